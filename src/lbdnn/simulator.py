"""Closed-loop simulation: a digital controller with zero-order hold on a continuous plant.

The control period ``dt`` and the plant integrator are separate: between two
samples the plant is integrated with ``substeps`` RK4 steps (default), with
one forward-Euler step per period (``integrator="euler"``, as the authors'
MATLAB code does), or by an engine handed the period (``integrator=`` an :class:`Integrator`,
e.g. MuJoCo, :class:`lbdnn.plants.mujoco_engine.MujocoIntegrator`).  Controllers see only measurements (true state + noise, or
``None`` while feedback is lost); the log keeps the true state for the metrics.

Faults (:mod:`lbdnn.faults`, ``SimulationOptions.faults``) are injected between the true state and
the controller (dropout, spikes, a stuck sensor), between the controller's ``u`` and the plant
(saturation, rate limit; the log keeps the *applied* ``u`` and the command as ``u_cmd``), and in the
plant itself (parameter drift).  Per-sample fault flags are logged in ``SimulationResult.faults``.

One period of :func:`simulate` is four small parts, each its own object: the measurement chain
(:class:`_Measurements`: noise, sensor faults, feedback loss), the controller's ``step``, the actuator
chain (:class:`_Actuator`: saturation, rate limit, anti-windup report) and the integrator
(:func:`_integrator`), with :class:`_Log` keeping what the result reports.  ``engine = "compiled"``
(default) runs the plant's and the reference's traced functions (:meth:`lbdnn.plants.Plant.compile`),
``"reference"`` the same Python equations.

With the compiled engine, a simulation the compiled loop supports — every fault (drift through the plant's
parametric trace, :func:`lbdnn.plants.compiled_model.drift_trace`), the RK4
integrator, a traced plant and reference, one of the built-in laws on an MLP or ResNet, no method
replaced on an instance — runs every period in one numba kernel (:mod:`lbdnn.loop`) that calls the
controller's compiled sample and applies these same chains; the result is the same bit for bit (tested).  :func:`lbdnn.loop.unsupported` says why a
simulation takes this Python loop instead.
"""
from __future__ import annotations

import math

from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from threadpoolctl import threadpool_limits

from . import limits, loop
from .controllers.base import Controller
from .errors import DivergenceError, LbdnnError, SettingsError, check_array, check_integer, check_number
from .faults import FaultConfig, FaultInjector, check_intervals
from .integrate import rk4
from .plants.base import Plant
from .plants.compiled_model import drift_trace
from .references import Reference
from .results import SimulationResult
from .traced import untraced


