"""The CLI end to end on a short run, and its exit codes."""
import json

import numpy as np
import pytest

from lbdnn.cli import main
from lbdnn.results import SimulationResult


def test_run_two_link_short(tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["run", "two-link", "--seed", "2", "--methods", "composite,tracking,observer,pd",
               "--duration", "2", "--out", str(out), "--no-progress"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["experiment"] == "two-link" and m["seed"] == 2
    assert m["config"]["sim"]["duration"] == 2.0 and m["config"]["gains"]["alpha3"] == 20.0
    assert set(m["methods"]) == {"composite", "tracking", "observer", "pd"}
    for k in ("e_rms_deg", "u_rms", "f_err_traj", "f_err_test"):
        assert isinstance(m["methods"]["composite"][k], float)
    assert m["methods"]["observer"]["f_err_test"] is None
    assert m["methods"]["pd"]["f_err_traj"] is None and m["methods"]["pd"]["f_err_test"] is None
    table = (out / "table.md").read_text()
    # a 2 s run is not the paper's experiment: no paper column, the change named
    assert "Composite" in table and "0.308" not in table and "`sim.duration = 2.0`" in table
    assert table in capsys.readouterr().out
    for f in ("figure1.png", "figure1.pdf", "composite.npz"):
        assert (out / f).stat().st_size > 1000
    assert (out / "figure1.png").read_bytes()[:4] == b"\x89PNG"
    res = SimulationResult.from_npz(out / "composite.npz")
    assert res.method == "composite" and res.u.shape == (200, 2)
    df = res.to_dataframe()
    assert list(df.columns[:3]) == ["t", "x1", "x2"] and len(df) == 200


def test_reproduction_options(tmp_path):
    """Euler integrator, noise off, θ̂(0) and test points from files (SPEC §10)."""
    theta0 = np.random.default_rng(0).uniform(-0.5, 0.5, 157)
    (tmp_path / "theta0.txt").write_text("\n".join(f"{v:.17g}" for v in theta0))
    pts = np.random.default_rng(1).uniform(-0.25, 0.25, (7, 4))
    np.save(tmp_path / "pts.npy", pts)
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'experiment = "two-link"\nmethods = ["composite"]\n[sim]\nduration = 1.0\nintegrator = "euler"\n'
                   f'noise = false\n[network]\ntheta0_file = "{tmp_path / "theta0.txt"}"\n'
                   f'[metrics]\ntest_points_file = "{tmp_path / "pts.npy"}"\n')
    out = tmp_path / "o"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["config"]["sim"]["integrator"] == "euler" and m["config"]["sim"]["noise"] is False
    res = SimulationResult.from_npz(out / "composite.npz")
    assert res.test_err is not None
    # noise off + same θ̂(0) file → bit-identical reruns
    out2 = tmp_path / "o2"
    assert main(["run", str(cfg), "--out", str(out2), "--no-progress"]) == 0
    np.testing.assert_array_equal(res.u, SimulationResult.from_npz(out2 / "composite.npz").u)


@pytest.mark.parametrize("argv,msg", [
    (["run", "two-link", "--methods", "composit"], "methods: unknown method"),
    (["run", "two-lnk"], "experiment: must be one of"),
    (["run", "two-link", "--duration", "-1"], "sim.duration"),
    (["run", "two-link", "--theta0-file", "/nope"], "network.theta0_file"),
])
def test_bad_usage_exits_2_without_traceback(argv, msg, capsys):
    assert main(argv + ["--no-progress"]) == 2
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err


def test_wrong_length_theta0_file(tmp_path, capsys):
    f = tmp_path / "t.txt"
    f.write_text("0.1\n0.2\n")
    assert main(["run", "two-link", "--theta0-file", str(f), "--duration", "0.1", "--no-progress",
                 "--out", str(tmp_path / "o")]) == 2
    assert "network.theta0_file: holds 2 values; the network has p = 157" in capsys.readouterr().err


def test_diverged_run_exits_1_and_is_marked(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('experiment = "two-link"\nmethods = ["pd"]\n[sim]\nduration = 1.0\ndivergence_bound = 1.5\n')
    out = tmp_path / "o"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 1
    m = json.loads((out / "metrics.json").read_text())["methods"]["pd"]
    assert m["diverged"] is True and m["e_rms_deg"] is None
    assert "diverged at t = " in m["error"] and "exceeds the bound 1.5" in m["error"]
    assert "diverged" in (out / "table.md").read_text()


def test_run_seeds_uses_sweep_engine_and_resumes(tmp_path, capsys):
    out = tmp_path / "s"
    argv = ["run", "two-link", "--seeds", "2", "--duration", "0.5", "--methods", "pd,observer", "--workers", "0",
            "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    files = sorted((out / "runs").glob("*.json"))
    assert len(files) == 4
    mtimes = [f.stat().st_mtime_ns for f in files]
    assert main(argv) == 0   # nothing recomputed
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    m = json.loads((out / "metrics.json").read_text())
    assert m["runs_done"] == 4 and "±" in (out / "table.md").read_text()


def test_run_ablation_small(tmp_path):
    out = tmp_path / "a"
    assert main(["run", "ablation", "--seeds", "2", "--duration", "0.3", "--workers", "0", "--out", str(out),
                 "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["runs_done"] == m["runs_expected"] == 24
    assert "% decrease" in (out / "table.md").read_text() and (out / "ablation.png").exists()
    assert main(["run", "ablation", "--preset", "published", "--out", str(out), "--no-progress"]) == 2
