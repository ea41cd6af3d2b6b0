"""The composite step with the *naive* Γ update, against the package's: ``python benchmarks/bench_naive_gain.py``.

``NaiveGain`` is explicit Euler of ``Γ̇ = βΓ − Γ Φ'ᵀΦ' Γ`` evaluated in that order: it forms the p×p
matrix ``Φ'ᵀΦ'`` and multiplies two p×p matrices, O(p³) per step against O(n p²) for the rank-n
update the package uses.  It is not a correct discretization (it can lose definiteness,
``tests/test_adaptation.py``) and exists only to be timed, so it lives here, outside the package and
outside ``lbdnn bench``.  For each case of ``lbdnn bench`` this replays the measurements of one
recorded closed-loop run (the same data for both) on one BLAS thread and prints the median step (µs)
of the package's step and of the naive one, and their ratio (docs/performance.md: "≥ 20× faster
than the naive order at p = 1062").

Run:  .venv/bin/python benchmarks/bench_naive_gain.py [--cases two-link-10x10] [--quick]
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from lbdnn.adaptation.least_squares import LeastSquaresGain
from lbdnn.bench import CASES, _config, _controller, _record, _time_steps

#: naive steps timed per case (the O(p³) step at p = 1062 takes ~0.1 s).
NAIVE_STEPS = {"two-link 5x5": 300, "uuv 5x5": 300, "two-link 10x10": 8}


class NaiveGain(LeastSquaresGain):
    """Explicit Euler of ``Γ̇ = βΓ − Γ Φ'ᵀΦ' Γ`` in the naive order (benchmark only)."""

    def update(self, H, dt):
        """One Euler step of Γ over ``dt`` with the regressor ``H = Φ'``, in the naive O(p³) order."""
        self.last_gain_Ht = None          # the composite law then forms Γ⁺Hᵀ itself
        G = self.Gamma
        beta = self.beta = self.forgetting(self.norm_est)
        G += dt * (beta * G - G @ (H.T @ H) @ G)
        w = G @ self._v
        nw = math.sqrt(float(w @ w))
        if nw > 0 and math.isfinite(nw):
            self._v = w / nw
        self.norm_est = min(nw, self.kappa0) if math.isfinite(nw) else self.kappa0
        self.updates += 1
        return True


def naive_controller(cfg):
    """The composite controller of ``cfg`` with its gain replaced by :class:`NaiveGain`."""
    _, _, ctrl = _controller(cfg)
    g = ctrl.adaptation.gain
    ctrl.adaptation.gain = NaiveGain(g.p, g.Gamma0, g.beta0, g.kappa0, g.lambda_min, g.lambda_max)
    ctrl.adaptation.reset()
    return ctrl


def time_naive(cfg, T, Y, count):
    """Per-step time (µs) with :class:`NaiveGain`; restarts if the naive Euler step breaks down."""
    ctrl = naive_controller(cfg)
    out, k, first = [], 0, True
    ctrl.reset()
    clock = time.perf_counter_ns
    while len(out) < count and k < len(T):
        t0 = clock()
        try:
            with np.errstate(all="ignore"):
                ctrl.step(T[k], Y[k])
        except Exception:          # noqa: BLE001 — an indefinite Γ may break the solve; start over
            ctrl.reset()
            first = True
            k += 1
            continue
        if not first:
            out.append((clock() - t0) / 1e3)
        first = False
        k += 1
    return out


def main(argv=None) -> int:
    """Time each case; print one Markdown row per case."""
    names = [c.name.replace(" ", "-") for c in CASES]
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=None, help="comma-separated subset of: " + ", ".join(names))
    p.add_argument("--quick", action="store_true", help="a few steps only (checks the script, not the timings)")
    args = p.parse_args(argv)
    want = names if args.cases is None else [w.strip() for w in args.cases.split(",") if w.strip()]
    unknown = [w for w in want if w not in names]
    if unknown:
        print(f"bench_naive_gain: unknown case(s) {unknown}; choose from {names}", file=sys.stderr)
        return 2
    print("| case | p | step median (µs) | naive step median (µs) | naive/step |\n|---|---|---|---|---|")
    for case in CASES:
        if case.name.replace(" ", "-") not in want:
            continue
        cfg = _config(case)
        steps = 12 if args.quick else case.steps
        with threadpool_limits(limits=1, user_api="blas"):
            T, Y = _record(cfg, steps)
            _, _, ctrl = _controller(cfg)
            _time_steps(ctrl, T, Y, min(steps, 50))                  # warm-up
            step = float(np.median(_time_steps(ctrl, T, Y, steps)[0]))
            naive = float(np.median(time_naive(cfg, T, Y, 3 if args.quick else NAIVE_STEPS[case.name])))
        print(f"| {case.name} | {ctrl.network.num_params} | {step:.1f} | {naive:.0f} | {naive / step:.1f}× |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
