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
        # Physical units (SPEC §6): the paper's R = 10 I and ±5 bounds are infeasible here.
        mpc=MPCConfig(horizon=5, r_u=1e-4, u_max=2000.0),
    )
    from ..config import MetricsConfig

    cfg = replace(cfg, metrics=MetricsConfig(steady_start=0.0))
    if name == "published":
        cfg = replace(cfg, reference_z_rate=0.25,
                      gains=replace(gains, alpha1=10.0, alpha2=20.0, alpha3=80.0, gamma0=0.25, beta0=1.0, kappa0=0.5),
                      mpc=replace(cfg.mpc, horizon=3))
    return cfg
