"""The closed loop compiled: every period of :func:`lbdnn.simulator.simulate` without Python.

:func:`closed_loop` is one numba kernel that runs the periods ``k0 … k1 − 1`` of a simulation: the
measurement chain (noise, the sensor's faults, feedback loss and dropouts), the controller's sample, the
actuator chain (saturation, rate limit, the applied input reported back), the log and the plant's RK4
period.  The controller's sample is the code its ``step()`` runs — :func:`~lbdnn.controllers.feedback.closed_sample`
or :func:`~lbdnn.controllers.feedback.open_loop_input` after the stored sample's advance (the observer, the
law, the excitation window) — with the network's Φ and Φ′ (:mod:`lbdnn.network`, :mod:`lbdnn.network_resnet`),
and the traced graphs of the plant and the reference run through the tape interpreter (:mod:`lbdnn.tape`),
so nothing is compiled per plant and the kernel is cached like every other.  Its state is the controller
objects' own arrays (θ̂, Γ and its certificates, the observer, the stored sample), so a run can leave the
loop at any period and go on in Python.

The loop returns to Python at a chunk's end (progress, the test-set error every ``test_every``), when
an excitation window closes (its decompositions go to the diagnostics thread), and at anything that
raises: a non-finite measurement, a singular ``g``, a lost definiteness, a refused applied input or a
divergence — Python then raises the error the Python loop would have, with the same message (:func:`run`).

:func:`unsupported` says when the loop cannot run a simulation (plant drift, an engine in the integrator
slot, a plant or reference that does not trace or whose graph the tape cannot run, a controller other
than the four built-in laws on an MLP or ResNet, …); :func:`lbdnn.simulator.simulate` then runs its
Python loop, with the same numbers.
"""
from __future__ import annotations

import math

import numpy as np

from .adaptation.composite import CompositeAdaptation, EulerCompositeAdaptation, composite_euler_step, composite_step
from .adaptation.least_squares import GAIN_STATE, matvec
from .adaptation.diagnostics import window_add
from .adaptation.observer import observer_advance
from .adaptation.tracking import TrackingAdaptation, tracking_step
from .controllers.feedback import (LbDNNController, ObserverBasedController, PDController, closed_sample,
                                  open_loop_input)
from .jit import kernel
from .network import MLP, mlp_forward, mlp_forward_jacobian
from .network_resnet import ResNet, resnet_forward, resnet_forward_jacobian
from .tape import Untranslatable, make_tape, run_tape

#: what a chunk ended on (the kernel's return code)
DONE, WINDOW, MEASUREMENT, PINV, DEFINITENESS, DIVERGED, APPLIED = 0, 1, 2, 3, 4, 5, 6
#: laws, by code
NO_LAW, TRACKING, COMPOSITE, COMPOSITE_EULER = 0, 1, 2, 3
#: networks, by code
NO_NET, NET_MLP, NET_RESNET = 0, 1, 2
#: the integer state (si) and the float state (sf) of a run, by index
PENDING, HAS_PREV, Z_ROWS, WINDOWS, PROJ_ACTIVE, K_AT, STATUS, STUCK_HELD = range(8)
T_PREV, Z_ELAPSED, LAM = range(3)


@kernel
def _net_fj(code, x, theta, offs, rows, k, L, nout, kind, Phi, D, h, B, Bn, y, J):
    if code == NET_MLP:
        mlp_forward_jacobian(x, theta, offs, rows, k, L, nout, kind, Phi, D, B, Bn, y, J)
    else:
        resnet_forward_jacobian(x, theta, offs, k, L, nout, kind, Phi, D, h, B, Bn, y, J)


@kernel
def _net_f(code, x, theta, offs, rows, k, L, nout, kind, Phi, D, h, y):
    if code == NET_MLP:
        mlp_forward(x, theta, offs, rows, k, L, nout, kind, Phi, D, y)
    else:
        resnet_forward(x, theta, offs, k, L, nout, kind, Phi, D, h, y)


@kernel
def _fg(tape, w, X, n, f, g):
    """``f``, ``g`` at ``X = [x, ẋ]`` through a plant's fg tape (``g`` comes out column-major)."""
    op, a, b, o, c = tape
    out = np.empty(n + g.size)
    run_tape(op, a, b, o, c, w, X, out)
    m = g.shape[1]
    for i in range(n):
        f[i] = out[i]
        for j in range(m):
            g[i, j] = out[n + j * n + i]


