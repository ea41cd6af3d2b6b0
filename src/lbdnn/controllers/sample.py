"""One control sample, compiled: the code :meth:`lbdnn.controllers.feedback.PDController.step` runs and
the compiled closed loop (:mod:`lbdnn.loop`) runs every period.

:func:`controller_sample` is the sample of the feedback laws (PD, observer-based, tracking-error and
composite Lb-DNN, on an MLP or a ResNet): the stored sample's advance over the time since it
(:func:`advance`: the observer, the adaptation law, the excitation window), then, with feedback, the
reference and ``g`` through their tapes, Φ and Φ′, and :func:`closed_sample` (the errors, f̂, the
compensation ``w``, ``E = f̂ − Φ``, the control law); without feedback :func:`open_loop_input`.  The
controller's Python methods run the same :func:`closed_sample` and :func:`open_loop_input` where this
kernel cannot (a network or law of one's own, an untraced plant or reference).

Its arguments are the controller objects' own arrays (``PDController._kernel_args``), and its scalar
state two small arrays: ``si`` (flags and counters) and ``sf`` (times), indexed by the names below.
``step()`` passes them as one record (:class:`SampleArgs`, through :func:`sample_step`): numba unboxes
each array argument of a call from Python, and one record is one argument.
"""
from __future__ import annotations

import inspect

import numpy as np

from ..adaptation.composite import composite_euler_step, composite_step
from ..adaptation.diagnostics import window_add
from ..adaptation.least_squares import matvec
from ..adaptation.observer import observer_advance, observer_estimate
from ..adaptation.tracking import tracking_step
from ..jit import borrowed, borrowed_fields, kernel, numba, scratch, structref
from ..network import mlp_forward, mlp_forward_jacobian
from ..network_resnet import resnet_forward, resnet_forward_jacobian
from ..tape import Untranslatable, evaluate, traced_tape
from .base import all_finite, g_pinv_solve

@kernel
def tracking_errors(x, xdot, x_d, xdot_d, alpha1, e, r):
    """``e = x − x_d`` and ``r = ė + α1 e`` into ``e``, ``r``."""
    for i in range(x.shape[0]):
        ei = x[i] - x_d[i]
        e[i] = ei
        r[i] = (xdot[i] - xdot_d[i]) + alpha1 * ei


@kernel
def control_input(xddot_d, e, r, w, alpha1, k_r, g, u, gu):
    """The control law (module docstring): ``v = ẍ_d − (α1 + k_r) r + (α1² − 1) e − w``, ``u = g⁺ v`` and
    ``g u`` into ``u``, ``gu``; returns :func:`~lbdnn.controllers.base.g_pinv_solve`'s status."""
    n = g.shape[0]
    v = scratch(n)
    c_r = alpha1 + k_r
    c_e = alpha1 * alpha1 - 1.0
    for i in range(n):
        v[i] = xddot_d[i] - c_r * r[i] + c_e * e[i] - w[i]
    status = g_pinv_solve(g, v, u)
    matvec(g, u, gu)   # g u: the same kernel as report_applied's, so reporting the command back is bit for bit
    return status


@kernel
def closed_sample(x, xdot, xr, vr, ar, g, phi, has_net, has_obs, alpha1, k_r,
                  flags, r_f, r_hat, integral, r_tilde0, k_f, r_tilde, f_hat, e, r, gu, xdd_ref, E, u):
    """A sample with feedback, once the states have advanced to it: ``e``, ``r``, the observer's f̂, the
    compensation ``w`` (Φ for a network, else f̂ for an observer, else 0), ``E = f̂ − Φ`` when there are
    both, and the control law into ``u``; ``e``, ``r``, ``g u``, ``ẍ_d`` and ``E`` are the stored sample
    (:class:`Sample`).  ``phi`` is Φ(X, θ̂) (ignored without a network), ``flags`` … ``f_hat`` the observer's
    arrays (ignored without one).  Returns :func:`control_input`'s status."""
    n = e.shape[0]
    tracking_errors(x, xdot, xr, vr, alpha1, e, r)
    if has_obs:
        observer_estimate(r, flags, r_f, r_hat, integral, r_tilde0, k_f, r_tilde, f_hat)
    w = scratch(n)
    for i in range(n):
        if has_net:
            w[i] = phi[i]
            if has_obs:
                E[i] = f_hat[i] - phi[i]
        elif has_obs:
            w[i] = f_hat[i]
        else:
            w[i] = 0.0
        xdd_ref[i] = ar[i]
    return control_input(ar, e, r, w, alpha1, k_r, g, u, gu)


