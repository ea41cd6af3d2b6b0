"""Per-window λ(Γ) of the excitation monitor: the Lanczos estimate against the exact ``eigvalsh``.

Each case runs twice on one trajectory (the diagnostics do not feed back into the law; asserted), once
with ``gamma_exact`` on and once off, and prints one row of docs/diagnostics.md's table: the windows'
median and worst relative error of λ_min and λ_max, the job's median thread CPU time per window, and how
far the per-step certificate ū lies above the exact λ_max at the windows.

    python scripts/lanczos_accuracy.py [two uuv duff big]
"""
import sys
from dataclasses import replace

import numpy as np
from threadpoolctl import threadpool_limits

from lbdnn import bench
from lbdnn.experiments import common
from lbdnn.experiments.registry import build_plant, build_reference, preset
from lbdnn.simulator import simulate


def run(cfg, exact, noise):
    plant, ref = build_plant(cfg), build_reference(cfg)
    ctrl = common.build_controller(cfg, "composite", plant, ref)
    ctrl.excitation.gamma_exact = exact
    res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, common.sim_options(cfg, ref),
                   noise=common.noise_for(cfg, ref) if noise else None)
    return res, ctrl.excitation


def case(label, cfg, noise):
    (ra, _), (rb, mb) = run(cfg, True, noise), run(cfg, False, noise)
    assert np.array_equal(ra.u, rb.u), "the diagnostics changed the trajectory"
    d0, d1 = ra.diagnostics, rb.diagnostics
    # the samples where a window's values first appear (sample 0 holds Γ(0)'s known spectrum: not a window)
    w = np.r_[False, np.diff(d0["excitation_windows"]) != 0] & np.isfinite(d0["lambda_min_gamma"])
    lo0, lo1 = d0["lambda_min_gamma"][w], d1["lambda_min_gamma"][w]
    hi0, hi1 = d0["lambda_max_gamma"][w], d1["lambda_max_gamma"][w]
    elo, ehi, eub = lo1 / lo0 - 1, 1 - hi1 / hi0, d1["lambda_max_gamma_ub"][w] / hi0 - 1
    p = common.build_network(cfg).num_params
    print(f"| {label} | {p} | {w.sum()} | {np.median(elo):.1e} / {elo.max():.1e} | {np.median(ehi):.1e} / "
          f"{ehi.max():.1e} | {1e3 * np.median(mb.work_seconds):.2f} ms | {np.median(eub):.1e} / {eub.max():.1e} |",
          flush=True)


def main(which):
    threadpool_limits(1)
    if "two" in which:
        case("two-link 5×5, paper preset (50 dB noise), 100 s", preset("two-link", "paper"), True)
    if "uuv" in which:
        cfg = preset("uuv", "paper")
        case("UUV 5×5, paper gains, no noise, no loss, 100 s", replace(cfg, sim=replace(cfg.sim, feedback_loss=())),
             False)
    if "duff" in which:       # (from a repository checkout: the example's settings file)
        case("Duffing–van der Pol 2×10, no noise, 100 s", bench._config(bench.CASES[4]), False)
    if "big" in which:
        cfg = bench._config(bench.CASES[2])
        case("two-link 10×10, no noise, 20 s", replace(cfg, sim=replace(cfg.sim, duration=20.0)), False)


if __name__ == "__main__":
    main(sys.argv[1:] or ["two", "uuv", "duff", "big"])