@kernel
def _ref(tape, w, t, xr, vr, ar):
    op, a, b, o, c = tape
    n = xr.shape[0]
    tt = np.empty(1)
    tt[0] = t
    out = np.empty(3 * n)
    run_tape(op, a, b, o, c, w, tt, out)
    for i in range(n):
        xr[i] = out[i]
        vr[i] = out[n + i]
        ar[i] = out[2 * n + i]


@kernel
def _advance(dt, si, sf, law, has_obs, obs_keeps_r, obs_flags, r_f, theta, G, st, lv, lKt, lWt, lS, lL, lGy, lGv,
             lev, w1, w2, w3, hv, z, fp, e_s, r_s, gu_s, xdd_s, H_s, E_s, alpha1, alpha2, k_f, r_tilde, f_hat, r_hat,
             integral, Z, window):
    """What the controller's ``_advance`` does with the stored sample over ``dt``: the observer, the law,
    the excitation window.  Returns a chunk code (DONE, WINDOW or DEFINITENESS)."""
    if has_obs:
        observer_advance(dt, e_s, r_s, gu_s, xdd_s, alpha1, alpha2, k_f, obs_keeps_r, obs_flags, r_f, r_tilde, f_hat,
                         r_hat, integral)
    if law == TRACKING:
        if tracking_step(theta, H_s, r_s, dt, fp[9], fp[1], fp[2], fp[3], fp[4], w1, w2):
            si[PROJ_ACTIVE] += 1
    elif law == COMPOSITE:
        if composite_step(theta, G, H_s, r_s, E_s, dt, fp[0], fp[1], fp[2], fp[3], fp[4], fp[5], fp[6], fp[7], fp[8],
                          st, lv, lKt, lWt, lS, lL, lGy, lGv, w1, w2, w3, hv, z):
            si[PROJ_ACTIVE] += 1
    elif law == COMPOSITE_EULER:
        active, lam = composite_euler_step(theta, G, H_s, r_s, E_s, dt, fp[0], fp[1], fp[2], fp[3], fp[4], fp[5],
                                           fp[6], st, lKt, lev, w1, w2, w3)
        if active:
            si[PROJ_ACTIVE] += 1
        if not lam > 0.0:
            sf[LAM] = lam
            return DEFINITENESS
    if law != NO_LAW and Z.shape[0] > 0:          # the excitation monitor's window
        rows, elapsed, full = window_add(Z, si[Z_ROWS], sf[Z_ELAPSED], H_s, dt, window)
        si[Z_ROWS] = rows
        sf[Z_ELAPSED] = elapsed
        if full:
            si[WINDOWS] += 1
            return WINDOW
    return DONE


