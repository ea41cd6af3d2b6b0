"""A residual fully connected network Φ(σ, θ) with its analytic Jacobian ∂Φ/∂θ.

The paper's footnote admits other architectures than the fully connected one (ResNets, LSTMs);
this one plugs into the adaptation laws through the same :class:`lbdnn.network.Network`
interface, with no change to them.  Layers (width ``L``, ``k`` residual blocks)::

    h_0 = W_inᵀ [σ; 1]                              input layer, linear, R^{2n} → R^L
    h_j = h_{j−1} + V_jᵀ [ς(h_{j−1}); 1]            residual block j = 1..k
    Φ   = W_outᵀ [ς(h_k); 1]                        output layer, linear, R^L → R^n

``W_in ∈ R^{(2n+1)×L}``, ``V_j ∈ R^{(L+1)×L}``, ``W_out ∈ R^{(L+1)×n}`` and
``θ = [vec(W_in); vec(V_1); …; vec(V_k); vec(W_out)]`` with ``vec`` stacking columns, as for
the MLP, so ``p = (2n+1)L + k(L+1)L + (L+1)n`` (two-link, ``k = L = 5``: ``p = 187``).

Jacobian: with ``B_j = ∂Φ/∂h_j`` (``n × L``), ``B_k = W_out[:-1]ᵀ ⊙ ς'(h_k)`` and the residual
recursion ``B_{j−1} = B_j + (B_j V_j[:-1]ᵀ) ⊙ ς'(h_{j−1})`` (the identity path of the block).
The block of ``Φ'`` for a layer with input ``φ`` and output gradient ``B`` is the outer product
``∂Φ_i/∂W[a, b] = B[i, b] φ[a]`` (eq. (Phiprime_j)'s structure); no Kronecker product is formed.
"""
from __future__ import annotations

import numpy as np

from .jit import kernel
from .network import ACTIVATIONS, CompiledNetwork, activation, activation_slope, check_architecture


@kernel
def resnet_forward(x, theta, offs, k, L, n, kind, Phi, D, h, y):
    """Φ(x, θ) into ``y``; ``Phi[0] = [x; 1]``, ``Phi[j+1] = φ_j = [ς(h_j); 1]``, ``D[j] = ς'(h_j)``."""
    ni = x.shape[0]
    for a in range(ni):
        Phi[0, a] = x[a]
    Phi[0, ni] = 1.0
    ri = ni + 1
    for b in range(L):                                 # h_0 = W_inᵀ [x; 1]
        s = 0.0
        for a in range(ri):
            s += Phi[0, a] * theta[b * ri + a]
        h[b] = s
    rl = L + 1
    for j in range(k + 1):
        for b in range(L):
            sv = activation(h[b], kind)
            Phi[j + 1, b] = sv
            D[j, b] = activation_slope(h[b], sv, kind)
        Phi[j + 1, L] = 1.0
        if j < k:                                      # h_{j+1} = h_j + V_{j+1}ᵀ φ_j
            off = offs[j + 1]
            for b in range(L):
                s = 0.0
                for a in range(rl):
                    s += Phi[j + 1, a] * theta[off + b * rl + a]
                h[b] += s
    off = offs[k + 1]
    for i in range(n):                                 # Φ = W_outᵀ φ_k
        s = 0.0
        for a in range(rl):
            s += Phi[k + 1, a] * theta[off + i * rl + a]
        y[i] = s


