"""Table I as mean ± std over seeds, for a preset: `python scripts/seed_table.py PRESET SEEDS OUT.json [METHODS]`.

METHODS (comma-separated, default all five) limits the runs, e.g. `tracking,composite` to refresh the
Lb-DNN rows alone.

Used to produce the README's and docs' multi-seed tables (the sweep engine does the same at scale).
"""
import dataclasses
import json
import sys

import numpy as np

from lbdnn.experiments import preset
from lbdnn.experiments.runner import prepare, run_method
from lbdnn.experiments.two_link import METRIC_KEYS, PAPER_TABLE_I
from lbdnn.methods import label

name, seeds, out = sys.argv[1], [int(s) for s in sys.argv[2].split(",")], sys.argv[3]
methods = tuple(sys.argv[4].split(",")) if len(sys.argv) > 4 else ("tracking", "composite", "observer", "pd", "mpc")
runs = {}
for s in seeds:
    cfg = dataclasses.replace(preset("two-link", name), seed=s)
    ctx = prepare(cfg)
    runs[s] = {m: run_method(cfg, m, context=ctx)[1] for m in methods}
    print(name, s, {m: round(v["e_rms_deg"], 3) for m, v in runs[s].items()}, flush=True)
json.dump(runs, open(out, "w"), indent=1)
lines = ["| Method | ‖e‖ RMS (deg) | ‖u‖ RMS (N·m) | on-traj. f err | test-set f err |", "|---|---|---|---|---|"]
for m in methods:
    cells = []
    for i, k in enumerate(METRIC_KEYS):
        vals = [runs[s][m][k] for s in seeds if runs[s][m][k] is not None]
        p = PAPER_TABLE_I[m][i]
        paper = "N/A" if p is None else f"{p:.3f}"
        cells.append("N/A (N/A)" if not vals else f"{np.mean(vals):.3f} ± {np.std(vals, ddof=1):.3f} ({paper})")
    lines.append(f"| {label(m)} | " + " | ".join(cells) + " |")
print("\n".join(lines))
