"""State-derivative observer (paper eq. (observer_2)), in integral form.

    d/dt r̂ = g u − ẍ_d + α1 (r − α1 e) + f̂ + α2 r̃
    f̂(t)   = f̂(t0) + k_f (r̃(t) − r̃(t0)) + ∫_{t0}^{t} (k_f α2 + 1) r̃ dτ,   r̃ = r − r̂

with ``r̂(t0) = r(t0)`` and ``f̂(t0) = 0``.  ``ṙ̃`` is never needed.  States step
once per control period by forward Euler (stable at the paper's gains:
the error dynamics ``ṙ̃ = f̃ − α2 r̃`` have ``Δt·α2 = 0.1``).

Timing of f̂ (:data:`TIMINGS`).  ``same-sample`` (default): the f̂ used at sample k is formed from r_k and
r̂_k, as the law reads.  ``previous-sample``: it is formed from r_{k−1} and r̂_k — at the end of the
previous sample, as the authors' code does — one sample older in r.  Both are first-order
discretizations of the same observer (they differ by O(Δt)); ``r̃ = r_k − r̂_k`` drives the step in both.
"""
from __future__ import annotations

import numpy as np

from ..errors import number_rule
from ..jit import kernel
from ..watch import watched


#: When f̂ is formed (module docstring): from the ``r`` of the sample where it is used, or of the one before.
TIMINGS = ("same-sample", "previous-sample")


#: the observer's flags (an int64 array), by index: f̂ started (``r̂(t0) = r(t0)`` done), a kept ``r`` exists
STARTED, HAS_R_F = 0, 1


@kernel
def observer_estimate(r, flags, r_f, r_hat, integral, r_tilde0, k_f, r_tilde, f_hat):
    """``r̃ = r − r̂`` and ``f̂ = k_f (r_f − r̂ − r̃(t0)) + ∫(k_f α2 + 1) r̃`` at the current sample, ``r_f`` the
    kept ``r`` of the previous sample once there is one (previous-sample timing), else ``r``; the first call
    sets ``r̂(t0) = r(t0)``."""
    n = r.shape[0]
    if flags[STARTED] == 0:
        for i in range(n):
            r_hat[i] = r[i]
        flags[STARTED] = 1
    kept = flags[HAS_R_F] != 0
    for i in range(n):
        r_tilde[i] = r[i] - r_hat[i]
        rf = r_f[i] if kept else r[i]
        f_hat[i] = k_f * ((rf - r_hat[i]) - r_tilde0[i]) + integral[i]


@kernel
def observer_advance(dt, e, r, gu, xdd_ref, alpha1, alpha2, k_f, keeps_r, flags, r_f, r_tilde, f_hat, r_hat,
                     integral):
    """One Euler step of ``r̂`` and of the integral with the sample's ``e, r, g u, ẍ_d, r̃, f̂``; with
    ``keeps_r`` (previous-sample timing) the sample's ``r`` is kept in ``r_f`` to form the next f̂."""
    for i in range(r.shape[0]):
        rt = r_tilde[i]
        r_hat[i] += dt * (gu[i] - xdd_ref[i] + alpha1 * (r[i] - alpha1 * e[i]) + f_hat[i] + alpha2 * rt)
        integral[i] += dt * (k_f * alpha2 + 1.0) * rt
    if keeps_r:
        for i in range(r.shape[0]):
            r_f[i] = r[i]
        flags[HAS_R_F] = 1


class StateDerivativeObserver:
    """Estimates ``f(x, ẋ)`` from ``r`` and the applied input.

    ``n`` is the number of coordinates, ``alpha1``, ``alpha2``, ``k_f`` the gains of the law above;
    ``timing`` (one of :data:`TIMINGS`) is the sample whose ``r`` forms f̂.
    """

    # what the compiled step caches or reads at every sample (lbdnn.watch)
    # (the gains meet their rule when written: the compiled step reads them unchecked)
    alpha1, alpha2, k_f = (watched(a, rule=number_rule(f"observer.{a}")) for a in ("alpha1", "alpha2", "k_f"))
    r_hat = watched("r_hat")

    def __init__(self, n: int, alpha1: float, alpha2: float, k_f: float, timing: str = "same-sample"):
        if timing not in TIMINGS:
            raise ValueError(f"observer timing must be one of {list(TIMINGS)}, got {timing!r}")
        self.n = n
        self.alpha1, self.alpha2, self.k_f = float(alpha1), float(alpha2), float(k_f)
        self.timing = timing
        self._keeps_r = timing == "previous-sample"   # decided once: advance() keeps its r to form f̂
        self.reset()

    def reset(self) -> None:
        self.r_hat = np.zeros(self.n)
        self.integral = np.zeros(self.n)   # ∫ (k_f α2 + 1) r̃ dτ
        self.r_tilde0 = np.zeros(self.n)
        self.f_hat = np.zeros(self.n)
        self._r_tilde = np.zeros(self.n)
        self._r_f = np.zeros(self.n)       # previous-sample timing: the r of the last advance, which forms f̂
        self._flags = np.zeros(2, dtype=np.int64)   # STARTED, HAS_R_F

    @property
    def started(self) -> bool:
        """Whether f̂ has started (the first :meth:`estimate` set ``r̂(t0) = r(t0)``)."""
        return bool(self._flags[STARTED])

    def kernel_args(self) -> tuple:
        """The observer's part of :func:`observer_estimate` after ``r``: flags, kept r, r̂, ∫, r̃(t0), k_f, r̃, f̂."""
        return (self._flags, self._r_f, self.r_hat, self.integral, self.r_tilde0, self.k_f, self._r_tilde,
                self.f_hat)

    def estimate(self, r: np.ndarray) -> np.ndarray:
        """``f̂`` at the current sample, given the current ``r`` (sets ``r̂(t0) = r(t0)`` on the first call)."""
        observer_estimate(np.ascontiguousarray(r, dtype=float), *self.kernel_args())
        return self.f_hat

    def advance(self, dt: float, e: np.ndarray, r: np.ndarray, gu: np.ndarray, xdd_ref: np.ndarray) -> None:
        """One Euler step of ``r̂`` and the integral with the sample's ``e, r, g u, ẍ_d``."""
        c = np.ascontiguousarray
        observer_advance(float(dt), c(e, dtype=float), c(r, dtype=float), c(gu, dtype=float),
                         c(xdd_ref, dtype=float), self.alpha1, self.alpha2, self.k_f, self._keeps_r, self._flags,
                         self._r_f, self._r_tilde, self.f_hat, self.r_hat, self.integral)

    def state(self) -> dict:
        return {"r_hat": self.r_hat.copy(), "integral": self.integral.copy(), "f_hat": self.f_hat.copy()}