@kernel
def open_loop_input(ar, phi, g, u):
    """The open-loop law without feedback, ``u = g⁺(x_d, ẋ_d) (ẍ_d − Φ(X_d, θ̂(t_loss)))`` (paper eq. (open
    loop control); ``phi`` = 0 without a network); returns :func:`~lbdnn.controllers.base.g_pinv_solve`'s status."""
    v = scratch(ar.shape[0])
    for i in range(ar.shape[0]):
        v[i] = ar[i] - phi[i]
    return g_pinv_solve(g, v, u)


#: what a sample, or a chunk of the loop, ended on (the kernels' return code)
DONE, WINDOW, MEASUREMENT, PINV, DEFINITENESS, DIVERGED, APPLIED = 0, 1, 2, 3, 4, 5, 6
#: laws, by code
NO_LAW, TRACKING, COMPOSITE, COMPOSITE_EULER = 0, 1, 2, 3
#: networks, by code
NO_NET, NET_MLP, NET_RESNET = 0, 1, 2
#: the integer state (si) and the float state (sf) of a controller (and of a run of the loop), by index
PENDING, HAS_PREV, Z_ROWS, WINDOWS, PROJ_ACTIVE, K_AT, STATUS, STUCK_HELD = range(8)
T_PREV, Z_ELAPSED, LAM = range(3)
#: the gains (fp), by index: the adaptation's, the control law's, the observer's
(ALPHA3, K_THETA, THETA_BAR, PROJ_DEN, RADIUS, BETA0, KAPPA0, LAM_MIN, LAM_MAX, GAMMA0, ALPHA1, K_R, OBS_ALPHA1,
 ALPHA2, K_F) = range(15)


@kernel
def network_fj(code, x, theta, offs, rows, k, L, nout, kind, Phi, D, h, B, Bn, y, J):
    """Φ into ``y`` and Φ′ into ``J`` of the network of ``code``."""
    if code == NET_MLP:
        mlp_forward_jacobian(x, theta, offs, rows, k, L, nout, kind, Phi, D, B, Bn, y, J)
    else:
        resnet_forward_jacobian(x, theta, offs, k, L, nout, kind, Phi, D, h, B, Bn, y, J)


@kernel
def network_f(code, x, theta, offs, rows, k, L, nout, kind, Phi, D, h, y):
    """Φ into ``y`` of the network of ``code``."""
    if code == NET_MLP:
        mlp_forward(x, theta, offs, rows, k, L, nout, kind, Phi, D, y)
    else:
        resnet_forward(x, theta, offs, k, L, nout, kind, Phi, D, h, y)


@kernel
def tape_fg(tape, w, X, n, f, g):
    """``f``, ``g`` at ``X = [x, ẋ]`` through a plant's fg tape (``g`` comes out column-major)."""
    out = scratch(n + g.size)
    evaluate(tape, w, X, out)
    m = g.shape[1]
    for i in range(n):
        f[i] = out[i]
        for j in range(m):
            g[i, j] = out[n + j * n + i]


@kernel
def tape_reference(tape, w, t, xr, vr, ar):
    """``(x_d, ẋ_d, ẍ_d)`` at ``t`` through a reference's tape."""
    n = xr.shape[0]
    tt = scratch(1)
    tt[0] = t
    out = scratch(3 * n)
    evaluate(tape, w, tt, out)
    for i in range(n):
        xr[i] = out[i]
        vr[i] = out[n + i]
        ar[i] = out[2 * n + i]


@kernel
def ill_conditioned(g):
    """The cheap test of ``g_pinv_solve`` flagged ``g``: its condition number, as ``check_pinv_status``
    computes it, against the same limit."""
    if g.shape[0] == g.shape[1]:
        return np.linalg.cond(g) > 1e12
    return np.linalg.cond(g @ g.T) > 1e12


