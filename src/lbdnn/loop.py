"""The closed loop compiled: every period of :func:`lbdnn.simulator.simulate` without Python.

:func:`closed_loop` is one numba kernel that runs the periods ``k0 … k1 − 1`` of a simulation: the
measurement chain (noise, the sensor's faults, feedback loss and dropouts), the controller's sample, the
actuator chain (saturation, rate limit, the applied input reported back), the log and the plant's RK4
period.  The controller's sample is :func:`lbdnn.controllers.sample.controller_sample`, the kernel its
``step()`` calls (the stored sample's advance, then the closed-loop or the open-loop law); the plant's
period and the logged reference run as tapes of their traced graphs (:mod:`lbdnn.tape`: their machine code,
:mod:`lbdnn.tape_native`, or the interpreter), so the kernel itself is the same for every plant and cached
like every other.  Its state is the controller objects' own
arrays (θ̂, Γ and its certificates, the observer, the stored sample, the sample's flags and times), so a
run can leave the loop at any period and go on in Python.

The loop returns to Python at a chunk's end (progress, the test-set error every ``test_every``), when
an excitation window closes (its decompositions go to the diagnostics thread), and at anything that
raises: a non-finite measurement, a singular ``g``, a lost definiteness, a refused applied input or a
divergence — Python then raises the error the Python loop would have, with the same message (:func:`run`).

:func:`unsupported` says when the loop cannot run a simulation (a drifting plant whose parameters do not
trace as inputs, an engine in the integrator slot, a plant or reference that does not trace or whose
graph the tape cannot run, a controller other than the four built-in laws on an MLP or ResNet, …);
:func:`lbdnn.simulator.simulate` then runs its Python loop, with the same numbers.
"""
from __future__ import annotations

import math

import numpy as np

from .adaptation.least_squares import matvec
from .controllers.feedback import PDController
from .controllers.sample import (APPLIED, COMPOSITE, COMPOSITE_EULER, DEFINITENESS, DIVERGED, DONE, HAS_PREV, K_AT,
                                 LAM, MEASUREMENT, NO_NET, PENDING, PINV, STATUS, STUCK_HELD, T_PREV, WINDOW, WINDOWS,
                                 controller_sample, model_tapes, network_f, tape_fg, tape_reference, work)
from .jit import borrowed, entry_point, kernel
from . import tape_native
from .tape import Untranslatable, derived_tape, evaluate, traced_tape