@dataclass(frozen=True)
class FeedbackSchedule:
    """Intervals ``[start, end)`` (s) on which state feedback is unavailable."""

    intervals: tuple[tuple[float, float], ...] = ()

    def lost(self, t: float) -> bool:
        """True when feedback is lost at time ``t`` (inside one of the intervals ``[start, end)``)."""
        return bool(self.mask(np.array([t]))[0])

    def mask(self, t: np.ndarray) -> np.ndarray:
        """:meth:`lost` at every time of ``t`` (a bool array)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape, dtype=bool)
        for a, b in self.intervals:
            out |= (a <= t) & (t < b)
        return out


@runtime_checkable
class Integrator(Protocol):
    """An engine that advances the true state over one control period (the simulator's integrator slot).

    ``advance(plant, X, u, dt, fg)`` returns ``[x, ẋ]`` at ``t + dt`` from ``X = [x, ẋ]`` at ``t`` with ``u``
    held; ``fg`` is ``plant.fg`` at ``X`` (the simulator has it already; an engine with its own model may
    ignore both).  ``reset()`` is called at the start of every run.
    """

    def advance(self, plant: Plant, X: np.ndarray, u: np.ndarray, dt: float, fg) -> np.ndarray: ...

    def reset(self) -> None: ...


@dataclass
class SimulationOptions:
    """How to simulate (the numerical side of :class:`lbdnn.config.SimConfig`)."""

    duration: float = 100.0
    """Length of the run (s): ``round(duration / dt)`` control periods of ``dt`` (a duration that is not a whole
    number of periods is rounded to the nearest one)."""
    dt: float = 0.01
    """Control period Δt (s); the controller is called once per period."""
    integrator: "str | Integrator" = "rk4"
    """``"rk4"`` (``substeps`` RK4 steps per period), ``"euler"`` (one Euler step per period), or an
    :class:`Integrator` that owns the truth (e.g. MuJoCo); the logged ``f`` is still ``plant.f``."""
    substeps: int = 4
    """RK4 steps per control period."""
    engine: str = "compiled"
    """``"compiled"``: the plant's ``f``, ``g`` and RK4 steps run through CasADi functions traced from its own
    ``dynamics`` (:meth:`lbdnn.plants.Plant.compile`; a plant that cannot be traced runs eagerly);
    ``"reference"``: the same equations and steps walked in Python.  Both give the same numbers to rounding."""
    divergence_bound: float = 1e6
    """Stop with :class:`DivergenceError` when ‖[x, ẋ]‖, ‖u‖ or a controller's ‖θ̂‖ exceeds this."""
    test_every: float = 0.5
    """Period (s) at which the test-set function error is recorded."""
    feedback: FeedbackSchedule = field(default_factory=FeedbackSchedule)
    """When state feedback is lost."""
    faults: FaultConfig = field(default_factory=FaultConfig)
    """Injected faults (:mod:`lbdnn.faults`); the default injects none."""
    fault_seed: object = None
    """Seed of the random faults (an int or a ``numpy.random.SeedSequence``; ``None``: 0), independent of the noise."""
    fault_scale: np.ndarray | None = None
    """Noise standard deviation of each measurement entry ``(2n,)``: the unit of spikes with ``units = "std"``."""
    metadata: dict = field(default_factory=dict)
    """Provenance copied into the result (the experiments put the settings here; saved with ``to_npz``)."""

    def validate(self, prefix: str = "SimulationOptions.") -> int:
        """Refuse timing a run cannot have, naming the field as ``prefix`` + its name; returns the number of
        control periods.  :func:`simulate` calls it before any work (``engine`` and ``integrator`` are checked
        where they are chosen), and the feedback schedule, the faults and their seed as a settings file's are."""
        steps = check_timing(prefix, self.duration, self.dt, self.substeps, self.divergence_bound, self.test_every)
        if not isinstance(self.feedback, FeedbackSchedule):
            raise SettingsError(f"{prefix}feedback", f"must be a FeedbackSchedule, got {type(self.feedback).__name__}")
        check_intervals(f"{prefix}feedback.", "intervals", self.feedback.intervals)
        if not isinstance(self.faults, FaultConfig):
            raise SettingsError(f"{prefix}faults", f"must be a FaultConfig, got {type(self.faults).__name__}")
        self.faults.validate(f"{prefix}faults.")
        seed = self.fault_seed
        if not (seed is None or isinstance(seed, np.random.SeedSequence)):
            try:                # what numpy's SeedSequence takes: an integer ≥ 0 or a sequence of them
                np.random.SeedSequence(seed)
            except (TypeError, ValueError) as exc:
                raise SettingsError(f"{prefix}fault_seed", f"must be an integer ≥ 0 (or a SeedSequence), got "
                                    f"{type(seed).__name__} {seed!r:.60}: {exc}") from None
        return steps


def check_timing(prefix: str, duration, dt, substeps, divergence_bound, test_every) -> int:
    """The timing rules of a run, for :class:`SimulationOptions` and the settings' ``[sim]`` table alike: each
    value a finite number > 0 (``substeps`` an integer ≥ 1; ``divergence_bound`` may be inf), ``dt ≤ duration``, the counts within their caps
    (:mod:`lbdnn.limits`); the field named as ``prefix + name``.  Returns ``round(duration / dt)``."""
    check_number(f"{prefix}duration", duration)
    check_number(f"{prefix}dt", dt)
    if dt > duration:
        raise SettingsError(f"{prefix}dt", f"must not exceed duration = {duration}, got {dt}")
    check_integer(f"{prefix}substeps", substeps, 1)
    limits.check_count(f"{prefix}substeps", substeps, "substeps", "RK4 steps per control period")
    steps = duration / dt
    limits.check_count(f"{prefix}duration" if dt >= 0.01 else f"{prefix}dt", math.ceil(steps), "steps",
                       f"control periods of one run (duration / dt = {duration:g} / {dt:g})")
    check_number(f"{prefix}divergence_bound", divergence_bound, allow_inf=True)    # inf: never stopped
    check_number(f"{prefix}test_every", test_every)
    return int(round(steps))


def _rk4(plant: Plant, X: np.ndarray, u: np.ndarray, h: float, steps: int, fg0=None) -> np.ndarray:
    """``steps`` RK4 steps of ``[ẋ, f + g u]`` with ``u`` held, eagerly (``f + g u`` from the plant's
    :meth:`~lbdnn.plants.base.Plant.accel`); ``fg0`` is ``(f, g)`` at ``X`` when the caller already has it
    (the simulator logs ``f`` there), which saves one evaluation."""
    n = plant.n

    def deriv(Z):
        return np.concatenate((Z[n:], plant.accel(Z[:n], Z[n:], u)))

    k1 = None if fg0 is None else np.concatenate((X[n:], fg0[0] + fg0[1] @ u))
    return rk4(deriv, X, h, steps, k1=k1)


def simulate(plant: Plant, controller: Controller, reference: Reference, x0, xd0,
             options: SimulationOptions | None = None, noise: np.ndarray | None = None,
             test_points: np.ndarray | None = None, progress=None) -> SimulationResult:
    """Run one closed loop and return its labelled log.

    Parameters
    ----------
    plant : Plant
        The system (its true dynamics; the controller holds its own model of ``g``).
    controller : Controller
        Called once per control period, ``u = controller.step(t, measurement)``.
    reference : Reference
        The desired trajectory (logged with the state).
    x0, xd0 : (n,) arrays
        The initial state x(0) and its derivative ẋ(0).
    options : SimulationOptions, optional
        Timing, integrator, feedback loss, faults and provenance (default: ``SimulationOptions()``).
    noise : (steps, 2n) array, optional
        Additive measurement noise per sample (see :mod:`lbdnn.noise`); NaN or inf entries stand for a sensor
        that reads them (refused by the controller, or lost feedback with ``nan_is_lost``).
    test_points : (N, 2n) array, optional
        Fixed points at which the test-set function error ``mean ‖f − Φ‖`` is logged (finite).
    progress : callable, optional
        Called with the number of steps done since the last call.

    Options, noise and test points of the wrong shape or kind are refused with a :class:`SettingsError`
    naming the argument, before any work.
    """
    opt = SimulationOptions() if options is None else options
    if not isinstance(opt, SimulationOptions):
        raise SettingsError("options", f"must be a SimulationOptions, got {type(opt).__name__}")
    n, m = plant.n, plant.m
    steps = opt.validate()
    if opt.fault_scale is not None:       # each measurement entry's noise std: the unit of spikes in "std"
        scale = check_array("SimulationOptions.fault_scale", opt.fault_scale, (2 * n,))
        if np.any(scale < 0):
            raise SettingsError("SimulationOptions.fault_scale", f"must be ≥ 0 (standard deviations), got {scale.tolist()}")
    width = limits.log_width(n)
    limits.check_allocation([("SimulationOptions.duration" if opt.dt >= 0.01 else "SimulationOptions.dt",
                              steps * width * 8, f"the log: {steps:,} steps × {width} values")])
    dt = opt.dt
    if getattr(reference, "n", n) != n:
        raise SettingsError("reference", f"has n = {reference.n} but the plant has n = {n}")
    try:
        X = np.concatenate((np.asarray(x0, dtype=float).ravel(), np.asarray(xd0, dtype=float).ravel()))
    except (TypeError, ValueError) as exc:
        raise SettingsError("x0", f"the initial state [x0, xd0] must be numbers: {exc}") from None
    if X.shape != (2 * n,):
        raise SettingsError("x0", f"initial state [x0, xd0] must have 2n = {2 * n} entries, got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise SettingsError("x0", f"initial state must be finite, got {X.tolist()}")
    # noise may hold NaN or inf: a sensor that reads them (the controller refuses or, nan_is_lost, drops them)
    noise = check_array("noise", noise, (steps, 2 * n), finite=False)
    test_points = check_array("test_points", test_points, (None, 2 * n))
    faults = opt.faults
    inj = FaultInjector(faults, plant, steps, dt, seed=opt.fault_seed, scale=opt.fault_scale) if faults.active else None
    t = np.arange(steps) * dt
    sensor = _Measurements(opt, inj, noise, t, n)
    actuator = _Actuator(inj, controller)
    log = _Log(plant, controller, steps, test_points, opt.test_every, dt)
    advance = _integrator(opt, inj, dt)
    bound = opt.divergence_bound
    controller.reset()
    saved_nan_is_lost = controller.nan_is_lost
    if sensor.nan_mode:   # a dropped sample arrives as NaN: the controller treats it as lost feedback
        controller.nan_is_lost = True
    P = plant
    traces = _select_engine(opt.engine, plant, controller, reference)
    # Tiny matrices: threads only cost here.  One BLAS thread until the diagnostics thread's last windows are
    # in (settle): LAPACK's rounding depends on its thread count, and the log must not depend on when they end.
    with threadpool_limits(limits=1, user_api="blas"):
        try:
            # Overflow/NaN inside a step is not warned about: the divergence check after the step stops the run
            # and names the quantity that left its bound.
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"), traces:
                if inj is not None and inj.cfg.drift.active:   # the drifted copies' one graph, where it traces
                    inj.drift_trace, inj.drift_trace_note = drift_trace(plant, inj.cfg.drift.parameters)
                why_not = loop.unsupported(plant, controller, reference, opt, inj,
                                           None if isinstance(opt.integrator, str) else opt.integrator)
                if not why_not:   # every period compiled: the same kernels, no Python per period
                    lost = sensor.scheduled | inj.drop if inj is not None else sensor.scheduled
                    X = loop.run(plant, controller, reference, opt, X, noise, lost, t, log, progress,
                                 _check_divergence, sensor, actuator)
                    sensor.lost[:] = lost
                    P = inj.plant if inj is not None else plant   # a drifted plant: the last period's
                for k in range(steps if why_not else 0):
                    tk = t[k]
                    if inj is not None:
                        P = inj.plant_at(k, tk)
                    meas, is_lost = sensor(k, tk, X)
                    u = controller.step(tk, meas)
                    u = np.asarray(u, dtype=float)
                    if u.shape != (m,):
                        raise LbdnnError(f"t = {tk:g} s: controller {controller.method!r} returned u of shape "
                                         f"{u.shape}; the plant takes ({m},)")
                    u = actuator(k, u)
                    f, g = P.fg(X[:n], X[n:])
                    log.record(k, tk, X, u, f, is_lost, P, reference)
                    X = advance(P, X, u, f, g)
                    _check_divergence(tk + dt, X, u, controller, bound)
                    if progress is not None and (k + 1) % 200 == 0:
                        progress(200)
        finally:
            controller.nan_is_lost = saved_nan_is_lost
        if progress is not None:
            progress(steps % 200)
        xr, vr, _ = reference.sample(t)
        controller.finish(t[-1] + dt)   # θ̂(T): the last sample's update, before the final test-set error
        controller.settle_diagnostics(log.diag)   # values computed off the control step, where they belong
        log.test_error(t[-1] + dt, P)
    return SimulationResult(
        method=controller.method, t=t, x=log.xs[:, :n], xd=log.xs[:, n:], x_ref=xr, xd_ref=vr, u=log.us,
        f_true=log.f_true, f_est=log.f_est, lost=sensor.lost,
        test_t=np.array(log.test_t) if log.test_t else None,
        test_err=np.array(log.test_err) if log.test_err else None,
        diagnostics={k: np.asarray(v, dtype=float) for k, v in log.diag.items()},
        final_state=X, theta=getattr(controller, "theta", None),
        u_cmd=actuator.u_cmd, y=sensor.ys, faults=dict(inj.flags) if inj is not None else {},
        metadata=dict(opt.metadata),
    )


class _Measurements:
    """The measurement chain: true state → + noise → sensor faults (spikes, stuck) → feedback loss (the
    schedule of ``SimulationOptions.feedback`` and the dropouts of ``faults.dropout``, one mask) → what the
    controller receives (``None`` while lost; all-NaN for a dropout in ``"nan"`` mode)."""

    def __init__(self, opt: SimulationOptions, inj, noise, t: np.ndarray, n: int):
        self.inj, self.noise = inj, noise
        self.scheduled = opt.feedback.mask(t)
        self.lost = np.zeros(t.size, dtype=bool)
        faults = opt.faults
        self.sensor_faults = inj is not None and faults.measurement_active
        self.nan_mode = inj is not None and faults.dropout.active and faults.dropout.mode == "nan"
        #: the faulty sensor's output where the controller received it (NaN elsewhere), only with sensor faults
        self.ys = np.full((t.size, 2 * n), np.nan) if self.sensor_faults else None

    def __call__(self, k: int, tk: float, X: np.ndarray):
        """``(measurement, lost)`` at sample ``k``."""
        is_lost = bool(self.scheduled[k])
        y = X if self.noise is None else X + self.noise[k]
        inj = self.inj
        if inj is None:
            meas = None if is_lost else y
        else:
            if self.sensor_faults:
                y = inj.measure(k, tk, y)
            dropped = inj.dropped(k, tk)
            meas = None if is_lost else (inj.deliver(y) if dropped else y)
            is_lost = is_lost or dropped
            if self.ys is not None and not is_lost:
                self.ys[k] = y
        self.lost[k] = is_lost
        return meas, is_lost


class _Actuator:
    """The actuator chain: commanded ``u`` → saturation, rate limit (``faults.actuator``) → applied ``u``;
    tells the controller the applied input when ``report_applied`` is set (anti-windup)."""

    def __init__(self, inj, controller: Controller):
        self.inj, self.controller = inj, controller
        active = inj is not None and inj.cfg.actuator.active
        self.report = active and inj.cfg.actuator.report_applied
        #: the commands, where an actuator fault can make them differ from the applied input
        self.u_cmd = np.empty((inj.steps, inj.m)) if active else None

    def __call__(self, k: int, u: np.ndarray) -> np.ndarray:
        if self.u_cmd is None:
            return u
        self.u_cmd[k] = u
        u = self.inj.actuate(k, u)
        if self.report:
            self.controller.report_applied(u)      # anti-windup: states advance with the applied u
        return u


class _Log:
    """What a run keeps per sample: the true state, the applied input, ``f`` and the controller's
    estimate of it, its diagnostics, and the test-set error every ``test_every`` seconds."""

    def __init__(self, plant, controller, steps, test_points, test_every, dt):
        n, m = plant.n, plant.m
        self.controller = controller
        self.xs = np.empty((steps, 2 * n))
        self.us = np.empty((steps, m))
        self.f_true = np.empty((steps, n))
        self.f_est = np.full((steps, n), np.nan) if controller.has_model else None
        self.diag: dict[str, list | np.ndarray] = {}   # lists, per sample; arrays from the compiled loop
        self.every = max(1, int(round(test_every / dt)))
        self.test_t, self.test_err = [], []
        self.points = test_points
        self.has_net = controller.model_estimate(np.zeros(2 * n)) is not None
        self.f_test = plant.f_batch(test_points) if (test_points is not None and self.has_net) else None
        if self.f_test is not None and not np.all(np.isfinite(self.f_test)):
            i = int(np.argwhere(~np.all(np.isfinite(self.f_test), axis=1))[0, 0])
            raise SettingsError("test_points", f"the plant's f is not finite at test point {i} "
                                f"({np.array2string(test_points[i], precision=3)}): the test-set error would be "
                                "inf or NaN; keep the points where the model is finite (settings: "
                                "metrics.test_half_width or metrics.test_points_file)")
        self.f_test_plant = plant

    def record(self, k, tk, X, u, f, is_lost, P, reference):
        ctrl = self.controller
        self.xs[k] = X
        self.us[k] = u
        self.f_true[k] = f
        if self.f_est is not None:
            self.f_est[k] = ctrl.f_estimate(X) if not is_lost else ctrl.f_estimate(
                np.concatenate(reference.at(tk)[:2]))
        for key, val in ctrl.diagnostics().items():
            self.diag.setdefault(key, []).append(val)
        if self.f_test is not None and k % self.every == 0:
            self.test_error(tk, P)

    def test_error(self, tk, P):
        """Log ``mean ‖f − Φ‖`` over the test points at ``tk`` (the plant ``P`` may have drifted)."""
        if self.f_test is None:
            return
        if P is not self.f_test_plant:   # drift: the test set's true f changes with the plant
            self.f_test, self.f_test_plant = P.f_batch(self.points), P
        self.test_t.append(tk)
        self.test_err.append(float(np.mean(np.linalg.norm(self.f_test - self.controller.model_estimate(self.points),
                                                          axis=1))))


def _integrator(opt: SimulationOptions, inj, dt: float):
    """``advance(P, X, u, f, g) -> X(t + dt)``: the engine in the integrator slot, one Euler step, or
    ``substeps`` RK4 steps (the plant's compiled advance where it has one meant for the Python paths:
    ``CompiledPlant.eager``)."""
    engine = _engine(opt, inj)
    if engine is not None:
        def advance(P, X, u, f, g):
            out = np.asarray(engine.advance(P, X, u, dt, (f, g)), dtype=float)
            if out.size != X.size:
                raise SettingsError("integrator", f"{type(engine).__name__}.advance returned {out.shape}, not the "
                                    f"state [x, ẋ] of {X.size} entries")
            return out.reshape(X.size)
    elif opt.integrator == "euler":
        def advance(P, X, u, f, g):
            n = X.size // 2
            return X + dt * np.concatenate((X[n:], f + g @ u))
    else:
        substeps = opt.substeps
        h = dt / substeps

        def advance(P, X, u, f, g):
            c = P.compiled
            if c is not None and c.eager:
                return c.advance(X, u, h, substeps)
            return _rk4(P, X, u, h, substeps, fg0=(f, g))   # k1 from the f, g just logged
    return advance


def _engine(opt: SimulationOptions, inj) -> Integrator | None:
    """The engine in the integrator slot (reset for this run), or ``None`` for the built-in RK4/Euler."""
    integ = opt.integrator
    if isinstance(integ, str):
        if integ not in ("rk4", "euler"):
            raise SettingsError("integrator", f"must be 'rk4', 'euler' or an Integrator, got {integ!r}")
        return None
    if not isinstance(integ, Integrator):
        raise SettingsError("integrator", f"{type(integ).__name__} has no advance(plant, X, u, dt, fg) and reset()")
    if inj is not None and opt.faults.drift.active:
        raise SettingsError("faults.drift", "plant drift changes the model's parameters; an engine in the integrator "
                            "slot integrates its own model, which the drift cannot reach")
    integ.reset()
    return integ


def _select_engine(engine: str, plant: Plant, controller: Controller, reference: Reference):
    """Compile the true plant, the controller's model and the references (``"compiled"``), or run with their
    traces set aside (``"reference"``); returns the context to run the loop in."""
    if engine not in ("compiled", "reference"):
        raise SettingsError("engine", f"must be 'compiled' or 'reference', got {engine!r}")
    objs = [o for o in {id(o): o for o in (plant, getattr(controller, "plant", None), reference,
                                           getattr(controller, "reference", None))}.values()
            if isinstance(o, (Plant, Reference))]
    if engine == "reference":
        return untraced(objs)
    for o in objs:
        o.compile()
    return nullcontext()


def _check_divergence(t, X, u, controller, bound):
    # u first: an input past the bound is the cause when the state it drove is past it too (a NaN state
    # named instead of the 1e16 input that made it)
    nu = math.sqrt(u.dot(u))   # (math on a float from .dot: a fraction of np.sqrt(u @ u) on tiny arrays)
    if not math.isfinite(nu) or nu > bound:
        raise DivergenceError(t, "‖u‖", nu, bound)
    nx = math.sqrt(X.dot(X))
    if not math.isfinite(nx) or nx > bound:
        raise DivergenceError(t, "‖[x, ẋ]‖", nx, bound)
    theta = getattr(controller, "theta", None)
    if theta is not None:
        nt = math.sqrt(theta.dot(theta))
        if not math.isfinite(nt) or nt > bound:
            raise DivergenceError(t, "‖θ̂‖", nt, bound)
