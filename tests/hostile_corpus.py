"""Hostile inputs for the ``lbdnn`` command: files, flags, plants, sweeps, output paths, resource sizes.

Each case is run by ``tests/test_hostile.py`` as a separate process in a fresh folder and must end with
an exit code in ``expect`` (1: the run failed, 2: bad input), name its culprit (every string of
``culprit`` in stderr), print no traceback and no warning, finish within the time bound, stay within
the memory bound, and touch no file outside its output folder ``out/``.

``files`` maps a path in the case folder to its content (``str`` or ``bytes``, or a callable taking the
case folder for anything else: FIFOs, folders); ``{d}`` in ``argv`` is the case folder.
"""
from __future__ import annotations

import json
import os

import numpy as np

TWO_LINK_P = 157   # parameters of the default 5×5 two-link network
#: a Panda on MuJoCo with MuJoCo's step ``{ts}``
PANDA = ('experiment = "panda"\nmethods = ["pd"]\n[robot]\ntruth = "mujoco"\n[robot.mujoco]\ntimestep = {ts}\n'
         '[sim]\nduration = 0.05\n')


def _plant(body: str, n: int = 2, m: int = 2, extra: str = "") -> str:
    return ("import numpy as np\nfrom lbdnn.plants import Plant\nfrom lbdnn.plants.ops import NUMPY\n"
            f"{extra}\nclass P(Plant):\n    n = {n}\n    m = {m}\n    name = 'p'\n"
            f"    def dynamics(self, x, xd, ops=NUMPY):\n{body}\n")


GOOD_F = "        return ops.vector([-x[0], -x[1]]), ops.matrix([[1.0, 0.0], [0.0, 1.0]])"
REFERENCE = ("import numpy as np\nfrom lbdnn.references import Reference\n"
             "class R(Reference):\n    n = 2\n    def __call__(self, t):\n"
             "        return (np.array([np.sin(t), 0.0]), np.array([np.cos(t), 0.0]), np.array([-np.sin(t), 0.0]))\n")


def _custom(plant_body: str | None = None, methods='["pd"]', plant_src: str | None = None, ref: str = REFERENCE,
            extra_toml: str = "") -> dict:
    return {"plant.py": plant_src if plant_src is not None else _plant(plant_body), "ref.py": ref,
            "c.toml": ('experiment = "custom"\nplant = "plant.py:P"\nreference = "ref.py:R"\n'
                       f'x0 = [0.1, 0.0]\nxd0 = [0.0, 0.0]\nmethods = {methods}\n{extra_toml}'
                       '[sim]\nduration = 0.2\n')}


def _fifo(name):
    def make(d):
        os.mkfifo(os.path.join(d, name))
    return make


def _lock_link(target):
    def make(d):
        os.makedirs(os.path.join(d, "out"))
        os.symlink(os.path.join(d, target), os.path.join(d, "out", ".lbdnn.lock"))
    return make


def _folder(name):
    def make(d):
        os.makedirs(os.path.join(d, name))
    return make


def _npy(arr) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.asarray(arr))
    return buf.getvalue()


def _saved_run(npz: bytes) -> dict:
    """A run folder ``run/`` whose metrics.json is valid and whose ``pd.npz`` is ``npz``."""
    from lbdnn.experiments import preset

    cfg = preset("two-link").replace(methods=("pd",))
    return {"run/metrics.json": json.dumps({"config": cfg.to_dict(), "methods": {"pd": {}}}), "run/pd.npz": npz}


def _grid(n_values: int, key: str = "seed") -> str:
    return ('[base]\nmethods = ["pd"]\nsim = { duration = 0.1 }\n[grid]\n'
            f'"{key}" = [{", ".join(str(i) for i in range(n_values))}]\n"x0" = [' +
            ", ".join(f"[{i}.0, 0.0]" for i in range(n_values)) + "]\n")


RUN = ["run"]
TL = ["run", "two-link", "--no-progress", "--out", "{d}/out"]
SHORT = TL + ["--duration", "0.1", "--methods", "pd"]
SWEEP = ["sweep", "{d}/s.toml", "--out", "{d}/out", "--workers", "0", "--no-progress"]

