"""Optional compiled (numba) closed loop of the Lb-DNN controllers on the two-link manipulator.

:func:`simulate_compiled` takes the same inputs as :func:`lbdnn.simulator.simulate` — a built
:class:`~lbdnn.controllers.feedback.LbDNNController` (composite or tracking-error law, MLP network
with tanh/sigmoid/swish), a :class:`~lbdnn.plants.TwoLink`, a
:class:`~lbdnn.references.TwoLinkReference`, :class:`~lbdnn.simulator.SimulationOptions` and the
measurement noise — extracts their parameters and runs the whole loop in one jitted function:

* the MLP forward pass and its analytic Jacobian (the same block structure as ``network.py``);
* the exact rank-n Γ step (Sherman–Morrison–Woodbury) with the same certified eigenvalue bounds:
  while the certificates ``ū ≥ λ_max(Γ)``, ``ρ̄ ≥ λ_max(Γ⁻¹)`` place the update inside
  ``(λ_Γ,min, λ_Γ,max)`` it is applied, otherwise the candidate's eigenvalues are computed exactly
  (``np.linalg.eigvalsh``, as the numpy path) and a candidate outside the bounds freezes Γ;
  the warm-started power step for ‖Γ‖; ``Γ⁺Hᵀ = (K − W(HW)ᵀ)/a``;
* the semi-implicit θ̂ step (Woodbury with ``I/(Δt α3) + HΓ⁺Hᵀ``), the Krstić projection and the
  radial clip; the state-derivative observer; the control law ``u = g⁻¹ v``;
* the plant by RK4 with ``substeps`` sub-steps (or one Euler step) under zero-order hold, feedback
  loss (open-loop law with frozen states), logging into preallocated arrays (t, x, ẋ, u, f, Φ, the
  controller's diagnostics), and the divergence checks of the simulator;
* the controller's optional excitation monitor (``adaptation/diagnostics.py``: rows √Δt Φ' per step,
  the exact window spectrum and exact λ(Γ) once per window), so the diagnostics match too.

Not compiled (:class:`UnsupportedError`; use the numpy simulator): other plants (UUV, custom),
other networks (ResNet), the observer-based/PD/MPC controllers, injected faults.  The test-set
error history is computed in Python from θ̂ snapshots logged by the kernel.

The network, the Γ pass, the small Cholesky solves and Γ̃ are the modules' own kernels
(``network.py``, ``adaptation/least_squares.py``, ``adaptation/composite.py``); what is still written
here a second time — the adaptation step around them, the two-link ``f``/``g``, the reference, the
integrator and the monitor — is the mirror that remains to be removed (issue 12), and
``tests/test_compiled.py`` requires agreement to 1e-10 over a 1,000-step noisy closed loop.

Γ is kept as a full symmetric matrix and streamed through once per step.  The rank-n update
``Γ⁺ = (Γ − WWᵀ)/a`` accepted at step k is *deferred*: step k needs only ``Γ⁺y``, ``Γ⁺v`` and
``Γ⁺Hᵀ``, which follow in O(np) from ``Γy``, ``Γv``, ``ΓHᵀ`` and ``W``; step k+1's single pass over
Γ writes the update into each row and, while the row is in cache, accumulates that step's
``ΓHᵀ``, ``Γy``, ``Γv`` (:func:`gamma_pass`; four rows at a time, dot-shaped inner loops over
contiguous rows; ``fastmath`` allows only reassociation and contraction, so LLVM vectorizes the
reductions and NaN/inf semantics are kept).  Whatever reads Γ itself — the exact eigenvalue
check, the excitation monitor's spectrum, :meth:`CompiledLoop.write_back` — first writes the
deferred update (:meth:`CompiledLoop.materialize`).

numba is an optional dependency (extra ``fast``): it is imported when the kernels are first
needed, never at import of this module. Kernels are compiled in memory (``cache=False``): nothing
is written next to the sources. :func:`available` says whether numba can be imported;
:func:`compile_kernels` compiles them and returns the seconds it took.
"""
from __future__ import annotations

import math
import time

import numpy as np

__all__ = ["available", "compile_kernels", "simulate_compiled", "CompiledLoop", "UnsupportedError"]

_ACT = {"tanh": 0, "sigmoid": 1, "swish": 2}
_MODE = {"composite": 0, "tracking": 1}

# status codes returned by the kernel
(_OK, _DIV_X, _DIV_U, _DIV_THETA, _SINGULAR, _BAD_MEAS, _BAD_TIME, _NOT_PD_GAMMA, _NOT_PD_THETA,
 _WINDOW_FULL) = range(10)

# rows of the float state vector ``sc`` (_DEF_INV_A: 1/a of the deferred rank-n update of Γ)
_T_PREV, _UB_MAX, _UB_INV, _NORM, _BETA, _DEF_INV_A = range(6)
# rows of the int state vector ``ist`` (_PENDING: a stored sample awaits its adaptation step;
# _DEFERRED: Γ's last rank-n update is held in ``Wt``/``sc[_DEF_INV_A]``, not yet written into G)
_HAS_T, _PENDING, _STARTED, _FROZEN, _EXACT, _UPDATES, _ACTIVE, _KSTEP, _DEFERRED = range(9)
# rows of the (9, n) observer / stored-sample array ``ob``
_RHAT, _INTEG, _FHAT, _RT, _PE, _PR, _PGU, _PAR, _PEE = range(9)


#: time types that skip the Python-side checks in CompiledLoop.step (the kernel checks finiteness and order)
_FAST_TIME = (float, np.float64)


class UnsupportedError(ValueError):
    """The controller/plant/reference combination has no compiled path (use the numpy simulator)."""


_KERNELS = None


def available() -> bool:
    """True when numba can be imported (the compiled path can run)."""
    try:
        import numba  # noqa: F401
    except Exception:  # noqa: BLE001 — any import failure means "not available"
        return False
    return True


def numba_version() -> str | None:
    try:
        import numba
    except Exception:  # noqa: BLE001
        return None
    return numba.__version__


def _kernels():
    global _KERNELS
    if _KERNELS is None:
        _KERNELS = _build()
    return _KERNELS


