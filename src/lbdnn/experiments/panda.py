"""The Franka Panda: joint-space tracking on a 7-DOF arm from its published URDF (docs/robots.md).

Every method tracks the same smooth multi-sine reference on all seven joints
(:func:`lbdnn.experiments.panda_preset.reference_arrays`), with gains from one rule
(:mod:`lbdnn.experiments.panda_preset`).  The truth is Pinocchio (preset ``paper``) or MuJoCo with
friction loss and joint limits the controllers do not know (preset ``mujoco``).

Metrics are Table I's (``e_rms_deg`` and the function errors over ``[metrics.steady_start, end]``,
``u_rms`` over the whole run; the logged true ``f`` is the arm's smooth drift ``−M⁻¹(nle + B q̇)``,
without MuJoCo's friction and limit forces), plus ``u_peak_ratio``: the largest ``|u_j| / effort_j``
over the run (above 1: the command exceeds the Panda's torque limit on some joint; only the NMPC is
bounded), and ``e_rms_deg_joint``, the per-joint RMS error (deg) over the same window.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import methods as method_registry
from ..config import ExperimentConfig
from ..io import save_figure
from ..metrics import steady_start, window_mask
from . import two_link
from ..presets import PANDA_EFFORT
from .panda_preset import reference_arrays

METRIC_KEYS = ("e_rms_deg", "u_rms", "f_err_traj", "f_err_test", "u_peak_ratio")
HEADERS = ("‖e‖ RMS (deg)", "‖u‖ RMS (N·m)", "on-traj. f err", "test-set f err", "peak |u|/limit")


def _system(cfg: ExperimentConfig) -> str:
    if cfg.robot.truth == "mujoco":
        mj = cfg.robot.mujoco
        return (f"Franka Panda, MuJoCo truth ({mj.integrator} at {mj.timestep:g} s; friction loss {mj.friction_loss:g} N·m, "
                f"joint limits {'on' if mj.joint_limits else 'off'})")
    return "Franka Panda, Pinocchio truth"


def build_plant(cfg: ExperimentConfig):
    """The Panda from its published URDF (the fingers locked), on Pinocchio."""
    from ..plants import URDFArm

    return URDFArm.from_robot("panda")


def build_reference(cfg: ExperimentConfig):
    """The multi-sine reference on all seven joints around the home posture."""
    from ..references import MultiSineReference

    return MultiSineReference(*reference_arrays())


def integrator(cfg: ExperimentConfig, plant):
    """MuJoCo as the truth (``robot.truth = "mujoco"``): it integrates the same URDF inside each period; else ``None``."""
    if cfg.robot is None or cfg.robot.truth != "mujoco":
        return None
    from ..plants.mujoco_engine import MujocoIntegrator

    return MujocoIntegrator(plant.urdf_text, cfg.robot.mujoco, joint_names=plant.joint_names)


def metrics(res, cfg: ExperimentConfig, ctrl) -> dict:
    out = two_link.metrics(res, cfg, ctrl)
    out["u_peak_ratio"] = float(np.max(np.abs(res.u) / np.asarray(PANDA_EFFORT)))
    w = window_mask(res.t, steady_start(cfg.sim.duration, cfg.metrics.steady_start))
    out["e_rms_deg_joint"] = np.degrees(np.sqrt(np.mean(res.e[w] ** 2, axis=0))).tolist()
    return out


def table(cfg: ExperimentConfig, methods: dict) -> str:
    return two_link.table(cfg, methods, paper=None, keys=METRIC_KEYS, headers=HEADERS, system=_system(cfg),
                          integrator="MuJoCo's" if cfg.robot.truth == "mujoco" else None)


def figures(cfg: ExperimentConfig, results: dict, out: Path, opts=None) -> list[Path]:
    """``figure1`` (Table I's figure: error and input norms, test-set error), ``joints`` (each joint's
    |e_j| in degrees) and the identification diagnostics; ``opts``: as for :func:`lbdnn.experiments.two_link.figures`."""
    from ..figure_options import DEFAULT

    opts = opts or DEFAULT
    title = f"{_system(cfg)} — preset {cfg.preset}, seed {cfg.seed}"
    paths = two_link.figures(cfg, results, Path(out), title=title, opts=opts)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = {m: r for m, r in results.items() if r is not None and (opts.methods is None or m in opts.methods)}
    order = method_registry.ordered(ok, first=("pd", "mpc", "tracking", "observer", "composite"))   # drawn in this order
    fig, axes = plt.subplots(7, 1, figsize=(10, 12), sharex=True)
    for j, ax in enumerate(axes):
        for m in order:
            r = ok[m]
            ax.plot(r.t, np.degrees(np.abs(r.e[:, j])), color=method_registry.color(m), lw=0.6,
                    label=method_registry.label(m))
        ax.set_yscale("log")
        ax.set_ylim(bottom=1e-3)   # below a millidegree is noise; keeps the panels readable
        ax.set_ylabel(f"|e{j + 1}| (deg)")
        ax.grid(alpha=0.3, which="both", lw=0.4)
    axes[-1].set_xlabel("t (s)")
    if order:
        h, lab = axes[0].get_legend_handles_labels()
        fig.legend(h[::-1], lab[::-1], loc="lower center", ncol=len(order), fontsize=8, frameon=False)
    fig.suptitle(title + " — per-joint tracking error", fontsize=10)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    paths += save_figure(fig, Path(out), "joints", formats=opts.formats, dpi=opts.dpi)
    plt.close(fig)
    return paths
