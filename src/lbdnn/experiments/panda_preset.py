"""The Franka Panda presets and the rule their gains come from (docs/robots.md).

**The gain rule** (fixed before any closed-loop comparison, the same for every method).  Every
method shares the feedback law ``u = g⁺(ẍ_d − (α1 + k_r) r + (α1² − 1) e − w)``; with a perfect
``w`` the error obeys ``ė = −α1 e + r``, ``ṙ = −e − k_r r + (f − w)``, so the drift a method fails to
cancel leaves a residual ``e ≈ (f − w)/(α1 k_r + 1)``.  On the Panda the drift (mostly gravity,
RMS ‖f‖ ≈ 55 rad/s² along the reference) is ≈ 22 times the two-link's (≈ 2.5 rad/s²), so:

- every *bandwidth* gain of the paper's two-link preset — α1, k_r (feedback) and α2, k_f (observer) — is
  multiplied by ``c = √(F_panda / F_two-link) = 4.675``, which keeps the residual that an uncompensated
  drift leaves at the paper's relative size (``α1 k_r`` scales with ``c²``), and keeps the observer
  ``Δt·α2 = 0.47`` inside the forward-Euler stability range;
- the adaptation gains (α3, Γ(0), β0, κ0, k_θ, θ̄) and the network are the paper's, unscaled: they act on
  the network's weights, not on a closed-loop time constant;
- the NMPC keeps the paper's horizon, model step and state weights, with the shared α1; its input
  weight is scaled so that effort weighs as much relative to tracking as on the two-link,
  ``r_u = 10⁻⁴ (τ_two-link / τ_panda)² = 1.403e-6`` (τ: RMS ‖torque‖ the reference needs), and its box is
  the arm's own torque limits from the URDF (87 N·m on joints 1–4, 12 N·m on 5–7).

``F`` and ``τ`` are RMS norms along each arm's reference over 100 s (:func:`gain_rule`, which
``tests/test_panda.py`` runs to check these constants; docs/robots.md applies it to a UR5).
"""
from __future__ import annotations

import math
from dataclasses import replace

from ..config import ExperimentConfig, Gains, MetricsConfig, MPCConfig, RobotConfig, SimConfig
from ..plants.mujoco_engine import MujocoOptions

#: The "ready" posture the reference is centred on (rad); inside every joint's limits.
PANDA_HOME = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)
#: Each joint: two sines of 0.2 rad at incommensurate frequencies (0.40–1.18 and 1.10–2.12 rad/s), so
#: all seven joints move at once, within ±0.4 rad of home and at most 0.66 rad/s.
REFERENCE_AMPLITUDE = 0.2
#: The Panda's torque limits (N·m), the URDF's ``<limit effort>``.
PANDA_EFFORT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)

#: The gain rule's scale c = √(F_panda / F_two-link) and the NMPC's input weight (module docstring).
BANDWIDTH_SCALE = 4.675
MPC_R_U = 1.403e-6
#: The paper's two-link gains the rule scales.
PAPER = Gains()


def reference_arrays():
    """``(center, amplitudes, frequencies, phases)`` of the Panda's reference (``MultiSineReference``)."""
    import numpy as np

    j = np.arange(7)
    freqs = np.column_stack([0.4 + 0.13 * j, 1.1 + 0.17 * j])
    phases = np.column_stack([2 * np.pi * j / 7, np.pi / 3 + 4 * np.pi * j / 7])
    return np.array(PANDA_HOME), REFERENCE_AMPLITUDE, freqs, phases


def drift_and_torque_rms(plant, reference, duration: float = 100.0, dt: float = 0.05) -> tuple[float, float]:
    """RMS ‖f‖ and RMS ‖torque‖ (``g⁻¹(ẍ_d − f)``) along ``reference`` over ``[0, duration)``, sampled every ``dt``."""
    import numpy as np

    X, V, A = reference.sample(np.arange(0.0, duration, dt))
    F = np.array([plant.f(x, v) for x, v in zip(X, V)])
    tau = np.array([np.linalg.solve(plant.g(x, v), a - f) for x, v, a, f in zip(X, V, A, F)])
    return math.sqrt(np.mean(np.sum(F ** 2, 1))), math.sqrt(np.mean(np.sum(tau ** 2, 1)))


def gain_rule(plant, reference) -> tuple[float, float]:
    """The rule for any arm (module docstring): ``(c, r_u)`` from its drift and torque along its reference,
    against the paper's two-link on its own; then ``panda_gains(c)`` and ``MPCConfig(r_u=r_u)``."""
    from ..plants import TwoLink
    from ..references import TwoLinkReference

    F2, T2 = drift_and_torque_rms(TwoLink(), TwoLinkReference())
    F, T = drift_and_torque_rms(plant, reference)
    return math.sqrt(F / F2), MPCConfig().r_u * (T2 / T) ** 2   # the paper's r_u = 1e-4


def panda_gains(c: float = BANDWIDTH_SCALE) -> Gains:
    """The paper's gains with the bandwidth gains (α1, k_r, α2, k_f) multiplied by ``c``."""
    p = PAPER
    return replace(p, alpha1=c * p.alpha1, k_r=c * p.k_r, alpha2=c * p.alpha2, k_f=c * p.k_f)


def panda_preset(name: str) -> ExperimentConfig:
    """``paper``: Pinocchio is the truth (the controller's own model); ``mujoco``: MuJoCo is, with joint
    friction loss and joint limits the controller's model lacks."""
    cfg = ExperimentConfig(
        experiment="panda", preset=name, x0=PANDA_HOME, xd0=(0.0,) * 7, gains=panda_gains(),
        # 40 s: the NMPC's solves on 7 joints cost ≈ 11 ms of CPU each (4,000 per run; 100 s runs of every
        # method over five seeds and two presets would cost hours on a 2-core machine); the error and
        # function metrics are over the second half, [20, 40] s.
        sim=SimConfig(duration=40.0),
        metrics=MetricsConfig(steady_start=20.0),
        mpc=MPCConfig(r_u=MPC_R_U, u_max=PANDA_EFFORT),
    )
    if name == "mujoco":
        # Dry friction of 0.5 N·m per joint (a round value fixed before any run, not identified; 18× the
        # torque joint 7 needs along the reference) and the URDF's position limits, both unknown to every
        # controller.
        mujoco = MujocoOptions(friction_loss=0.5, joint_limits=True)
        cfg = replace(cfg, robot=RobotConfig(truth="mujoco", mujoco=mujoco))
    return cfg