@kernel
def advance(dt, si, sf, fp, law, has_obs, obs_keeps_r, theta, G, st, lKt, lWt, lS, lL, lGy, lev, w1, w2,
            w3, hv, z, obs_flags, r_f, r_hat, integral, r_tilde, f_hat, e_s, r_s, gu_s, xdd_s, H_s, E_s, Z, window):
    """The stored sample's advance over ``dt``: the observer, the law, the excitation window (what the
    controllers' ``_advance`` methods do).  Returns DONE, WINDOW (the window is full) or DEFINITENESS."""
    if has_obs:
        observer_advance(dt, e_s, r_s, gu_s, xdd_s, fp[OBS_ALPHA1], fp[ALPHA2], fp[K_F], obs_keeps_r, obs_flags, r_f,
                         r_tilde, f_hat, r_hat, integral)
    if law == TRACKING:
        if tracking_step(theta, H_s, r_s, dt, fp[GAMMA0], fp[K_THETA], fp[THETA_BAR], fp[PROJ_DEN], fp[RADIUS], w1,
                         w2):
            si[PROJ_ACTIVE] += 1
    elif law == COMPOSITE:
        if composite_step(theta, G, H_s, r_s, E_s, dt, fp[ALPHA3], fp[K_THETA], fp[THETA_BAR], fp[PROJ_DEN],
                          fp[RADIUS], fp[BETA0], fp[KAPPA0], fp[LAM_MIN], fp[LAM_MAX], st, lKt, lWt, lS, lL, lGy,
                          w1, w2, w3, hv, z):
            si[PROJ_ACTIVE] += 1
    elif law == COMPOSITE_EULER:
        active, lam = composite_euler_step(theta, G, H_s, r_s, E_s, dt, fp[ALPHA3], fp[K_THETA], fp[THETA_BAR],
                                           fp[PROJ_DEN], fp[RADIUS], fp[BETA0], fp[KAPPA0], st, lKt, lev, w1, w2, w3)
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
def controller_sample(t, y, lost, Z, si, sf, fp, model_fg, model_w, ref_tape, ref_w, law, net, has_obs, obs_keeps_r,
                      theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, B, Bn,
                      G, st, lKt, lWt, lS, lL, lGy, lev, w1, w2, w3, hv, z,
                      obs_flags, r_f, r_hat, integral, r_tilde0, r_tilde, f_hat,
                      e_s, r_s, gu_s, xdd_s, H_s, E_s, g_s, window, u, xr, vr, ar, phi, fk, g, Xd):
    """One sample at ``t`` (module docstring): ``y`` the measured ``[x, ẋ]`` (checked finite by the caller),
    ignored when ``lost``; ``Z`` the excitation window's row buffer (0 rows: none, or no room needed); the
    input into ``u``.  Returns DONE, WINDOW (an excitation window closed: the
    caller decomposes it), DEFINITENESS (``sf[LAM]``) or PINV (``si[STATUS]``, ``g_s`` the ``g``)."""
    # the caller owns every array for the whole call: the calls below pass them without counting references
    (y, Z, si, sf, fp, model_fg, model_w, ref_tape, ref_w, theta, offs, rows, Phi, D, nh, B, Bn, G, st, lKt, lWt,
     lS, lL, lGy, lev, w1, w2, w3, hv, z, obs_flags, r_f, r_hat, integral, r_tilde0, r_tilde, f_hat, e_s, r_s,
     gu_s, xdd_s, H_s, E_s, g_s, u, xr, vr, ar, phi, fk, g, Xd) = borrowed(
        (y, Z, si, sf, fp, model_fg, model_w, ref_tape, ref_w, theta, offs, rows, Phi, D, nh, B, Bn, G, st, lKt,
         lWt, lS, lL, lGy, lev, w1, w2, w3, hv, z, obs_flags, r_f, r_hat, integral, r_tilde0, r_tilde, f_hat, e_s,
         r_s, gu_s, xdd_s, H_s, E_s, g_s, u, xr, vr, ar, phi, fk, g, Xd))
    n = xr.shape[0]
    has_net = net != NO_NET
    code = DONE
    if si[PENDING] == 1 and si[HAS_PREV] == 1:      # the stored sample's period (or, lost, its catch-up)
        code = advance(t - sf[T_PREV], si, sf, fp, law, has_obs, obs_keeps_r, theta, G, st, lKt, lWt, lS, lL,
                       lGy, lev, w1, w2, w3, hv, z, obs_flags, r_f, r_hat, integral, r_tilde, f_hat, e_s, r_s,
                       gu_s, xdd_s, H_s, E_s, Z, window)
        if code == DEFINITENESS:
            return code
    if not lost:
        tape_reference(ref_tape, ref_w, t, xr, vr, ar)
        tape_fg(model_fg, model_w, y, n, fk, g)
        if has_net:
            network_fj(net, y, theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, B, Bn, phi, H_s)
        status = closed_sample(y[:n], y[n:], xr, vr, ar, g, phi, has_net, has_obs, fp[ALPHA1], fp[K_R],
                               obs_flags, r_f, r_hat, integral, r_tilde0, fp[K_F], r_tilde, f_hat,
                               e_s, r_s, gu_s, xdd_s, E_s, u)
        g_s[:, :] = g
        si[PENDING] = 1
    else:
        si[PENDING] = 0
        tape_reference(ref_tape, ref_w, t, xr, vr, ar)   # the open-loop law at the desired state
        for i in range(n):
            Xd[i] = xr[i]
            Xd[n + i] = vr[i]
        tape_fg(model_fg, model_w, Xd, n, fk, g)
        if has_net:
            network_f(net, Xd, theta, offs, rows, nk, nL, nout, nkind, Phi, D, nh, phi)
        else:
            for i in range(n):
                phi[i] = 0.0
        status = open_loop_input(ar, phi, g, u)
        if status != 0:
            g_s[:, :] = g
    if status != 0:
        si[STATUS] = status
        if status != 3 or ill_conditioned(g):
            return PINV
    sf[T_PREV] = t
    si[HAS_PREV] = 1
    return code