@kernel
def closed_loop(k0, k1, dt, times, X, noise, lost, bound,
                plant_fg, plant_w, adv_tape, adv_w, adv_h, adv_calls,
                model_fg, model_w, ref_tape, ref_w, log_ref_tape, log_ref_w,
                alpha1, k_r, law, net, has_obs, obs_keeps_r,
                theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, B, Bn,
                G, st, lv, lKt, lWt, lS, lL, lGy, lGv, lev, w1, w2, w3, hv, z, fp,
                obs_flags, r_f, r_hat, integral, r_tilde0, k_f, r_tilde, f_hat, alpha2,
                e_s, r_s, gu_s, xdd_s, H_s, E_s, g_s, Z, window, si, sf,
                xs, us, f_true, f_est, d_theta, d_gamma, d_lmin, d_beta, d_frozen, d_windows,
                y, nan_lost, spike, spike_any, stuck_on, stuck_idx, stuck_val, ys,
                limit, rate, u_prev, report, u_cmd, saturated, rate_limited):
    """Periods ``k0 … k1 − 1`` (module docstring).  Returns ``(code, k)``: ``k`` the period the code
    concerns (for DONE, ``k1``).  ``y`` receives each measurement; the sensor's faults (``spike`` rows
    added where ``spike_any``, the ``stuck_idx`` entries held while ``stuck_on``), the actuator's
    (``limit``, ``rate``; empty when off) and their logs (``ys``, ``u_cmd``, the flags; 0 rows when off)
    as :mod:`lbdnn.faults` applies them."""
    n = xs.shape[1] // 2
    m = us.shape[1]
    sensor = spike.shape[0] > 0 or stuck_idx.shape[0] > 0
    step_max = np.empty(m)
    for j in range(rate.shape[0]):
        step_max[j] = rate[j] * dt
    xr, vr, ar = np.empty(n), np.empty(n), np.empty(n)
    u = np.empty(m)
    phi, fk = np.zeros(n), np.empty(n)
    g, gt = np.empty((n, m)), np.empty((n, m))
    Xd = np.empty(2 * n)
    Xn = np.empty(2 * n)
    hh = np.empty(1)
    hh[0] = adv_h
    has_net = net != NO_NET
    for k in range(k0, k1):
        si[K_AT] = k
        t = times[k]
        code = DONE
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
        if si[PENDING] == 1 and si[HAS_PREV] == 1:      # the stored sample's period (or, lost, _catch_up)
            code = _advance(t - sf[T_PREV], si, sf, law, has_obs, obs_keeps_r, obs_flags, r_f, theta, G, st, lv,
                            lKt, lWt, lS, lL, lGy, lGv, lev, w1, w2, w3, hv, z, fp, e_s, r_s, gu_s, xdd_s, H_s, E_s,
                            alpha1, alpha2, k_f, r_tilde, f_hat, r_hat, integral, Z, window)
            if code == DEFINITENESS:
                return DEFINITENESS, k
        if not ctrl_lost:
            _ref(ref_tape, ref_w, t, xr, vr, ar)
            _fg(model_fg, model_w, y, n, fk, g)
            if has_net:
                _net_fj(net, y, theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, B, Bn, phi, H_s)
            status = closed_sample(y[:n], y[n:], xr, vr, ar, g, phi, has_net, has_obs, alpha1, k_r,
                                   obs_flags, r_f, r_hat, integral, r_tilde0, k_f, r_tilde, f_hat,
                                   e_s, r_s, gu_s, xdd_s, E_s, u)
            g_s[:, :] = g
            if status != 0:
                si[STATUS] = status
                if status != 3 or _ill_conditioned(g):
                    return PINV, k
            si[PENDING] = 1
        else:
            si[PENDING] = 0
            _ref(ref_tape, ref_w, t, xr, vr, ar)           # the open-loop law at the desired state
            for i in range(n):
                Xd[i] = xr[i]
                Xd[n + i] = vr[i]
            _fg(model_fg, model_w, Xd, n, fk, gt)
            if has_net:
                _net_f(net, Xd, theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, phi)
            status = open_loop_input(ar, phi, gt, u)
            if status != 0:
                g_s[:, :] = gt
                si[STATUS] = status
                if status != 3 or _ill_conditioned(gt):
                    return PINV, k
        sf[T_PREV] = t
        si[HAS_PREV] = 1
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
        _fg(plant_fg, plant_w, X, n, fk, gt)
        for i in range(2 * n):
            xs[k, i] = X[i]
        for j in range(m):
            us[k, j] = u[j]
        for i in range(n):
            f_true[k, i] = fk[i]
        if has_net:
            if lost[k]:
                _ref(log_ref_tape, log_ref_w, t, xr, vr, ar)
                for i in range(n):
                    Xd[i] = xr[i]
                    Xd[n + i] = vr[i]
                _net_f(net, Xd, theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, fk)
            else:
                _net_f(net, X, theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, fk)
            for i in range(n):
                f_est[k, i] = fk[i]
            d_theta[k] = math.sqrt(theta.dot(theta))
        elif has_obs:
            for i in range(n):
                f_est[k, i] = f_hat[i]
        if law == COMPOSITE or law == COMPOSITE_EULER:
            s0 = st[0]
            d_gamma[k] = s0["norm_est"]
            d_lmin[k] = 1.0 / s0["ub_inv"]
            d_beta[k] = s0["beta"]
            d_frozen[k] = 1.0 if s0["frozen"] != 0 else 0.0
        d_windows[k] = si[WINDOWS]
        # the plant's period: the traced RK4 steps, u held
        for i in range(2 * n):
            Xn[i] = X[i]
        for _ in range(adv_calls):
            xin = np.concatenate((Xn, u, hh))
            run_tape(adv_tape[0], adv_tape[1], adv_tape[2], adv_tape[3], adv_tape[4], adv_w, xin, Xn)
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


