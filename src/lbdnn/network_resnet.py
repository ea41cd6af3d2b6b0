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

from .network import ACTIVATIONS, Network, check_architecture


class ResNet(Network):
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
        check_architecture("ResNet", activation, input_size=input_size, output_size=output_size, blocks=blocks,
                           width=width)
        self.input_size = int(input_size)
        self.output_size = int(output_size)
        self.blocks = int(blocks)
        self.width = int(width)
        self.activation = activation
        self._act, self._dact = ACTIVATIONS[activation]
        L, k = self.width, self.blocks
        #: (rows, cols) of W_in, V_1 … V_k, W_out; rows include the bias row.
        self.shapes = [(self.input_size + 1, L)] + [(L + 1, L)] * k + [(L + 1, self.output_size)]
        self.offsets = np.cumsum([0] + [r * c for r, c in self.shapes]).tolist()
        self.num_params = self.offsets[-1]

    # ------------------------------------------------------------------ parameters

    # ------------------------------------------------------------------ evaluation

    def forward(self, x, theta):
        x, theta = self._check(x, theta)
        return self.forward_batch(x[None, :], theta)[0]

    def forward_batch(self, X, theta):
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[1] != self.input_size:
            raise ValueError(f"ResNet: inputs must have {self.input_size} columns, got {X.shape[1]}")
        Ws = self.weights(np.asarray(theta, dtype=float))
        h = X @ Ws[0][:-1] + Ws[0][-1]
        for V in Ws[1:-1]:
            h = h + self._act(h) @ V[:-1] + V[-1]
        W = Ws[-1]
        return self._act(h) @ W[:-1] + W[-1]

    def forward_and_jacobian(self, x, theta, out=None):
        x, theta = self._check(x, theta)
        n, k, L = self.output_size, self.blocks, self.width
        Ws = self.weights(theta)
        o = self.offsets
        # Forward: keep every block's input φ_j = [ς(h_j); 1] and ς'(h_j).
        phi_in = np.append(x, 1.0)
        h = phi_in @ Ws[0]
        phis, ders = [], []
        for j in range(k + 1):
            s = self._act(h)
            phis.append(np.append(s, 1.0))
            ders.append(self._dact(h, s))
            if j < k:
                h = h + phis[j] @ Ws[j + 1]
        y = phis[k] @ Ws[-1]
        # The block views below need a C-ordered float64 J; any other ``out`` is filled by a copy.
        direct = out is not None and out.flags.c_contiguous and out.dtype == np.float64
        J = out if direct else np.empty((n, self.num_params))
        # Output layer: ∂Φ_i/∂W_out[a, b] = δ_ib φ_k[a]  (column-major: index b·(L+1) + a).
        Jout = J[:, o[k + 1]:o[k + 2]].reshape(n, n, L + 1)
        Jout[...] = 0.0
        Jout[np.arange(n), np.arange(n), :] = phis[k]
        # Backward through the residual blocks.
        B = Ws[-1][:-1].T * ders[k]                                   # ∂Φ/∂h_k, n × L
        for j in range(k, 0, -1):
            V = Ws[j]
            J[:, o[j]:o[j + 1]].reshape(n, L, L + 1)[...] = B[:, :, None] * phis[j - 1][None, None, :]
            B = B + (B @ V[:-1].T) * ders[j - 1]
        J[:, o[0]:o[1]].reshape(n, L, self.input_size + 1)[...] = B[:, :, None] * phi_in[None, None, :]
        if out is not None and not direct:
            out[...] = J
            J = out
        return y, J

    def describe(self) -> dict:
        return {"type": "ResNet", "input_size": self.input_size, "output_size": self.output_size,
                "blocks": self.blocks, "width": self.width, "activation": self.activation,
                "num_params": self.num_params}