def _build():  # noqa: C901 — the kernels, defined once numba is imported
    import ctypes

    import numba
    from numba import njit

    jit = njit(cache=False, fastmath={"contract", "reassoc"}, error_model="numpy", nogil=True)

    # The math is the modules' kernels (one implementation); this module only adds its loop around them.
    from .adaptation.composite import gamma_tilde_from
    from .adaptation.least_squares import cholesky_small as cholesky
    from .adaptation.least_squares import cholesky_solve as chol_solve
    from .adaptation.least_squares import gamma_pass, symv, update_row
    from .network import mlp_forward as net_forward
    from .network import mlp_forward_jacobian as net_forward_jac

    @jit
    def gamma_tilde(H, Kt, L2, hv, z, Gv, out):
        gamma_tilde_from(H, Kt, L2, Gv, hv, z, out)

    # ------------------------------------------------------------------ small dense helpers
    @jit
    def materialize(G, Wt, sc, ist):
        """Write a deferred rank-n update into G (Γ ← (Γ − WWᵀ)/a), so that G is Γ itself."""
        if ist[8] == 0:
            return
        for j in range(G.shape[0]):
            update_row(G, Wt, sc[5], j)
        ist[8] = 0

    @jit
    def gamma_times(G, Wt, sc, ist, v, out):
        """out = Γ v for the current Γ, deferred update included: (G v − W (Wᵀv))/a."""
        symv(G, v, out)
        if ist[8] == 1:
            n, p = Wt.shape
            inv_a = sc[5]
            for i in range(n):
                c = 0.0
                for l in range(p):
                    c += Wt[i, l] * v[l]
                for l in range(p):
                    out[l] -= c * Wt[i, l]
            for l in range(p):
                out[l] *= inv_a

    # ------------------------------------------------------------------ two-link plant and reference
    @jit
    def fg(x0, x1, v0, v1, prm, f, g):
        p1, p2, p3, f1, f2 = prm[15], prm[16], prm[17], prm[18], prm[19]
        c2 = math.cos(x1)
        s2 = math.sin(x1)
        m00 = p1 + 2.0 * p3 * c2
        m01 = p2 + p3 * c2
        m10 = m01
        m11 = p2
        b0 = (-p3 * s2 * v1) * v0 + (-p3 * s2 * (v0 + v1)) * v1 + f1 * v0
        b1 = (p3 * s2 * v0) * v0 + f2 * v1
        det = m00 * m11 - m01 * m10
        if det == 0.0 or not math.isfinite(det):
            return False
        f[0] = -((m11 * b0 - m01 * b1) / det)
        f[1] = -((m00 * b1 - m10 * b0) / det)
        g[0, 0] = m11 / det
        g[0, 1] = -m01 / det
        g[1, 0] = -m10 / det
        g[1, 1] = m00 / det
        return True

    @jit
    def reference(t, amp, xr, vr, ar):
        s = math.sin(t)
        c = math.cos(t)
        w = amp * math.exp(-s)
        wd = -c * w
        wdd = (s + c * c) * w
        xr[0] = w * s
        xr[1] = w * c
        vr[0] = wd * s + w * c
        vr[1] = wd * c - w * s
        ar[0] = wdd * s + 2.0 * wd * c - w * s
        ar[1] = wdd * c - 2.0 * wd * s - w * c

    @jit
    def solve_g(g, v, u, cond_limit):
        """u = g⁻¹ v (2×2); returns the condition number if g is singular/ill-conditioned, else 0."""
        a00, a01, a10, a11 = g[0, 0], g[0, 1], g[1, 0], g[1, 1]
        det = a00 * a11 - a01 * a10
        fro2 = a00 * a00 + a01 * a01 + a10 * a10 + a11 * a11
        ok = det != 0.0 and math.isfinite(det)
        if ok:
            u[0] = (a11 * v[0] - a01 * v[1]) / det
            u[1] = (a00 * v[1] - a10 * v[0]) / det
            ok = math.isfinite(u[0]) and math.isfinite(u[1])
        # 2-norm condition number of a 2×2 from its singular values
        disc = math.sqrt(max(fro2 * fro2 - 4.0 * det * det, 0.0))
        smax2 = 0.5 * (fro2 + disc)
        smin2 = (det * det) / smax2 if smax2 > 0.0 else 0.0
        cond = math.sqrt(smax2 / smin2) if smin2 > 0.0 else math.inf
        if not ok:
            return cond
        amax = max(abs(a00), abs(a01), abs(a10), abs(a11))
        umax = max(abs(u[0]), abs(u[1]))
        vmax = max(max(abs(v[0]), abs(v[1])), 1e-300)
        if umax * amax > 1e8 * vmax and cond > cond_limit:
            return cond
        return 0.0

    # ------------------------------------------------------------------ adaptation
    @jit
    def adapt_update(dt, H, r, E, theta, G, pv, cand, Kt, Wt, wk, sm, prm, ip, sc, ist):
        """One adaptation step (composite: Γ first, then the semi-implicit θ̂ step; tracking: Γ0 I)."""
        n, p = H.shape
        mode = ip[4]
        alpha3, k_theta = prm[4], prm[5]
        y, Gy, Gv, dirv, Gg = wk[0], wk[1], wk[2], wk[3], wk[4]
        theta_bar, den, radius, gamma0 = prm[10], prm[12], prm[13], prm[14]
        if mode == 1:  # tracking-error law, constant Γ = γ0 I
            for l in range(p):
                s = 0.0
                for i in range(n):
                    s += H[i, l] * r[i]
                dirv[l] = (s - k_theta * theta[l]) * gamma0
        else:
            # y = Φ'ᵀ(r + α3 E) − k_θ θ̂
            for i in range(n):
                sm[0, i] = r[i] + alpha3 * E[i]
            for l in range(p):
                s = 0.0
                for i in range(n):
                    s += H[i, l] * sm[0, i]
                y[l] = s - k_theta * theta[l]
            # ---- 1. Γ first: exact rank-n step with certified bounds.  One pass over Γ writes the
            # previous step's deferred update and forms K = ΓHᵀ (Kt), Γy, Γv with the Γ before this step.
            gamma_pass(G, Wt, sc[5], ist[8] == 1, H, y, pv, Kt, Gy, Gv)
            ist[8] = 0
            applied = False
            if ist[3] == 0:
                beta0, kappa0, lam_min, lam_max = prm[6], prm[7], prm[8], prm[9]
                beta = max(0.0, beta0 * (1.0 - sc[3] / kappa0))
                sc[4] = beta
                a = math.exp(-beta * dt)
                c = dt if beta * dt < 1e-12 else -math.expm1(-beta * dt) / beta
                s_ = c / a
                S = sm[1:1 + n, :n]
                Lc = sm[1 + n:1 + 2 * n, :n]
                for i in range(n):
                    for m in range(n):
                        s = 0.0
                        for l in range(p):
                            s += H[i, l] * Kt[m, l]
                        S[i, m] = s
                    S[i, i] += 1.0 / s_
                if not cholesky(S, Lc):
                    return _NOT_PD_GAMMA
                for i in range(n):                          # W = K L⁻ᵀ  (rows of Wt)
                    for l in range(p):
                        Wt[i, l] = Kt[i, l]
                    for q in range(i):
                        lq = Lc[i, q]
                        for l in range(p):
                            Wt[i, l] -= lq * Wt[q, l]
                    inv = 1.0 / Lc[i, i]
                    for l in range(p):
                        Wt[i, l] *= inv
                hh = 0.0
                for i in range(n):
                    for l in range(p):
                        hh += H[i, l] * H[i, l]
                ub_max = sc[1] / a
                ub_inv = a * sc[2] + c * hh
                inv_a = 1.0 / a
                if not (ub_max < lam_max and 1.0 / ub_inv > lam_min):
                    # certificates inconclusive: exact extreme eigenvalues of the candidate
                    for j in range(p):
                        for l in range(p):
                            s = G[j, l]
                            for i in range(n):
                                s -= Wt[i, j] * Wt[i, l]
                            cand[j, l] = s * inv_a
                    for j in range(p):                      # exact symmetry for eigvalsh
                        for l in range(j):
                            cand[j, l] = cand[l, j]
                    ev = np.linalg.eigvalsh(cand)
                    ist[4] += 1
                    if not (lam_min < ev[0] and ev[p - 1] < lam_max):
                        ist[3] = 1                          # frozen from now on; Γ, K, Γy unchanged
                    else:
                        ub_max, ub_inv = ev[p - 1], 1.0 / ev[0]
                        for j in range(p):
                            for l in range(p):
                                G[j, l] = cand[j, l]
                        symv(G, y, Gy)
                        symv(G, pv, Gv)
                        applied = True
                else:
                    # Γ⁺ = (Γ − WWᵀ)/a is deferred to the next step's pass over Γ; meanwhile
                    # Γ⁺x = (Γx − W(Wᵀx))/a for the products this step needs (O(np)).
                    ist[8] = 1
                    sc[5] = inv_a
                    for i in range(n):
                        cy = 0.0
                        cv = 0.0
                        for l in range(p):
                            cy += Wt[i, l] * y[l]
                            cv += Wt[i, l] * pv[l]
                        for l in range(p):
                            Gy[l] -= cy * Wt[i, l]
                            Gv[l] -= cv * Wt[i, l]
                    for l in range(p):
                        Gy[l] *= inv_a
                        Gv[l] *= inv_a
                    applied = True
                if applied:
                    sc[1], sc[2] = ub_max, ub_inv
                    # Γ⁺Hᵀ = (K − W (HW)ᵀ)/a, in place in Kt
                    HW = sm[1:1 + n, :n]
                    for i in range(n):
                        for m in range(n):
                            s = 0.0
                            for l in range(p):
                                s += H[i, l] * Wt[m, l]
                            HW[i, m] = s
                    for i in range(n):
                        for l in range(p):
                            s = Kt[i, l]
                            for m in range(n):
                                s -= Wt[m, l] * HW[i, m]
                            Kt[i, l] = s * inv_a
                    # one warm-started power step for ‖Γ‖, capped by ū
                    nw = 0.0
                    for l in range(p):
                        nw += Gv[l] * Gv[l]
                    nw = math.sqrt(nw)
                    if nw > 0.0:
                        for l in range(p):
                            pv[l] = Gv[l] / nw
                    sc[3] = min(nw, sc[1])
                    ist[5] += 1
            # not applied (frozen): K = ΓHᵀ and Γy are the pass's, with the unchanged Γ
            # ---- 2. semi-implicit θ̂ step: Γ̃ v = Γ⁺v − K (I/(Δt α3) + HK)⁻¹ H Γ⁺v
            S2 = sm[1:1 + n, :n]
            L2 = sm[1 + n:1 + 2 * n, :n]
            for i in range(n):
                for m in range(n):
                    s = 0.0
                    for l in range(p):
                        s += H[i, l] * Kt[m, l]
                    S2[i, m] = s
                S2[i, i] += 1.0 / (dt * alpha3)
            if not cholesky(S2, L2):
                return _NOT_PD_THETA
            gamma_tilde(H, Kt, L2, sm[1 + 2 * n, :n], sm[2 + 2 * n, :n], Gy, dirv)
        # ---- projection (Krstić et al., App. E), Γ-weighted
        sq = 0.0
        for l in range(p):
            sq += theta[l] * theta[l]
        P = (sq - theta_bar * theta_bar) / den
        if P >= 0.0:
            gd = 0.0
            for l in range(p):
                gd += theta[l] * dirv[l]
            if gd > 0.0:
                if mode == 1:
                    for l in range(p):
                        Gg[l] = gamma0 * theta[l]
                else:
                    gamma_times(G, Wt, sc, ist, theta, Gg)
                    gamma_tilde(H, Kt, sm[1 + n:1 + 2 * n, :n], sm[1 + 2 * n, :n], sm[2 + 2 * n, :n], Gg, Gg)
                tg = 0.0
                for l in range(p):
                    tg += theta[l] * Gg[l]
                coef = min(1.0, P) * gd / tg
                for l in range(p):
                    dirv[l] -= coef * Gg[l]
                ist[6] += 1
        # ---- Euler step and radial clip
        sq = 0.0
        for l in range(p):
            theta[l] += dt * dirv[l]
            sq += theta[l] * theta[l]
        nrm = math.sqrt(sq)
        if nrm > radius:
            sc_ = radius / nrm
            for l in range(p):
                theta[l] *= sc_
        return _OK

    # ------------------------------------------------------------------ excitation monitor
    @jit
    def mon_close(Zb, exf, exi, G, Wt, sc, ist):
        """ExcitationMonitor._close: exact spectrum of the window's ∫Φ'ᵀΦ' and (with a gain) of Γ."""
        p = Zb.shape[1]
        m = exi[2]
        ev = np.zeros(p)
        if m > 0:
            Z = np.ascontiguousarray(Zb[:m])
            if m < p:
                e = np.linalg.eigvalsh(np.dot(Z, Z.T))
                for q in range(m):
                    ev[p - m + q] = max(e[q], 0.0)
            else:
                ev = np.linalg.eigvalsh(np.dot(Z.T, Z))
        top = ev[p - 1]
        exi[3] += 1
        exf[3] = ev[0]
        exf[4] = top
        cnt = 0
        if top > 0.0:
            for q in range(p):
                if ev[q] > exf[1] * top:
                    cnt += 1
        exf[5] = float(cnt)
        exf[6] = float(exi[3])
        if exi[1] == 1:
            if ist[5] == 0 and math.isfinite(exf[9]):
                exf[7] = exf[9]
                exf[8] = exf[9]
            else:
                materialize(G, Wt, sc, ist)         # eigvalsh needs Γ itself
                eg = np.linalg.eigvalsh(G)
                exf[7] = eg[0]
                exf[8] = eg[p - 1]
        exi[2] = 0
        exf[2] = 0.0

    @jit
    def mon_add(H, dt, Zb, exf, exi, G, Wt, sc, ist):
        """ExcitationMonitor.add: store the rows √Δt Φ'; close the window when it is full."""
        n, p = H.shape
        rows = exi[2]
        if rows + n > Zb.shape[0]:
            return _WINDOW_FULL
        sq = math.sqrt(dt)
        for i in range(n):
            for l in range(p):
                Zb[rows + i, l] = H[i, l] * sq
        exi[2] = rows + n
        exf[2] += dt
        if exf[2] >= exf[0] * (1.0 - 1e-9):
            mon_close(Zb, exf, exi, G, Wt, sc, ist)
        return _OK

    # ------------------------------------------------------------------ one controller step
    @jit
    def ctrl_step(t, lost, meas, u, theta, G, pv, cand, H, Kt, Wt, wk, sm, ob, Phi, D, B, Bn,
                  offs, rows, prm, ip, sc, ist, tmp, Zb, exf, exi):
        """``controller.step(t, meas)``: u into ``u``; returns a status code."""
        n = ip[0]
        k, L, kind, mode = ip[1], ip[2], ip[3], ip[4]
        alpha1, k_r, alpha2, k_f = prm[0], prm[1], prm[2], prm[3]
        amp, cond_limit = prm[20], prm[21]
        if not math.isfinite(t) or (ist[0] == 1 and not t > sc[0]):
            return _BAD_TIME
        xr, vr, ar = tmp[0, :n], tmp[1, :n], tmp[2, :n]
        phi, v = tmp[3, :n], tmp[4, :n]
        X = tmp[5, :2 * n]
        gm = sm[3 + 2 * n:3 + 3 * n, :n]
        fv = tmp[6, :n]
        if not lost:
            for i in range(2 * n):
                if not math.isfinite(meas[i]):
                    return _BAD_MEAS
        if ist[1] == 1 and ist[0] == 1:
            # the stored sample advances the states over dt, also when this sample is lost: the open-loop
            # law then runs on θ̂(t_loss), not on θ̂ one step older
            dt = t - sc[0]
            if mode == 0:   # observer advance with the stored sample
                for i in range(n):
                    rt = ob[_RT, i]
                    ob[_RHAT, i] += dt * (ob[_PGU, i] - ob[_PAR, i] + alpha1 * (ob[_PR, i] - alpha1 * ob[_PE, i])
                                          + ob[_FHAT, i] + alpha2 * rt)
                    ob[_INTEG, i] += dt * (k_f * alpha2 + 1.0) * rt
            st = adapt_update(dt, H, ob[_PR], ob[_PEE], theta, G, pv, cand, Kt, Wt, wk, sm, prm, ip, sc, ist)
            if st != _OK:
                return st
            if exi[0] == 1:
                st = mon_add(H, dt, Zb, exf, exi, G, Wt, sc, ist)
                if st != _OK:
                    return st
        reference(t, amp, xr, vr, ar)
        if lost:
            # u = g⁺(x_d, ẋ_d)(ẍ_d − Φ(X_d, θ̂)); states frozen, next sample does not advance
            for i in range(n):
                X[i] = xr[i]
                X[n + i] = vr[i]
            net_forward(X, theta, offs, rows, k, L, n, kind, Phi, D, phi)
            for i in range(n):
                v[i] = ar[i] - phi[i]
            if not fg(xr[0], xr[1], vr[0], vr[1], prm, fv, gm):
                return _SINGULAR
            if solve_g(gm, v, u, cond_limit) != 0.0:
                return _SINGULAR
            ist[1] = 0
        else:
            e, r = tmp[7, :n], tmp[8, :n]
            for i in range(n):
                e[i] = meas[i] - xr[i]
                r[i] = (meas[n + i] - vr[i]) + alpha1 * e[i]
                X[i] = meas[i]
                X[n + i] = meas[n + i]
            net_forward_jac(X, theta, offs, rows, k, L, n, kind, Phi, D, B, Bn, phi, H)
            if mode == 0:
                if ist[2] == 0:
                    for i in range(n):
                        ob[_RHAT, i] = r[i]
                    ist[2] = 1
                for i in range(n):
                    rt = r[i] - ob[_RHAT, i]
                    ob[_RT, i] = rt
                    ob[_FHAT, i] = k_f * (rt - 0.0) + ob[_INTEG, i]
                    ob[_PEE, i] = ob[_FHAT, i] - phi[i]
            for i in range(n):
                v[i] = ar[i] - (alpha1 + k_r) * r[i] + (alpha1 * alpha1 - 1.0) * e[i] - phi[i]
            if not fg(meas[0], meas[1], meas[2], meas[3], prm, fv, gm):
                return _SINGULAR
            if solve_g(gm, v, u, cond_limit) != 0.0:
                return _SINGULAR
            for i in range(n):
                s = 0.0
                for m in range(n):
                    s += gm[i, m] * u[m]
                ob[_PGU, i] = s
                ob[_PE, i] = e[i]
                ob[_PR, i] = r[i]
                ob[_PAR, i] = ar[i]
            ist[1] = 1
        sc[0] = t
        ist[0] = 1
        ist[7] += 1
        return _OK

    # ------------------------------------------------------------------ the closed loop
    @jit
    def deriv(Z, u, prm, f, g, out):
        fg(Z[0], Z[1], Z[2], Z[3], prm, f, g)
        out[0] = Z[2]
        out[1] = Z[3]
        out[2] = f[0] + (g[0, 0] * u[0] + g[0, 1] * u[1])
        out[3] = f[1] + (g[1, 0] * u[0] + g[1, 1] * u[1])

    @jit
    def run(t, noise, has_noise, intervals, substeps, euler, bound, every, X0,
            xs, us, f_true, f_est, xref, lost_log, diag, theta_hist,
            theta, G, pv, cand, H, Kt, Wt, wk, sm, ob, Phi, D, B, Bn, offs, rows, prm, ip, sc, ist, tmp, Zb, exf, exi,
            out):
        """The simulator's loop; returns (status, step); ``out`` gets the final [x, ẋ] and the failing value."""
        steps = t.shape[0]
        n = ip[0]
        k, L, kind, mode = ip[1], ip[2], ip[3], ip[4]
        amp = prm[20]
        dt = prm[22]
        h = dt / substeps
        Xs = np.empty(2 * n)
        for i in range(2 * n):
            Xs[i] = X0[i]
        meas = np.empty(2 * n)
        u = np.empty(n)
        f = np.empty(n)
        g = np.empty((n, n))
        fs = np.empty(n)
        gs = np.empty((n, n))
        k1 = np.empty(2 * n)
        k2 = np.empty(2 * n)
        k3 = np.empty(2 * n)
        k4 = np.empty(2 * n)
        Zs = np.empty(2 * n)
        Xe = np.empty(2 * n)
        phi = np.empty(n)
        xr, vr, ar = np.empty(n), np.empty(n), np.empty(n)
        nh = 0
        for kk in range(steps):
            tk = t[kk]
            is_lost = False
            for q in range(intervals.shape[0]):
                if intervals[q, 0] <= tk and tk < intervals[q, 1]:
                    is_lost = True
            lost_log[kk] = is_lost
            for i in range(2 * n):
                meas[i] = Xs[i] + noise[kk, i] if has_noise else Xs[i]
            st = ctrl_step(tk, is_lost, meas, u, theta, G, pv, cand, H, Kt, Wt, wk, sm, ob, Phi, D, B, Bn,
                           offs, rows, prm, ip, sc, ist, tmp, Zb, exf, exi)
            if st != _OK:
                out[2 * n] = tk
                return st, kk
            for i in range(2 * n):
                xs[kk, i] = Xs[i]
            for i in range(n):
                us[kk, i] = u[i]
            fg(Xs[0], Xs[1], Xs[2], Xs[3], prm, f, g)
            for i in range(n):
                f_true[kk, i] = f[i]
            reference(tk, amp, xr, vr, ar)
            for i in range(n):
                xref[kk, i] = xr[i]
                xref[kk, n + i] = vr[i]
            if is_lost:
                for i in range(n):
                    Xe[i] = xr[i]
                    Xe[n + i] = vr[i]
                net_forward(Xe, theta, offs, rows, k, L, n, kind, Phi, D, phi)
            else:
                net_forward(Xs, theta, offs, rows, k, L, n, kind, Phi, D, phi)
            for i in range(n):
                f_est[kk, i] = phi[i]
            sq = 0.0
            for l in range(theta.shape[0]):
                sq += theta[l] * theta[l]
            diag[kk, 0] = math.sqrt(sq)
            diag[kk, 1] = sc[3]
            diag[kk, 2] = 1.0 / sc[2]
            diag[kk, 3] = sc[4]
            diag[kk, 4] = float(ist[3])
            for q in range(6):
                diag[kk, 5 + q] = exf[3 + q]
            if every > 0 and kk % every == 0:
                for l in range(theta.shape[0]):
                    theta_hist[nh, l] = theta[l]
                nh += 1
            # plant: Euler, or RK4 sub-steps with u held (k1 of the first from the f, g just logged)
            if euler:
                for i in range(n):
                    k1[i] = Xs[n + i]
                    k1[n + i] = f[i] + (g[i, 0] * u[0] + g[i, 1] * u[1])
                for i in range(2 * n):
                    Xs[i] = Xs[i] + dt * k1[i]
            else:
                for sstep in range(substeps):
                    if sstep == 0:
                        for i in range(n):
                            k1[i] = Xs[n + i]
                            k1[n + i] = f[i] + (g[i, 0] * u[0] + g[i, 1] * u[1])
                    else:
                        deriv(Xs, u, prm, fs, gs, k1)
                    for i in range(2 * n):
                        Zs[i] = Xs[i] + 0.5 * h * k1[i]
                    deriv(Zs, u, prm, fs, gs, k2)
                    for i in range(2 * n):
                        Zs[i] = Xs[i] + 0.5 * h * k2[i]
                    deriv(Zs, u, prm, fs, gs, k3)
                    for i in range(2 * n):
                        Zs[i] = Xs[i] + h * k3[i]
                    deriv(Zs, u, prm, fs, gs, k4)
                    for i in range(2 * n):
                        Xs[i] = Xs[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            for i in range(2 * n):
                out[i] = Xs[i]
            # divergence checks (simulator._check_divergence)
            nx = 0.0
            for i in range(2 * n):
                nx += Xs[i] * Xs[i]
            nx = math.sqrt(nx)
            if not math.isfinite(nx) or nx > bound:
                out[2 * n] = tk + dt
                out[2 * n + 1] = nx
                return _DIV_X, kk
            nu = 0.0
            for i in range(n):
                nu += u[i] * u[i]
            nu = math.sqrt(nu)
            if not math.isfinite(nu) or nu > bound:
                out[2 * n] = tk + dt
                out[2 * n + 1] = nu
                return _DIV_U, kk
            nt = diag[kk, 0]
            if not math.isfinite(nt) or nt > bound:
                out[2 * n] = tk + dt
                out[2 * n + 1] = nt
                return _DIV_THETA, kk
        return _OK, steps

    # ------------------------------------------------------------------ replay (benchmark)
    libc_clock = None
    try:
        libc = ctypes.CDLL(None)
        libc_clock = libc.clock_gettime
        libc_clock.argtypes = [ctypes.c_int, ctypes.c_void_p]
        libc_clock.restype = ctypes.c_int
    except (OSError, AttributeError):
        libc_clock = None

    if libc_clock is not None:
        clock_fn = libc_clock

        @jit
        def now_ns(buf):
            clock_fn(1, buf.ctypes)          # CLOCK_MONOTONIC
            return buf[0] * 1000000000 + buf[1]
    else:
        @jit
        def now_ns(buf):
            return 0

    @jit
    def replay(T, Y, times_ns, theta, G, pv, cand, H, Kt, Wt, wk, sm, ob, Phi, D, B, Bn,
               offs, rows, prm, ip, sc, ist, tmp, Zb, exf, exi, us):
        """``controller.step(T[k], Y[k])`` for every k, each timed (ns) into ``times_ns``."""
        buf = np.zeros(2, np.int64)
        u = np.empty(ip[0])
        for kk in range(T.shape[0]):
            t0 = now_ns(buf)
            st = ctrl_step(T[kk], False, Y[kk], u, theta, G, pv, cand, H, Kt, Wt, wk, sm, ob, Phi, D, B, Bn,
                           offs, rows, prm, ip, sc, ist, tmp, Zb, exf, exi)
            times_ns[kk] = now_ns(buf) - t0
            if st != _OK:
                return st, kk
            for i in range(u.shape[0]):
                us[kk, i] = u[i]
        return _OK, T.shape[0]

    return {"run": run, "replay": replay, "step": ctrl_step, "materialize": materialize, "gamma_pass": gamma_pass, "has_clock": libc_clock is not None,
            "numba": numba.__version__}


# ====================================================================== Python side

class CompiledLoop:
    """The arrays of one compiled closed loop, extracted from a built :class:`LbDNNController`.

    ``CompiledLoop(controller, plant, reference)`` checks that the combination is supported
    (LbDNNController with a composite or tracking-error law, :class:`~lbdnn.network.MLP`,
    :class:`~lbdnn.plants.TwoLink`, :class:`~lbdnn.references.TwoLinkReference`) and raises
    :class:`UnsupportedError` otherwise.  :meth:`reset` returns to the controller's initial state.
    """

    def __init__(self, controller, plant, reference=None):
        from .adaptation import CompositeAdaptation, LeastSquaresGain, TrackingAdaptation
        from .controllers.feedback import LbDNNController
        from .network import MLP
        from .plants.two_link import TwoLink
        from .references import TwoLinkReference

        if type(controller) is not LbDNNController:
            raise UnsupportedError(f"compiled path: needs an LbDNNController, got {type(controller).__name__}")
        net = controller.network
        if type(net) is not MLP or net.activation not in _ACT:
            raise UnsupportedError(f"compiled path: needs an MLP network, got {type(net).__name__}")
        if type(plant) is not TwoLink or type(controller.plant) is not TwoLink:
            raise UnsupportedError("compiled path: the plant must be the two-link manipulator (TwoLink)")
        if controller.plant.params != plant.params:
            raise UnsupportedError("compiled path: the controller's plant model differs from the simulated plant")
        ref = controller.reference
        for rr in (ref, reference):
            if rr is not None and type(rr) is not TwoLinkReference:
                raise UnsupportedError(f"compiled path: needs a TwoLinkReference, got {type(rr).__name__}")
        if reference is not None and reference.amplitude != ref.amplitude:
            raise UnsupportedError("compiled path: the logged reference differs from the controller's")
        if type(controller)._closed_loop is not LbDNNController._closed_loop or controller.nan_is_lost:
            raise UnsupportedError("compiled path: a customised controller step is not supported")
        adapt = controller.adaptation
        if type(adapt) is CompositeAdaptation:
            mode = _MODE["composite"]
            gain = adapt.gain
            if type(gain) is not LeastSquaresGain:
                raise UnsupportedError(f"compiled path: needs LeastSquaresGain, got {type(gain).__name__}")
            if controller.observer is None:
                raise UnsupportedError("compiled path: the composite law needs the observer")
        elif type(adapt) is TrackingAdaptation:
            mode = _MODE["tracking"]
            gain = None
            if controller.observer is not None:
                raise UnsupportedError("compiled path: the tracking-error law runs without an observer")
        else:
            raise UnsupportedError(f"compiled path: unsupported adaptation law {type(adapt).__name__}")
        self.controller, self.plant, self.reference = controller, plant, ref
        self.mode = mode
        self.n = n = plant.n
        self.p = p = net.num_params
        k, L = net.hidden_layers, net.neurons
        self.offs = np.asarray(net.offsets, dtype=np.int64)
        self.rows = np.asarray([r for r, _ in net.shapes], dtype=np.int64)
        self.ip = np.array([n, k, L, _ACT[net.activation], mode, p], dtype=np.int64)
        proj = adapt.projection
        pp = plant.params
        obs = controller.observer
        prm = np.zeros(24)
        prm[0], prm[1] = controller.alpha1, controller.k_r
        if obs is not None:
            prm[2], prm[3] = obs.alpha2, obs.k_f
            if obs.alpha1 != controller.alpha1:
                raise UnsupportedError("compiled path: observer α1 differs from the controller's")
        if mode == 0:
            prm[4], prm[5] = adapt.alpha3, adapt.k_theta
            prm[6], prm[7], prm[8], prm[9] = gain.beta0, gain.kappa0, gain.lambda_min, gain.lambda_max
        else:
            prm[5], prm[14] = adapt.k_theta, adapt.gamma0
        prm[10], prm[11], prm[12], prm[13] = proj.theta_bar, proj.eps, proj._den, proj.radius
        prm[15:20] = pp.p1, pp.p2, pp.p3, pp.f1, pp.f2
        prm[20] = ref.amplitude
        prm[21] = 1e12                                         # apply_g_pinv's cond_limit
        self.prm = prm
        w = max(2 * n + 1, L + 1)
        self.Phi = np.ones((k + 1, w))
        self.D = np.empty((k, L))
        self.B = np.empty((n, max(L, n)))
        self.Bn = np.empty((n, max(L, n)))
        self.H = np.zeros((n, p))
        self.Kt = np.zeros((n, p))
        self.Wt = np.zeros((n, p))
        self.wk = np.zeros((5, p))
        self.sm = np.zeros((3 + 3 * n, max(n, 1)))
        self.tmp = np.zeros((9, 2 * n))
        self.cand = np.zeros((p, p)) if mode == 0 else np.zeros((1, 1))
        # the optional excitation monitor (lbdnn.adaptation.diagnostics.ExcitationMonitor), mirrored in the kernel
        mon = getattr(controller, "excitation", None)
        self.monitor = mon
        self.exf = np.zeros(10)
        self.exi = np.zeros(4, dtype=np.int64)
        self.Zb = np.zeros((1, p))
        self.diag_keys = (["theta_norm", "gamma_norm", "lambda_min_gamma_lb", "beta", "gamma_frozen"] if mode == 0
                          else ["theta_norm"])
        self.diag_cols = list(range(len(self.diag_keys)))
        if mon is not None:
            if type(mon).__name__ != "ExcitationMonitor" or mon.p != p:
                raise UnsupportedError(f"compiled path: unsupported excitation monitor {type(mon).__name__}")
            if mon.gain is not None and (mode != 0 or mon.gain is not gain):
                raise UnsupportedError("compiled path: the excitation monitor must watch the controller's own gain")
            keys = ["excitation_min", "excitation_max", "excitation_rank", "excitation_windows"]
            if mon.gain is not None:
                keys += ["lambda_min_gamma", "lambda_max_gamma"]
            self.diag_keys += keys
            self.diag_cols += list(range(5, 5 + len(keys)))
        self._meas = np.zeros(2 * n)
        self._u = np.zeros(n)
        self._step_kernel = None
        self.reset()
        self._step_kernel = _kernels()["step"]

    def reset(self) -> None:
        """Reset the controller (as ``simulate`` does) and copy its initial state."""
        ctrl = self.controller
        ctrl.reset()
        adapt = ctrl.adaptation
        self.theta = np.array(adapt.theta, dtype=float)
        self._active0 = adapt.projection.active_steps   # write_back adds this loop's count to it
        self._failed = None                              # the error that left the state undefined
        n, p = self.n, self.p
        self.sc = np.zeros(6)
        self.ist = np.zeros(9, dtype=np.int64)
        self.ob = np.zeros((9, n))
        if self.mode == 0:
            gain = adapt.gain
            self.G = np.array(gain.Gamma, dtype=float, order="C")
            self.pv = np.array(gain._v, dtype=float)
            self.sc[1:5] = gain.ub_max, gain.ub_inv, gain.norm_est, gain.beta
            self.ist[3] = int(gain.frozen)
        else:
            self.G = np.zeros((1, 1))
            self.pv = np.zeros(p)
            self.sc[2] = 1.0
        mon = self.monitor
        self.exf[:] = 0.0
        self.exi[:] = 0
        if mon is not None:
            v = mon.values()
            self.exi[0] = 1
            self.exi[1] = int(mon.gain is not None)
            self.exi[3] = int(mon.windows)
            self.exf[0], self.exf[1] = mon.window, mon.rel_threshold
            self.exf[3:7] = [v["excitation_min"], v["excitation_max"], v["excitation_rank"], v["excitation_windows"]]
            if mon.gain is not None:
                self.exf[7:9] = v["lambda_min_gamma"], v["lambda_max_gamma"]
                sc0 = getattr(mon.gain, "_scalar0", None)
                self.exf[9] = float(sc0) if sc0 is not None else math.nan
            else:
                self.exf[7:10] = math.nan

    def _window_buffer(self, dt: float) -> None:
        """Room for one excitation window of rows √Δt Φ' at the control period ``dt`` (keeps stored rows)."""
        if self.monitor is not None and dt > 0:
            cap = self.n * (int(1.25 * self.monitor.window / dt) + 3)
            if self.Zb.shape[0] < cap:
                self._resize_window(cap)

    def _resize_window(self, rows_cap: int) -> None:
        rows = int(self.exi[2])
        Z = np.zeros((rows_cap, self.p))
        Z[:rows] = self.Zb[:rows]
        self.Zb = Z

    def _state(self):
        return (self.theta, self.G, self.pv, self.cand, self.H, self.Kt, self.Wt, self.wk, self.sm, self.ob,
                self.Phi, self.D, self.B, self.Bn, self.offs, self.rows, self.prm, self.ip, self.sc, self.ist,
                self.tmp, self.Zb, self.exf, self.exi)

    def materialize(self) -> None:
        """Write Γ's deferred rank-n update into :attr:`G` (the kernels hold the last one back)."""
        if self.mode == 0:
            _kernels()["materialize"](self.G, self.Wt, self.sc, self.ist)

    def write_back(self) -> None:
        """Copy the final θ̂, Γ (with its certificates and counters) and observer states into the controller."""
        self.materialize()
        ctrl = self.controller
        adapt = ctrl.adaptation
        adapt.theta = self.theta.copy()
        adapt.projection.active_steps = self._active0 + int(self.ist[_ACTIVE])
        if self.mode == 0:
            gain = adapt.gain
            gain.Gamma = self.G.copy()
            gain.ub_max, gain.ub_inv, gain.norm_est, gain.beta = (float(v) for v in self.sc[1:5])
            gain._v = self.pv.copy()
            gain.frozen = bool(self.ist[_FROZEN])
            gain.exact_checks = int(self.ist[_EXACT])
            gain.updates = int(self.ist[_UPDATES])
            gain.last_gain_Ht = None
            obs = ctrl.observer
            obs.r_hat = self.ob[_RHAT].copy()
            obs.integral = self.ob[_INTEG].copy()
            obs.f_hat = self.ob[_FHAT].copy()
            obs.started = bool(self.ist[_STARTED])
            obs._r_tilde = self.ob[_RT].copy()
        # the step state, so that ctrl.step can take over at the next sample
        ctrl._t_prev = float(self.sc[_T_PREV]) if self.ist[_HAS_T] else None
        ctrl._k = int(self.ist[_KSTEP])
        ctrl._pending = bool(self.ist[_PENDING])
        if ctrl._pending:
            H = ctrl._H[ctrl._slot]
            H[...] = self.H                                   # Φ' of the stored sample
            E = self.ob[_PEE].copy() if self.mode == 0 else None
            from .controllers.feedback import Sample

            ctrl._prev = Sample(self.ob[_PE].copy(), self.ob[_PR].copy(), self.ob[_PGU].copy(), self.ob[_PAR].copy(), H, E)
        mon = self.monitor
        if mon is not None:
            keys = ("excitation_min", "excitation_max", "excitation_rank", "excitation_windows",
                    "lambda_min_gamma", "lambda_max_gamma")
            mon.windows = int(self.exi[3])
            for q, key in enumerate(keys[: 6 if mon.gain is not None else 4]):
                mon._values[key] = float(self.exf[3 + q])
            mon._Z = self.Zb.copy()
            mon._rows = int(self.exi[2])
            mon._elapsed = float(self.exf[2])

    def step(self, t: float, measurement) -> np.ndarray:
        """``u = controller.step(t, measurement)`` in compiled code, one control period at a time.

        For a real control loop: the same law, states and checks as
        :meth:`LbDNNController.step` — ``measurement`` is ``[x, ẋ]`` (``None`` when feedback is lost),
        ``t`` must increase, and a bad time or measurement raises the same
        :class:`~lbdnn.errors.MeasurementError` (nothing changes; the loop stays usable).  A failure
        inside the step (singular ``g``, a non-positive-definite solve) leaves the state undefined, as
        for the numpy controller: later calls raise until :meth:`reset`.  Returns a new ``(m,)`` array.

        The state lives in this object's arrays; the numpy controller is not updated step by step —
        :meth:`write_back` copies everything into it, after which ``controller.step`` can take over.
        The first call in a process compiles the kernels (≈ 10–30 s): call
        :func:`compile_kernels` before the loop starts.
        """
        if self._failed is not None:
            from .errors import ControllerError

            raise ControllerError(f"step {int(self.ist[_KSTEP])}: an earlier step failed ({self._failed}); "
                                  "the compiled controller's state is undefined: call reset()")
        n = self.n
        if type(t) not in _FAST_TIME or measurement is not None and not (
                type(measurement) is np.ndarray and measurement.dtype == np.float64 and measurement.shape == (2 * n,)):
            t, measurement = self._checked(t, measurement)       # anything but the fast path: numpy's own checks
        lost = measurement is None
        if not lost:
            self._meas[:] = measurement
        if not lost or self.ist[_PENDING]:   # a lost sample still advances the stored one (its window row)
            if self.monitor is not None and self.exi[2] + n > self.Zb.shape[0]:
                # first closed-loop advance: size the window from this period, else double it
                self._window_buffer(t - self.sc[_T_PREV] if self.ist[_HAS_T] else 0.0)
                if self.exi[2] + n > self.Zb.shape[0]:
                    self._resize_window(max(2 * self.Zb.shape[0], 16 * n))
        st = self._step_kernel(float(t), lost, self._meas, self._u, *self._state())
        if st != _OK:
            if st in (_BAD_MEAS, _BAD_TIME):
                self._checked(t, measurement)                    # raises numpy's message; nothing has changed
            err = _error(st, int(self.ist[_KSTEP]), t, None, None, self)
            self._failed = str(err)
            raise err
        return self._u.copy()

    def _checked(self, t, measurement):
        """The numpy controller's time and measurement checks (same errors, same messages)."""
        ctrl = self.controller
        ctrl._k = int(self.ist[_KSTEP])
        ctrl._t_prev = float(self.sc[_T_PREV]) if self.ist[_HAS_T] else None
        t = ctrl._time(t)
        meas = ctrl._validate(t, measurement)
        return t, None if meas is None else np.concatenate(meas)

    def replay(self, T, Y):
        """Run ``controller.step(T[k], Y[k])`` for all k in compiled code; returns ``(u, step times in µs)``.

        The step is what the numpy bench times as one ``step()``: states advance, network and
        Jacobian, Γ and θ̂ updates, observer, control law.  Each step is timed inside the kernel
        (CLOCK_MONOTONIC); without a usable clock the times are NaN.
        """
        kern = _kernels()
        T = np.ascontiguousarray(T, dtype=float)
        Y = np.ascontiguousarray(Y, dtype=float)
        self._window_buffer(float(np.min(np.diff(T))) if len(T) > 1 else 1.0)
        times = np.zeros(T.shape[0], dtype=np.int64)
        us = np.zeros((T.shape[0], self.n))
        st, k = kern["replay"](T, Y, times, *self._state(), us)
        self.materialize()
        if st != _OK:
            raise _error(st, k, float(T[k]) if k < len(T) else math.nan, None, None, self)
        t_us = times / 1e3 if kern["has_clock"] else np.full(T.shape[0], np.nan)
        return us, t_us


def _error(status, k, t, value, bound, loop):
    from .errors import DivergenceError, MeasurementError, SingularInputMatrixError

    if status == _DIV_X:
        return DivergenceError(t, "‖[x, ẋ]‖", value, bound)
    if status == _DIV_U:
        return DivergenceError(t, "‖u‖", value, bound)
    if status == _DIV_THETA:
        return DivergenceError(t, "‖θ̂‖", value, bound)
    if status == _SINGULAR:
        return SingularInputMatrixError(t, math.inf)
    if status == _BAD_MEAS:
        return MeasurementError(f"step {k} (t = {t:g}): measurement entries are not finite")
    if status == _BAD_TIME:
        return MeasurementError(f"step {k}: time must be finite and increase between calls, got t = {t!r}")
    if status == _WINDOW_FULL:
        return UnsupportedError("compiled path: the excitation window outgrew its buffer (irregular sample times?)")
    from .controllers import base as _base

    wrap = getattr(_base, "ControllerError", None)       # what controller.step raises for a failed computation
    msg = ("Γ update: S is not positive definite" if status == _NOT_PD_GAMMA
           else "θ̂ step: I/(Δt α3) + HΓ⁺Hᵀ is not positive definite")
    if wrap is None:
        return np.linalg.LinAlgError(msg)
    return wrap(f"step {k} (t = {t:g} s): compiled controller failed: LinAlgError: {msg}")


_COMPILE_SECONDS = None


def compile_kernels() -> float:
    """Compile the kernels by running a tiny closed loop; returns the seconds the compilation took.

    Only the first call in a process compiles (``cache=False``: nothing is written to disk); later
    calls return the first call's time at no cost.
    """
    global _COMPILE_SECONDS
    if _COMPILE_SECONDS is not None:
        return _COMPILE_SECONDS
    from .adaptation import BallProjection, CompositeAdaptation, LeastSquaresGain, StateDerivativeObserver
    from .controllers.feedback import LbDNNController
    from .network import MLP
    from .plants.two_link import TwoLink
    from .references import TwoLinkReference
    from .simulator import SimulationOptions

    t0 = time.perf_counter()
    _kernels()
    plant, ref = TwoLink(), TwoLinkReference()
    net = MLP(4, 2, 1, 2)
    theta0 = np.full(net.num_params, 0.1)
    gain = LeastSquaresGain(net.num_params, 1.0, 10.0, 2.0, 1e-5, 4.0)
    adapt = CompositeAdaptation(theta0, gain, 20.0, 1e-4, BallProjection(100.0, 1.0))
    ctrl = LbDNNController(plant, ref, net, adapt, 5.0, 5.0, observer=StateDerivativeObserver(2, 5.0, 10.0, 10.0),
                           method="composite")
    simulate_compiled(plant, ctrl, ref, [1.0, -1.0], [0.0, 0.0], SimulationOptions(duration=0.03),
                      noise=np.zeros((3, 4)))
    CompiledLoop(ctrl, plant, ref).replay(np.array([0.0, 0.01]), np.zeros((2, 4)))
    _COMPILE_SECONDS = time.perf_counter() - t0
    return _COMPILE_SECONDS


def simulate_compiled(plant, controller, reference, x0, xd0, options=None, noise=None, test_points=None,
                      progress=None):
    """:func:`lbdnn.simulator.simulate` for the two-link Lb-DNN loop, in compiled code.

    Same arguments and the same :class:`~lbdnn.results.SimulationResult` (diagnostics included);
    the controller's final θ̂, Γ and observer states are written back into it.  Raises
    :class:`UnsupportedError` for a combination without a compiled path, ``ImportError`` without numba.
    """
    from .results import SimulationResult
    from .simulator import SimulationOptions

    opt = options or SimulationOptions()
    if opt.integrator not in ("rk4", "euler"):
        raise UnsupportedError(f"compiled path: unknown integrator {opt.integrator!r}")
    if getattr(getattr(opt, "faults", None), "active", False):
        raise UnsupportedError("compiled path: injected faults are not supported (use lbdnn.simulator.simulate)")
    loop = CompiledLoop(controller, plant, reference)
    kern = _kernels()
    n, m = plant.n, plant.m
    steps = int(round(opt.duration / opt.dt))
    dt = opt.dt
    X = np.concatenate((np.asarray(x0, dtype=float), np.asarray(xd0, dtype=float)))
    if X.shape != (2 * n,):
        raise ValueError(f"initial state must have 2n = {2 * n} entries, got {X.shape}")
    if noise is not None and noise.shape != (steps, 2 * n):
        raise ValueError(f"noise must have shape ({steps}, {2 * n}), got {noise.shape}")
    t = np.arange(steps) * dt
    xs = np.empty((steps, 2 * n))
    us = np.empty((steps, m))
    f_true = np.empty((steps, n))
    f_est = np.full((steps, n), np.nan)
    xref = np.empty((steps, 2 * n))
    lost = np.zeros(steps, dtype=np.bool_)
    diag = np.empty((steps, 11))
    every = max(1, int(round(opt.test_every / dt)))
    want_test = test_points is not None
    theta_hist = np.empty(((steps + every - 1) // every if want_test else 0, loop.p))
    intervals = np.asarray(opt.feedback.intervals, dtype=float).reshape(-1, 2)
    substeps = 1 if opt.integrator == "euler" else int(opt.substeps)
    out = np.zeros(2 * n + 2)
    loop.prm[22] = dt
    loop._window_buffer(dt)
    noise_arr = np.zeros((1, 2 * n)) if noise is None else np.ascontiguousarray(noise, dtype=float)
    status, k = kern["run"](t, noise_arr, noise is not None, intervals, substeps, opt.integrator == "euler",
                            float(opt.divergence_bound), every if want_test else 0, X,
                            xs, us, f_true, f_est, xref, lost, diag, theta_hist, *loop._state(), out)
    loop.write_back()
    if status != _OK:
        raise _error(status, k, float(out[2 * n]), float(out[2 * n + 1]), float(opt.divergence_bound), loop)
    if progress is not None:
        progress(steps)
    controller.finish(t[-1] + dt)   # θ̂(T), as lbdnn.simulator.simulate: the last sample's update
    net = controller.network
    test_t = test_err = None
    if want_test:
        f_test = plant.f_batch(test_points)
        test_t = list(t[::every])
        test_err = [float(np.mean(np.linalg.norm(f_test - net.forward_batch(test_points, th), axis=1)))
                    for th in theta_hist]
        test_t.append(t[-1] + dt)
        test_err.append(float(np.mean(np.linalg.norm(f_test - net.forward_batch(test_points, controller.theta),
                                                     axis=1))))
        test_t, test_err = np.array(test_t), np.array(test_err)
    diagnostics = {key: diag[:, col].copy() for key, col in zip(loop.diag_keys, loop.diag_cols)}
    extra = {}
    fields = getattr(SimulationResult, "__dataclass_fields__", {})
    if "metadata" in fields:
        extra["metadata"] = dict(getattr(opt, "metadata", {}) or {})
    return SimulationResult(
        method=controller.method, t=t, x=xs[:, :n], xd=xs[:, n:], x_ref=xref[:, :n], xd_ref=xref[:, n:], u=us,
        f_true=f_true, f_est=f_est, lost=lost, test_t=test_t, test_err=test_err, diagnostics=diagnostics,
        final_state=out[:2 * n].copy(), theta=controller.theta.copy(), **extra,
    )
