"""The DNN Φ(σ, θ) and its analytic Jacobian Φ'(σ, θ) = ∂Φ/∂θ (SPEC §2).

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

import numpy as np


def _tanh(z):
    return np.tanh(z)


def _dtanh(z, s):
    return 1.0 - s * s


def _sigmoid(z):
    return 0.5 * (1.0 + np.tanh(0.5 * z))  # overflow-free logistic


def _dsigmoid(z, s):
    return s * (1.0 - s)


def _swish(z):
    return z * _sigmoid(z)


def _dswish(z, s):
    sg = _sigmoid(z)
    return sg + z * sg * (1.0 - sg)


#: name → (ς, ς') where ς' takes the pre-activation ``z`` and ``ς(z)``.
ACTIVATIONS = {
    "tanh": (_tanh, _dtanh),
    "sigmoid": (_sigmoid, _dsigmoid),
    "swish": (_swish, _dswish),
}


class Network(ABC):
    """Interface every architecture implements for the adaptation laws."""

    input_size: int
    output_size: int
    num_params: int

    @abstractmethod
    def forward(self, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Φ(x, θ), shape ``(output_size,)``."""

    @abstractmethod
    def forward_and_jacobian(self, x, theta, out=None) -> tuple[np.ndarray, np.ndarray]:
        """``(Φ, Φ')`` in one pass; ``out`` is an optional ``(output_size, num_params)`` buffer."""

    def jacobian(self, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Φ'(x, θ) = ∂Φ/∂θ, shape ``(output_size, num_params)``."""
        return self.forward_and_jacobian(x, theta)[1]

    def forward_batch(self, X: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Φ at each row of ``X`` (``(N, input_size)``) → ``(N, output_size)``."""
        return np.array([self.forward(x, theta) for x in np.atleast_2d(X)])

    def init_params(self, rng: np.random.Generator, low: float = -0.5, high: float = 0.5) -> np.ndarray:
        """``θ̂(0) ~ U(low, high)`` element-wise (paper: U(−0.5, 0.5))."""
        return rng.uniform(low, high, size=self.num_params)

    def describe(self) -> dict:
        return {"type": type(self).__name__, "num_params": self.num_params}


class MLP(Network):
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

    def __init__(self, input_size: int, output_size: int, hidden_layers: int, neurons: int, activation: str = "tanh"):
        for name, val in (("input_size", input_size), ("output_size", output_size),
                          ("hidden_layers", hidden_layers), ("neurons", neurons)):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
                raise ValueError(f"MLP: {name} must be a positive integer, got {val!r}")
        if activation not in ACTIVATIONS:
            raise ValueError(f"MLP: activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        self.input_size = int(input_size)
        self.output_size = int(output_size)
        self.hidden_layers = int(hidden_layers)
        self.neurons = int(neurons)
        self.activation = activation
        self._act, self._dact = ACTIVATIONS[activation]
        L, k = self.neurons, self.hidden_layers
        # (rows, cols) of V_0 … V_k; rows include the bias row.
        self.shapes = [(self.input_size + 1, L)] + [(L + 1, L)] * (k - 1) + [(L + 1, self.output_size)]
        self.offsets = np.cumsum([0] + [r * c for r, c in self.shapes]).tolist()
        self.num_params = self.offsets[-1]
        # Preallocated augmented layer inputs φ_j (last entry is the constant 1).
        self._phi = [np.ones(r) for r, _ in self.shapes]

    def weights(self, theta: np.ndarray) -> list[np.ndarray]:
        """Views ``V_0 … V_k`` into ``theta`` (column-major, no copy)."""
        return [theta[a:b].reshape(s, order="F") for a, b, s in zip(self.offsets[:-1], self.offsets[1:], self.shapes)]

    def _check(self, x, theta):
        x = np.asarray(x, dtype=float)
        theta = np.asarray(theta, dtype=float)
        if x.shape != (self.input_size,):
            raise ValueError(f"MLP: input must have shape ({self.input_size},), got {x.shape}")
        if theta.shape != (self.num_params,):
            raise ValueError(f"MLP: theta must have shape ({self.num_params},), got {theta.shape}")
        return x, theta

    def forward(self, x, theta):
        x, theta = self._check(x, theta)
        Vs = self.weights(theta)
        h = np.append(x, 1.0)
        for V in Vs[:-1]:
            h = np.append(self._act(h @ V), 1.0)
        return h @ Vs[-1]

    def forward_batch(self, X, theta):
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[1] != self.input_size:
            raise ValueError(f"MLP: inputs must have {self.input_size} columns, got {X.shape[1]}")
        Vs = self.weights(np.asarray(theta, dtype=float))
        ones = np.ones((X.shape[0], 1))
        h = np.hstack([X, ones])
        for V in Vs[:-1]:
            h = np.hstack([self._act(h @ V), ones])
        return h @ Vs[-1]

    def forward_and_jacobian(self, x, theta, out=None):
        x, theta = self._check(x, theta)
        n, k = self.output_size, self.hidden_layers
        Vs = self.weights(theta)
        phi = self._phi
        phi[0][:-1] = x
        zs, ss = [], []
        for j in range(k):
            z = phi[j] @ Vs[j]
            s = self._act(z)
            zs.append(z)
            ss.append(s)
            phi[j + 1][:-1] = s
        y = phi[k] @ Vs[k]
        J = np.empty((n, self.num_params)) if out is None else out
        # Backpropagate B_j = ∂Φ/∂Φ_j from B_k = I_n.
        B = np.eye(n)
        for j in range(k, -1, -1):
            a, b = self.offsets[j], self.offsets[j + 1]
            r, c = self.shapes[j]
            # Block j, row i: vec of outer(φ_j, B[i]) in column-major order.
            np.multiply(B[:, :, None], phi[j][None, None, :], out=J[:, a:b].reshape(n, c, r))
            if j > 0:
                B = (B @ Vs[j][:-1, :].T) * self._dact(zs[j - 1], ss[j - 1])
        return y, J

    def describe(self) -> dict:
        return {"type": "MLP", "input_size": self.input_size, "output_size": self.output_size,
                "hidden_layers": self.hidden_layers, "neurons": self.neurons,
                "activation": self.activation, "num_params": self.num_params}
