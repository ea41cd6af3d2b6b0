"""NMPC solve-time benchmark on the two-link (SPEC §5): 10 s closed loop, 1000 solves per variant.

Run:  .venv/bin/python benchmarks/bench_nmpc.py [--duration 10] [--variants sqp-qrqp-gn,ipopt]

The plant is integrated with RK4 (4 sub-steps per 10 ms control period, zero-order hold on u),
from x(0) = [1, −1] rad, ẋ(0) = 0, without noise.  For each solver variant it prints the median
and 95th-percentile solve time, the number of solver failures, the RMS tracking error (deg)
over t ∈ [5, 10] s (over the last half of the run for other durations)
and the median wall time of the whole ``step`` call.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np

from lbdnn.controllers.nmpc import NMPC, NMPCSettings
from lbdnn.plants import TwoLink
from lbdnn.references import TwoLinkReference
from lbdnn.simulator import _rk4

#: name -> NMPCSettings overrides (on top of the paper's two-link MPC defaults).
VARIANTS: dict[str, dict] = {
    "sqp-qrqp-gn": dict(solver="sqp", qpsol="qrqp", hessian="gauss-newton"),
    "sqp-qrqp-gn-jit": dict(solver="sqp", qpsol="qrqp", hessian="gauss-newton", jit=True),
    "sqp-qrqp-exact": dict(solver="sqp", qpsol="qrqp", hessian="exact"),
    "sqp-osqp-gn": dict(solver="sqp", qpsol="osqp", hessian="gauss-newton"),
    "sqp-qpoases-gn": dict(solver="sqp", qpsol="qpoases", hessian="gauss-newton"),
    "sqp-daqp-gn": dict(solver="sqp", qpsol="daqp", hessian="gauss-newton"),
    "ipopt": dict(solver="ipopt"),
    "ipopt-100it": dict(solver="ipopt", max_iter=100),
    "ipopt-jit": dict(solver="ipopt", jit=True),
    "ipopt-noexpand": dict(solver="ipopt", expand=False),
    "ipopt-nowarmdual": dict(solver="ipopt", warm_start_dual=False),
}


def closed_loop(ctrl, plant, ref, duration=10.0, dt=0.01, substeps=4, x0=(1.0, -1.0)):
    """Simulate; returns times, positions, reference positions and inputs.

    The wall time of each whole ``ctrl.step`` call (solve plus reference sampling and
    bookkeeping) is left in ``closed_loop.step_times``.
    """
    x = np.array(x0, dtype=float)
    v = np.zeros(plant.n)
    steps = int(round(duration / dt))
    T = np.arange(steps) * dt
    X = np.empty((steps, plant.n))
    XR = np.empty((steps, plant.n))
    U = np.empty((steps, plant.m))
    step_times = []
    for k, t in enumerate(T):
        X[k] = x
        XR[k] = ref(t)[0]
        t0 = time.perf_counter()
        u = ctrl.step(t, np.concatenate([x, v]))
        step_times.append(time.perf_counter() - t0)
        U[k] = u
        X_next = _rk4(plant, np.concatenate([x, v]), u, dt / substeps, substeps)   # the simulator's integrator
        x, v = X_next[:plant.n], X_next[plant.n:]
    closed_loop.step_times = step_times
    return T, X, XR, U


def rms_error_deg(T, X, XR, t0, t1):
    sel = (T >= t0 - 1e-9) & (T <= t1 + 1e-9)
    e = np.linalg.norm(X[sel] - XR[sel], axis=1)
    return float(np.degrees(np.sqrt(np.mean(e ** 2))))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    args = ap.parse_args(argv)
    # Failures are counted and reported in the table; do not print one warning per failed solve.
    logging.getLogger("lbdnn.nmpc").setLevel(logging.ERROR)
    plant, ref = TwoLink(), TwoLinkReference()
    print(f"{'variant':20s} {'median ms':>10s} {'p95 ms':>8s} {'max ms':>8s} {'fail':>5s} {'solves':>6s}"
          f" {'e_RMS deg':>10s} {'step ms':>8s} {'build s':>8s}")
    names = [v for v in args.variants.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        ap.error(f"--variants: unknown {', '.join(unknown)}; choose from {', '.join(VARIANTS)}")
    for name in names:
        kw = VARIANTS[name]
        tb = time.perf_counter()
        ctrl = NMPC(plant, ref, NMPCSettings(**kw))
        build = time.perf_counter() - tb
        T, X, XR, U = closed_loop(ctrl, plant, ref, duration=args.duration)
        st = ctrl.solve_stats()
        erms = rms_error_deg(T, X, XR, args.duration / 2, args.duration)
        tag = name + ("" if not kw.get("jit") or ctrl.jit_active else " (jit failed)")
        print(f"{tag:20s} {st['solve_ms_median']:10.3f} {st['solve_ms_p95']:8.3f}"
              f" {1e3 * max(ctrl.solve_times):8.2f} {st['solver_failures']:5d} {st['solves']:6d}"
              f" {erms:10.4f} {1e3 * np.median(closed_loop.step_times):8.3f} {build:8.2f}")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
