"""Controllers built on the common feedback law of the paper's eq. (control input):

    u = g⁺(x, ẋ) (ẍ_d − (α1 + k_r) r + (α1² − 1) e − w),   r = ė + α1 e

with ``w = Φ(X, θ̂)`` for the Lb-DNN methods, ``w = f̂`` for observer-based
disturbance rejection and ``w = 0`` for nonlinear PD.
"""
from __future__ import annotations

import operator
from dataclasses import dataclass

import numpy as np

from ..adaptation import (BallProjection, CompositeAdaptation, LeastSquaresGain, StateDerivativeObserver,
                          TrackingAdaptation)
from ..adaptation.composite import EulerCompositeAdaptation
from ..adaptation.diagnostics import ExcitationMonitor
from ..adaptation.inputs import scaled_norm
from ..adaptation.least_squares import GAIN_STATE, EulerGain, gamma0_extremes, matvec
from ..errors import (ControllerError, DivergenceError, LbdnnError, SettingsError, check_array, check_number,
                      number_rule)
from ..jit import entry_point
from ..network import MLP, Network
from ..plants.base import Plant
from ..references import Reference
from ..network_resnet import ResNet
from .. import tape_native
from ..tape import Untranslatable
from .. import watch
from ..watch import watched
from .base import STEP_FAILURES, Controller, check_part, check_pinv_status, check_plant_and_reference
from . import sample as ks
from .sample import closed_sample, control_input, open_loop_input, tracking_errors  # noqa: F401 — re-exported (their old home)

#: The discretizations of the composite law (``gains.adaptation_step``): the Γ gain and θ̂ law of each.
ADAPTATION_STEPS = {"exact": (LeastSquaresGain, CompositeAdaptation), "euler": (EulerGain, EulerCompositeAdaptation)}


#: gains that may be 0 (the others must be > 0; every gain must be finite): no leakage, no prediction error
#: (an ablation), no lower eigenvalue bound on Γ
_MAY_BE_ZERO = ("k_theta", "alpha3", "gamma_min")


def check_gains(prefix: str = "", **gains) -> None:
    """Refuse gains the laws cannot run with, naming the field (``prefix`` + its name): each a finite number
    > 0 (``k_theta``, ``alpha3``, ``gamma_min`` ≥ 0); where given, ``gamma_min < Γ(0) < kappa0 ≤ gamma_max``
    (:func:`~lbdnn.adaptation.least_squares.gamma0_extremes`; a matrix Γ(0) is checked there when the gain
    is built).  The one set of rules for the settings' ``[gains]`` table and the factories below."""
    for name, v in gains.items():
        if not (name == "gamma0" and np.ndim(v) == 2):
            check_number(f"{prefix}{name}", v, name in _MAY_BE_ZERO)
    g0 = gains.get("gamma0")
    if g0 is not None and np.ndim(g0) != 2:
        gamma0_extremes(g0, gains.get("gamma_min"), gains.get("kappa0"), gains.get("gamma_max"), prefix)


def check_theta0(theta0, p: int, theta_bar: float, prefix: str = "") -> np.ndarray:
    """θ̂(0) as a float vector of the network's ``p`` parameters, finite and strictly inside the projection
    ball (‖θ̂‖ ≤ θ̄ + ε is kept from there on) — or a :class:`SettingsError` naming ``theta0`` (the compiled
    kernels do not check their indices: a short θ̂ must stop here) or ``prefix + "theta_bar"``."""
    try:
        shape = np.shape(theta0)
    except (TypeError, ValueError):      # a ragged list: check_array names it
        shape = (p,)
    if shape != (p,):
        raise SettingsError("theta0", f"must have the network's p = {p} parameters, shape ({p},), got shape {shape}")
    th = check_array("theta0", theta0, (p,), finite=False)
    if not np.all(np.isfinite(th)):
        raise SettingsError("theta0", f"must be finite, got {int(np.sum(~np.isfinite(th)))} non-finite entries")
    nrm = scaled_norm(th)
    if not nrm < theta_bar:
        raise SettingsError(f"{prefix}theta_bar", f"must exceed ‖θ̂(0)‖ = {nrm:.4g}, got {theta_bar}")
    return th


