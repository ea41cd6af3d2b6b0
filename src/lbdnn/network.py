"""The DNN Φ(σ, θ) and its analytic Jacobian Φ'(σ, θ) = ∂Φ/∂θ.

Layer recursion (paper eq. (phij_dnn)): ``Φ_0 = V_0ᵀ [σ; 1]``,
``Φ_j = V_jᵀ [ς(Φ_{j−1}); 1]``, ``Φ = Φ_k``.  ``θ`` stacks ``vec(V_0) … vec(V_k)``
with ``vec`` stacking columns (column-major), so the block of ``Φ'`` for ``V_j``
is ``B_j ⊗ φ_jᵀ`` row by row (eq. (Phiprime_j)): ``∂Φ_i/∂V_j[a, b] = B_j[i, b] φ_j[a]``
with ``B_j = ∂Φ/∂Φ_j``.  No Kronecker product with an identity is ever formed.

Any other architecture plugs into the controllers through the same
:class:`Network` interface (``num_params``, ``forward``, ``jacobian``,
``forward_and_jacobian``, ``forward_batch``, ``init_params``).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
import math

import numpy as np

from .jit import kernel

#: name → the code the kernels switch on.
ACTIVATIONS = {"tanh": 0, "sigmoid": 1, "swish": 2}


@kernel
def activation(z, kind):
    """ς(z): tanh (0), the logistic written overflow-free through tanh (1), swish z·logistic(z) (2)."""
    if kind == 0:
        return math.tanh(z)
    sg = 0.5 * (1.0 + math.tanh(0.5 * z))
    if kind == 1:
        return sg
    return z * sg


@kernel
def activation_slope(z, s, kind):
    """ς'(z) given ``s = ς(z)``."""
    if kind == 0:
        return 1.0 - s * s
    if kind == 1:
        return s * (1.0 - s)
    sg = 0.5 * (1.0 + math.tanh(0.5 * z))
    return sg + z * sg * (1.0 - sg)


@kernel
def mlp_forward(x, theta, offs, rows, k, L, n, kind, Phi, D, y):
    """Φ(x, θ) into ``y``: ``Φ_j = V_jᵀ φ_j``, ``φ_{j+1} = [ς(Φ_j); 1]`` kept in ``Phi[j+1]`` (``Phi[0] = [x; 1]``),
    ς'(Φ_j) in ``D[j]``.  ``V_j[a, b] = θ[offs[j] + a + b·rows[j]]`` (column-major vec)."""
    ni = x.shape[0]
    for a in range(ni):
        Phi[0, a] = x[a]
    Phi[0, ni] = 1.0
    for j in range(k):
        rj = rows[j]
        off = offs[j]
        for b in range(L):
            base = off + b * rj
            s = 0.0
            for a in range(rj):
                s += Phi[j, a] * theta[base + a]
            sv = activation(s, kind)
            Phi[j + 1, b] = sv
            D[j, b] = activation_slope(s, sv, kind)
        Phi[j + 1, L] = 1.0
    off = offs[k]
    rk = L + 1
    for i in range(n):
        base = off + i * rk
        s = 0.0
        for a in range(rk):
            s += Phi[k, a] * theta[base + a]
        y[i] = s


@kernel
def mlp_forward_jacobian(x, theta, offs, rows, k, L, n, kind, Phi, D, B, Bn, y, J):
    """Φ into ``y`` and Φ' = ∂Φ/∂θ into ``J`` (n×p): block j is ``B_j[i, b] φ_j[a]`` at column
    ``offs[j] + a + b·rows[j]`` (eq. (Phiprime_j)); ``B_k = I``, ``B_{j−1} = (B_j V_j[:-1]ᵀ) ⊙ ς'(Φ_{j−1})``."""
    mlp_forward(x, theta, offs, rows, k, L, n, kind, Phi, D, y)
    off = offs[k]
    rk = L + 1
    for i in range(n):                        # output block: ∂Φ_i/∂V_k[a, b] = δ_ib φ_k[a]
        for c in range(off, offs[k + 1]):
            J[i, c] = 0.0
        for a in range(rk):
            J[i, off + a + i * rk] = Phi[k, a]
    for i in range(n):                        # B_{k−1}[i, c] = V_k[c, i] ς'(Φ_{k−1})[c]
        for c in range(L):
            B[i, c] = theta[off + c + i * rk] * D[k - 1, c]
    for j in range(k - 1, -1, -1):
        rj = rows[j]
        off = offs[j]
        for i in range(n):
            for b in range(L):
                bb = B[i, b]
                base = off + b * rj
                for a in range(rj):
                    J[i, base + a] = bb * Phi[j, a]
        if j > 0:
            for i in range(n):
                for c in range(L):
                    s = 0.0
                    for b in range(L):
                        s += B[i, b] * theta[off + c + b * rj]
                    Bn[i, c] = s * D[j - 1, c]
            for i in range(n):
                for c in range(L):
                    B[i, c] = Bn[i, c]