CASES = [
    # ---------------------------------------------------------------- settings files
    dict(id="toml-not-utf8", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": b"seed = 1\n# \xff\xfe\n"},
         expect=(2,), culprit=["c.toml", "UTF-8"]),
    dict(id="toml-binary", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": bytes(range(256)) * 4},
         expect=(2,), culprit=["c.toml"]),
    dict(id="toml-nested-1e5", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files={"c.toml": "x = " + "[" * 100_000 + "]" * 100_000 + "\n"}, expect=(2,), culprit=["c.toml", "nested"]),
    dict(id="toml-syntax", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": "[sim\nduration = 1\n"},
         expect=(2,), culprit=["c.toml", "not valid TOML"]),
    dict(id="toml-is-a-folder", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": _folder("c.toml")},
         expect=(2,), culprit=["c.toml"]),
    dict(id="toml-missing", argv=RUN + ["{d}/missing.toml", "--out", "{d}/out"], files={}, expect=(2,),
         culprit=["missing.toml"]),
    dict(id="toml-too-big", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], env={"LBDNN_MAX_FILE_MB": "1"},
         files={"c.toml": "# " + "x" * (2 * 2 ** 20) + "\n"}, expect=(2,), culprit=["c.toml", "LBDNN_MAX_FILE_MB"]),
    dict(id="toml-snr-minus-inf", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files={"c.toml": "[sim]\nsnr_db = -inf\n"}, expect=(2,), culprit=["sim.snr_db"]),
    dict(id="toml-snr-nan", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": "[sim]\nsnr_db = nan\n"},
         expect=(2,), culprit=["sim.snr_db"]),
    dict(id="toml-unknown-section", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": "[simm]\nx = 1\n"},
         expect=(2,), culprit=["simm"]),
    dict(id="toml-table-as-value", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": "sim = 3\n"},
         expect=(2,), culprit=["sim"]),
    # ---------------------------------------------------------------- resource sizes
    dict(id="neurons-1e6", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": "[network]\nneurons = 1000000\n"},
         expect=(2,), culprit=["network.neurons", "TiB"]),
    dict(id="neurons-100-small-machine", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], env={"LBDNN_MEMORY_LIMIT": "4G"},
         files={"c.toml": "[network]\nneurons = 100\n"}, expect=(2,), culprit=["network.neurons", "GiB", "LBDNN_MEMORY_LIMIT"]),
    dict(id="hidden-layers-1e9", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files={"c.toml": "[network]\nhidden_layers = 1000000000\nneurons = 1\n"}, expect=(2,),
         culprit=["network.hidden_layers"]),
    dict(id="duration-1e9", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": "[sim]\nduration = 1e9\n"},
         expect=(2,), culprit=["sim.duration", "LBDNN_MAX_STEPS"]),
    dict(id="duration-1e5-small-machine", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], env={"LBDNN_MEMORY_LIMIT": "2G"},
         files={"c.toml": "[sim]\nduration = 1e5\n"}, expect=(2,), culprit=["sim.duration", "logs"]),
    dict(id="dt-1e-9", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": "[sim]\ndt = 1e-9\n"},
         expect=(2,), culprit=["sim.dt"]),
    dict(id="dt-1e-6-window-memory", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], env={"LBDNN_MEMORY_LIMIT": "4G"},
         files={"c.toml": "methods = [\"composite\"]\n[gains]\nbeta0 = 1.0\n[sim]\ndt = 1e-6\nduration = 2.0\n"},
         expect=(2,), culprit=["sim.dt", "excitation window"]),
    dict(id="test-count-1e9-int", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files={"c.toml": "[metrics]\ntest_count = 1000000000\n"}, expect=(2,), culprit=["metrics.test_count"]),
    dict(id="test-count-1e9-float", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files={"c.toml": "[metrics]\ntest_count = 1e9\n"}, expect=(2,), culprit=["metrics.test_count", "integer"]),
    dict(id="test-count-memory", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], env={"LBDNN_MEMORY_LIMIT": "500M"},
         files={"c.toml": "[metrics]\ntest_count = 900000\n"}, expect=(2,), culprit=["metrics.test_count"]),
    dict(id="substeps-1e9", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": "[sim]\nsubsteps = 1000000000\n"},
         expect=(2,), culprit=["sim.substeps", "LBDNN_MAX_SUBSTEPS"]),
    dict(id="horizon-1e6", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], files={"c.toml": "[mpc]\nhorizon = 1000000\n"},
         expect=(2,), culprit=["mpc.horizon", "LBDNN_MAX_HORIZON"]),
    dict(id="seeds-1e9", argv=SHORT + ["--seeds", "1000000000"], files={}, expect=(2,), culprit=["--seeds", "LBDNN_MAX_SEEDS"]),
    dict(id="seeds-1e9-float", argv=SHORT + ["--seeds", "1e9"], files={}, expect=(2,), culprit=["--seeds"]),
    dict(id="workers-1e6", argv=SHORT + ["--seeds", "2", "--workers", "1000000"], files={}, expect=(2,),
         culprit=["--workers", "LBDNN_MAX_WORKERS"]),
    dict(id="ablation-seeds-1e6", argv=["run", "ablation", "--seeds", "1000000", "--out", "{d}/out", "--no-progress"],
         files={}, expect=(2,), culprit=["--seeds"]),
    dict(id="outage-seeds-1e6", argv=["run", "outage", "--seeds", "1000000", "--out", "{d}/out", "--no-progress"],
         files={}, expect=(2,), culprit=["--seeds"]),
    dict(id="bad-max-env", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"], env={"LBDNN_MAX_STEPS": "lots"},
         files={"c.toml": "[sim]\nduration = 0.1\n"}, expect=(2,), culprit=["LBDNN_MAX_STEPS"]),
    dict(id="bad-memory-env", argv=SHORT, env={"LBDNN_MEMORY_LIMIT": "plenty"}, files={}, expect=(2,),
         culprit=["LBDNN_MEMORY_LIMIT"]),
    # ---------------------------------------------------------------- flags
    dict(id="flag-snr-nan", argv=SHORT + ["--snr-db", "nan"], files={}, expect=(2,), culprit=["sim.snr_db"]),
    dict(id="flag-snr-minus-inf", argv=SHORT + ["--snr-db=-inf"], files={}, expect=(2,), culprit=["sim.snr_db"]),
    dict(id="flag-seeds-0", argv=SHORT + ["--seeds", "0"], files={}, expect=(2,), culprit=["--seeds"]),
    dict(id="flag-seeds-negative", argv=SHORT + ["--seeds", "-3"], files={}, expect=(2,), culprit=["--seeds"]),
    dict(id="flag-methods-typo", argv=TL + ["--methods", "composit"], files={}, expect=(2,), culprit=["methods", "composite"]),
    dict(id="flag-methods-empty", argv=TL + ["--methods", ","], files={}, expect=(2,), culprit=["methods"]),
    dict(id="flag-duration-negative", argv=TL + ["--duration=-1"], files={}, expect=(2,), culprit=["sim.duration"]),
    dict(id="flag-duration-nan", argv=TL + ["--duration", "nan"], files={}, expect=(2,), culprit=["duration"]),
    dict(id="flag-duration-inf", argv=TL + ["--duration", "inf"], files={}, expect=(2,), culprit=["sim.duration"]),
    dict(id="flag-seed-negative", argv=SHORT + ["--seed=-1"], files={}, expect=(2,), culprit=["seed"]),
    dict(id="flag-integrator", argv=SHORT + ["--integrator", "rk5"], files={}, expect=(2,), culprit=["--integrator"]),
    dict(id="flag-preset", argv=SHORT + ["--preset", "fast"], files={}, expect=(2,), culprit=["--preset"]),
    dict(id="flag-workers-alone", argv=SHORT + ["--workers", "2"], files={}, expect=(2,), culprit=["--workers"]),
    dict(id="flag-unknown-target", argv=["run", "two-lnk", "--out", "{d}/out"], files={}, expect=(2,),
         culprit=["experiment", "two-link"]),
    dict(id="theta0-missing", argv=SHORT + ["--theta0-file", "{d}/none.txt"], files={}, expect=(2,),
         culprit=["network.theta0_file"]),
    dict(id="theta0-binary", argv=SHORT + ["--theta0-file", "{d}/t.txt"], files={"t.txt": bytes(range(256))},
         expect=(2,), culprit=["network.theta0_file"]),
    dict(id="theta0-nan", argv=SHORT[:-2] + ["--methods", "tracking", "--theta0-file", "{d}/t.txt"],
         files={"t.txt": "nan\n" * TWO_LINK_P}, expect=(2,), culprit=["network.theta0_file", "not finite"]),
    dict(id="theta0-length", argv=SHORT[:-2] + ["--methods", "tracking", "--theta0-file", "{d}/t.txt"],
         files={"t.txt": "0.1\n" * 5}, expect=(2,), culprit=["network.theta0_file", "157"]),
    dict(id="theta0-pickle-npy", argv=SHORT[:-2] + ["--methods", "tracking", "--theta0-file", "{d}/t.npy"],
         files={"t.npy": _npy(np.array([{"a": 1}], dtype=object))}, expect=(2,), culprit=["network.theta0_file"]),
    dict(id="test-points-nan", argv=SHORT[:-2] + ["--methods", "tracking", "--test-points-file", "{d}/p.csv"],
         files={"p.csv": "0.1,0.2,0.3,0.4\n0.1,nan,0.3,0.4\n"}, expect=(2,), culprit=["metrics.test_points_file", "not finite"]),
    dict(id="test-points-columns", argv=SHORT + ["--test-points-file", "{d}/p.txt"],
         files={"p.txt": "0.1 0.2 0.3\n"}, expect=(2,), culprit=["metrics.test_points_file", "4"]),
    dict(id="test-points-ragged", argv=SHORT + ["--test-points-file", "{d}/p.csv"],
         files={"p.csv": "0.1,0.2,0.3,0.4\n0.1,0.2\n"}, expect=(2,), culprit=["metrics.test_points_file"]),
    dict(id="test-points-truncated-npy", argv=SHORT + ["--test-points-file", "{d}/p.npy"],
         files={"p.npy": _npy(np.zeros((50, 4)))[:100]}, expect=(2,), culprit=["metrics.test_points_file"]),
    dict(id="test-points-folder", argv=SHORT + ["--test-points-file", "{d}/p"], files={"p": _folder("p")},
         expect=(2,), culprit=["metrics.test_points_file"]),
    # ---------------------------------------------------------------- output paths
    dict(id="out-is-a-file", argv=TL[:-2] + ["--out", "{d}/f", "--duration", "0.1", "--methods", "pd"],
         files={"f": "x"}, expect=(2,), culprit=["--out", "not a folder"]),
    dict(id="out-under-a-file", argv=TL[:-2] + ["--out", "{d}/f/sub", "--duration", "0.1", "--methods", "pd"],
         files={"f": "x"}, expect=(2,), culprit=["--out", "f"]),
    dict(id="out-is-a-fifo", argv=TL[:-2] + ["--out", "{d}/q", "--duration", "0.1", "--methods", "pd"],
         files={"q": _fifo("q")}, expect=(2,), culprit=["--out"]),
    dict(id="out-in-proc", argv=TL[:-2] + ["--out", "/proc/lbdnn-hostile-out", "--duration", "0.1", "--methods", "pd"],
         files={}, expect=(2,), culprit=["--out", "/proc/lbdnn-hostile-out"]),
    dict(id="out-under-a-device", argv=TL[:-2] + ["--out", "/dev/null/out", "--duration", "0.1", "--methods", "pd"],
         files={}, expect=(2,), culprit=["--out", "/dev/null"]),
    dict(id="out-lock-is-a-folder", argv=SHORT, files={"out/.lbdnn.lock": _folder("out/.lbdnn.lock")},
         expect=(2,), culprit=[".lbdnn.lock"]),
    dict(id="out-metrics-is-a-folder", argv=SHORT, files={"out/metrics.json": _folder("out/metrics.json")},
         expect=(1, 2), culprit=["metrics.json"]),
    dict(id="sweep-out-is-a-file", argv=["sweep", "{d}/s.toml", "--out", "{d}/f", "--workers", "0"],
         files={"f": "x", "s.toml": _grid(2)}, expect=(2,), culprit=["--out"]),
    dict(id="bench-json-fifo", argv=["bench", "--quick", "--json", "{d}/q"], files={"q": _fifo("q")}, expect=(2,),
         culprit=["--json", "FIFO"]),
    dict(id="bench-json-folder", argv=["bench", "--quick", "--json", "{d}/j"], files={"j": _folder("j")},
         expect=(2,), culprit=["--json", "folder"]),
    dict(id="bench-json-under-file", argv=["bench", "--quick", "--json", "{d}/f/b.json"], files={"f": "x"},
         expect=(2,), culprit=["--json"]),
    dict(id="plot-out-is-a-file", argv=["plot", "{d}/run", "--out", "{d}/f"],
         files={**_saved_run(b"not a zip"), "f": "x"}, expect=(2,), culprit=["--out", "not a folder"]),
    # ---------------------------------------------------------------- plants
    dict(id="plant-f-wrong-shape", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom("        return ops.vector([0.0, 0.0, 0.0]), ops.matrix([[1.0, 0.0], [0.0, 1.0]])"),
         expect=(2,), culprit=["plant", "f with n = 2", "(3,)"]),
    dict(id="plant-g-wrong-shape", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom("        return ops.vector([0.0, 0.0]), np.ones((3, 2))"), expect=(2,), culprit=["plant", "g of shape"]),
    dict(id="plant-f-nan", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom("        return ops.vector([np.nan, 0.0]), ops.matrix([[1.0, 0.0], [0.0, 1.0]])"),
         expect=(2,), culprit=["plant", "not finite"]),
    dict(id="plant-raises", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom("        raise ZeroDivisionError('oops')"), expect=(2,), culprit=["plant", "ZeroDivisionError"]),
    dict(id="plant-syntax-error", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom(plant_src="def broken(:\n"), expect=(2,), culprit=["plant", "SyntaxError"]),
    dict(id="plant-recursion-on-import", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom(plant_src="def f(): return f()\nf()\n"), expect=(2,), culprit=["plant", "RecursionError"]),
    dict(id="plant-not-a-plant", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom(plant_src="class P:\n    pass\n"), expect=(2,), culprit=["plant", "subclass"]),
    dict(id="plant-n-zero", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom(plant_src=_plant(GOOD_F, n=0)), expect=(2,), culprit=["plant", "n must be a positive integer"]),
    dict(id="plant-file-missing", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files={k: v for k, v in _custom(GOOD_F).items() if k != "plant.py"}, expect=(2,), culprit=["plant", "no such file"]),
    dict(id="plant-module-missing", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files={"ref.py": REFERENCE, "c.toml": 'experiment = "custom"\nplant = "no_such_module_xyz:P"\n'
                'reference = "ref.py:R"\nx0 = [0.0, 0.0]\nxd0 = [0.0, 0.0]\n'}, expect=(2,),
         culprit=["plant", "no_such_module_xyz"]),
    dict(id="reference-wrong-n", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom(GOOD_F, ref=REFERENCE.replace("n = 2", "n = 3")), expect=(2,), culprit=["reference", "n = 3"]),
    dict(id="plant-numpy-only-mpc", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files=_custom("        x = np.asarray(x, dtype=float)\n        return np.array([-np.sin(x[0]), -x[1]]), np.eye(2)",
                       methods='["pd", "mpc"]'),
         expect=(1,), culprit=["mpc", "failed"], outputs=["metrics.json", "pd.npz", "table.md"]),
    # ---------------------------------------------------------------- sweeps
    dict(id="sweep-grid-1e6", argv=SWEEP, files={"s.toml": '[base]\nmethods = ["pd"]\n[grid]\nseed = [' +
         ", ".join(map(str, range(1000))) + ']\n"sim.duration" = [' + ", ".join(f"{i + 1}.0" for i in range(1000)) + "]\n"},
         expect=(2,), culprit=["grid", "LBDNN_MAX_RUNS"]),
    dict(id="sweep-max-runs", argv=SWEEP, env={"LBDNN_MAX_RUNS": "3"}, files={"s.toml": _grid(4)}, expect=(2,),
         culprit=["grid", "LBDNN_MAX_RUNS"]),
    dict(id="sweep-memory", argv=SWEEP, env={"LBDNN_MEMORY_LIMIT": "4G"},
         files={"s.toml": '[base]\nmethods = ["composite"]\nnetwork = { neurons = 100 }\n[grid]\nseed = [0]\n'},
         expect=(2,), culprit=["network.neurons"]),
    dict(id="sweep-unknown-table", argv=SWEEP, files={"s.toml": "[bases]\nseed = 1\n"}, expect=(2,), culprit=["bases"]),
    dict(id="sweep-grid-not-list", argv=SWEEP, files={"s.toml": "[grid]\nseed = 3\n"}, expect=(2,), culprit=["grid.seed"]),
    dict(id="sweep-grid-bad-path", argv=SWEEP, files={"s.toml": '[grid]\n"sim..dt" = [0.01]\n'}, expect=(2,),
         culprit=["sim..dt"]),
    dict(id="sweep-runs-empty", argv=SWEEP, files={"s.toml": "runs = []\n"}, expect=(2,), culprit=["runs"]),
    dict(id="sweep-binary", argv=SWEEP, files={"s.toml": b"\x00\x01\x02\xff" * 100}, expect=(2,), culprit=["s.toml"]),
    dict(id="sweep-bad-value", argv=SWEEP, files={"s.toml": '[grid]\n"sim.snr_db" = [50.0, "-inf"]\n'}, expect=(2,),
         culprit=["sim.snr_db"]),
    dict(id="sweep-seeds-flag", argv=SWEEP + ["--seeds", "3"], files={"s.toml": _grid(2)}, expect=(2,), culprit=["--seeds"]),
    dict(id="sweep-no-out", argv=["sweep", "{d}/s.toml"], files={"s.toml": _grid(2)}, expect=(2,), culprit=["--out"]),
    dict(id="sweep-plant-relative-missing", argv=SWEEP,
         files={"s.toml": '[base]\nexperiment = "custom"\nplant = "nowhere/plant.py:P"\nreference = "ref.py:R"\n'
                          'x0 = [0.0, 0.0]\nxd0 = [0.0, 0.0]\n', "ref.py": REFERENCE}, expect=(2,),
         culprit=["plant", "nowhere/plant.py"]),
    # ---------------------------------------------------------------- saved runs (plot)
    dict(id="plot-truncated-npz", argv=["plot", "{d}/run", "--out", "{d}/out"], files=_saved_run(b"PK\x03\x04trunc"),
         expect=(2,), culprit=["pd.npz", "truncated"]),
    dict(id="plot-no-metrics", argv=["plot", "{d}/run", "--out", "{d}/out"], files={"run/x": "1"}, expect=(2,),
         culprit=["metrics.json"]),
    dict(id="plot-metrics-nested", argv=["plot", "{d}/run", "--out", "{d}/out"],
         files={"run/metrics.json": "[" * 100_000 + "]" * 100_000}, expect=(2,), culprit=["metrics.json"]),
    dict(id="plot-metrics-not-utf8", argv=["plot", "{d}/run", "--out", "{d}/out"], files={"run/metrics.json": b"{\xff}"},
         expect=(2,), culprit=["metrics.json"]),
    dict(id="plot-metrics-not-a-run", argv=["plot", "{d}/run", "--out", "{d}/out"], files={"run/metrics.json": "[1, 2]"},
         expect=(2,), culprit=["metrics.json"]),
    # ---------------------------------------------------------------- the test points and their seed
    dict(id="metrics-test-seed-negative", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files={"c.toml": 'methods = ["pd"]\n[sim]\nduration = 0.2\n[metrics]\ntest_seed = -5\n'}, expect=(2,),
         culprit=["metrics.test_seed"]),
    dict(id="metrics-test-half-width-1e308", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files={"c.toml": 'methods = ["pd"]\n[sim]\nduration = 0.2\n[metrics]\ntest_half_width = 1e308\n'},
         expect=(2,), culprit=["metrics.test_half_width"]),
    dict(id="metrics-test-half-width-1e200", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files={"c.toml": 'methods = ["composite"]\n[sim]\nduration = 0.2\n[metrics]\ntest_half_width = 1e200\n'},
         expect=(2,), culprit=["test_points", "not finite", "metrics.test_half_width"]),
    # ---------------------------------------------------------------- custom references that return the wrong thing
    dict(id="reference-returns-two-values", argv=RUN + ["{d}/c.toml", "--out", "{d}/out"],
         files=_custom(GOOD_F, ref=REFERENCE.replace(
             "        return (np.array([np.sin(t), 0.0]), np.array([np.cos(t), 0.0]), np.array([-np.sin(t), 0.0]))",
             "        return (np.zeros(2), np.zeros(2))")),
         expect=(2,), culprit=["reference", "must return (x_d, ẋ_d, ẍ_d)"]),
    dict(id="reference-nan-late-with-noise", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files=_custom(GOOD_F, ref=REFERENCE.replace(
             "        return (np.array([np.sin(t), 0.0]),",
             "        v = np.nan if t > 0.1 else 0.0\n        return (np.array([np.sin(t), v]),")),
         expect=(2,), culprit=["reference", "not finite at t = 0.1"]),
    # ---------------------------------------------------------------- the bench's arguments
    dict(id="bench-json-empty-path", argv=["bench", "--quick", "--cases", "two-link-5x5", "--json", ""], files={},
         expect=(2,), culprit=["--json", "empty"]),
    dict(id="bench-cases-one-typo", argv=["bench", "--quick", "--cases", "two-link-5x5,nope"], files={},
         expect=(2,), culprit=["--cases", "nope is not a case"]),
    # ---------------------------------------------------------------- a run shorter than its figure's zoom
    dict(id="run-shorter-than-the-zoom", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files={"c.toml": 'methods = ["pd"]\n[sim]\nduration = 0.02\n'}, expect=(0,), culprit=[],
         outputs=["metrics.json", "table.md", "figure1.png"]),
    # ---------------------------------------------------------------- runs that fail
    dict(id="divergence-no-warnings", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files={"c.toml": 'methods = ["composite", "pd"]\n[sim]\nduration = 0.2\ndivergence_bound = 1e-3\n'},
         expect=(1,), culprit=["diverged", "composite", "pd"], outputs=["metrics.json", "table.md"]),
    dict(id="divergence-overflow", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files={"c.toml": 'methods = ["pd"]\n[gains]\nalpha1 = 1e150\nk_r = 1e150\n[sim]\nduration = 0.2\n'
                          'divergence_bound = 1e300\n'}, expect=(1,), culprit=["pd"], outputs=["metrics.json"]),
    # ---------------------------------------------------------------- a second probe's holes
    dict(id="mpc-jit-flags-shell", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files={"c.toml": 'methods = ["mpc"]\n[mpc]\njit = true\njit_flags = ["-O1 ; touch pwned ;"]\n'
                          '[sim]\nduration = 0.05\n'}, expect=(0,),     # each flag one quoted word: gcc refuses
         culprit=["NMPC jit compilation failed", "'-O1 ; touch pwned ;'"], outputs=["metrics.json"]),   # it, no shell runs it
    dict(id="lock-file-is-a-symlink", argv=RUN + ["two-link", "--methods", "pd", "--duration", "0.05", "--out",
                                                   "{d}/out", "--no-progress"],
         files={"victim.txt": "data\n", "out": _lock_link("victim.txt")}, expect=(2,),
         culprit=[".lbdnn.lock", "symbolic link"]),
    dict(id="mujoco-timestep-1e-12", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files={"c.toml": PANDA.format(ts="1e-12")}, expect=(2,), culprit=["robot.mujoco.timestep", "LBDNN_MAX_SUBSTEPS"]),
    dict(id="mujoco-timestep-not-dividing", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files={"c.toml": PANDA.format(ts="0.003")}, expect=(2,), culprit=["robot.mujoco.timestep", "whole MuJoCo steps"]),
    dict(id="dask-address-without-port", argv=RUN + ["two-link", "--methods", "pd", "--duration", "0.05", "--seeds",
                                                      "2", "--dask", "foo", "--out", "{d}/out", "--no-progress"],
         files={}, expect=(2,), culprit=["--dask", "'foo' is not a scheduler address"]),
    dict(id="dask-address-empty", argv=RUN + ["two-link", "--methods", "pd", "--duration", "0.05", "--seeds", "2",
                                               "--dask", "", "--out", "{d}/out", "--no-progress"],
         files={}, expect=(2,), culprit=["--dask", "must be 'local' or a scheduler address"]),
    dict(id="init-range-1e308", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files={"c.toml": 'methods = ["tracking"]\n[network]\ninit_range = 1e308\n[sim]\nduration = 0.05\n'},
         expect=(2,), culprit=["network.init_range", "must be ≤ 1e+300"]),
    dict(id="uuv-z-rate-nan", argv=RUN + ["{d}/c.toml", "--out", "{d}/out", "--no-progress"],
         files={"c.toml": 'experiment = "uuv"\nmethods = ["pd"]\nreference_z_rate = nan\n[sim]\nduration = 0.05\n'
                          'feedback_loss = []\n'},
         expect=(2,), culprit=["reference_z_rate", "must be finite"]),
    dict(id="sweep-ablation-one-seed", argv=["sweep", "--ablation", "--seeds", "1", "--out", "{d}/out", "--no-progress"],
         files={}, expect=(2,), culprit=["--seeds", "at least 2 seeds"]),   # it ran, its Wilcoxon test "N/A"
    dict(id="plot-sweep-without-runs", argv=["plot", "{d}/s", "--out", "{d}/out"],
         files={"s/sweep.json": '{"runs": []}'}, expect=(2,), culprit=["sweep.json", "without its runs/ folder"]),
]