def _check_parts(n: int, p: int, adaptation, observer, excitation) -> None:
    """The parts of a controller built by hand must fit each other: the compiled step does not check its
    indices, so a law, gain, monitor or observer of another size must stop here, named.  A part of a user's
    own kind that does not say its size (no ``theta0``, ``p`` or ``n``) is taken as it is."""
    net = f"the network has p = {p} parameters"
    if excitation is not None and not isinstance(excitation, ExcitationMonitor):
        raise SettingsError("excitation", f"must be an ExcitationMonitor or None, got {type(excitation).__name__}")
    if type(adaptation) in (CompositeAdaptation, EulerCompositeAdaptation, TrackingAdaptation):
        if not isinstance(adaptation.projection, BallProjection):
            raise SettingsError("adaptation.projection", f"must be a BallProjection, got "
                                f"{type(adaptation.projection).__name__}")
        if type(adaptation) is not TrackingAdaptation and not isinstance(adaptation.gain, (LeastSquaresGain, EulerGain)):
            raise SettingsError("adaptation.gain", f"must be a LeastSquaresGain (or an EulerGain), got "
                                f"{type(adaptation.gain).__name__}")
    if getattr(adaptation, "uses_prediction_error", False) and not isinstance(observer, StateDerivativeObserver):
        # without it the prediction error would be read as 0: another law, silently
        raise SettingsError("observer", f"the composite law's prediction error needs a StateDerivativeObserver, "
                            f"got {type(observer).__name__}")
    checks = []
    theta0 = getattr(adaptation, "theta0", None)
    if theta0 is not None:
        checks.append(("adaptation", np.size(theta0), p, "θ̂(0) has {} entries; " + net))
    gain = getattr(adaptation, "gain", None)
    if getattr(gain, "p", None) is not None:
        checks.append(("adaptation.gain", gain.p, p, "Γ is {0} × {0}; " + net))
    if getattr(excitation, "p", None) is not None:
        checks.append(("excitation", excitation.p, p, "the monitor is made for p = {}; " + net))
    if getattr(observer, "n", None) is not None:
        checks.append(("observer", observer.n, n, f"the observer has n = {{}}; the plant has n = {n}"))
    for field, got, want, message in checks:
        if got != want:
            raise SettingsError(field, message.format(got))


