"""The named presets of the built-in plants (pure settings, no plant code).

The two-link arm and the UUV have ``paper`` (the paper's equations and gains on correct physics) and
``published`` (the settings its published tables were produced with); the Franka Panda has ``paper``
(Pinocchio is the truth) and ``mujoco`` (MuJoCo is, with friction and joint limits), its gains from one
rule (:mod:`lbdnn.experiments.panda_preset`, docs/robots.md).  The experiment registry
(:mod:`lbdnn.experiments.registry`) maps each experiment to these functions; :func:`lbdnn.experiments.preset`
is the public way in.
"""
from __future__ import annotations

import math
from dataclasses import replace

from .config import ExperimentConfig, Gains, MetricsConfig, MPCConfig, RobotConfig, SimConfig
from .errors import SettingsError
from .plants.mujoco_engine import MujocoOptions
from .registries import did_you_mean

#: The preset names of the two-link arm and the UUV (the paper's plants).
PRESET_NAMES = ("paper", "published")
#: The Panda's preset names.
PANDA_PRESET_NAMES = ("paper", "mujoco")

#: Feedback-denied intervals of the paper's UUV experiment (s).
UUV_FEEDBACK_LOSS = ((5.0, 6.0), (7.0, 8.0), (9.0, 10.0), (11.0, 12.0), (14.0, 15.0), (17.0, 18.0),
                     (19.0, 20.0), (21.0, 22.0), (24.0, 25.0), (26.0, 27.0))


def _check(name: str, experiment: str, names=PRESET_NAMES) -> None:
    if name not in names:
        raise SettingsError("preset", f"{experiment} has the presets {list(names)}, got {name!r}"
                            + did_you_mean(name, names))


def two_link(name: str = "paper") -> ExperimentConfig:
    """The two-link manipulator's preset ``name`` (the defaults of the settings are the paper's values)."""
    _check(name, "two-link")
    cfg = ExperimentConfig(experiment="two-link", preset=name)
    if name == "published":
        cfg = replace(cfg, x0=(-1.0, 1.0), gains=replace(cfg.gains, k_f=20.0),
                      mpc=replace(cfg.mpc, horizon=3, u_max=100.0))
    return cfg


def uuv(name: str = "paper") -> ExperimentConfig:
    """The UUV's preset ``name``: its gains, the helix, the feedback-denied intervals and the MPC's weights."""
    _check(name, "uuv")
    gains = Gains(alpha1=5.0, alpha2=10.0, alpha3=40.0, k_r=20.0, k_f=20.0, k_theta=1e-4, gamma0=0.5,
                  beta0=10.0, kappa0=1.0)
    cfg = ExperimentConfig(
        experiment="uuv", preset=name, x0=(-0.5, -0.5, -0.5, 0.0, 0.0, 0.0), xd0=(0.0,) * 6,
        reference_z_rate=0.1, gains=gains,
        sim=SimConfig(duration=30.0, feedback_loss=UUV_FEEDBACK_LOSS),
        # Physical units: the paper's R = 10 I and ±5 bounds belong to a differently scaled
        # model and are infeasible here (the helix alone needs ~250 N of thrust at steady state).
        # R = r_u I with r_u = (Δt_model / 100)² = 1e-8: one unit of input (N or N·m) costs as much as
        # the velocity change it produces in one model step on a 100 kg (kg·m²) axis, between the
        # vehicle's masses (215–265 kg) and inertias (40–80 kg·m²), so on a single step the penalty
        # halves a dead-beat gain: effort is a regularizer, not the dominant term.  (r_u = 1e-4 made
        # the penalty dominate: MPC barely acted, |u| ≤ 32 N and 2.7 m RMS position error; r_u = 2e-9
        # amplified the angular-rate noise more: ~190 N·m median torque, against ~140 at 1e-8 and ~40
        # for the composite controller.)
        # u_max = 2000 (N for forces, N·m for torques; one scalar bound for all inputs): about 8× the
        # steady-state thrust (~250 N), so the box is active mainly in the initial transient and when
        # feedback returns (paper preset, seed 0: 109 of 3000 samples).  The NLP is feasible for any
        # bound (box constraints only); solves take ~0.5 ms (N = 5), no solver failures in 10 runs.
        mpc=MPCConfig(horizon=5, r_u=1e-8, u_max=2000.0),
        metrics=MetricsConfig(steady_start=0.0),
    )
    if name == "published":
        cfg = replace(cfg, reference_z_rate=0.25,
                      gains=replace(gains, alpha1=10.0, alpha2=20.0, alpha3=80.0, gamma0=0.25, beta0=1.0, kappa0=0.5),
                      mpc=replace(cfg.mpc, horizon=3))
    return cfg


# ----------------------------------------------------------------------------- the Franka Panda

#: The "ready" posture the reference is centred on (rad); inside every joint's limits.
PANDA_HOME = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)
#: The Panda's torque limits (N·m), the URDF's ``<limit effort>``.
PANDA_EFFORT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
#: The gain rule's scale c = √(F_panda / F_two-link) and the NMPC's input weight
#: (:mod:`lbdnn.experiments.panda_preset`, whose ``gain_rule`` recomputes both from the plants).
BANDWIDTH_SCALE = 4.675
MPC_R_U = 1.403e-6
#: The paper's two-link gains the rule scales.
PAPER = Gains()


def panda_gains(c: float = BANDWIDTH_SCALE) -> Gains:
    """The paper's gains with the bandwidth gains (α1, k_r, α2, k_f) multiplied by ``c``."""
    p = PAPER
    return replace(p, alpha1=c * p.alpha1, k_r=c * p.k_r, alpha2=c * p.alpha2, k_f=c * p.k_f)


def panda(name: str = "paper") -> ExperimentConfig:
    """The Panda's preset ``name``: ``paper``, Pinocchio is the truth (the controller's own model); ``mujoco``,
    MuJoCo is, with joint friction loss and joint limits the controller's model lacks."""
    _check(name, "panda", PANDA_PRESET_NAMES)
    cfg = ExperimentConfig(
        experiment="panda", preset=name, x0=PANDA_HOME, xd0=(0.0,) * 7, gains=panda_gains(), robot=RobotConfig(),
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


#: experiment name → its preset function, for the built-in plants.
BUILT_IN = {"two-link": two_link, "uuv": uuv, "panda": panda}
