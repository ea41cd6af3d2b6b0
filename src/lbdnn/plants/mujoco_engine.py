"""MuJoCo as an independent truth for a URDF arm: an integrator the simulator hands each period to.

MuJoCo parses the same dynamics-only URDF text as :class:`lbdnn.plants.urdf.URDFArm` (inertials,
joint axes, damping, limits; the locked joints already fixed) and integrates it at its own step
inside each control period, with the input ``u`` applied as joint torques (``qfrc_applied``) and
held.  Two effects the controller's model does not have can be switched on, as deliberate model
mismatch the network must absorb: joint **friction loss** (dry friction, a MuJoCo constraint) and
the URDF's **joint limits**.  The controller still gets only ``(q, q̇)`` and Pinocchio's ``g``.

The simulator's state stays ``[q, q̇]``; :meth:`MujocoIntegrator.advance` writes it into MuJoCo's
data, steps, and reads it back (the data persist across periods, so the constraint solver's warm
start carries over).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SettingsError

#: MuJoCo integrators by name (``mjtIntegrator``).
INTEGRATORS = ("RK4", "Euler", "implicit", "implicitfast")


@dataclass(frozen=True)
class MujocoOptions:
    """How MuJoCo simulates the arm."""

    timestep: float = 0.002
    """MuJoCo's own step (s); it must divide the control period, which is integrated in ``Δt / timestep`` steps
    (at most ``LBDNN_MAX_SUBSTEPS``, 1,000 by default)."""
    integrator: str = "RK4"
    """MuJoCo's integrator: ``RK4``, ``Euler``, ``implicit`` or ``implicitfast``."""
    friction_loss: float = 0.0
    """Dry friction of every joint (N·m; MuJoCo ``frictionloss``), absent from the controller's model."""
    joint_limits: bool = False
    """Enforce the URDF's joint position limits (MuJoCo constraints), absent from the controller's model."""

    def validate(self, prefix: str = "mujoco.") -> None:
        import math

        if not (isinstance(self.timestep, (int, float)) and math.isfinite(self.timestep) and self.timestep > 0):
            raise SettingsError(f"{prefix}timestep", f"must be > 0 and finite, got {self.timestep!r}")
        if self.integrator not in INTEGRATORS:
            raise SettingsError(f"{prefix}integrator", f"must be one of {list(INTEGRATORS)}, got {self.integrator!r}")
        if not (math.isfinite(self.friction_loss) and self.friction_loss >= 0):
            raise SettingsError(f"{prefix}friction_loss", f"must be ≥ 0 and finite, got {self.friction_loss!r}")


def steps_per_period(dt: float, timestep: float, field: str, period: str) -> int:
    """MuJoCo's steps of ``timestep`` in a control period ``dt``: whole ones (to rounding), at most
    ``LBDNN_MAX_SUBSTEPS`` — else a :class:`SettingsError` naming ``field`` (``period``: how the message names
    ``dt``).  Whole steps that do not fill the period would move the plant's clock away from the controller's:
    0.003 s steps over 0.01 s periods ran it at 0.9×.  The one rule of the settings and the engine."""
    from ..limits import check_count

    steps = dt / timestep
    if not (round(steps) >= 1 and abs(steps - round(steps)) <= 1e-9 * steps):
        raise SettingsError(field, f"must divide {period} = {dt:g} s into whole MuJoCo steps, got {timestep:g} s "
                            f"({steps:.6g} steps a period)")
    check_count(field, round(steps), "substeps", f"MuJoCo steps a period ({period} / timestep = {dt:g} / {timestep:g})")
    return round(steps)


class MujocoIntegrator:
    """Advance ``[q, q̇]`` over one control period in MuJoCo (the simulator's integrator slot).

    Parameters
    ----------
    urdf_text : str
        A dynamics-only URDF (:func:`lbdnn.plants.urdf.dynamics_urdf`), e.g. ``URDFArm.urdf_text``.
    options : MujocoOptions
        Step, integrator, and the switchable mismatch (friction loss, joint limits).
    joint_names : sequence of str, optional
        The plant's joint order; checked against MuJoCo's.
    """

    name = "mujoco"

    def __init__(self, urdf_text: str, options: MujocoOptions | None = None, joint_names=None):
        try:
            import mujoco
        except ImportError:
            raise SettingsError("integrator", "MuJoCo is not installed: pip install 'lbdnn[robots]'") from None
        self.options = opt = options or MujocoOptions()
        opt.validate()
        self._mj = mujoco
        try:
            self.model = mujoco.MjModel.from_xml_string(urdf_text)
        except ValueError as exc:
            raise SettingsError("urdf", f"MuJoCo cannot load the URDF: {exc}") from None
        m = self.model
        names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m.njnt))
        if m.nq != m.nv:
            raise SettingsError("urdf", f"MuJoCo model has nq = {m.nq} ≠ nv = {m.nv} (only 1-DOF joints are supported)")
        if joint_names is not None and tuple(joint_names) != names:
            raise SettingsError("urdf", f"MuJoCo's joints {names} differ from the plant's {tuple(joint_names)}")
        self.joint_names = names
        self.n = m.nv
        m.opt.timestep = float(opt.timestep)
        m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{opt.integrator.upper()}")
        m.dof_frictionloss[:] = opt.friction_loss
        m.jnt_limited[:] = 1 if opt.joint_limits else 0
        self.data = mujoco.MjData(m)
        self._steps: dict[float, int] = {}     # MuJoCo's steps of each period checked (_check_period)

    def _check_period(self, dt: float) -> int:
        """MuJoCo's steps in a period ``dt`` (:func:`steps_per_period`), kept for the periods that follow."""
        self._steps[dt] = steps = steps_per_period(dt, self.model.opt.timestep, "timestep", "the period")
        return steps

    def reset(self) -> None:
        """Fresh MuJoCo data (called by the simulator at the start of each run)."""
        self.data = self._mj.MjData(self.model)

    def advance(self, plant, X: np.ndarray, u: np.ndarray, dt: float, fg=None) -> np.ndarray:
        """``[q, q̇]`` after ``dt`` with the torque ``u`` held (``plant`` and ``fg`` are unused: MuJoCo is the truth)."""
        n, d, mj = self.n, self.data, self._mj
        steps = self._steps.get(dt) or self._check_period(dt)
        d.qpos[:] = X[:n]
        d.qvel[:] = X[n:]
        d.qfrc_applied[:] = u
        for _ in range(steps):
            mj.mj_step(self.model, d)
        return np.concatenate((d.qpos, d.qvel))

    # ------------------------------------------------------------------ the engine's dynamics (tests, docs)
    def forward(self, q, qd, u=None) -> np.ndarray:
        """MuJoCo's ``q̈`` at ``(q, q̇)`` under the torque ``u`` (default 0), constraints included."""
        d = self._mj.MjData(self.model)
        d.qpos[:] = q
        d.qvel[:] = qd
        d.qfrc_applied[:] = 0.0 if u is None else u
        self._mj.mj_forward(self.model, d)
        return d.qacc.copy()

    def mass_bias(self, q, qd) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's ``M(q)`` and non-inertial torque ``qfrc_bias − qfrc_passive`` (= ``nle + B q̇``)."""
        d = self._mj.MjData(self.model)
        d.qpos[:] = q
        d.qvel[:] = qd
        self._mj.mj_forward(self.model, d)
        M = np.zeros((self.n, self.n))
        self._mj.mj_fullM(self.model, d, M)
        return M, d.qfrc_bias - d.qfrc_passive