# ----------------------------------------------------------------------------- one argument for step()

#: the arguments of :func:`controller_sample` after ``(t, y, lost, Z)``, in order: the fields of
#: :class:`SampleArgs` (each named ``a_<name>``: a field may not share a name with the record's constructor's
#: own variables)
SAMPLE_ARGS = tuple(inspect.signature(controller_sample.py_func).parameters)[4:]


@structref.register
class SampleArgsType(numba.core.types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, numba.core.types.unliteral(typ)) for name, typ in fields)


class SampleArgs(structref.StructRefProxy):
    """The controller's arrays and settings of :func:`controller_sample` as one object.

    numba unboxes every array argument of a call from Python (≈ 0.1 µs each: some sixty per sample);
    one record is one argument.  It holds the same arrays (no copies), so the controller's Python
    methods and the compiled loop see its writes.  Made by :func:`sample_args`; valid in this process only."""


structref.define_proxy(SampleArgs, SampleArgsType, [f"a_{name}" for name in SAMPLE_ARGS])


@kernel
def sample_args(args):
    """The :class:`SampleArgs` of the argument tuple ``args`` (``PDController._kernel_args``)."""
    return SampleArgs(*args)


@kernel
def sample_step(t, y, lost, Z, a):
    """:func:`controller_sample` on the arguments the record ``a`` holds — what ``step()`` calls (the
    arrays borrowed from the record: no reference counted per field).  A measurement that is not finite
    returns MEASUREMENT before anything moves (``step()``'s own checks then tell what is wrong with it)."""
    if not lost and not all_finite(y):
        return MEASUREMENT
    return controller_sample(t, y, lost, Z, *borrowed_fields(a))


# ----------------------------------------------------------------------------- the tapes of a model

def model_tapes(plant, reference) -> tuple:
    """``(fg tape, reference tape)`` of the traced ``plant`` and ``reference``, made once per trace and kept
    with it; raises :class:`~lbdnn.tape.Untranslatable` (with the reason) where there is none."""
    cp, cr = plant.__dict__.get("_compiled"), reference.__dict__.get("_compiled")
    if cp is None or cr is None:
        what = "plant" if cp is None else "reference"
        obj = plant if cp is None else reference
        raise Untranslatable(f"the {what} is not traced ({getattr(obj, 'compile_note', '') or 'not compiled'})")
    out = [traced_tape(cp, "fg", lambda: cp._fg_fn), traced_tape(cr, "at", lambda: cr._fn)]
    n, m = plant.n, plant.m
    for tape, what, ins, outs in ((out[0], "g", (n, n), (n, n * m)), (out[1], "reference", (1,), (n, n, n))):
        if (tape.sizes_in, tape.sizes_out) != (ins, outs):   # the kernels read and write by these sizes
            raise Untranslatable(f"the traced {what} has inputs {tape.sizes_in} and outputs {tape.sizes_out}")
    return tuple(out)


def work(tape) -> np.ndarray:
    """A work vector for ``tape``."""
    return np.zeros(max(1, tape.work))