@kernel
def _ill_conditioned(g):
    """The cheap test of ``g_pinv_solve`` flagged ``g``: its condition number, as ``check_pinv_status``
    computes it, against the same limit."""
    if g.shape[0] == g.shape[1]:
        return np.linalg.cond(g) > 1e12
    return np.linalg.cond(g @ g.T) > 1e12


# ----------------------------------------------------------------------------- the driver

#: False: every simulation takes the Python loop (the tests compare the two loops with it)
ENABLED = True


def unsupported(plant, controller, reference, opt, inj, integrator_engine) -> str:
    """Why :func:`run` cannot run this simulation ("" when it can)."""
    if not ENABLED:
        return "lbdnn.loop.ENABLED is False"
    if opt.engine != "compiled":
        return "the reference engine was asked for"
    if inj is not None and inj.cfg.drift.active:
        return "the plant drifts (faults.drift)"
    if integrator_engine is not None or opt.integrator != "rk4":
        return f"integrator {opt.integrator!r}"
    kind = type(controller)
    if kind not in (PDController, ObserverBasedController, LbDNNController):
        return f"controller {kind.__name__}"
    if isinstance(controller, LbDNNController):
        if type(controller.network) not in (MLP, ResNet):
            return f"network {type(controller.network).__name__}"
        if type(controller.adaptation) not in (CompositeAdaptation, EulerCompositeAdaptation, TrackingAdaptation):
            return f"adaptation {type(controller.adaptation).__name__}"
        if not controller.adaptation.__dict__.get("fast", True):
            return "the adaptation runs eagerly"
    parts = (controller, getattr(controller, "adaptation", None), getattr(getattr(controller, "adaptation", None),
             "gain", None), getattr(controller, "observer", None), getattr(controller, "network", None),
             getattr(controller, "excitation", None))
    for obj in parts:
        for name, value in (vars(obj).items() if obj is not None else ()):
            if callable(value) and callable(getattr(type(obj), name, None)):   # a method replaced on the instance
                return f"{type(obj).__name__}.{name} is replaced on the instance"
    for what, obj in (("plant", plant), ("the controller's plant", controller.plant), ("reference", reference),
                      ("the controller's reference", controller.reference)):
        if getattr(obj, "compiled", None) is None:
            return f"{what} is not traced ({getattr(obj, 'compile_note', '') or 'not compiled'})"
    sizes = (controller.plant.n, controller.plant.m, controller.reference.n, reference.n)
    if sizes != (plant.n, plant.m, plant.n, plant.n):
        return "the controller's model, the reference and the plant differ in size"
    try:
        tp = _tapes(plant, controller, reference, opt.substeps)
    except Untranslatable as exc:
        return str(exc)
    n, m = plant.n, plant.m
    expected = {"plant_fg": ((n, n), (n, n * m)), "model_fg": ((n, n), (n, n * m)), "ref": ((1,), (n, n, n)),
                "log_ref": ((1,), (n, n, n)), "advance": ((2 * n, m, 1), (2 * n,))}
    for key, (ins, outs) in expected.items():   # the kernel reads and writes by these sizes, unchecked
        if (tp[key].sizes_in, tp[key].sizes_out) != (ins, outs):
            return f"the traced {key} has inputs {tp[key].sizes_in} and outputs {tp[key].sizes_out}"
    return ""