@kernel
def closed_loop(k0, k1, dt, times, X, noise, lost, bound, plant_fg, plant_w, adv_tape, adv_w, adv_h, adv_calls,
                dfg_tape, dfg_w, dadv_tape, dadv_w, p_row, p_tab, log_ref_tape, log_ref_w, xs, us, f_true, f_est,
                d_theta, d_gamma, d_lmin, d_beta, d_frozen, d_windows, y, nan_lost, spike, spike_any, stuck_on,
                stuck_idx, stuck_val, ys, limit, rate, u_prev, report, u_cmd, saturated, rate_limited, Z, ctl):
    """Periods ``k0 … k1 − 1`` (module docstring).  Returns ``(code, k)``: ``k`` the period the code
    concerns (for DONE, ``k1``).  ``ctl`` is the controller's part (``PDController._kernel_args``), ``Z``
    its excitation window's buffer; ``y`` receives each measurement; the sensor's faults (``spike`` rows
    added where ``spike_any``, the ``stuck_idx`` entries held while ``stuck_on``), the actuator's
    (``limit``, ``rate``; empty when off) and their logs (``ys``, ``u_cmd``, the flags; 0 rows when off)
    as :mod:`lbdnn.faults` applies them.  Plant drift: in a period whose row ``p_row[k]`` is not −1 the
    true plant is the drifting one's graph (``dfg_tape``, ``dadv_tape``: its parameters as the last
    input) at the parameters ``p_tab[p_row[k]]``, those of :meth:`lbdnn.faults.FaultInjector.plant_at`'s
    copy (:meth:`~lbdnn.faults.FaultInjector.drift_table`; ``p_row`` empty: no drift)."""
    # the caller owns every array for the whole call: the calls below pass them without counting references
    ctl = borrowed(ctl)
    (y, Z, X, plant_fg, plant_w, adv_tape, adv_w, dfg_tape, dfg_w, dadv_tape, dadv_w, p_tab, log_ref_tape,
     log_ref_w) = borrowed((y, Z, X, plant_fg, plant_w, adv_tape, adv_w, dfg_tape, dfg_w, dadv_tape, dadv_w, p_tab,
                            log_ref_tape, log_ref_w))
    (si, sf, fp, model_fg, model_w, ref_tape, ref_w, law, net, has_obs, obs_keeps_r,
     theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, B, Bn,
     G, st, lKt, lWt, lS, lL, lGy, lev, w1, w2, w3, hv, z,
     obs_flags, r_f, r_hat, integral, r_tilde0, r_tilde, f_hat,
     e_s, r_s, gu_s, xdd_s, H_s, E_s, g_s, window, u, xr, vr, ar, phi, fk, g, Xd) = ctl
    n = xs.shape[1] // 2
    m = us.shape[1]
    has_net = net != NO_NET
    sensor = spike.shape[0] > 0 or stuck_idx.shape[0] > 0
    step_max = np.empty(m)
    for j in range(rate.shape[0]):
        step_max[j] = rate[j] * dt
    Xn = np.empty(2 * n)
    gt = np.empty((n, m))
    pk = p_tab[0] if p_tab.shape[0] > 0 else np.empty(0)    # the drifted parameters of the period
    # the RK4 period's inputs [X, u, h] (and the drifted parameters), and f, g's [X, p]: filled per period
    npk = p_tab.shape[1]
    adv_in, dadv_in, dfg_in = np.empty(2 * n + m + 1), np.empty(2 * n + m + 1 + npk), np.empty(2 * n + npk)
    for k in range(k0, k1):
        si[K_AT] = k
        t = times[k]
        drifted = p_row.shape[0] > 0 and p_row[k] >= 0
        if drifted:
            pk = p_tab[p_row[k]]
        ctrl_lost = lost[k]
        if sensor or not lost[k]:                       # the measurement chain (faults see lost samples too)
            for i in range(2 * n):
                y[i] = X[i] + noise[k, i]
            if spike.shape[0] > 0 and spike_any[k]:
                for i in range(2 * n):
                    y[i] = y[i] + spike[k, i]
            if stuck_idx.shape[0] > 0:
                if stuck_on[k]:
                    if si[STUCK_HELD] == 0:
                        for j in range(stuck_idx.shape[0]):
                            stuck_val[j] = y[stuck_idx[j]]
                        si[STUCK_HELD] = 1
                    for j in range(stuck_idx.shape[0]):
                        y[stuck_idx[j]] = stuck_val[j]
                else:
                    si[STUCK_HELD] = 0
        if not lost[k]:                                  # the measurement is checked before anything moves
            if ys.shape[0] > 0:
                for i in range(2 * n):
                    ys[k, i] = y[i]
            for i in range(2 * n):
                if not np.isfinite(y[i]):
                    if not nan_lost:
                        return MEASUREMENT, k
                    for j in range(2 * n):
                        if np.isinf(y[j]):
                            return MEASUREMENT, k
                    ctrl_lost = True                     # all-NaN entries stand for lost feedback
                    break
        code = controller_sample(t, y, ctrl_lost, Z, *ctl)
        if code == DEFINITENESS or code == PINV:
            return code, k
        if u_cmd.shape[0] > 0:                           # the actuator chain: saturation, rate limit
            for j in range(m):
                u_cmd[k, j] = u[j]
            if limit.shape[0] > 0:
                sat = False
                for j in range(m):
                    a = u[j]
                    if a > limit[j]:
                        a = limit[j]
                    elif a < -limit[j]:
                        a = -limit[j]
                    if a != u[j]:
                        sat = True
                    u[j] = a
                saturated[k] = sat
            if rate.shape[0] > 0:
                lim = False
                for j in range(m):
                    d = u[j] - u_prev[j]
                    if abs(d) > step_max[j]:
                        u[j] = u_prev[j] + (step_max[j] if d > step_max[j] else -step_max[j])
                        lim = True
                rate_limited[k] = lim
            for j in range(m):
                u_prev[j] = u[j]
            if report:                                   # anti-windup: the stored sample's g u is g u_applied
                for j in range(m):
                    if not np.isfinite(u[j]):
                        for jj in range(m):
                            us[k, jj] = u[jj]
                        return APPLIED, k
                if si[PENDING] == 1:
                    matvec(g_s, u, gu_s)
        # the log, as the Python loop keeps it
        if drifted:
            for i in range(2 * n):
                dfg_in[i] = X[i]
            for i in range(npk):
                dfg_in[2 * n + i] = pk[i]
            tape_fg(dfg_tape, dfg_w, dfg_in, n, fk, gt)
        else:
            tape_fg(plant_fg, plant_w, X, n, fk, gt)
        for i in range(2 * n):
            xs[k, i] = X[i]
        for j in range(m):
            us[k, j] = u[j]
        for i in range(n):
            f_true[k, i] = fk[i]
        if has_net:
            if lost[k]:
                tape_reference(log_ref_tape, log_ref_w, t, xr, vr, ar)
                for i in range(n):
                    Xd[i] = xr[i]
                    Xd[n + i] = vr[i]
                network_f(net, Xd, theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, fk)
            else:
                network_f(net, X, theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, fk)
            for i in range(n):
                f_est[k, i] = fk[i]
            d_theta[k] = math.sqrt(theta.dot(theta))
        elif has_obs:
            for i in range(n):
                f_est[k, i] = f_hat[i]
        if law == COMPOSITE or law == COMPOSITE_EULER:
            s0 = st[0]
            d_gamma[k] = s0["ub_max"]
            d_lmin[k] = 1.0 / s0["ub_inv"]
            d_beta[k] = s0["beta"]
            d_frozen[k] = 1.0 if s0["frozen"] != 0 else 0.0
        d_windows[k] = si[WINDOWS]
        # the plant's period: the traced RK4 steps, u held
        for i in range(2 * n):
            Xn[i] = X[i]
        xin = dadv_in if drifted else adv_in
        for j in range(m):
            xin[2 * n + j] = u[j]
        xin[2 * n + m] = adv_h
        if drifted:
            for i in range(npk):
                xin[2 * n + m + 1 + i] = pk[i]
        for _ in range(adv_calls):
            for i in range(2 * n):
                xin[i] = Xn[i]
            if drifted:
                evaluate(dadv_tape, dadv_w, xin, Xn)
            else:
                evaluate(adv_tape, adv_w, xin, Xn)
        for i in range(2 * n):
            X[i] = Xn[i]
        nx = math.sqrt(X.dot(X))
        nu = math.sqrt(u.dot(u))
        nt = math.sqrt(theta.dot(theta)) if has_net else 0.0
        if not (math.isfinite(nx) and nx <= bound and math.isfinite(nu) and nu <= bound
                and math.isfinite(nt) and nt <= bound):
            return DIVERGED, k
        if code == WINDOW:
            return WINDOW, k
    return DONE, k1


