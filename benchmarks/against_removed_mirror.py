"""The one engine against the removed hand-written mirror (``lbdnn.compiled``), on this machine.

The speed targets of the engine's issue were set from the mirror's numbers on another machine.  This
script measures both on the machine it runs on: it checks out the mirror's last tree (``5e0f66a^``) into
a temporary git worktree, and alternates separate processes of that tree and of this one, each timing
the two-link 5×5 (100 s) and 10×10 (10 s) composite simulations with and without the excitation
diagnostics (best of a few runs) and the Python-called ``step()`` (median over a recorded run).  It prints
one JSON line per process and a table: each tree's median over the rounds and, per round, this tree's
number over the mirror's (the two measured a minute apart: on a shared machine the ratio is steadier than
either number).

Run from the repository root:  .venv/bin/python benchmarks/against_removed_mirror.py [--rounds 3]
(about five minutes for three rounds; needs the repository's git history).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MIRROR_COMMIT = "5e0f66a^"      # the last tree with lbdnn.compiled
ROOT = Path(__file__).resolve().parents[1]

#: one process's measurements: run with the tree's src first on sys.path
MEASURE = r'''
import json, sys, time
import numpy as np
from threadpoolctl import threadpool_limits
from lbdnn import bench
mirror = sys.argv[1] == "mirror"
out = {}
with threadpool_limits(1, user_api="blas"):
    for index, seconds, samples in ((0, 100.0, 3000), (2, 10.0, 600)):
        case = bench.CASES[index]
        cfg = bench._config(case)
        opt = bench._sim_options(cfg, seconds)
        T, Y = bench._record(cfg, samples)
        for diagnostics in (True, False):
            runs = []
            for _ in range(3 if index == 0 else 2):
                plant, ref, ctrl = bench._controller(cfg)
                if not diagnostics:
                    ctrl.excitation = None
                t0 = time.perf_counter()
                if mirror:
                    from lbdnn import compiled
                    compiled.simulate_compiled(plant, ctrl, ref, cfg.x0, cfg.xd0, opt)
                else:
                    from lbdnn.simulator import simulate
                    simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, opt)
                runs.append(time.perf_counter() - t0)
            out[f"{case.name}, {seconds:g} s, diagnostics {'on' if diagnostics else 'off'} (s)"] = min(runs)
        plant, ref, ctrl = bench._controller(cfg)
        clock = time.perf_counter_ns
        if mirror:
            from lbdnn import compiled
            loop = compiled.CompiledLoop(ctrl, plant, ref)
            step, reset = loop.step, loop.reset
        else:
            step, reset = ctrl.step, ctrl.reset
        medians = []
        for _ in range(4):                       # the first is a warm-up
            reset()
            us = []
            for k in range(len(T)):
                t0 = clock()
                step(T[k], Y[k])
                us.append((clock() - t0) / 1e3)
            medians.append(float(np.median(us[1:])))
        out[f"{case.name}, step() from Python, median (us)"] = min(medians[1:])
print(json.dumps(out))
'''


def _measure(tree: Path, which: str, cache: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree / "src"))
    if which == "mirror":               # its own numba cache (this tree's kernels keep the user cache)
        env["NUMBA_CACHE_DIR"] = str(cache)
    proc = subprocess.run([sys.executable, "-c", MEASURE, which], cwd=tree, env=env, capture_output=True, text=True,
                          timeout=1800)
    if proc.returncode != 0:
        raise SystemExit(f"the {which} tree failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="alternations of the two trees (default 3)")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "mirror"
        made = subprocess.run(["git", "worktree", "add", "--detach", "-f", str(old), MIRROR_COMMIT], cwd=ROOT,
                              capture_output=True, text=True)
        if made.returncode != 0:
            raise SystemExit(f"cannot check out {MIRROR_COMMIT}: {made.stderr.strip()}")
        try:
            results = {"mirror": [], "engine": []}
            for r in range(args.rounds):
                for which, tree in (("mirror", old), ("engine", ROOT)):
                    started = time.perf_counter()
                    results[which].append(_measure(tree, which, Path(tmp) / "mirror-cache"))
                    print(f"round {r + 1}, {which}: {json.dumps(results[which][-1])} "
                          f"({time.perf_counter() - started:.0f} s)", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT, capture_output=True)
    print("\n| two-link | removed mirror (median of rounds) | this tree (median) | this tree / mirror, per round |")
    print("|---|---|---|---|")
    for key in results["engine"][0]:
        old_v = [res[key] for res in results["mirror"]]
        new_v = [res[key] for res in results["engine"]]
        ratios = sorted(b / a for a, b in zip(old_v, new_v))
        fmt = "{:.1f}" if "us" in key else "{:.3f}"
        print(f"| {key} | {fmt.format(statistics.median(old_v))} | {fmt.format(statistics.median(new_v))} | "
              + ", ".join(f"{r:.2f}" for r in ratios) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
