"""Recursive Newton–Euler in CasADi, built from a parsed Pinocchio model (the NMPC's symbolic arm).

The pip build of Pinocchio has no ``pinocchio.casadi``, so the inverse dynamics are written
here once, from the model's joint placements, joint axes and body inertias (Featherstone's
algorithm in Pinocchio's conventions: spatial vectors ``(linear, angular)`` expressed in each
joint's frame, the base accelerating at ``−gravity``).  ``M(q)`` is the Jacobian of
``τ = rnea(q, q̇, q̈)`` in ``q̈`` (exact: ``τ`` is affine in ``q̈``) and ``nle = rnea(q, q̇, 0)``.
Tested against Pinocchio's ``rnea``, ``crba`` and ``aba`` (``tests/test_robots.py``).
"""
from __future__ import annotations

import numpy as np


def _joint_axes(model):
    """Per joint ``(kind, axis)``: ``kind`` is ``"R"`` (revolute) or ``"P"`` (prismatic), from the
    joint's motion subspace ``S = (linear, angular)``, constant for these joints."""
    import pinocchio as pin

    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model), np.zeros(model.nv))
    out = []
    for i in range(1, model.njoints):
        S = np.asarray(data.joints[i].S, dtype=float).reshape(6)
        lin, ang = S[:3], S[3:]
        if np.linalg.norm(lin) < 1e-12 and abs(np.linalg.norm(ang) - 1) < 1e-9:
            out.append(("R", ang))
        elif np.linalg.norm(ang) < 1e-12 and abs(np.linalg.norm(lin) - 1) < 1e-9:
            out.append(("P", lin))
        else:
            raise ValueError(f"joint {model.names[i]!r} ({model.joints[i].shortname()}) is neither revolute nor prismatic")
    return out


def _rotation(ca, axis, angle):
    """Rodrigues: rotation by ``angle`` about the unit ``axis`` (constants folded by SX)."""
    K = ca.DM([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return ca.DM.eye(3) + ca.sin(angle) * K + (1 - ca.cos(angle)) * ca.mtimes(K, K)


def rnea_expr(model, q, v, a):
    """``τ = M(q) q̈ + nle(q, q̇)`` as a CasADi expression in the symbols ``q, v = q̇, a = q̈``."""
    import casadi as ca

    nj = model.njoints
    axes = _joint_axes(model)
    zero = ca.SX.zeros(3, 1)
    g = np.asarray(model.gravity.linear, dtype=float)
    # per body: rotation/translation to the parent (x_parent = R x_i + p), velocity, acceleration
    R, p, w, vl, aw, al = [None] * nj, [None] * nj, [zero] * nj, [zero] * nj, [zero] * nj, [ca.SX(-g)] * nj
    for i in range(1, nj):
        kind, axis = axes[i - 1]
        X = model.jointPlacements[i]
        Rp, pp = ca.DM(np.asarray(X.rotation)), ca.DM(np.asarray(X.translation))
        qi, vi, ai = q[i - 1], v[i - 1], a[i - 1]
        ax = ca.DM(axis)
        if kind == "R":
            R[i], p[i] = ca.mtimes(Rp, _rotation(ca, axis, qi)), pp
        else:
            R[i], p[i] = Rp, pp + ca.mtimes(Rp, ax) * qi
        lam = model.parents[i]
        Rt = R[i].T
        # the parent's motion seen in frame i (actInv), plus the joint's own
        wi = ca.mtimes(Rt, w[lam])
        vli = ca.mtimes(Rt, vl[lam] - ca.cross(p[i], w[lam]))
        awi = ca.mtimes(Rt, aw[lam])
        ali = ca.mtimes(Rt, al[lam] - ca.cross(p[i], aw[lam]))
        if kind == "R":
            wi = wi + ax * vi
            # a += S q̈ + v × (S q̇), spatial motion cross product
            awi = awi + ax * ai + ca.cross(wi, ax * vi)
            ali = ali + ca.cross(vli, ax * vi)
        else:
            vli = vli + ax * vi
            ali = ali + ax * ai + ca.cross(wi, ax * vi)
        w[i], vl[i], aw[i], al[i] = wi, vli, awi, ali
    fl, fa = [zero] * nj, [zero] * nj
    for i in range(1, nj):
        I = model.inertias[i]
        mass, c, Ic = float(I.mass), ca.DM(np.asarray(I.lever)), ca.DM(np.asarray(I.inertia))

        def inertia_times(lin, ang):   # spatial inertia (at the frame origin) times a motion
            hl = mass * (lin + ca.cross(ang, c))
            return hl, ca.mtimes(Ic, ang) + ca.cross(c, hl)

        hl, ha = inertia_times(vl[i], w[i])
        Al, Aa = inertia_times(al[i], aw[i])
        # f = I a + v ×* (I v)
        fl[i] = Al + ca.cross(w[i], hl)
        fa[i] = Aa + ca.cross(w[i], ha) + ca.cross(vl[i], hl)
    tau = [None] * (nj - 1)
    for i in range(nj - 1, 0, -1):
        kind, axis = axes[i - 1]
        ax = ca.DM(axis)
        tau[i - 1] = ca.dot(ax, fa[i] if kind == "R" else fl[i])
        lam = model.parents[i]
        if lam > 0:   # transmit the force to the parent (act)
            Rf = ca.mtimes(R[i], fl[i])
            fl[lam] = fl[lam] + Rf
            fa[lam] = fa[lam] + ca.mtimes(R[i], fa[i]) + ca.cross(p[i], Rf)
    return ca.vertcat(*tau)


def rnea_function(model):
    """CasADi Function ``(q, q̇, q̈) -> τ``."""
    import casadi as ca

    n = model.nv
    q, v, a = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("a", n)
    return ca.Function("rnea", [q, v, a], [rnea_expr(model, q, v, a)], ["q", "v", "a"], ["tau"])


def mass_bias_function(model):
    """CasADi Function ``(q, q̇) -> (M, nle)``."""
    import casadi as ca

    n = model.nv
    q, v, a = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("a", n)
    tau = rnea_expr(model, q, v, a)
    M = ca.substitute(ca.jacobian(tau, a), a, ca.SX.zeros(n))
    nle = ca.substitute(tau, a, ca.SX.zeros(n))
    return ca.Function("mass_bias", [q, v], [M, nle], ["q", "v"], ["M", "nle"])


def casadi_fg(model, damping):
    """CasADi Function ``(q, q̇) -> (f, g)`` with ``f = −M⁻¹(nle + B q̇)``, ``g = M⁻¹``."""
    import casadi as ca

    n = model.nv
    q, v = ca.SX.sym("q", n), ca.SX.sym("v", n)
    M, nle = mass_bias_function(model)(q, v)
    g = ca.solve(M, ca.SX.eye(n))
    f = -ca.mtimes(g, nle + ca.DM(np.asarray(damping, dtype=float)) * v)
    return ca.Function("urdf_fg", [q, v], [f, g], ["q", "v"], ["f", "g"])