# ----------------------------------------------------------------------------- the driver

#: False: every simulation takes the Python loop (the tests compare the two loops with it)
ENABLED = True


def unsupported(plant, controller, reference, opt, inj, integrator_engine) -> str:
    """Why :func:`run` cannot run this simulation ("" when it can)."""
    if not ENABLED:
        return "lbdnn.loop.ENABLED is False"
    if opt.engine != "compiled":
        return "the reference engine was asked for"
    if inj is not None and inj.cfg.drift.active and inj.drift_trace is None:
        return f"the plant drifts (faults.drift) and {inj.drift_trace_note or 'its drift is not traced'}"
    if integrator_engine is not None or opt.integrator != "rk4":
        return f"integrator {opt.integrator!r}"
    if not isinstance(controller, PDController):
        return f"controller {type(controller).__name__}"
    if not controller.compiled_step:
        return "the controller's compiled_step is False"
    why = controller.kernel_reason()
    if why:
        return why
    if (controller.plant.n, controller.plant.m, reference.n) != (plant.n, plant.m, plant.n):
        return "the controller's model, the reference and the plant differ in size"
    try:
        tp = _tapes(plant, reference, opt.substeps, inj)
    except Untranslatable as exc:
        return str(exc)
    n, m = plant.n, plant.m
    if (tp["advance"].sizes_in, tp["advance"].sizes_out) != ((2 * n, m, 1), (2 * n,)):   # read unchecked
        return f"the traced advance has inputs {tp['advance'].sizes_in} and outputs {tp['advance'].sizes_out}"
    return ""


