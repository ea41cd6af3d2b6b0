"""Six-DOF unmanned underwater vehicle in earth-fixed form (paper Appendix IX.2).

State ``x = η = [x, y, z, φ, θ, ψ]`` (earth-fixed position and ZYX Euler angles),
``ẋ = η̇ = J(η) ν`` with ``ν = [u, v, w, p, q, r]`` the body-fixed velocities and
``J = blkdiag(J1, J2)``: ``J1 = Rz(ψ) Ry(θ) Rx(φ)`` the body-to-earth rotation and ``J2`` the
Euler-rate transform.  Body-frame dynamics (``G = 0``, neutrally buoyant)::

    M ν̇ + C(ν) ν + D(ν) ν = τ_b,   M = diag(m),  D = diag(d1 + d2 |ν|),

with ``C(ν)`` the paper's ``V_m`` (the skew-symmetric rigid-body Coriolis matrix of a vehicle
with diagonal inertia).  In the earth-fixed frame the paper writes
``η̈ = −M̄⁻¹ (C̄ η̇ + D̄ η̇) + M̄⁻¹ τ_n`` with ``M̄ = J⁻ᵀ M J⁻¹``,
``C̄ = J⁻ᵀ [C(ν) − M J⁻¹ J̇] J⁻¹``, ``D̄ = J⁻ᵀ D(ν) J⁻¹`` and ``τ_n = J⁻ᵀ τ_b``.
The implementation uses the exact identities

    g = M̄⁻¹ = J M⁻¹ Jᵀ,
    f = −M̄⁻¹ (C̄ + D̄) η̇ = J̇ ν − J M⁻¹ (C(ν) + D(ν)) ν,   ν = J⁻¹ η̇,

with the closed-form ``J⁻¹ = blkdiag(J1ᵀ, J2⁻¹)``, so no matrix is inverted or solved
numerically.  ``J̇ ν`` uses ``J̇1 = J1 S(ω)`` (``ω = ν[3:]``, ``S(a) b = a × b``) and the
element-wise derivative of ``J2``.  The model is singular at pitch ``θ = ±π/2`` (``J2``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace


from .base import Plant
from .ops import NUMPY


@dataclass(frozen=True)
class UUVParams:
    """Rigid-body inertia and hydrodynamic damping (paper Table, Dixon 2003 eq. 2.247).

    Each field is a 6-tuple ordered ``(surge, sway, heave, roll, pitch, yaw)``.
    """

    m: tuple[float, ...] = (215.0, 265.0, 265.0, 40.0, 80.0, 80.0)
    """Diagonal of the inertia matrix ``M``: masses (kg) for surge/sway/heave, then moments of
    inertia (kg·m²) for roll/pitch/yaw."""
    d1: tuple[float, ...] = (70.0, 100.0, 200.0, 30.0, 50.0, 50.0)
    """Linear damping coefficients ``d_i1`` (N·s/m linear, N·m·s/rad angular)."""
    d2: tuple[float, ...] = (100.0, 200.0, 50.0, 50.0, 100.0, 100.0)
    """Quadratic damping coefficients ``d_i2`` in ``D_ii = d_i1 + d_i2 |ν_i|``
    (N·s²/m² linear, N·m·s²/rad² angular)."""

    def __post_init__(self):
        for name in ("m", "d1", "d2"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 6:
                raise ValueError(f"UUVParams.{name} needs 6 entries, got {len(value)}")
            object.__setattr__(self, name, value)
        if any(v <= 0 for v in self.m):
            raise ValueError("UUVParams.m must be positive")


def _trig(eta, ops):
    phi, th, psi = ops.index(eta, 3), ops.index(eta, 4), ops.index(eta, 5)
    return ops.sin(phi), ops.cos(phi), ops.sin(th), ops.cos(th), ops.sin(psi), ops.cos(psi)


def _j1(sf, cf, st, ct, ss, cs):
    """Body-to-earth rotation ``Rz(ψ) Ry(θ) Rx(φ)`` as nested rows of scalars."""
    return [
        [cs * ct, -ss * cf + cs * st * sf, ss * sf + cs * cf * st],
        [ss * ct, cs * cf + sf * st * ss, -cs * sf + st * ss * cf],
        [-st, ct * sf, ct * cf],
    ]


def _j2(sf, cf, st, ct):
    """Euler-rate transform ``Θ̇ = J2 ω`` (singular at ``cos θ = 0``)."""
    tt = st / ct
    return [
        [1.0, sf * tt, cf * tt],
        [0.0, cf, -sf],
        [0.0, sf / ct, cf / ct],
    ]


def _j2inv(sf, cf, st, ct):
    """Closed-form ``J2⁻¹`` (``ω = J2⁻¹ Θ̇``)."""
    return [
        [1.0, 0.0, -st],
        [0.0, cf, ct * sf],
        [0.0, -sf, ct * cf],
    ]


def _j2dot(sf, cf, st, ct, dphi, dth):
    """Element-wise time derivative of :func:`_j2` along ``(φ̇, θ̇)``."""
    tt = st / ct
    sec2 = 1.0 / (ct * ct)
    return [
        [0.0, cf * tt * dphi + sf * sec2 * dth, -sf * tt * dphi + cf * sec2 * dth],
        [0.0, -sf * dphi, -cf * dphi],
        [0.0, cf / ct * dphi + sf * st * sec2 * dth, -sf / ct * dphi + cf * st * sec2 * dth],
    ]


def _mv(r, v):
    """3×3 nested-rows matrix times a 3-list (written out: this is the hot path)."""
    return [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    ]


def _mtv(r, v):
    """Transpose of a 3×3 nested-rows matrix times a 3-list."""
    return [
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    ]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _skew(a):
    """``S(a)`` with ``S(a) b = a × b``."""
    return [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]


def _blkdiag(a, b):
    z = [0.0, 0.0, 0.0]
    return [list(r) + z for r in a] + [z + list(r) for r in b]


def _scaled_gram(rows, w):
    """``A diag(w) Aᵀ`` for a 3×3 nested-rows ``A`` (symmetric; 6 unique entries)."""
    r0, r1, r2 = rows
    s0 = [r0[0] * w[0], r0[1] * w[1], r0[2] * w[2]]
    s1 = [r1[0] * w[0], r1[1] * w[1], r1[2] * w[2]]
    s2 = [r2[0] * w[0], r2[1] * w[1], r2[2] * w[2]]
    g00 = s0[0] * r0[0] + s0[1] * r0[1] + s0[2] * r0[2]
    g01 = s0[0] * r1[0] + s0[1] * r1[1] + s0[2] * r1[2]
    g02 = s0[0] * r2[0] + s0[1] * r2[1] + s0[2] * r2[2]
    g11 = s1[0] * r1[0] + s1[1] * r1[1] + s1[2] * r1[2]
    g12 = s1[0] * r2[0] + s1[1] * r2[1] + s1[2] * r2[2]
    g22 = s2[0] * r2[0] + s2[1] * r2[1] + s2[2] * r2[2]
    return [[g00, g01, g02], [g01, g11, g12], [g02, g12, g22]]


class UUV(Plant):
    """The paper's 6-DOF UUV in earth-fixed coordinates; ``n = m = 6``.

    ``u = τ_n`` is the earth-fixed generalized force; the body-frame force/torque is
    ``τ_b = Jᵀ τ_n`` (:meth:`body_forces`).  ``params``: its :class:`UUVParams` (default the paper's).

    In the kinematic and dynamic helpers below, ``eta`` is the pose η (earth-fixed position and Euler
    angles), ``etadot`` its derivative η̇, ``nu`` the body-frame velocity ν, ``tau_n``/``tau_b`` the
    earth-fixed/body-frame force and torque, and ``ops`` the numpy or CasADi functions to write them with.
    """

    n = 6
    m = 6
    name = "uuv"

    def __init__(self, params: UUVParams | None = None):
        self.params = params or UUVParams()
        p = self.params
        self._minv = tuple(1.0 / mi for mi in p.m)

    # ---- kinematics -------------------------------------------------------------------
    def J(self, eta, ops=NUMPY):
        """``J(η) = blkdiag(J1, J2)`` (6×6) at ``eta``, ``η̇ = J ν`` (``ops``: numpy or CasADi)."""
        sf, cf, st, ct, ss, cs = _trig(eta, ops)
        return ops.matrix(_blkdiag(_j1(sf, cf, st, ct, ss, cs), _j2(sf, cf, st, ct)))

    def J_inv(self, eta, ops=NUMPY):
        """Closed-form ``J(η)⁻¹ = blkdiag(J1ᵀ, J2⁻¹)`` (6×6) at ``eta`` (``ops``: numpy or CasADi)."""
        sf, cf, st, ct, ss, cs = _trig(eta, ops)
        j1 = _j1(sf, cf, st, ct, ss, cs)
        j1t = [[j1[c][r] for c in range(3)] for r in range(3)]
        return ops.matrix(_blkdiag(j1t, _j2inv(sf, cf, st, ct)))

    def Jdot(self, eta, etadot, ops=NUMPY):
        """Analytic ``J̇(η, η̇)`` (6×6) at ``eta``, ``etadot``: ``J̇1 = J1 S(ω)`` with ``ω = J2⁻¹ Θ̇``, ``J̇2`` element-wise (``ops``: numpy or CasADi)."""
        sf, cf, st, ct, ss, cs = _trig(eta, ops)
        j1 = _j1(sf, cf, st, ct, ss, cs)
        dang = [ops.index(etadot, i) for i in (3, 4, 5)]
        omega = _mv(_j2inv(sf, cf, st, ct), dang)
        sk = _skew(omega)
        j1dot = [[sum(j1[i][k] * sk[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
        return ops.matrix(_blkdiag(j1dot, _j2dot(sf, cf, st, ct, dang[0], dang[1])))

    def body_velocity(self, eta, etadot, ops=NUMPY):
        """``ν = J(η)⁻¹ η̇`` (shape (6,)) from ``eta`` and ``etadot`` (``ops``: numpy or CasADi)."""
        sf, cf, st, ct, ss, cs = _trig(eta, ops)
        j1 = _j1(sf, cf, st, ct, ss, cs)
        lin = _mtv(j1, [ops.index(etadot, i) for i in range(3)])
        ang = _mv(_j2inv(sf, cf, st, ct), [ops.index(etadot, i) for i in range(3, 6)])
        return ops.vector(lin + ang)

    def body_forces(self, eta, tau_n, ops=NUMPY):
        """Body-frame force/torque ``τ_b = J(η)ᵀ τ_n`` at ``eta`` from ``tau_n`` (N for the first 3, N·m for the last 3; ``ops``: numpy or CasADi)."""
        return ops.matmul(ops.transpose(self.J(eta, ops)), tau_n)

    def earth_forces(self, eta, tau_b, ops=NUMPY):
        """Inverse of :meth:`body_forces`: ``τ_n = J(η)⁻ᵀ τ_b`` at ``eta`` from ``tau_b`` (``ops``: numpy or CasADi)."""
        return ops.matmul(ops.transpose(self.J_inv(eta, ops)), tau_b)

    # ---- body-frame model -------------------------------------------------------------
    def mass_matrix(self, ops=NUMPY):
        """Body-frame inertia ``M = diag(m)`` (``ops``: numpy or CasADi)."""
        return ops.diag(list(self.params.m))

    def _coriolis_rows(self, nu):
        m = self.params.m
        a = [m[i] * nu[i] for i in range(6)]  # momenta m_i ν_i
        return [
            [0.0, 0.0, 0.0, 0.0, a[2], -a[1]],
            [0.0, 0.0, 0.0, -a[2], 0.0, a[0]],
            [0.0, 0.0, 0.0, a[1], -a[0], 0.0],
            [0.0, a[2], -a[1], 0.0, a[5], -a[4]],
            [-a[2], 0.0, a[0], -a[5], 0.0, a[3]],
            [a[1], -a[0], 0.0, a[4], -a[3], 0.0],
        ]

    def coriolis(self, nu, ops=NUMPY):
        """The paper's ``V_m = C(ν)`` (6×6, skew-symmetric) at ``nu`` (``ops``: numpy or CasADi)."""
        return ops.matrix(self._coriolis_rows([ops.index(nu, i) for i in range(6)]))

    def damping(self, nu, ops=NUMPY):
        """``D(ν) = diag(d_i1 + d_i2 |ν_i|)`` at ``nu`` (``ops``: numpy or CasADi)."""
        p = self.params
        return ops.diag([p.d1[i] + p.d2[i] * ops.abs(ops.index(nu, i)) for i in range(6)])

    def _body_accel_free(self, nu, ops):
        """``−M⁻¹ (C(ν) + D(ν)) ν`` as a list of 6 scalars."""
        p = self.params
        m, d1, d2, minv = p.m, p.d1, p.d2, self._minv
        v, w = nu[:3], nu[3:]
        hv = [m[0] * v[0], m[1] * v[1], m[2] * v[2]]
        hw = [m[3] * w[0], m[4] * w[1], m[5] * w[2]]
        # C(ν) ν = [ω × M1 ν1 ;  ν1 × M1 ν1 + ω × M2 ω]  (V_m ν written out)
        c_lin = _cross(w, hv)
        c_v, c_w = _cross(v, hv), _cross(w, hw)
        cnu = c_lin + [c_v[0] + c_w[0], c_v[1] + c_w[1], c_v[2] + c_w[2]]
        return [-(cnu[i] + (d1[i] + d2[i] * ops.abs(nu[i])) * nu[i]) * minv[i] for i in range(6)]

    def body_dynamics(self, nu, tau_b, ops=NUMPY):
        """``ν̇ = M⁻¹ (τ_b − C(ν) ν − D(ν) ν)`` (shape (6,)) at ``nu`` under ``tau_b`` (``ops``: numpy or CasADi)."""
        nu_l = [ops.index(nu, i) for i in range(6)]
        a = self._body_accel_free(nu_l, ops)
        return ops.vector([a[i] + ops.index(tau_b, i) * self._minv[i] for i in range(6)])

    # ---- earth-fixed model (the Plant protocol) ---------------------------------------
    def dynamics(self, x, xdot, ops=NUMPY):
        sf, cf, st, ct, ss, cs = _trig(x, ops)
        j1 = _j1(sf, cf, st, ct, ss, cs)
        j2 = _j2(sf, cf, st, ct)
        dlin = [ops.index(xdot, i) for i in range(3)]
        dang = [ops.index(xdot, i) for i in range(3, 6)]
        v = _mtv(j1, dlin)  # ν1 = J1ᵀ ṗ
        w = _mv(_j2inv(sf, cf, st, ct), dang)  # ν2 = J2⁻¹ Θ̇
        a = self._body_accel_free(v + w, ops)
        # η̈ (τ = 0) = J ν̇ + J̇ ν;  J̇1 ν1 = J1 (ω × ν1)
        wxv = _cross(w, v)
        f_lin = _mv(j1, [a[i] + wxv[i] for i in range(3)])
        f_ang_a = _mv(j2, a[3:])
        f_ang_d = _mv(_j2dot(sf, cf, st, ct, dang[0], dang[1]), w)
        f = ops.vector(f_lin + [f_ang_a[i] + f_ang_d[i] for i in range(3)])
        minv = self._minv
        g = ops.matrix(_blkdiag(_scaled_gram(j1, minv[:3]), _scaled_gram(j2, minv[3:])))
        return f, g

    def with_params(self, **changes) -> "UUV":
        """A UUV with some parameters changed (6-tuples), e.g. ``with_params(d1=(...))``; ``M⁻¹`` is recomputed."""
        return type(self)(replace(self.params, **changes))

    def to_dict(self) -> dict:
        p = self.params
        return {"name": self.name, "m": list(p.m), "d1": list(p.d1), "d2": list(p.d2)}
