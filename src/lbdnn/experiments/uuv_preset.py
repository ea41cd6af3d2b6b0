"""UUV presets (SPEC §6, §10)."""
from __future__ import annotations

from dataclasses import replace

from ..config import ExperimentConfig, Gains, MPCConfig, SimConfig

#: Feedback-denied intervals of the paper's UUV experiment (s).
UUV_FEEDBACK_LOSS = ((5.0, 6.0), (7.0, 8.0), (9.0, 10.0), (11.0, 12.0), (14.0, 15.0), (17.0, 18.0),
                     (19.0, 20.0), (21.0, 22.0), (24.0, 25.0), (26.0, 27.0))


def uuv_preset(name: str) -> ExperimentConfig:
    gains = Gains(alpha1=5.0, alpha2=10.0, alpha3=40.0, k_r=20.0, k_f=20.0, k_theta=1e-4, gamma0=0.5,
                  beta0=10.0, kappa0=1.0)
    cfg = ExperimentConfig(
        experiment="uuv", preset=name, x0=(-0.5, -0.5, -0.5, 0.0, 0.0, 0.0), xd0=(0.0,) * 6,
        reference_z_rate=0.1, gains=gains,
        sim=SimConfig(duration=30.0, feedback_loss=UUV_FEEDBACK_LOSS),
        # Physical units (SPEC §6): the paper's R = 10 I and ±5 bounds belong to a differently scaled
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
    )
    from ..config import MetricsConfig

    cfg = replace(cfg, metrics=MetricsConfig(steady_start=0.0))
    if name == "published":
        cfg = replace(cfg, reference_z_rate=0.25,
                      gains=replace(gains, alpha1=10.0, alpha2=20.0, alpha3=80.0, gamma0=0.25, beta0=1.0, kappa0=0.5),
                      mpc=replace(cfg.mpc, horizon=3))
    return cfg
