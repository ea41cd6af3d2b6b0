"""Write the golden logs of ``tests/golden_cases.py`` into ``tests/golden/`` (one ``.npz`` per case).

Run once, from the tree whose numbers are to be frozen:  python scripts/make_golden.py
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from golden_cases import CASES, GOLDEN, run_case  # noqa: E402

GOLDEN.mkdir(exist_ok=True)
for name, (_, methods) in CASES.items():
    arrays = {}
    for method in methods:
        for key, val in run_case(name, method).items():
            arrays[f"{method}/{key}"] = val
    np.savez_compressed(GOLDEN / f"{name}.npz", **arrays)
    print(name, ", ".join(methods), f"{(GOLDEN / f'{name}.npz').stat().st_size / 1e3:.0f} kB")