def _tapes(plant, reference, substeps, inj=None):
    """The tapes of the true plant (its period's advance, its f and g), of the drifting plant where ``inj``
    drifts it (the same with its parameters as an input) and of the logged reference, made once per traced
    object and kept with its trace (:func:`lbdnn.controllers.sample.model_tapes`, which also raises where
    one is not traced or not of the sizes the kernel reads)."""
    fg, ref = model_tapes(plant, reference)
    cp = plant.compiled
    unrolled = substeps if substeps <= cp.UNROLL else 1
    adv = _advance_tape(cp, unrolled)
    out = {"advance": adv, "advance_calls": substeps // unrolled, "plant_fg": fg, "log_ref": ref,
           "drift_fg": fg, "drift_advance": adv}
    trace = inj.drift_trace if inj is not None else None
    if trace is not None:
        out["drift_fg"] = traced_tape(trace, "fg", lambda: trace._fg_fn)
        out["drift_advance"] = _advance_tape(trace, unrolled)
        n, m, q = plant.n, plant.m, trace.size
        for key, ins, outs in (("drift_fg", (n, n, q), (n, n * m)), ("drift_advance", (2 * n, m, 1, q), (2 * n,))):
            if (out[key].sizes_in, out[key].sizes_out) != (ins, outs):
                raise Untranslatable(f"the drifting plant's traced {key[6:]} has inputs {out[key].sizes_in} and "
                                     f"outputs {out[key].sizes_out}")
    return out


def _advance_tape(cp, unrolled: int):
    """The tape of ``unrolled`` RK4 steps of the traced plant ``cp``, kept with it — and made once per process
    for each plant graph: the period is built from ``f`` and ``g`` alone."""
    fg = traced_tape(cp, "fg", lambda: cp._fg_fn)
    return derived_tape(cp, ("advance", unrolled), fg, lambda: cp._build_advance(unrolled))