@kernel
def mlp_forward_batch(X, theta, offs, rows, k, L, n, kind, Phi, D, Y):
    """Φ at each row of ``X`` into the rows of ``Y``."""
    for r in range(X.shape[0]):
        mlp_forward(X[r], theta, offs, rows, k, L, n, kind, Phi, D, Y[r])


#: the most weights a built-in network is built with (8 GB of θ̂ alone; the composite law's Γ needs p² of them)
MAX_PARAMS = 10 ** 9


def check_architecture(kind: str, activation: str, count=None, **sizes) -> None:
    """Shared argument checks of the fully connected architectures (positive integer sizes, known ς; with
    ``count``, called with the sizes in their order (``count(*sizes.values())``), the network's p, at most
    :data:`MAX_PARAMS`: a size that would exhaust memory is named, not a ``MemoryError`` of its buffers)."""
    for name, val in sizes.items():
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
            raise ValueError(f"{kind}: {name} must be a positive integer, got {val!r}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"{kind}: activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    if count is not None:
        p = count(*(int(v) for v in sizes.values()))
        if p > MAX_PARAMS:
            raise ValueError(f"{kind}: {', '.join(f'{k} = {v}' for k, v in sizes.items())} make p = {p:.3g} weights, "
                             f"more than {MAX_PARAMS:.0e} (memory)")


class Network(ABC):
    """Interface every architecture implements for the adaptation laws."""

    input_size: int
    output_size: int
    num_params: int

    @abstractmethod
    def forward(self, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Φ(x, θ) for the input ``x`` and the weights ``theta``, shape ``(output_size,)``."""

    @abstractmethod
    def forward_and_jacobian(self, x, theta, out=None) -> tuple[np.ndarray, np.ndarray]:
        """``(Φ, Φ')`` at ``x`` and ``theta`` in one pass; ``out`` is an optional ``(output_size, num_params)`` buffer."""

    def _check(self, x, theta):
        """``(x, θ)`` as float arrays of shapes ``(input_size,)`` and ``(num_params,)``, else a named error."""
        if (type(x) is np.ndarray and type(theta) is np.ndarray and x.dtype == np.float64 == theta.dtype
                and x.shape == (self.input_size,) and theta.shape == (self.num_params,)
                and x.flags.c_contiguous and theta.flags.c_contiguous):
            return x, theta                             # the controller's own arrays: nothing to convert
        x = np.ascontiguousarray(x, dtype=float)        # one compiled specialization of the kernels
        if x.shape != (self.input_size,):
            raise ValueError(f"{type(self).__name__}: input must have shape ({self.input_size},), got {x.shape}")
        return x, self._check_theta(theta)

    def _check_theta(self, theta):
        """``θ`` as a float array of shape ``(num_params,)``, else a named error."""
        theta = np.ascontiguousarray(theta, dtype=float)
        if theta.shape != (self.num_params,):
            raise ValueError(f"{type(self).__name__}: theta must have shape ({self.num_params},), got {theta.shape}")
        return theta

    def weights(self, theta: np.ndarray) -> list[np.ndarray]:
        """Column-major views of the layer matrices in ``theta`` (layered architectures with ``shapes``, ``offsets``)."""
        return [theta[a:b].reshape(s, order="F") for a, b, s in zip(self.offsets[:-1], self.offsets[1:], self.shapes)]

    def jacobian(self, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Φ'(x, θ) = ∂Φ/∂θ at ``x`` and ``theta``, shape ``(output_size, num_params)``."""
        return self.forward_and_jacobian(x, theta)[1]

    def forward_batch(self, X: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Φ at each row of ``X`` (``(N, input_size)``) with the weights ``theta`` → ``(N, output_size)``."""
        return np.array([self.forward(x, theta) for x in np.atleast_2d(X)])

    def init_params(self, rng: np.random.Generator, low: float = -0.5, high: float = 0.5) -> np.ndarray:
        """``θ̂(0) ~ U(low, high)`` element-wise from the generator ``rng`` (paper: U(−0.5, 0.5)); ``low < high``,
        both finite, ``high − low`` too."""
        for name, v in (("low", low), ("high", high)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise ValueError(f"init_params: {name} must be a finite number, got {v!r}")
        if not (low < high and math.isfinite(float(high) - float(low))):
            raise ValueError(f"init_params: must have low < high and a finite high − low, got low = {low!r}, "
                             f"high = {high!r}")
        return rng.uniform(low, high, size=self.num_params)

    def describe(self) -> dict:
        return {"type": type(self).__name__, "num_params": self.num_params}


class CompiledNetwork(Network):
    """A built-in architecture: its forward pass, batch and Jacobian are kernels (``_forward``,
    ``_forward_batch``, ``_forward_jacobian``, set by the subclass) called on :meth:`kernel_args`; the
    compiled sample calls the same kernels on the same arguments."""

    _forward = _forward_batch = _forward_jacobian = None

    def kernel_args(self) -> tuple:
        """The architecture and work buffers that follow ``(x, θ)`` in the kernels."""
        raise NotImplementedError

    def forward(self, x, theta):
        x, theta = self._check(x, theta)
        y = np.empty(self.output_size)
        self._forward(x, theta, *self.kernel_args(), y)
        return y

    def forward_batch(self, X, theta):
        X = np.ascontiguousarray(np.atleast_2d(np.asarray(X, dtype=float)))
        if X.ndim != 2 or X.shape[1] != self.input_size:
            raise ValueError(f"{type(self).__name__}: inputs must have shape (N, {self.input_size}), got {X.shape}")
        Y = np.empty((X.shape[0], self.output_size))
        self._forward_batch(X, self._check_theta(theta), *self.kernel_args(), Y)
        return Y

    def forward_and_jacobian(self, x, theta, out=None):
        x, theta = self._check(x, theta)
        if out is not None and getattr(out, "shape", None) != (self.output_size, self.num_params):
            raise ValueError(f"{type(self).__name__}: out must have shape ({self.output_size}, {self.num_params}), "
                             f"got {getattr(out, 'shape', type(out).__name__)}")
        direct = out is not None and out.flags.c_contiguous and out.dtype == np.float64
        J = out if direct else np.empty((self.output_size, self.num_params))
        y = np.empty(self.output_size)
        self._forward_jacobian(x, theta, *self.kernel_args(), self._B, self._Bn, y, J)
        if out is not None and not direct:
            out[...] = J
            J = out
        return y, J


class MLP(CompiledNetwork):
    """Fully connected network with ``hidden_layers`` layers of ``neurons`` units.

    Parameters
    ----------
    input_size : int
        Length of σ (``2n`` for the controllers).
    output_size : int
        Length of Φ (``n``).
    hidden_layers : int
        ``k ≥ 1``.
    neurons : int
        ``L ≥ 1`` units per hidden layer.
    activation : str
        ``"tanh"`` (default), ``"sigmoid"`` or ``"swish"``.
    """

    @staticmethod
    def count_params(input_size: int, output_size: int, hidden_layers: int, neurons: int) -> int:
        """p of this architecture without building it: the sizes of :attr:`shapes` summed in closed form."""
        L, k = neurons, hidden_layers
        return (input_size + 1) * L + (k - 1) * (L + 1) * L + (L + 1) * output_size

    def __init__(self, input_size: int, output_size: int, hidden_layers: int, neurons: int, activation: str = "tanh"):
        check_architecture("MLP", activation, MLP.count_params, input_size=input_size, output_size=output_size,
                           hidden_layers=hidden_layers, neurons=neurons)
        self.input_size = int(input_size)
        self.output_size = int(output_size)
        self.hidden_layers = int(hidden_layers)
        self.neurons = int(neurons)
        self.activation = activation
        L, k = self.neurons, self.hidden_layers
        # (rows, cols) of V_0 … V_k; rows include the bias row.
        self.shapes = [(self.input_size + 1, L)] + [(L + 1, L)] * (k - 1) + [(L + 1, self.output_size)]
        self.offsets = np.cumsum([0] + [r * c for r, c in self.shapes]).tolist()
        self.num_params = self.offsets[-1]
        self._offs = np.array(self.offsets, dtype=np.int64)
        self._rows = np.array([r for r, _ in self.shapes], dtype=np.int64)
        self._kind = ACTIVATIONS[activation]
        # The kernels' work buffers: φ_j (row j), ς'(Φ_j), B_j and its successor.
        self._Phi = np.ones((k + 1, max(self.input_size, L) + 1))
        self._D = np.empty((k, L))
        self._B = np.empty((self.output_size, L))
        self._Bn = np.empty((self.output_size, L))

    _forward, _forward_batch, _forward_jacobian = (staticmethod(mlp_forward), staticmethod(mlp_forward_batch),
                                                   staticmethod(mlp_forward_jacobian))

    def kernel_args(self) -> tuple:
        """The architecture and work buffers that follow ``(x, θ)`` in the MLP kernels."""
        return (self._offs, self._rows, self.hidden_layers, self.neurons, self.output_size, self._kind,
                self._Phi, self._D)

    def describe(self) -> dict:
        return {"type": "MLP", "input_size": self.input_size, "output_size": self.output_size,
                "hidden_layers": self.hidden_layers, "neurons": self.neurons,
                "activation": self.activation, "num_params": self.num_params}
