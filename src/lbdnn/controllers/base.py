"""What every controller shares: ``step(t, measurement) -> u`` and its own state.

A controller is a digital controller: call :meth:`Controller.step` once per
control period with the current time and the measured ``[x, ẋ]`` (length ``2n``)
and apply the returned ``u`` until the next call (zero-order hold).  Passing
``None`` as the measurement means state feedback is lost at that sample; each
controller then applies its open-loop law with its internal states
frozen.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from ..errors import (ControllerError, LbdnnError, MeasurementError, SettingsError,  # noqa: F401
                      SingularInputMatrixError, not_numbers)
from ..jit import entry_point, kernel, scratch
from ..plants.base import Plant
from ..references import Reference


@kernel(hold_lock=True)     # 0.3 µs: releasing the interpreter lock would cost more (see kernel)
def all_finite(y):
    """Whether every entry of the vector ``y`` is finite."""
    for v in y:
        if not math.isfinite(v):
            return False
    return True


_finite = None

#: what a failing sample raises (besides lbdnn's own errors), turned into a ControllerError by step()
STEP_FAILURES = (ArithmeticError, ValueError, TypeError, IndexError, MemoryError, np.linalg.LinAlgError)


def _is_finite(y: np.ndarray) -> bool:
    """:func:`all_finite` of a float64 vector, called through its entry point (0.3 µs; ``y.dot(y)`` took 1)."""
    global _finite
    if _finite is None:
        _finite = entry_point(all_finite, np.zeros(1))
    return _finite(y)


@kernel
def g_pinv_solve(g, v, out):
    """``out = g⁺ v`` with ``g⁺ = gᵀ (g gᵀ)⁻¹`` (``g`` square: ``g⁻¹ v``), by LU with partial pivoting.

    Returns 0 when done, 1 when ``g`` or ``v`` is not finite, 2 when the solve breaks down (a zero
    pivot or a non-finite result), 3 when the result is so large against ``v`` that the condition number
    must be checked (the caller's SVD, only then).
    """
    n, m = g.shape
    for i in range(n):
        if not np.isfinite(v[i]):
            return 1
        for j in range(m):
            if not np.isfinite(g[i, j]):
                return 1
    a = scratch(n * n).reshape((n, n))
    if n == m:
        a[:, :] = g
    else:
        for i in range(n):
            for k in range(n):
                acc = 0.0
                for j in range(m):
                    acc += g[i, j] * g[k, j]
                a[i, k] = acc
    amax = 0.0
    vmax = 0.0
    for i in range(n):
        vmax = max(vmax, abs(v[i]))
        for k in range(n):
            amax = max(amax, abs(a[i, k]))
    sol = scratch(n)
    for i in range(n):
        sol[i] = v[i]
    for c in range(n):                       # elimination with partial pivoting
        piv = c
        for i in range(c + 1, n):
            if abs(a[i, c]) > abs(a[piv, c]):
                piv = i
        if a[piv, c] == 0.0:
            return 2
        if piv != c:
            for k in range(n):
                a[c, k], a[piv, k] = a[piv, k], a[c, k]
            sol[c], sol[piv] = sol[piv], sol[c]
        for i in range(c + 1, n):
            f = a[i, c] / a[c, c]
            for k in range(c + 1, n):
                a[i, k] -= f * a[c, k]
            sol[i] -= f * sol[c]
    smax = 0.0
    for c in range(n - 1, -1, -1):
        acc = sol[c]
        for k in range(c + 1, n):
            acc -= a[c, k] * sol[k]
        sol[c] = acc / a[c, c]
        if not np.isfinite(sol[c]):
            return 2
        smax = max(smax, abs(sol[c]))
    if n == m:
        out[:] = sol
    else:
        for j in range(m):
            acc = 0.0
            for i in range(n):
                acc += g[i, j] * sol[i]
            out[j] = acc
    # a cheap test first; the SVD-based condition number only when it looks bad
    return 3 if smax * amax > 1e8 * max(vmax, 1e-300) else 0


def apply_g_pinv(g: np.ndarray, v: np.ndarray, t: float, cond_limit: float = 1e12) -> np.ndarray:
    """``g⁺ v`` with ``g⁺ = gᵀ (g gᵀ)⁻¹`` by linear solves (:func:`g_pinv_solve`).

    Raises :class:`SingularInputMatrixError` naming ``t`` and the condition
    number when ``g`` is singular or worse conditioned than ``cond_limit``.
    """
    g = np.ascontiguousarray(g, dtype=float)
    v = np.ascontiguousarray(v, dtype=float)
    if g.ndim != 2 or v.shape != (g.shape[0],):   # the kernel does not check its indices
        raise ControllerError(f"t = {t:g} s: g⁺ v needs g of shape (n, m) and v of shape (n,), got {g.shape} and {v.shape}")
    out = np.empty(g.shape[1])
    check_pinv_status(g_pinv_solve(g, v, out), g, t, cond_limit)
    return out


def check_pinv_status(status: int, g: np.ndarray, t: float, cond_limit: float = 1e12) -> None:
    """Raise what a :func:`g_pinv_solve` status means at time ``t`` (nothing for a clean solve)."""
    if status == 0:
        return
    if status == 1:
        what = "g" if not np.all(np.isfinite(g)) else "the commanded acceleration g u"
        raise ControllerError(f"t = {t:g} s: {what} is not finite (state or reference out of range)")
    a = g if g.shape[0] == g.shape[1] else g @ g.T
    cond = float(np.linalg.cond(a))
    if status == 2 or cond > cond_limit:
        raise SingularInputMatrixError(t, cond)


#: what a controller reads of its plant and its reference
_PARTS = {"plant": (("n", "m", "g"), "Plant"), "reference": (("n", "at"), "Reference")}


def check_part(what: str, obj):
    """``obj`` if it has what a controller reads of its ``what`` (``"plant"`` or ``"reference"``), else a
    :class:`SettingsError` naming it — the rule of the controllers' watched ``plant`` and ``reference`` too (one
    swapped in later is read by the compiled step unchecked)."""
    needs, kind = _PARTS[what]
    if not all(hasattr(obj, a) for a in needs):
        raise SettingsError(what, f"must be a {kind} (with {', '.join(needs)}), got {type(obj).__name__} {obj!r:.60}")
    return obj


def check_plant_and_reference(plant, reference) -> None:
    """Refuse a plant or a reference without what a controller reads of it, or of another n, naming which —
    at construction, and where one is swapped in later."""
    check_part("plant", plant)
    check_part("reference", reference)
    if reference.n != plant.n:     # (simulate checks its own reference the same way)
        raise SettingsError("reference", f"has n = {reference.n} but the plant has n = {plant.n}")


class Controller(ABC):
    """Base class: holds the plant model (``g``), the reference and the gains."""

    #: short method name used in results ("composite", "tracking", ...).
    method: str = "controller"
    #: True when the controller carries a model of ``f`` (Φ or f̂).
    has_model: bool = False

    def __init__(self, plant: Plant, reference: Reference):
        check_plant_and_reference(plant, reference)
        # g and the reference are evaluated every step: through their traced functions where they trace
        self.plant = plant.compile() if isinstance(plant, Plant) else plant
        self.reference = reference.compile() if isinstance(reference, Reference) else reference
        self.n = plant.n
        self._t_prev: float | None = None
        self._k = 0

    def reset(self) -> None:
        """Return to the initial internal state."""
        self._t_prev = None
        self._t_end = None
        self._k = 0

    def _time(self, t) -> float:
        """``t`` as a float; anything else (None, a string, an array, a complex) is a :class:`MeasurementError`."""
        if type(t) is float or type(t) is np.float64:
            return float(t)
        if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, float, np.integer, np.floating)) \
                and not (isinstance(t, np.ndarray) and t.shape == () and t.dtype.kind in "iuf"):
            raise MeasurementError(f"step {self._k}: time t must be a real number (s), got {type(t).__name__} {t!r}")
        try:
            return float(t)
        except OverflowError:   # an int beyond the float range
            raise MeasurementError(f"step {self._k}: time t = {t!r} is not finite as a float") from None

    def _validate(self, t: float, measurement):
        """Check time and measurement; returns ``[x, ẋ]`` (a contiguous float array) or ``None`` if feedback
        is lost."""
        if not math.isfinite(t):
            raise MeasurementError(f"step {self._k}: time t = {t!r} is not finite")
        t_prev = self._t_prev
        if t_prev is not None and t <= t_prev:
            raise MeasurementError(
                f"step {self._k}: time must increase between calls, got t = {t!r} after t = {t_prev!r}")
        if measurement is None:
            return None
        try:
            y = np.asarray(measurement)
            what = not_numbers(y)
            if what is not None:
                raise TypeError(what)
            y = y.astype(float, copy=False)
        except (TypeError, ValueError) as exc:   # dicts, ragged lists, complex numbers, …
            raise MeasurementError(f"step {self._k} (t = {t:g}): measurement must be {2 * self.n} real numbers "
                                   f"[x, ẋ], got {type(measurement).__name__} ({exc})") from None
        if y.shape != (2 * self.n,):
            raise MeasurementError(
                f"step {self._k} (t = {t:g}): measurement must have shape ({2 * self.n},) = [x, ẋ], got {y.shape}")
        if not y.flags.c_contiguous:     # the kernels are compiled for contiguous arrays
            y = y.copy()
        if not _is_finite(y):
            bad = [i for i in range(y.size) if not np.isfinite(y[i])]
            if self.nan_is_lost and np.all(np.isnan(y[bad])):
                return None
            raise MeasurementError(
                f"step {self._k} (t = {t:g}): measurement entries {bad} are not finite: {y[bad].tolist()}")
        return y

    #: treat a measurement containing NaN as a lost-feedback sample instead of an error.
    nan_is_lost: bool = False
    #: the time :meth:`finish` brought the states to (None: not finished since the last reset)
    _t_end: float | None = None

    def step(self, t: float, measurement) -> np.ndarray:
        """Control input ``u(t)`` (shape ``(m,)``) at time ``t`` for the ``measurement`` ``[x, ẋ]`` (length ``2n``),
        or ``None`` when feedback is lost at this sample."""
        t = self._time(t)
        if self._t_end is not None and not t > self._t_end:
            raise MeasurementError(f"step {self._k}: t = {t!r} does not come after finish(t = {self._t_end!r}), which "
                                   "advanced the states to that time (reset() starts a run again)")
        meas = self._validate(t, measurement)
        t_prev = self._t_prev
        dt = None if t_prev is None else t - t_prev
        if dt is not None and not (math.isfinite(dt) and dt > 0):
            raise MeasurementError(f"step {self._k}: the time step t − t_prev = {t!r} − {self._t_prev!r} is not a "
                                   "positive finite number")
        try:
            u = self._sample(t, dt, meas)
        except LbdnnError:
            raise
        except STEP_FAILURES as exc:
            raise self._failure(t, dt, exc) from exc
        self._t_prev = t
        self._k += 1
        return u

    def _failure(self, t: float, dt: float | None, exc: Exception) -> ControllerError:
        """The contract of step(): only lbdnn errors escape, naming the step and the time; the original is
        chained (``--debug`` shows it).  The controller's state is undefined afterwards: call reset()."""
        return ControllerError(f"step {self._k} (t = {t:g} s, dt = {dt!r}): {self.method} controller failed: "
                               f"{type(exc).__name__}: {exc}")

    def _sample(self, t: float, dt: float | None, y: np.ndarray | None) -> np.ndarray:
        """The input at ``t`` for the validated measurement ``y`` (``None``: feedback lost), ``dt`` the time
        since the previous sample (``None`` on the first)."""
        if y is None:
            self._catch_up(dt)
            u = self._open_loop(t)
            self._on_lost(t)
            return u
        return self._closed_loop(t, dt, y[: self.n], y[self.n:])

    def report_applied(self, u_applied) -> None:
        """Tell the controller the input ``u_applied`` the actuator actually applied since the last :meth:`step`.

        The anti-windup path: where the actuator saturates or rate-limits the command, a controller
        with an internal model (the observer, and through it the composite law) would otherwise
        integrate the *commanded* ``g u`` and mistake the gap for a disturbance.  Call it after each
        :meth:`step` with the applied ``u`` (shape ``(m,)``); the states advance with it at the next
        sample.  Optional: without it the commanded input is used (the paper's setting).  Controllers
        without such states accept and ignore it.
        """
        try:
            u = np.asarray(u_applied, dtype=float)
        except (TypeError, ValueError) as exc:
            raise MeasurementError(f"step {self._k}: applied input must be {self.plant.m} real numbers, got "
                                   f"{type(u_applied).__name__} ({exc})") from None
        if u.shape != (self.plant.m,) or not np.all(np.isfinite(u)):
            raise MeasurementError(f"step {self._k}: applied input must be {self.plant.m} finite numbers (shape "
                                   f"({self.plant.m},)), got shape {u.shape}: {u.tolist()}")
        self._applied(u)

    def _applied(self, u: np.ndarray) -> None:
        """Use the validated applied input (default: nothing to correct)."""

    @abstractmethod
    def _closed_loop(self, t: float, dt: float | None, x: np.ndarray, xdot: np.ndarray) -> np.ndarray:
        """``dt`` is the time since the previous call (``None`` on the first)."""

    @abstractmethod
    def _open_loop(self, t: float) -> np.ndarray:
        """The input without feedback at ``t`` (the feedback laws: ``u = g⁺(x_d, ẋ_d)(ẍ_d − w(X_d))``)."""

    def _on_lost(self, t: float) -> None:
        """Hook: a lost sample; internal states stay frozen."""

    def _catch_up(self, dt: float | None) -> None:
        """Hook: feedback is lost at this sample; advance what the last sample with feedback still owes
        over ``dt`` (default: nothing), so the open-loop law starts from the states at ``t_loss``."""

    def finish(self, t: float) -> None:
        """End of a run at time ``t`` (after the last sample): apply the update the last sample's data still
        owe over ``t − t_last``, so :meth:`model_estimate` and ``theta`` are those at ``t`` (the simulator
        logs the final test-set error after it).  Call it once, after the last :meth:`step`."""
        t = self._time(t)
        if self._t_prev is None:
            return
        if not (np.isfinite(t) and t > self._t_prev):
            raise MeasurementError(f"finish: t = {t!r} must come after the last step, t = {self._t_prev!r}")
        if self._t_end is not None and not t > self._t_end:
            raise MeasurementError(f"finish: t = {t!r} must come after the last finish(t = {self._t_end!r})")
        dt = t - self._t_prev
        try:
            self._catch_up(dt)
        except LbdnnError:
            raise
        except STEP_FAILURES as exc:      # the contract of step(): only lbdnn errors escape
            raise self._failure(t, dt, exc) from exc
        self._t_end = t

    def model_estimate(self, X: np.ndarray) -> np.ndarray | None:
        """The controller's current estimate of ``f`` at ``X = [x, ẋ]`` (``None`` if it has no model)."""
        return None

    def diagnostics(self) -> dict:
        """Scalars worth logging each step (e.g. λ_min(Γ)); empty by default."""
        return {}

    def settle_diagnostics(self, diag: dict) -> None:
        """After a run: complete the per-sample log ``diag`` of :meth:`diagnostics` (keyed lists), where
        values computed off the control step arrived late (default: nothing to do)."""