def _shaped(t, what: str, value, shape: tuple) -> np.ndarray:
    """``value`` as a contiguous float array of ``shape`` — the kernels below do not check their indices,
    so a reference or a ``g`` of another shape must stop here, named, not be read out of bounds."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape and value.flags.c_contiguous:
        return value                 # the traced functions' results: nothing to convert
    a = np.ascontiguousarray(value, dtype=float)
    if a.shape != shape:
        raise ControllerError(f"t = {t:g} s: {what} must have shape {shape}, got {a.shape}")
    return a


#: where the input lands in the tuple of ``PDController._kernel_args`` (its last eight: the work arrays)
_U = -8
_NO_ROWS = np.zeros((0, 1))
_sample_step, _DONE = ks.sample_step, ks.DONE
_FLOATS, _F8 = (float, np.float64), np.dtype(np.float64)     # step()'s short path takes these
_PROJ_ACTIVE, _Z_ROWS, _WINDOWS, _Z_ELAPSED = ks.PROJ_ACTIVE, ks.Z_ROWS, ks.WINDOWS, ks.Z_ELAPSED
assert _WINDOWS == _Z_ROWS + 1          # the monitor keeps both as one view of si (_bind_state)
_NO_ADAPTATION = (0.0,) * 10     # fp's adaptation gains, for the laws without adaptation


@dataclass
class Sample:
    """What a closed-loop sample leaves for the update of the controller's states at the next sample
    (the controller's arrays, written in place at every sample with feedback)."""

    e: np.ndarray
    """Tracking error ``e = x − x_d``."""
    r: np.ndarray
    """Filtered error ``r = ė + α1 e``."""
    gu: np.ndarray
    """``g u`` of the input held over the period (the applied one after :meth:`Controller.report_applied`)."""
    xdd_ref: np.ndarray
    """Desired acceleration ``ẍ_d``."""
    H: np.ndarray
    """Regressor ``Φ'(X, θ̂)`` (the Lb-DNN laws; 0 × 0 otherwise)."""
    E: np.ndarray
    """Prediction error ``E = f̂ − Φ`` (the composite law; unused otherwise)."""
    g: np.ndarray
    """``g(x, ẋ)``, for the ``g u`` of an applied input."""

    @classmethod
    def zeros(cls, n: int, m: int, p: int = 0) -> "Sample":
        z = np.zeros
        return cls(z(n), z(n), z(n), z(n), z((n, p) if p else (0, 0)), z(n), z((n, m)))


class PDController(Controller):
    """The nonlinear PD law, ``w = 0``; the observer-based and Lb-DNN controllers extend it with their
    compensation term ``w`` and internal states.

    ``plant`` provides ``g`` (and ``n``), ``reference`` the desired trajectory; ``alpha1`` is α1 in
    ``r = ė + α1 e`` and ``k_r`` the gain on ``r``.
    """

    method = "pd"
    # what the compiled step's cached arguments were made from, and its gains (lbdnn.watch): a write of
    # any of them makes the next step check its arguments and read its gains again
    plant = watched("plant", rule=lambda self, v: check_part("plant", v))
    reference = watched("reference", rule=lambda self, v: check_part("reference", v))
    # (the gains meet their rule when written: the compiled step reads them unchecked)
    alpha1, k_r = watched("alpha1", rule=number_rule("alpha1")), watched("k_r", rule=number_rule("k_r"))
    observer = watched("observer", "the observer of f̂ (the observer-based and composite laws), None for PD "
                                   "and the tracking-error law")
    _w_observer: StateDerivativeObserver | None = None
    #: True (default): where the law, the network and the traced model allow it, :meth:`step` runs the
    #: sample as one compiled kernel (:func:`lbdnn.controllers.sample.controller_sample`: the kernels the
    #: Python methods call, in their order, the same numbers); False: the Python methods, so that an
    #: override or a wrapper put on the instance runs.  Either way the state is the same arrays.
    compiled_step: bool = True

    def __init__(self, plant: Plant, reference: Reference, alpha1: float, k_r: float):
        check_gains(alpha1=alpha1, k_r=k_r)
        super().__init__(plant, reference)
        self.alpha1 = float(alpha1)
        self.k_r = float(k_r)
        self._pending = False   # previous sample was closed-loop: its data advance the states
        z = np.zeros(self.n)
        self._no_obs = (np.zeros(2, dtype=np.int64), z, z, z, z, 0.0, z, z)   # closed_sample's, without observer
        self._prev = Sample.zeros(self.n, plant.m, self._num_params())
        self._zero_phi = np.zeros(self.n)
        self._fp = np.zeros(ks.K_F + 1)
        self._fp_of = ()            # the gains _fp holds
        self._no_y = np.zeros(2 * self.n)   # the compiled sample's measurement while feedback is lost
        self._y_shape = (2 * self.n,)
        self._ctl = None        # the compiled sample's arguments (_kernel_args), made at its first use

    def _num_params(self) -> int:
        return 0

    def __getstate__(self):
        # the compiled sample's arguments hold machine-code addresses of this process: made again after a copy
        state = self.__dict__.copy()
        state["_ctl"] = None
        return state

    def reset(self) -> None:
        super().reset()
        self._pending = False
        self._ctl = None

    # The flags and times of the sample live in two small arrays, which the compiled sample and the loop
    # read and write: _pending and _t_prev are views of them.
    @property
    def _pending(self) -> bool:
        return bool(self._si[ks.PENDING])

    @_pending.setter
    def _pending(self, value) -> None:
        self._si[ks.PENDING] = 1 if value else 0

    @property
    def _t_prev(self) -> float | None:
        return self._sf.item(ks.T_PREV) if self._si.item(ks.HAS_PREV) else None   # item(): half the time

    @_t_prev.setter
    def _t_prev(self, value) -> None:
        if "_si" not in self.__dict__:          # Controller.__init__ sets it first
            self._si = np.zeros(ks.STUCK_HELD + 1, dtype=np.int64)
            self._sf = np.zeros(ks.LAM + 1)
        if value is None:
            self._si[ks.HAS_PREV] = 0
        else:
            self._si[ks.HAS_PREV] = 1
            self._sf[ks.T_PREV] = value

    # ---- the compiled sample
    def _kernel_parts(self) -> list:
        """The objects whose methods the compiled sample stands for (a method replaced on one of them
        must run, so the sample is not compiled then)."""
        return [self, self.observer]

    def kernel_reason(self) -> str:
        """Why :meth:`step` cannot run this controller's sample compiled ("" when it can)."""
        if type(self) not in (PDController, ObserverBasedController, LbDNNController):
            return f"controller {type(self).__name__}"
        for obj in self._kernel_parts():
            for name, value in (vars(obj).items() if obj is not None else ()):
                if callable(value) and callable(getattr(type(obj), name, None)):
                    return f"{type(obj).__name__}.{name} is replaced on the instance"
        if (self.plant.n, self.plant.m, self.reference.n) != (self.n, self._prev.g.shape[1], self.n):
            return "the model and the reference differ in size"
        try:
            ks.model_tapes(self.plant, self.reference)
        except Untranslatable as exc:
            return str(exc)
        return ""

    def _kernel_key(self) -> tuple:
        """What the cached arguments were made from: the model's traces and the arrays a reset may replace."""
        obs = self.observer
        return (self.plant.__dict__.get("_compiled"), self.reference.__dict__.get("_compiled"),
                None if obs is None else obs.r_hat)

    def _network_args(self) -> tuple:
        """``(law code, network code, θ̂, the network's and the law's arrays)`` of controller_sample."""
        i1, d1, d2 = np.zeros(1, dtype=np.int64), np.zeros(1), np.zeros((1, 1))
        net = (np.zeros(1), i1, i1, 0, 0, 0, 0, d2, d2, d1, d2, d2)
        law = (d2, np.zeros(1, dtype=GAIN_STATE), d2, d2, d2, d2, d1, d1, d1, d1, d1, d1, d1)
        return ks.NO_LAW, ks.NO_NET, net, law

    def _gains(self) -> tuple:
        """The gains of fp (:data:`lbdnn.controllers.sample.ALPHA3` …), read at every sample (a gain changed
        between samples takes effect at the next)."""
        obs = self.observer
        if obs is None:
            return _NO_ADAPTATION + (self.alpha1, self.k_r, 0.0, 0.0, 0.0)
        return _NO_ADAPTATION + (self.alpha1, self.k_r, obs.alpha1, obs.alpha2, obs.k_f)

    def _kernel_args(self) -> tuple:
        """The compiled sample's arguments after ``(t, y, lost, Z)``, or ``None`` (:meth:`kernel_reason`);
        made once, again after a reset or a new trace; the gains are read at every call where a watched
        attribute was written since the last (:mod:`lbdnn.watch`: otherwise nothing can have changed)."""
        c = self._ctl
        if c is not None and c[4] == watch.writes[0]:
            return c[1]
        if c is None or not all(map(operator.is_, c[0], self._kernel_key())):
            args = None
            self._check_fit()
            if not self.kernel_reason():
                fg, ref = ks.model_tapes(self.plant, self.reference)
                law, net, net_args, law_args = self._network_args()
                obs = self.observer
                obs_args = obs.kernel_args() if obs is not None else self._no_obs
                flags, r_f, r_hat, integral, r_tilde0, _, r_tilde, f_hat = obs_args
                s, n, m = self._prev, self.n, self.plant.m
                args = (self._si, self._sf, self._fp, tape_native.program(fg), ks.work(fg), tape_native.program(ref),
                        ks.work(ref),
                        law, net, int(obs is not None), int(obs is not None and obs._keeps_r), *net_args,
                        *law_args, flags, r_f, r_hat, integral, r_tilde0, r_tilde, f_hat,
                        s.e, s.r, s.gu, s.xdd_ref, s.H, s.E, s.g, self._window(),
                        np.empty(m), np.empty(n), np.empty(n), np.empty(n), np.zeros(n), np.empty(n),
                        np.empty((n, m)), np.empty(2 * n))
            # the key after the arguments: they make buffers; the record: step()'s one argument for all of them;
            # its kernel called without the dispatcher (step() passes the same types every time: a float t,
            # a float64 vector y, a bool, the monitor's float64 row buffer or _NO_ROWS, this record)
            record = ks.sample_args(args) if args is not None else None
            call = entry_point(_sample_step, 0.0, self._no_y, False, _NO_ROWS, record) if args is not None else None
            c = (self._kernel_key(), args, record, call)
            if args is not None:
                self._bind_state()
        if c[1] is not None:
            gains = self._gains()
            if gains != self._fp_of:                    # a tuple compare costs less than numpy's conversion
                self._fp[:] = self._fp_of = gains
        self._ctl = c = c[:4] + (watch.writes[0],)     # what was checked, as of this count of writes
        return c[1]

    def _window(self) -> float:
        return 1.0

    def _check_fit(self) -> None:
        """Refuse parts that do not fit each other before the compiled sample's arguments are made (a part can
        be swapped in after construction)."""
        check_plant_and_reference(self.plant, self.reference)
        if self.method == "observer" and not isinstance(self.observer, StateDerivativeObserver):
            raise SettingsError("observer", f"the observer-based law's f̂ needs a StateDerivativeObserver, got "
                                f"{type(self.observer).__name__}")

    def _bind_state(self) -> None:
        """Have the objects whose counters the compiled sample writes (the projection's, the excitation
        window's) keep them in the sample's state arrays, so that nothing is copied between them per step."""

    def _z_buffer(self, dt) -> np.ndarray:
        return _NO_ROWS

    def _window_closed(self) -> None:
        """The compiled sample filled an excitation window."""

    def step(self, t: float, measurement) -> np.ndarray:
        # The common case — the compiled sample, a float time after the last, a float64 vector of the right
        # shape — takes a short path: Python's share of a step is most of what separates it from the
        # compiled sample's own time.  Its measurement is checked finite in the kernel, before anything
        # moves; anything else, or a refused measurement, takes Controller.step and its checks.
        ctl = self._ctl
        if (ctl is not None and ctl[1] is not None and type(measurement) is np.ndarray and type(t) in _FLOATS
                and measurement.shape == self._y_shape and measurement.dtype == _F8
                and measurement.flags.c_contiguous and self.compiled_step and t - t == 0.0 and self._t_end is None):
            t = float(t)
            dt = t - self._sf.item(ks.T_PREV) if self._si.item(ks.HAS_PREV) else None
            if dt is None or (dt > 0.0 and dt - dt == 0.0):
                args = self._kernel_args()
                if args is not None:
                    try:
                        u = self._compiled_sample(t, dt, measurement, args)
                    except LbdnnError:
                        raise
                    except STEP_FAILURES as exc:
                        raise self._failure(t, dt, exc) from exc
                    if u is not None:
                        self._k += 1
                        return u
        return super().step(t, measurement)

    def _sample(self, t, dt, y):
        ctl = self._kernel_args() if self.compiled_step else None
        if ctl is None:
            return super()._sample(t, dt, y)
        return self._compiled_sample(t, dt, y, ctl)

    def _compiled_sample(self, t, dt, y, ctl):
        """The sample as one compiled call on the cached arguments ``ctl``; ``None`` (nothing moved) when the
        kernel refuses the measurement."""
        lost = y is None
        code = self._ctl[3](t, self._no_y if lost else y, lost, self._z_buffer(dt), self._ctl[2])
        if code == _DONE:
            return ctl[_U].copy()
        if code == ks.MEASUREMENT:
            return None
        if code == ks.WINDOW:
            self._window_closed()
        elif code == ks.PINV:
            check_pinv_status(int(self._si[ks.STATUS]), self._prev.g, t)
            self._t_prev = t        # not refused after all (the kernel stopped before it set the time)
        elif code == ks.DEFINITENESS:
            t_prev = self._t_prev
            raise DivergenceError(t_prev + (t - t_prev), self.adaptation.QUANTITY, float(self._sf[ks.LAM]), 0.0,
                                  rule="is not above the bound")
        return ctl[_U].copy()

    def errors(self, t, x, xdot):
        """``e, r`` and the reference ``(x_d, ẋ_d, ẍ_d)`` at ``t`` for the state ``x`` and its derivative ``xdot``."""
        xr, vr, ar = self._reference_at(t)
        e, r = np.empty(self.n), np.empty(self.n)
        tracking_errors(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(xdot, dtype=float), xr, vr,
                        self.alpha1, e, r)
        return e, r, xr, vr, ar

    def _reference_at(self, t):
        n = (self.n,)
        return tuple(_shaped(t, what, v, n) for what, v in zip(("x_d", "ẋ_d", "ẍ_d"), self.reference.at(t)))

    def _g_at(self, t, x, xdot):
        return _shaped(t, "g", self.plant.g(x, xdot), (self.n, self.plant.m))

    def _phi(self, X, H_out) -> np.ndarray:
        """Φ(X, θ̂), with Φ' into ``H_out`` (0 without a network)."""
        return self._zero_phi

    def _phi_open_loop(self, X) -> np.ndarray:
        """Φ(X_d, θ̂) of the open-loop law (0 without a network)."""
        return self._zero_phi

    def _advance(self, dt: float) -> None:
        """Step internal states over ``dt`` with the data stored at the previous sample."""

    def _closed_loop(self, t, dt, x, xdot):
        if self._pending and dt is not None:
            self._advance(dt)
        xr, vr, ar = self._reference_at(t)
        g = self._g_at(t, x, xdot)
        s = self._prev
        phi = self._phi(np.concatenate((x, xdot)), s.H)
        obs = self.observer.kernel_args() if self.observer is not None else self._no_obs
        u = np.empty(self.plant.m)
        status = closed_sample(x, xdot, xr, vr, ar, g, phi, self._num_params() > 0, self.observer is not None,
                               self.alpha1, self.k_r, *obs, s.e, s.r, s.gu, s.xdd_ref, s.E, u)
        check_pinv_status(status, g, t)
        s.g[:, :] = g
        self._pending = True
        return u

    def _open_loop(self, t):
        xr, vr, ar = self._reference_at(t)
        phi = self._phi_open_loop(np.concatenate((xr, vr)))
        g = self._g_at(t, xr, vr)
        u = np.empty(self.plant.m)
        check_pinv_status(open_loop_input(ar, phi, g, u), g, t)
        return u

    def _applied(self, u):
        # anti-windup: the stored sample's g u becomes g u_applied
        if self._pending:
            matvec(self._prev.g, np.ascontiguousarray(u, dtype=float), self._prev.gu)

    def _catch_up(self, dt):
        # The last sample with feedback advances the states over its own period before the outage (or the
        # run's end): the open-loop law runs on θ̂(t_loss), the final test-set error uses θ̂(T).
        if self._pending and dt is not None:
            self._advance(dt)
            self._pending = False

    def _on_lost(self, t):
        self._pending = False   # freeze: the outage's samples never advance the states


class ObserverBasedController(PDController):
    """Observer-based disturbance rejection (Han 2009): ``w = f̂`` from the observer.

    ``plant``, ``reference``, ``alpha1``, ``k_r``: as for :class:`PDController`; ``alpha2`` and ``k_f``:
    the state-derivative observer's gains α2 and k_f; ``observer_timing`` the sample whose ``r`` forms f̂
    (:data:`lbdnn.adaptation.observer.TIMINGS`).
    """

    method = "observer"
    has_model = True

    def __init__(self, plant, reference, alpha1, k_r, alpha2, k_f, observer_timing: str = "same-sample"):
        check_gains(alpha2=alpha2, k_f=k_f)
        super().__init__(plant, reference, alpha1, k_r)
        self.observer = StateDerivativeObserver(plant.n, alpha1, alpha2, k_f, observer_timing)

    def reset(self):
        super().reset()
        self.observer.reset()

    def _advance(self, dt):
        s = self._prev
        self.observer.advance(dt, s.e, s.r, s.gu, s.xdd_ref)

    def f_estimate(self, X):
        """On-trajectory estimate of ``f``: the observer's ``f̂`` (independent of ``X``)."""
        return self.observer.f_hat.copy()


class LbDNNController(PDController):
    """Lb-DNN control with ``w = Φ(X, θ̂)`` and an adaptation law for θ̂.

    The composite law also needs the observer (for ``E = f̂ − Φ``); the
    tracking-error law does not.  ``excitation`` is an optional
    :class:`~lbdnn.adaptation.diagnostics.ExcitationMonitor`, fed the same ``Φ'`` and ``Δt`` as the
    adaptation at every closed-loop step; its held values join :meth:`diagnostics`.  It only
    observes: the control and adaptation are identical with or without it.
    
    ``plant``, ``reference``, ``alpha1``, ``k_r``: as for :class:`PDController`; ``network`` is Φ,
    ``adaptation`` the law that updates θ̂, ``observer`` the state-derivative observer (composite law),
    ``method`` the name in the results.
    """

    has_model = True
    network, adaptation, excitation = (watched(a) for a in ("network", "adaptation", "excitation"))

    def __init__(self, plant, reference, network: Network, adaptation, alpha1, k_r,
                 observer: StateDerivativeObserver | None = None, method: str = "lbdnn",
                 excitation: ExcitationMonitor | None = None):
        if network.input_size != 2 * plant.n or network.output_size != plant.n:
            raise ValueError(f"network maps {network.input_size} → {network.output_size}, "
                             f"the plant needs {2 * plant.n} → {plant.n}")
        _check_parts(plant.n, network.num_params, adaptation, observer, excitation)
        self.network = network
        super().__init__(plant, reference, alpha1, k_r)
        self.adaptation = adaptation
        self.observer = observer
        self.method = method
        self.excitation = excitation

    def _num_params(self) -> int:
        return self.network.num_params

    def _check_fit(self) -> None:
        check_plant_and_reference(self.plant, self.reference)
        needs = ("input_size", "output_size", "num_params", "forward_and_jacobian")
        if not all(hasattr(self.network, a) for a in needs):     # (a network of one's own: the interface, not the base)
            raise SettingsError("network", f"must be a network (with {', '.join(needs)}, as lbdnn.network.Network), "
                                f"got {type(self.network).__name__}")
        _check_parts(self.n, self.network.num_params, self.adaptation, self.observer, self.excitation)

    # ---- the compiled sample: the network's and the law's part
    def _kernel_parts(self):
        ad = self.adaptation
        return super()._kernel_parts() + [self.network, ad, getattr(ad, "gain", None), self.excitation]

    def kernel_reason(self):
        if type(self.network) not in (MLP, ResNet):
            return f"network {type(self.network).__name__}"
        ad = self.adaptation
        if type(ad) not in (CompositeAdaptation, EulerCompositeAdaptation, TrackingAdaptation):
            return f"adaptation {type(ad).__name__}"
        if not ad.__dict__.get("fast", True):
            return "the adaptation runs eagerly"
        if type(ad) is not TrackingAdaptation and type(ad.gain) not in (LeastSquaresGain, EulerGain):
            return f"gain {type(ad.gain).__name__}"
        return super().kernel_reason()

    def _kernel_key(self):
        ad = self.adaptation
        g = ad.gain if type(ad) is not TrackingAdaptation else None
        return super()._kernel_key() + (ad.theta, getattr(g, "_G", None), getattr(g, "_Kt", None),
                                        self.network, self.excitation, ad.projection)

    def _network_args(self):
        nw, ad, n = self.network, self.adaptation, self.n
        if isinstance(nw, MLP):
            offs, rows, k, L, nout, kind, Phi, D = nw.kernel_args()
            code, h = ks.NET_MLP, np.zeros(1)
        else:
            offs, k, L, nout, kind, Phi, D, h = nw.kernel_args()
            code, rows = ks.NET_RESNET, np.zeros(1, dtype=np.int64)
        net = (ad.theta, offs, rows, k, L, nout, kind, Phi, D, h, nw._B, nw._Bn)
        law = super()._network_args()[3]                    # placeholders, as for PD
        if isinstance(ad, TrackingAdaptation):
            return ks.TRACKING, code, net, law[:8] + tuple(ad._work) + law[10:]
        gn = ad.gain
        Kt, Wt, S, L = gn._buffers(n)
        euler = isinstance(gn, EulerGain)
        law = (gn._G, gn.state, Kt, Wt, S, L, gn._Gy, gn._ev if euler else law[7], *ad._work,
               np.empty(n), np.empty(n))
        return (ks.COMPOSITE_EULER if euler else ks.COMPOSITE), code, net, law

    def _gains(self):
        ad, obs = self.adaptation, self.observer
        pr = ad.projection
        o = (obs.alpha1, obs.alpha2, obs.k_f) if obs is not None else (0.0, 0.0, 0.0)
        if type(ad) is TrackingAdaptation:
            return (0.0, ad.k_theta, pr.theta_bar, pr._den, pr.radius, 0.0, 0.0, 0.0, 0.0, ad.gamma0, self.alpha1,
                    self.k_r) + o
        gn = ad.gain
        return (ad.alpha3, ad.k_theta, pr.theta_bar, pr._den, pr.radius, gn.beta0, gn.kappa0, gn.lambda_min,
                gn.lambda_max, 0.0, self.alpha1, self.k_r) + o

    def _window(self):
        return self.excitation.window if self.excitation is not None else 1.0

    def _bind_state(self):
        si, mon = self._si, self.excitation
        self.adaptation.projection.bind(si[_PROJ_ACTIVE:_PROJ_ACTIVE + 1])
        if mon is not None:                          # rows and windows are neighbours in si
            mon.bind(si[_Z_ROWS:_WINDOWS + 1], self._sf[_Z_ELAPSED:_Z_ELAPSED + 1])

    def _z_buffer(self, dt):
        mon = self.excitation
        return _NO_ROWS if mon is None or dt is None else mon.room(self.n, dt)

    def _window_closed(self):
        mon = self.excitation
        mon.windows -= 1          # the kernel counted the window in si, where mon keeps it; _close counts it
        mon._close()

    @property
    def theta(self) -> np.ndarray:
        return self.adaptation.theta

    def reset(self):
        self._check_fit()       # parts can be replaced after construction (a new law, a monitor)
        super().reset()
        self.adaptation.reset()
        if self.observer is not None:
            self.observer.reset()
        if self.excitation is not None:
            self.excitation.reset()

    def _phi(self, X, H_out):
        phi, H = self.network.forward_and_jacobian(X, self.adaptation.theta, out=H_out)
        if H is not H_out:              # a network of one's own may not fill the buffer it is given
            H_out[...] = H
        return _shaped(0.0, "Φ", phi, (self.n,))

    def _phi_open_loop(self, X):
        return _shaped(0.0, "Φ", self.network.forward(X, self.adaptation.theta), (self.n,))

    def _advance(self, dt):
        s = self._prev
        if self.observer is not None:
            self.observer.advance(dt, s.e, s.r, s.gu, s.xdd_ref)
        try:
            self.adaptation.update(dt, s.H, s.r, s.E)
        except DivergenceError as exc:   # the law knows its step, not the clock: the time is this sample's
            raise DivergenceError(self._t_prev + dt, exc.quantity, exc.value, exc.bound, exc.rule) from None
        if self.excitation is not None:
            self.excitation.add(s.H, dt)

    def model_estimate(self, X):
        X = np.asarray(X, dtype=float)
        if X.ndim == 2:
            return self.network.forward_batch(X, self.adaptation.theta)
        return self.network.forward(X, self.adaptation.theta)

    def f_estimate(self, X):
        """On-trajectory estimate of ``f`` at ``X = [x, ẋ]``: ``Φ(X, θ̂)``."""
        return self.model_estimate(X)

    def diagnostics(self):
        d = self.adaptation.diagnostics()
        if self.excitation is not None:
            d.update(self.excitation.values())
        return d

    def settle_diagnostics(self, diag):
        if self.excitation is not None:
            self.excitation.settle(diag)


def composite_controller(plant, reference, network, theta0, *, alpha1, alpha2, alpha3, k_r, k_f, k_theta,
                         gamma0, beta0, kappa0, gamma_min, gamma_max, theta_bar, proj_eps,
                         excitation_window: float | None = 1.0,
                         excitation_threshold: float = 1e-6,
                         excitation_gamma: bool = True, adaptation_step: str = "exact",
                         observer_timing: str = "same-sample", excitation_background: bool = True,
                         excitation_gamma_exact: bool = False) -> LbDNNController:
    """The paper's composite Lb-DNN controller.

    ``plant`` and ``reference``: the system and its desired trajectory; ``network`` is Φ and ``theta0`` θ̂(0).
    Gains (lbdnn.config.Gains documents each): ``alpha1`` (r = ė + α1 e), ``alpha2`` and ``k_f`` (the
    observer), ``alpha3`` (weight of the prediction error), ``k_r`` (feedback on r), ``k_theta`` (leakage),
    ``gamma0`` (Γ(0) = γ0 I), ``beta0`` and ``kappa0`` (the forgetting factor β = β0 (1 − ‖Γ‖/κ0)),
    ``gamma_min`` and ``gamma_max`` (the bounds imposed on the eigenvalues of Γ), ``theta_bar`` and
    ``proj_eps`` (the projection ball ‖θ̂‖ ≤ θ̄ and its boundary layer).

    ``excitation_window`` (s; ``None`` turns the diagnostics off) and ``excitation_threshold`` set up
    its :class:`~lbdnn.adaptation.diagnostics.ExcitationMonitor` (windowed ``∫ Φ'ᵀΦ'`` and
    λ_min/λ_max(Γ), once per window; docs/diagnostics.md).  λ(Γ) are Lanczos estimates (40 products
    with Γ per window, warm-started; ``excitation_gamma_exact=True`` computes them exactly, an O(p³)
    ``eigvalsh`` per window, ≈ 150 ms at p = 1062); ``excitation_gamma=False`` leaves them out, keeping
    the per-step certified bounds ``lambda_max_gamma_ub`` and ``lambda_min_gamma_lb``.
    ``excitation_background`` (default True) runs each window's decompositions on the diagnostics
    thread instead of in the step that closes the window (the logged values are the same).

    ``adaptation_step`` (a key of :data:`ADAPTATION_STEPS`) picks the discretization of the Γ and θ̂
    steps: ``exact`` (the rank-n step of Γ with its bounds, the semi-implicit θ̂ step) or ``euler`` (the
    authors' explicit Euler with the exact ‖Γ‖₂, no eigenvalue bounds; a Γ that loses definiteness ends
    the run as diverged).  ``observer_timing``: as for :class:`ObserverBasedController`.
    """
    if adaptation_step not in ADAPTATION_STEPS:
        raise ValueError(f"adaptation_step must be one of {list(ADAPTATION_STEPS)}, got {adaptation_step!r}")
    check_gains(alpha1=alpha1, alpha2=alpha2, alpha3=alpha3, k_r=k_r, k_f=k_f, k_theta=k_theta, gamma0=gamma0,
                beta0=beta0, kappa0=kappa0, gamma_min=gamma_min, gamma_max=gamma_max, theta_bar=theta_bar,
                proj_eps=proj_eps)
    theta0 = check_theta0(theta0, network.num_params, theta_bar)
    gain_cls, law_cls = ADAPTATION_STEPS[adaptation_step]
    gain = gain_cls(network.num_params, gamma0, beta0, kappa0, gamma_min, gamma_max)
    adapt = law_cls(theta0, gain, alpha3, k_theta, BallProjection(theta_bar, proj_eps))
    obs = StateDerivativeObserver(plant.n, alpha1, alpha2, k_f, observer_timing)
    mon = _monitor(network.num_params, excitation_window, excitation_threshold, gain=gain if excitation_gamma else None,
                   background=excitation_background, gamma_exact=excitation_gamma_exact)
    return LbDNNController(plant, reference, network, adapt, alpha1, k_r, observer=obs, method="composite",
                           excitation=mon)


def tracking_controller(plant, reference, network, theta0, *, alpha1, k_r, k_theta, gamma0, theta_bar,
                        proj_eps, excitation_window: float | None = 1.0,
                        excitation_threshold: float = 1e-6, excitation_background: bool = True) -> LbDNNController:
    """The tracking-error-based Lb-DNN baseline (constant Γ = γ0 I).

    ``plant``, ``reference``, ``network``, ``theta0``, ``alpha1``, ``k_r``, ``k_theta``, ``gamma0``,
    ``theta_bar``, ``proj_eps``: as for :func:`composite_controller` (``gamma0`` is the constant Γ's scale).

    ``excitation_window`` / ``excitation_threshold`` / ``excitation_background``: its regressor's
    excitation diagnostics, as for :func:`composite_controller` (no Γ extremes: Γ = γ0 I is constant).
    """
    if np.ndim(gamma0) != 0:
        raise SettingsError("gamma0", f"the tracking law's Γ is γ0 I: gamma0 must be a number, got an array of "
                            f"shape {np.shape(gamma0)}")
    check_gains(alpha1=alpha1, k_r=k_r, k_theta=k_theta, gamma0=gamma0, theta_bar=theta_bar, proj_eps=proj_eps)
    adapt = TrackingAdaptation(check_theta0(theta0, network.num_params, theta_bar), gamma0, k_theta,
                               BallProjection(theta_bar, proj_eps))
    mon = _monitor(network.num_params, excitation_window, excitation_threshold, background=excitation_background)
    return LbDNNController(plant, reference, network, adapt, alpha1, k_r, observer=None, method="tracking",
                           excitation=mon)


def _monitor(p, window, threshold, **options) -> ExcitationMonitor | None:
    """The factories' excitation monitor (``window = None``: none), its arguments' errors named as the factories'
    keywords."""
    if window is None:
        return None
    try:
        return ExcitationMonitor(p, window, threshold, **options)
    except SettingsError as exc:
        name = {"window": "excitation_window", "rel_threshold": "excitation_threshold"}.get(exc.field)
        if name is None:
            raise
        raise SettingsError(name, exc.message) from None


#: The former name of :class:`PDController` (kept so that code written against it runs unchanged).
FeedbackController = PDController