def _fault_part(sensor, actuator, nan_is_lost, t, n, m):
    """The measurement buffer and the fault arguments of :func:`closed_loop` (empty arrays for a fault
    that is off), from the simulator's measurement and actuator chains."""
    inj = sensor.inj
    none_f, none_b = np.zeros((0, 2 * n)), np.zeros(0, dtype=np.bool_)
    spike, spike_any, stuck_on, stuck_idx = none_f, none_b, none_b, np.zeros(0, dtype=np.int64)
    limit = rate = np.zeros(0)
    u_cmd, saturated, rate_limited, report = np.zeros((0, m)), none_b, none_b, False
    if inj is not None:
        if inj.spike is not None:
            spike = np.ascontiguousarray(inj.spike, dtype=float)
            spike_any = np.ascontiguousarray(spike.any(axis=1))
        st = inj.cfg.stuck
        if st.active:
            stuck_idx = np.ascontiguousarray(inj._stuck_idx, dtype=np.int64)
            stuck_on = np.array([st.on(float(tk)) for tk in t], dtype=np.bool_)
        if inj.limit is not None:
            limit, saturated = np.ascontiguousarray(inj.limit, dtype=float), inj.flags["saturated"]
        if inj.rate is not None:
            rate, rate_limited = np.ascontiguousarray(inj.rate, dtype=float), inj.flags["rate_limited"]
        if actuator.u_cmd is not None:
            u_cmd, report = actuator.u_cmd, bool(actuator.report)
        u_prev = inj._u_prev
    else:
        u_prev = np.zeros(m)
    ys = sensor.ys if sensor.ys is not None else none_f
    return (np.empty(2 * n), bool(nan_is_lost), spike, spike_any, stuck_on, stuck_idx,
            np.zeros(stuck_idx.shape[0]), ys, limit, rate, u_prev, report, u_cmd, saturated, rate_limited)


