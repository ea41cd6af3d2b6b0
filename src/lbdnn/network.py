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


def check_architecture(kind: str, activation: str, **sizes) -> None:
    """Shared argument checks of the fully connected architectures (positive integer sizes, known ς)."""
    for name, val in sizes.items():
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
            raise ValueError(f"{kind}: {name} must be a positive integer, got {val!r}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"{kind}: activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")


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
        x = np.asarray(x, dtype=float)
        theta = np.asarray(theta, dtype=float)
        name = type(self).__name__
        if x.shape != (self.input_size,):
            raise ValueError(f"{name}: input must have shape ({self.input_size},), got {x.shape}")
        if theta.shape != (self.num_params,):
            raise ValueError(f"{name}: theta must have shape ({self.num_params},), got {theta.shape}")
        return x, theta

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
        """``θ̂(0) ~ U(low, high)`` element-wise from the generator ``rng`` (paper: U(−0.5, 0.5))."""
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

    @staticmethod
    def count_params(input_size: int, output_size: int, hidden_layers: int, neurons: int) -> int:
        """p of this architecture without building it: the sizes of :attr:`shapes` summed in closed form."""
        L, k = neurons, hidden_layers
        return (input_size + 1) * L + (k - 1) * (L + 1) * L + (L + 1) * output_size

    def __init__(self, input_size: int, output_size: int, hidden_layers: int, neurons: int, activation: str = "tanh"):
        check_architecture("MLP", activation, input_size=input_size, output_size=output_size,
                           hidden_layers=hidden_layers, neurons=neurons)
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
        # Work buffers of forward_and_jacobian, stacked over the hidden layers so that the
        # k−1 equally shaped hidden blocks of Φ' are written by one broadcast multiply:
        #   _Phi[j−1] = φ_j = [ς(Φ_{j−1}); 1] (j = 1..k),  _Z[j] = Φ_j pre-activation,
        #   _B[j] = B_j = ∂Φ/∂Φ_j (j = 0..k−1; B_k = I_n is implicit).
        self._Phi = np.ones((k, L + 1))
        self._Z = np.empty((k, L))
        self._B = np.empty((k, self.output_size, L))
        self._eye = np.eye(self.output_size)
        # Per-layer views of those buffers, made once (a view costs as much as a tiny op).
        self._Zv = list(self._Z)
        self._Sv = [row[:-1] for row in self._Phi]
        self._Phiv = list(self._Phi)
        self._Bv = list(self._B)
        self._D = np.empty((k, L))
        self._bcast = (self._B[0][:, :, None], self._phi[0][None, None, :],
                       self._B[1:].transpose(1, 0, 2)[:, :, :, None], self._Phi[None, :k - 1, None, :],
                       self._eye[:, :, None], self._Phi[k - 1][None, None, :])
        self._fphi = [np.ones(r) for r, _ in self.shapes]   # forward()'s own buffers
        self._fz = [np.empty(L) for _ in range(k)]
        self._theta_views = (None, None)     # (θ array, its weight views) — θ̂ is updated in place
        self._out_views: dict[int, tuple] = {}

    def _views_of(self, theta):
        """``V_j`` and ``V_j[:-1]ᵀ`` as views of ``theta``, cached while the same array is passed."""
        held, views = self._theta_views
        if held is not theta:
            Vs = self.weights(theta)
            views = (Vs, [V[:-1, :].T for V in Vs])
            self._theta_views = (theta, views)
        return views

    def _blocks_of(self, J, cache=True):
        """Views of ``J`` (C-ordered) for the input block, the stacked hidden blocks and the output block."""
        hit = self._out_views.get(id(J)) if cache else None
        if hit is not None and hit[0] is J:
            return hit[1]
        n, k, L, o = self.output_size, self.hidden_layers, self.neurons, self.offsets
        blocks = (J[:, o[0]:o[1]].reshape(n, L, self.input_size + 1),       # [i, b, a] = B_0[i,b] φ_0[a]
                  J[:, o[1]:o[k]].reshape(n, k - 1, L, L + 1),             # [i, j−1, b, a], j = 1..k−1
                  J[:, o[k]:o[k + 1]].reshape(n, n, L + 1))                # [i, b, a] = δ_ib φ_k[a]
        if cache:
            if len(self._out_views) > 8:
                self._out_views.clear()
            self._out_views[id(J)] = (J, blocks)                            # holds J: the id stays unique
        return blocks

    def forward(self, x, theta):
        x, theta = self._check(x, theta)
        Vs, _ = self._views_of(theta)
        h = self._fphi[0]                     # [x; 1], then [ς(Φ_j); 1] in preallocated buffers
        h[:-1] = x
        for V, nxt, z in zip(Vs[:-1], self._fphi[1:], self._fz):
            np.dot(h, V, out=z)
            if self.activation == "tanh":
                np.tanh(z, out=nxt[:-1])
            else:
                nxt[:-1] = self._act(z)
            h = nxt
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
        Vs, Wt = self._views_of(theta)
        phi0, Z, S, B = self._phi[0], self._Zv, self._Sv, self._Bv
        tanh = self.activation == "tanh"
        # Forward: Φ_j = V_jᵀ φ_j, φ_{j+1} = [ς(Φ_j); 1] written straight into the stacked buffer.
        phi0[:-1] = x
        h = phi0
        for j in range(k):
            np.dot(h, Vs[j], out=Z[j])
            if tanh:
                np.tanh(Z[j], out=S[j])
            else:
                S[j][...] = self._act(Z[j])
            h = self._Phiv[j]
        y = h @ Vs[k]
        # The block views below need a C-ordered J; any other ``out`` is filled by a copy.
        direct = out is not None and out.flags.c_contiguous and out.dtype == np.float64
        J = out if direct else np.empty((n, self.num_params))
        # Backward: B_k = I_n,  B_{j−1} = (B_j V_j[:-1]ᵀ) ⊙ ς'(Φ_{j−1})  (ς' of all layers at once).
        if tanh:                                                    # ς' = 1 − ς²
            D = np.multiply(self._Phi[:, :-1], self._Phi[:, :-1], out=self._D)
            np.subtract(1.0, D, out=D)
        else:
            D = self._dact(self._Z, self._Phi[:, :-1])
        np.multiply(Wt[k], D[k - 1], out=B[k - 1])
        for j in range(k - 1, 0, -1):
            np.dot(B[j], Wt[j], out=B[j - 1])
            np.multiply(B[j - 1], D[j - 1], out=B[j - 1])
        # Φ' block j, row i: vec of outer(φ_j, B_j[i]) in column-major order (eq. (Phiprime_j)).
        J0, Jh, Jk = self._blocks_of(J, cache=direct)
        b0, p0, bh, ph, ek, pk = self._bcast
        np.multiply(b0, p0, out=J0)
        if k > 1:
            np.multiply(bh, ph, out=Jh)                             # all k−1 hidden blocks at once
        np.multiply(ek, pk, out=Jk)
        if out is not None and not direct:
            out[...] = J
            J = out
        return y, J

    def describe(self) -> dict:
        return {"type": "MLP", "input_size": self.input_size, "output_size": self.output_size,
                "hidden_layers": self.hidden_layers, "neurons": self.neurons,
                "activation": self.activation, "num_params": self.num_params}
