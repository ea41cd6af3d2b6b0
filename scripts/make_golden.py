"""Write the golden logs of ``tests/golden_cases.py`` into ``tests/golden/`` (one ``.npz`` per case).

Run once, from the tree whose numbers are to be frozen:  python scripts/make_golden.py

``--only METHOD[,METHOD]`` rewrites only those methods' arrays (a deliberate change of one law) and
keeps every other array of the files as it is, after checking that the tree still reproduces them to
the test's tolerance.  Logged quantities are stored under the files' names (``RENAMED`` of
tests/test_golden.py), which the test maps the tree's names to.
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from golden_cases import CASES, GOLDEN, run_case  # noqa: E402
from test_golden import RENAMED  # noqa: E402

parser = argparse.ArgumentParser()
parser.add_argument("--only", default=None, help="comma-separated methods whose arrays are rewritten")
args = parser.parse_args()
only = None if args.only is None else {m.strip() for m in args.only.split(",") if m.strip()}

GOLDEN.mkdir(exist_ok=True)
for name, (_, methods) in CASES.items():
    path = GOLDEN / f"{name}.npz"
    old = dict(np.load(path)) if (only is not None and path.exists()) else {}
    arrays = {}
    for method in methods:
        new = {RENAMED.get(k, k): v for k, v in run_case(name, method).items()}
        for key, val in new.items():
            full = f"{method}/{key}"
            if only is None or method in only:
                arrays[full] = val
                continue
            kept = old[full]
            scale = max(1.0, float(np.nanmax(np.abs(kept)))) if kept.size and np.isfinite(kept).any() else 1.0
            np.testing.assert_allclose(val, kept, rtol=1e-10, atol=1e-10 * scale, err_msg=f"{name}/{full} moved")
            arrays[full] = kept
    np.savez_compressed(path, **arrays)
    print(name, ", ".join(methods), f"{path.stat().st_size / 1e3:.0f} kB")
