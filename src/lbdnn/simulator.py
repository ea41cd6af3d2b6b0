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
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from threadpoolctl import threadpool_limits

from .controllers.base import Controller
from .integrate import rk4
from .errors import DivergenceError, LbdnnError, SettingsError
from .faults import FaultConfig, FaultInjector
from .plants.base import Plant
from .references import Reference
from .results import SimulationResult


@dataclass(frozen=True)
class FeedbackSchedule:
    """Intervals ``[start, end)`` (s) on which state feedback is unavailable."""

    intervals: tuple[tuple[float, float], ...] = ()

    def lost(self, t: float) -> bool:
        """True when feedback is lost at time ``t`` (inside one of the intervals ``[start, end)``)."""
        return any(a <= t < b for a, b in self.intervals)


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
    """Length of the run (s)."""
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


def _rk4(plant: Plant, X: np.ndarray, u: np.ndarray, h: float, steps: int, fg0=None) -> np.ndarray:
    """``steps`` RK4 steps of ``[ẋ, f + g u]`` with ``u`` held, eagerly; ``fg0`` is ``(f, g)`` at ``X`` when the
    caller already has it (the simulator logs ``f`` there), which saves one evaluation."""
    n = plant.n

    def deriv(Z):
        f, g = plant.fg(Z[:n], Z[n:])
        return np.concatenate((Z[n:], f + g @ u))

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
        Additive measurement noise per sample (see :mod:`lbdnn.noise`).
    test_points : (N, 2n) array, optional
        Fixed points at which the test-set function error ``mean ‖f − Φ‖`` is logged.
    progress : callable, optional
        Called with the number of steps done since the last call.
    """
    opt = options or SimulationOptions()
    n, m = plant.n, plant.m
    steps = int(round(opt.duration / opt.dt))
    dt = opt.dt
    X = np.concatenate((np.asarray(x0, dtype=float).ravel(), np.asarray(xd0, dtype=float).ravel()))
    if X.shape != (2 * n,):
        raise SettingsError("x0", f"initial state [x0, xd0] must have 2n = {2 * n} entries, got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise SettingsError("x0", f"initial state must be finite, got {X.tolist()}")
    if noise is not None and noise.shape != (steps, 2 * n):
        raise SettingsError("noise", f"must have shape ({steps}, {2 * n}), got {noise.shape}")
    faults = opt.faults
    inj = FaultInjector(faults, plant, steps, dt, seed=opt.fault_seed, scale=opt.fault_scale) if faults.active else None
    meas_faults = inj is not None and faults.measurement_active
    t = np.arange(steps) * dt
    xs = np.empty((steps, 2 * n))
    us = np.empty((steps, m))
    u_cmd = np.empty((steps, m)) if (inj is not None and faults.actuator.active) else None
    ys = np.full((steps, 2 * n), np.nan) if meas_faults else None
    f_true = np.empty((steps, n))
    f_est = np.full((steps, n), np.nan) if controller.has_model else None
    lost = np.zeros(steps, dtype=bool)
    diag_log: dict[str, list] = {}
    every = max(1, int(round(opt.test_every / dt)))
    test_t, test_err = [], []
    f_test = plant.f_batch(test_points) if (test_points is not None and hasattr(controller, "model_estimate")) else None
    has_net = controller.model_estimate(np.zeros(2 * n)) is not None
    engine = _engine(opt, inj)
    substeps = 1 if opt.integrator == "euler" else opt.substeps
    h = dt / substeps
    bound = opt.divergence_bound
    controller.reset()
    nan_mode = inj is not None and faults.dropout.active and faults.dropout.mode == "nan"
    saved_nan_is_lost = controller.nan_is_lost
    if nan_mode:   # a dropped sample arrives as NaN: the controller treats it as lost feedback
        controller.nan_is_lost = True
    P, f_test_plant = plant, plant
    eager = _select_engine(opt.engine, plant, controller, reference)
    try:
        # Tiny matrices: threads only cost here.  Overflow/NaN inside a step is not warned about: the
        # divergence check after the step stops the run and names the quantity that left its bound.
        with threadpool_limits(limits=1, user_api="blas"), np.errstate(over="ignore", invalid="ignore",
                                                                        divide="ignore"):
            for k in range(steps):
                tk = t[k]
                is_lost = opt.feedback.lost(tk)
                if inj is None:
                    meas = None if is_lost else (X if noise is None else X + noise[k])
                else:
                    P = inj.plant_at(k, tk)
                    y = X if noise is None else X + noise[k]
                    if meas_faults:
                        y = inj.measure(k, tk, y)
                    dropped = inj.dropped(k, tk)
                    meas = None if is_lost else (inj.deliver(y) if dropped else y)
                    is_lost = is_lost or dropped
                    if ys is not None and not is_lost:
                        ys[k] = y
                lost[k] = is_lost
                u = controller.step(tk, meas)
                u = np.asarray(u, dtype=float)
                if u.shape != (m,):
                    raise LbdnnError(f"t = {tk:g} s: controller {controller.method!r} returned u of shape {u.shape}; "
                                     f"the plant takes ({m},)")
                if inj is not None and u_cmd is not None:
                    u_cmd[k] = u
                    u = inj.actuate(k, u)
                    if faults.actuator.report_applied:
                        controller.report_applied(u)      # anti-windup: states advance with the applied u
                xs[k] = X
                us[k] = u
                f, g = P.fg(X[:n], X[n:])
                f_true[k] = f
                if f_est is not None:
                    f_est[k] = controller.f_estimate(X) if not is_lost else controller.f_estimate(
                        np.concatenate(reference.at(tk)[:2]))
                for key, val in controller.diagnostics().items():
                    diag_log.setdefault(key, []).append(val)
                if has_net and f_test is not None and k % every == 0:
                    if P is not f_test_plant:   # drift: the test set's true f changes with the plant
                        f_test, f_test_plant = P.f_batch(test_points), P
                    test_t.append(tk)
                    test_err.append(float(np.mean(np.linalg.norm(f_test - controller.model_estimate(test_points), axis=1))))
                if engine is not None:
                    X = np.asarray(engine.advance(P, X, u, dt, (f, g)), dtype=float).reshape(2 * n)
                elif opt.integrator == "euler":
                    X = X + dt * np.concatenate((X[n:], f + g @ u))
                elif P.compiled is not None:
                    X = P.compiled.advance(X, u, h, substeps)
                else:
                    X = _rk4(P, X, u, h, substeps, fg0=(f, g))   # k1 from the f, g just logged
                _check_divergence(tk + dt, X, u, controller, bound)
                if progress is not None and (k + 1) % 200 == 0:
                    progress(200)
    finally:
        controller.nan_is_lost = saved_nan_is_lost
        for obj, cached in eager:
            obj.__dict__["_compiled"] = cached
    if progress is not None:
        progress(steps % 200)
    xr, vr, _ = reference.sample(t)
    controller.finish(t[-1] + dt)   # θ̂(T): the last sample's update, before the final test-set error
    if has_net and f_test is not None:
        if P is not f_test_plant:
            f_test = P.f_batch(test_points)
        test_t.append(t[-1] + dt)
        test_err.append(float(np.mean(np.linalg.norm(f_test - controller.model_estimate(test_points), axis=1))))
    return SimulationResult(
        method=controller.method, t=t, x=xs[:, :n], xd=xs[:, n:], x_ref=xr, xd_ref=vr, u=us,
        f_true=f_true, f_est=f_est, lost=lost,
        test_t=np.array(test_t) if test_t else None, test_err=np.array(test_err) if test_err else None,
        diagnostics={k: np.asarray(v, dtype=float) for k, v in diag_log.items()},
        final_state=X, theta=getattr(controller, "theta", None),
        u_cmd=u_cmd, y=ys, faults=dict(inj.flags) if inj is not None else {},
        metadata=dict(opt.metadata),
    )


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


def _select_engine(engine: str, plant: Plant, controller: Controller, reference: Reference) -> list:
    """Compile the true plant, the controller's model and the references (``"compiled"``) or set their
    traced functions aside for this run (``"reference"``); returns what to put back afterwards."""
    if engine not in ("compiled", "reference"):
        raise SettingsError("engine", f"must be 'compiled' or 'reference', got {engine!r}")
    objs = [o for o in {id(o): o for o in (plant, getattr(controller, "plant", None), reference,
                                           getattr(controller, "reference", None))}.values()
            if isinstance(o, (Plant, Reference))]
    if engine == "compiled":
        for o in objs:
            o.compile()
        return []
    return [(o, o.__dict__.pop("_compiled")) for o in objs if o.compiled is not None]


def _check_divergence(t, X, u, controller, bound):
    nx = float(np.sqrt(X @ X))
    if not np.isfinite(nx) or nx > bound:
        raise DivergenceError(t, "‖[x, ẋ]‖", nx, bound)
    nu = float(np.sqrt(u @ u))
    if not np.isfinite(nu) or nu > bound:
        raise DivergenceError(t, "‖u‖", nu, bound)
    theta = getattr(controller, "theta", None)
    if theta is not None:
        nt = float(np.sqrt(theta @ theta))
        if not np.isfinite(nt) or nt > bound:
            raise DivergenceError(t, "‖θ̂‖", nt, bound)