def run(plant, controller, reference, opt, X, noise, lost, t, log, progress, check_divergence, sensor,
        actuator) -> np.ndarray:
    """Run the whole simulation's periods through :func:`closed_loop`, keeping ``controller``, ``log`` and
    the measurement and actuator chains (``sensor``, ``actuator``: their logs and fault flags) exactly as
    :func:`lbdnn.simulator.simulate`'s Python loop leaves them; returns the final state.  ``lost`` is the
    feedback-loss mask (schedule and dropouts).  Errors are raised as that loop raises them (the same
    types and messages)."""
    from .controllers.base import check_pinv_status
    from .errors import ControllerError, DivergenceError, LbdnnError

    n, m = plant.n, plant.m
    steps, dt = t.size, opt.dt
    inj = sensor.inj
    tp = _tapes(plant, reference, opt.substeps, inj)
    trace = inj.drift_trace if inj is not None else None
    p_fac, p_row, p_tab = inj.drift_table(t) if trace is not None else (None, np.zeros(0, dtype=np.int64),
                                                                         np.zeros((0, 0)))
    ctrl = controller
    ctl = ctrl._kernel_args()                       # the controller's own arrays, read and written in place
    si, sf = ctl[0], ctl[1]
    s = ctrl._prev
    mon = getattr(ctrl, "excitation", None)     # its counters are views of si, sf (PDController._bind_state)
    si[STUCK_HELD] = 0
    # the log's columns this controller has (in the order its diagnostics() gives them)
    keys = list(ctrl.diagnostics())
    d_theta, d_gamma, d_lmin, d_beta, d_frozen, d_windows = (np.full(steps, np.nan) for _ in range(6))
    f_est = log.f_est if log.f_est is not None else np.zeros((1, n))
    noise_view = np.ascontiguousarray(noise, dtype=float) if noise is not None else np.zeros((steps, 2 * n))
    Xc = np.array(X, dtype=float)
    faults = _fault_part(sensor, actuator, ctrl.nan_is_lost, t, n, m)
    ws = {k: work(tp[k]) for k in ("plant_fg", "advance", "log_ref", "drift_fg", "drift_advance")}
    pg = {k: tape_native.program(tp[k]) for k in ws}   # machine code where it compiles (same numbers)
    test_every = log.every if log.f_test is not None else 0

    def z_buffer(left):           # room for the rest of a window (or of the run): a chunk ends where one closes
        return np.zeros((0, 1)) if mon is None else mon.room(n, dt, left)

    Z = z_buffer(steps)

    def write_back(k_end):
        ctrl._k = k_end

    k = 0
    next_progress = 200
    call = None     # closed_loop's compiled code: the run's arguments keep their types from chunk to chunk
    while k < steps:
        k1 = steps
        if test_every:
            k1 = min(k1, (k // test_every) * test_every + 1 if k % test_every == 0 else
                     ((k // test_every) + 1) * test_every + 1)
        if progress is not None:
            k1 = min(k1, next_progress)
        args = (k, k1, dt, t, Xc, noise_view, lost, float(opt.divergence_bound),
                pg["plant_fg"], ws["plant_fg"], pg["advance"], ws["advance"], float(dt / opt.substeps),
                int(tp["advance_calls"]), pg["drift_fg"], ws["drift_fg"], pg["drift_advance"], ws["drift_advance"],
                p_row, p_tab, pg["log_ref"], ws["log_ref"], log.xs, log.us, log.f_true, f_est, d_theta, d_gamma,
                d_lmin, d_beta, d_frozen, d_windows, *faults, Z, ctl)
        try:
            if call is None:   # past the dispatcher, which types ~100 arrays anew at each chunk: 56 → 28 µs
                call = entry_point(closed_loop, *args)
            code, kk = call(*args)
        except LbdnnError:
            raise
        except (ArithmeticError, ValueError, TypeError, IndexError, MemoryError, np.linalg.LinAlgError) as exc:
            kk = int(si[K_AT])
            write_back(kk)
            tk = float(t[kk])
            dtk = None if not si[HAS_PREV] else tk - float(sf[T_PREV])
            raise ControllerError(f"step {kk} (t = {tk:g} s, dt = {dtk!r}): {ctrl.method} controller failed: "
                                  f"{type(exc).__name__}: {exc}") from exc
        kk = int(kk)
        if code == DONE:
            k = kk
        elif code == WINDOW:
            k = kk + 1
            ctrl._window_closed()
            Z = z_buffer(steps - k)
        else:
            write_back(kk)
            tk = float(t[kk])
            if code == MEASUREMENT:
                ctrl._k = kk
                ctrl._validate(tk, faults[0].copy())
                raise ControllerError(f"step {kk} (t = {tk:g} s): the measurement was refused by the compiled loop")
            if code == PINV:
                check_pinv_status(int(si[STATUS]), s.g, tk)
                raise ControllerError(f"t = {tk:g} s: g⁺ v failed (status {int(si[STATUS])})")
            if code == DEFINITENESS:
                t_prev = float(sf[T_PREV])
                raise DivergenceError(t_prev + (tk - t_prev), ctrl.adaptation.QUANTITY, float(sf[LAM]), 0.0,
                                      rule="is not above the bound")
            if code == APPLIED:
                ctrl.report_applied(log.us[kk].copy())
                raise ControllerError(f"step {kk} (t = {tk:g} s): the applied input was refused by the compiled loop")
            if code == DIVERGED:
                check_divergence(tk + dt, Xc, log.us[kk], ctrl, opt.divergence_bound)
                raise DivergenceError(tk + dt, "‖[x, ẋ]‖", float(np.sqrt(Xc @ Xc)), opt.divergence_bound)
        if test_every and (k - 1) % test_every == 0:
            write_back(k)
            log.test_error(float(t[k - 1]), inj.plant_at(k - 1, t[k - 1]) if trace is not None else plant)
        if progress is not None and k >= next_progress:
            progress(200)
            next_progress += 200
    write_back(steps)
    if trace is not None:               # the injector as the Python loop leaves it: the last period's plant
        inj.plant_at(steps - 1, t[-1])
        inj.flags["drift_factor"][:] = p_fac
    if inj is not None:                 # the flags that do not depend on the run, as the chain sets them
        for key, value in (("dropout", inj.drop), ("spike", faults[3]), ("stuck", faults[4])):
            if key in inj.flags:
                inj.flags[key][:] = value
    columns = {"theta_norm": d_theta, "lambda_max_gamma_ub": d_gamma, "lambda_min_gamma_lb": d_lmin, "beta": d_beta,
               "gamma_frozen": d_frozen, "excitation_windows": d_windows}
    for key in keys:
        log.diag[key] = columns[key] if key in columns else np.full(steps, math.nan)   # arrays: no list round trip
    if mon is not None:
        mon._values["excitation_windows"] = float(mon.windows)
    return Xc