@kernel
def resnet_forward_jacobian(x, theta, offs, k, L, n, kind, Phi, D, h, B, Bn, y, J):
    """Φ into ``y`` and Φ' into ``J`` (n×p) by the residual recursion of the module docstring."""
    resnet_forward(x, theta, offs, k, L, n, kind, Phi, D, h, y)
    rl = L + 1
    off = offs[k + 1]
    for i in range(n):                                 # output block: δ_ib φ_k[a]
        for c in range(off, offs[k + 2]):
            J[i, c] = 0.0
        for a in range(rl):
            J[i, off + a + i * rl] = Phi[k + 1, a]
    for i in range(n):                                 # B_k = W_out[:-1]ᵀ ⊙ ς'(h_k)
        for c in range(L):
            B[i, c] = theta[off + c + i * rl] * D[k, c]
    for j in range(k, 0, -1):
        off = offs[j]
        for i in range(n):                             # block V_j: B_j[i, b] φ_{j−1}[a]
            for b in range(L):
                bb = B[i, b]
                for a in range(rl):
                    J[i, off + b * rl + a] = bb * Phi[j, a]
        for i in range(n):                             # B_{j−1} = B_j + (B_j V_j[:-1]ᵀ) ⊙ ς'(h_{j−1})
            for c in range(L):
                s = 0.0
                for b in range(L):
                    s += B[i, b] * theta[off + c + b * rl]
                Bn[i, c] = B[i, c] + s * D[j - 1, c]
        for i in range(n):
            for c in range(L):
                B[i, c] = Bn[i, c]
    ri = x.shape[0] + 1
    for i in range(n):                                 # input block: B_0[i, b] [x; 1][a]
        for b in range(L):
            bb = B[i, b]
            for a in range(ri):
                J[i, b * ri + a] = bb * Phi[0, a]


@kernel
def resnet_forward_batch(X, theta, offs, k, L, n, kind, Phi, D, h, Y):
    """Φ at each row of ``X`` into the rows of ``Y``."""
    for r in range(X.shape[0]):
        resnet_forward(X[r], theta, offs, k, L, n, kind, Phi, D, h, Y[r])


class ResNet(CompiledNetwork):
    """Residual fully connected network: linear input layer, ``blocks`` residual blocks, linear output.

    Parameters
    ----------
    input_size : int
        Length of σ (``2n`` for the controllers).
    output_size : int
        Length of Φ (``n``).
    blocks : int
        ``k ≥ 1`` residual blocks (the setting ``network.hidden_layers``).
    width : int
        ``L ≥ 1`` units per block (the setting ``network.neurons``).
    activation : str
        ``"tanh"`` (default), ``"sigmoid"`` or ``"swish"``.
    """

    @staticmethod
    def count_params(input_size: int, output_size: int, blocks: int, width: int) -> int:
        """p of this architecture without building it: the sizes of :attr:`shapes` summed in closed form."""
        L, k = width, blocks
        return (input_size + 1) * L + k * (L + 1) * L + (L + 1) * output_size

    def __init__(self, input_size: int, output_size: int, blocks: int, width: int, activation: str = "tanh"):
        check_architecture("ResNet", activation, ResNet.count_params, input_size=input_size, output_size=output_size,
                           blocks=blocks, width=width)
        self.input_size = int(input_size)
        self.output_size = int(output_size)
        self.blocks = int(blocks)
        self.width = int(width)
        self.activation = activation
        L, k = self.width, self.blocks
        #: (rows, cols) of W_in, V_1 … V_k, W_out; rows include the bias row.
        self.shapes = [(self.input_size + 1, L)] + [(L + 1, L)] * k + [(L + 1, self.output_size)]
        self.offsets = np.cumsum([0] + [r * c for r, c in self.shapes]).tolist()
        self.num_params = self.offsets[-1]

        self._offs = np.array(self.offsets, dtype=np.int64)
        self._kind = ACTIVATIONS[activation]
        self._Phi = np.ones((k + 2, max(self.input_size, L) + 1))     # [x; 1], φ_0 … φ_k
        self._D = np.empty((k + 1, L))
        self._h = np.empty(L)
        self._B = np.empty((self.output_size, L))
        self._Bn = np.empty((self.output_size, L))

    _forward, _forward_batch, _forward_jacobian = (staticmethod(resnet_forward), staticmethod(resnet_forward_batch),
                                                   staticmethod(resnet_forward_jacobian))

    def kernel_args(self) -> tuple:
        """The architecture and work buffers that follow ``(x, θ)`` in the ResNet kernels."""
        return (self._offs, self.blocks, self.width, self.output_size, self._kind, self._Phi, self._D, self._h)

    def describe(self) -> dict:
        return {"type": "ResNet", "input_size": self.input_size, "output_size": self.output_size,
                "blocks": self.blocks, "width": self.width, "activation": self.activation,
                "num_params": self.num_params}