def _tapes(plant, controller, reference, substeps):
    """The tapes a run needs, made once per traced object and kept with its trace."""
    cp = plant.compiled
    unrolled = substeps if substeps <= cp.UNROLL else 1
    cache = cp.__dict__.setdefault("_tapes", {})
    if ("advance", unrolled) not in cache:
        cache[("advance", unrolled)] = make_tape(cp._build_advance(unrolled))
    out = {"advance": cache[("advance", unrolled)], "advance_calls": substeps // unrolled}
    for key, obj in (("plant_fg", plant), ("model_fg", controller.plant)):
        c = obj.compiled.__dict__.setdefault("_tapes", {})
        if "fg" not in c:
            c["fg"] = make_tape(obj.compiled._fg_fn)
        out[key] = c["fg"]
    for key, obj in (("ref", controller.reference), ("log_ref", reference)):
        c = obj.compiled.__dict__.setdefault("_tapes", {})
        if "at" not in c:
            c["at"] = make_tape(obj.compiled._fn)
        out[key] = c["at"]
    return out


def _network_part(ctrl):
    """``(code, θ̂, p, the network's arguments of closed_loop)`` (placeholders without a network)."""
    if not isinstance(ctrl, LbDNNController):
        i1, d1, d2 = np.zeros(1, dtype=np.int64), np.zeros(1), np.zeros((1, 1))
        return NO_NET, np.zeros(1), 1, (i1, i1, 0, 0, 0, 0, d2, d2, d1, d2, d2)
    nw = ctrl.network
    if isinstance(nw, MLP):
        offs, rows, k, L, nout, kind, Phi, D = nw.kernel_args()
        code, h = NET_MLP, np.zeros(1)
    else:
        offs, k, L, nout, kind, Phi, D, h = nw.kernel_args()
        code, rows = NET_RESNET, np.zeros(1, dtype=np.int64)
    return code, ctrl.adaptation.theta, nw.num_params, (offs, rows, k, L, nout, kind, Phi, D, h, nw._B, nw._Bn)


def _law_part(ctrl, n):
    """``(code, fp, the law's arrays of closed_loop)``: ``fp`` = [α3, k_θ, θ̄, the projection's boundary
    layer, its clip radius, β0, κ0, λ_min, λ_max, γ0]."""
    from .adaptation.least_squares import EulerGain

    d1, d2 = np.zeros(1), np.zeros((1, 1))
    fp = np.zeros(10)
    G, st = d2, np.zeros(1, dtype=GAIN_STATE)
    v, Kt, Wt, S, L, Gy, Gv, ev, w1, w2, w3 = d1, d2, d2, d2, d2, d1, d1, d1, d1, d1, d1
    code = NO_LAW
    if isinstance(ctrl, LbDNNController):
        ad = ctrl.adaptation
        pr = ad.projection
        fp[1:5] = ad.k_theta, pr.theta_bar, pr._den, pr.radius
        if isinstance(ad, TrackingAdaptation):
            code, fp[9] = TRACKING, ad.gamma0
            w1, w2 = ad._work
        else:
            gn = ad.gain
            fp[0], fp[5], fp[6], fp[7], fp[8] = ad.alpha3, gn.beta0, gn.kappa0, gn.lambda_min, gn.lambda_max
            G, st = gn._G, gn.state
            Kt, Wt, S, L = gn._buffers(n)
            v, Gy, Gv = gn._v, gn._Gy, gn._Gv
            w1, w2, w3 = ad._work
            code = COMPOSITE_EULER if isinstance(gn, EulerGain) else COMPOSITE
            if code == COMPOSITE_EULER:
                ev = gn._ev
    return code, fp, (G, st, v, Kt, Wt, S, L, Gy, Gv, ev, w1, w2, w3, np.empty(n), np.empty(n))


def _observer_part(ctrl):
    """``(has one, keeps r (previous-sample timing), the observer's arrays and α2 of closed_loop)``."""
    obs = ctrl.observer
    if obs is None:
        return 0, 0, (*ctrl._no_obs, 0.0)
    return 1, int(obs._keeps_r), (*obs.kernel_args(), obs.alpha2)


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


def _work(tape):
    return np.zeros(max(1, tape.work))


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
    tp = _tapes(plant, controller, reference, opt.substeps)
    ctrl = controller
    lbdnn = isinstance(ctrl, LbDNNController)
    net, theta, p, net_args = _network_part(ctrl)
    law, fp, law_args = _law_part(ctrl, n)
    has_obs, obs_keeps_r, obs_args = _observer_part(ctrl)
    s = ctrl._prev                                  # the stored sample: the controller's arrays, in place
    sample_args = (s.e, s.r, s.gu, s.xdd_ref, s.H, s.E, s.g)
    # the excitation monitor
    mon = getattr(ctrl, "excitation", None)
    window = mon.window if mon is not None else 1.0
    # the scalar state
    si = np.zeros(STUCK_HELD + 1, dtype=np.int64)
    sf = np.zeros(LAM + 1)
    si[PENDING] = int(bool(ctrl._pending))
    si[HAS_PREV] = int(ctrl._t_prev is not None)
    sf[T_PREV] = ctrl._t_prev if ctrl._t_prev is not None else 0.0
    if lbdnn:
        si[PROJ_ACTIVE] = ctrl.adaptation.projection.active_steps
    # the log's columns this controller has (in the order its diagnostics() gives them)
    keys = list(ctrl.diagnostics())
    d_theta, d_gamma, d_lmin, d_beta, d_frozen, d_windows = (np.full(steps, np.nan) for _ in range(6))
    f_est = log.f_est if log.f_est is not None else np.zeros((1, n))
    noise_arr = noise if noise is not None else np.zeros((1, 2 * n))
    noise_view = noise_arr if noise is not None else np.broadcast_to(noise_arr, (steps, 2 * n))
    noise_view = np.ascontiguousarray(noise_view)
    Xc = np.array(X, dtype=float)
    faults = _fault_part(sensor, actuator, ctrl.nan_is_lost, t, n, m)
    ws = {k: _work(tp[k]) for k in ("plant_fg", "advance", "model_fg", "ref", "log_ref")}
    test_every = log.every if log.f_test is not None else 0

    def z_buffer():
        if mon is None:
            return np.zeros((0, 1))
        need = n * (int(1.25 * mon.window / dt) + 2)
        if mon._Z is None or mon._Z.shape[0] < max(need, mon._rows + n) or mon._Z.shape[1] != mon.p:
            Z = np.empty((max(need, 2 * (mon._rows + n)), mon.p))
            if mon._Z is not None and mon._rows:
                Z[: mon._rows] = mon._Z[: mon._rows]
            mon._Z = Z
        return mon._Z

    Z = z_buffer()
    if mon is not None:
        si[Z_ROWS], sf[Z_ELAPSED], si[WINDOWS] = mon._rows, mon._elapsed, mon.windows

    def write_back(k_end):
        ctrl._pending = bool(si[PENDING])
        ctrl._t_prev = float(sf[T_PREV]) if si[HAS_PREV] else None
        ctrl._k = k_end
        if lbdnn:
            ctrl.adaptation.projection.active_steps = int(si[PROJ_ACTIVE])
        if mon is not None:
            mon._rows, mon._elapsed = int(si[Z_ROWS]), float(sf[Z_ELAPSED])

    k = 0
    next_progress = 200
    while k < steps:
        k1 = steps
        if test_every:
            k1 = min(k1, (k // test_every) * test_every + 1 if k % test_every == 0 else
                     ((k // test_every) + 1) * test_every + 1)
        if progress is not None:
            k1 = min(k1, next_progress)
        try:
            code, kk = closed_loop(k, k1, dt, t, Xc, noise_view, lost, float(opt.divergence_bound),
                                   tp["plant_fg"].arrays(), ws["plant_fg"], tp["advance"].arrays(), ws["advance"],
                                   float(dt / opt.substeps), int(tp["advance_calls"]),
                                   tp["model_fg"].arrays(), ws["model_fg"], tp["ref"].arrays(), ws["ref"],
                                   tp["log_ref"].arrays(), ws["log_ref"],
                                   float(ctrl.alpha1), float(ctrl.k_r), law, net, has_obs, obs_keeps_r,
                                   theta, *net_args, *law_args, fp, *obs_args, *sample_args, Z, window, si, sf,
                                   log.xs, log.us, log.f_true, f_est, d_theta, d_gamma, d_lmin, d_beta, d_frozen,
                                   d_windows, *faults)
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
            mon.windows = int(si[WINDOWS]) - 1        # _close counts it
            mon._rows, mon._elapsed = int(si[Z_ROWS]), float(sf[Z_ELAPSED])
            mon._close()
            si[Z_ROWS], sf[Z_ELAPSED] = 0, 0.0
            Z = z_buffer()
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
            log.test_error(float(t[k - 1]), plant)
        if progress is not None and k >= next_progress:
            progress(200)
            next_progress += 200
    write_back(steps)
    inj = sensor.inj
    if inj is not None:                 # the flags that do not depend on the run, as the chain sets them
        for key, value in (("dropout", inj.drop), ("spike", faults[3]), ("stuck", faults[4])):
            if key in inj.flags:
                inj.flags[key][:] = value
    columns = {"theta_norm": d_theta, "gamma_norm": d_gamma, "lambda_min_gamma_lb": d_lmin, "beta": d_beta,
               "gamma_frozen": d_frozen, "excitation_windows": d_windows}
    for key in keys:
        log.diag[key] = columns[key].tolist() if key in columns else [math.nan] * steps
    if mon is not None:
        mon._values["excitation_windows"] = float(mon.windows)
    return Xc
