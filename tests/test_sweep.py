"""Sweeps: grid expansion, kill-and-resume, Dask = process pool bit for bit, corrupt files recomputed."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lbdnn.cli import main
from lbdnn.errors import SettingsError
from lbdnn.experiments.sweeps import expand, load_sweep, run_sweep
from lbdnn.sweep import canonical_json, read_record, run_path, sha256_hex

LBDNN = str(Path(sys.executable).parent / "lbdnn")


def _toml(path, duration, seeds, neurons=(3,), methods=('["composite"]', '["tracking"]')):
    path.write_text(f"""
[base]
experiment = "two-link"
sim = {{ duration = {duration} }}
network = {{ hidden_layers = 3 }}

[grid]
"network.neurons" = {list(neurons)}
seed = {list(seeds)}
methods = [{", ".join(methods)}]
""")
    return path


def _alive_in_group(pgid):
    """Processes of a process group that are still running (zombies awaiting a reaper do not count)."""
    if not os.path.isdir("/proc"):
        try:
            os.killpg(pgid, 0)
            return [pgid]
        except ProcessLookupError:
            return []
    alive = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            if int(fields[2]) == pgid and fields[0] != "Z":
                alive.append(int(d))
    return alive


def _files(out):
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in (out / "runs").iterdir()}


def test_expand_grid_runs_and_split():
    spec = {"base": {"sim": {"duration": 1.0}, "methods": ["composite", "tracking"]},
            "grid": {"gains.alpha3": [10, 20], "seed": [0, 1]}}
    runs = expand(spec)
    assert len(runs) == 2 * 2 * 2                      # α3 × seed × (split) method
    assert {r.method for r in runs} == {"composite", "tracking"}
    assert all(r.settings["methods"] == [r.method] for r in runs)
    assert all(r.key == sha256_hex(canonical_json(r.settings)) for r in runs)
    assert len({r.key for r in runs}) == 8
    assert {r.settings["gains"]["alpha3"] for r in runs} == {10.0, 20.0}
    # the same run asked twice is one run; keys do not depend on how it was asked for
    again = expand({"base": {"sim": {"duration": 1.0}},
                    "runs": [{"gains": {"alpha3": 10.0}, "seed": 1, "methods": ["tracking"]}] * 2})
    assert len(again) == 1 and again[0].key in {r.key for r in runs}
    with pytest.raises(SettingsError, match=r"gains.alpha9: unknown setting.*sweep point: gains.alpha9 = 1"):
        expand({"grid": {"gains.alpha9": [1]}})
    with pytest.raises(SettingsError, match="grid.seed"):
        expand({"grid": {"seed": 3}})
    with pytest.raises(SettingsError, match="unknown sweep table"):
        expand({"bsae": {}})


def test_killed_sweep_resumes_without_recomputing(tmp_path):
    """SIGKILL the sweep mid-run; the rerun computes exactly the runs that had not finished."""
    cfg = _toml(tmp_path / "s.toml", duration=40.0, seeds=range(5))   # runs long enough to be killed mid-way
    expected = {r.key for r in load_sweep(cfg)}
    assert len(expected) == 10
    out = tmp_path / "out"
    proc = subprocess.Popen([LBDNN, "sweep", str(cfg), "--workers", "2", "--out", str(out), "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 300             # on a cold cache the workers compile the kernels first
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "runs").is_dir() and any((out / "runs").glob("*.json")):
                break
            time.sleep(0.005)
        assert proc.poll() is None, "the sweep finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        # its worker processes notice and exit instead of lingering as orphans
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and _alive_in_group(proc.pid):
            time.sleep(0.1)
        left = _alive_in_group(proc.pid)
        for pid in left:
            os.kill(pid, signal.SIGKILL)
        assert not left, "worker processes outlived the killed sweep"
    finally:
        if proc.poll() is None:
            proc.kill()
    before = {n: v for n, v in _files(out).items() if n.endswith(".json")}
    done = {n[:-5] for n in before}
    assert done and done < expected
    assert all(read_record(out / "runs" / n) for n in before)    # what finished is complete
    summary = run_sweep(load_sweep(cfg), out, workers=2, progress=False, echo=lambda *a: None)
    assert set(summary["reused"]) == done
    assert set(summary["computed"]) == expected - done         # none recomputed, none missing
    assert len(summary["computed"]) + len(summary["reused"]) == len(expected)
    assert not summary["failed"]
    after = _files(out)
    # every run exactly once (its record and its time series), no temp files
    assert set(after) == {f"{k}.json" for k in expected} | {f"{k}.npz" for k in expected}
    for n, v in before.items():
        assert after[n] == v                                     # untouched: same mtime, same bytes
    # a third run has nothing to do
    third = run_sweep(load_sweep(cfg), out, workers=2, progress=False, echo=lambda *a: None)
    assert third["computed"] == [] and len(third["reused"]) == 10
    m = json.loads((out / "metrics.json").read_text())
    assert m["runs_done"] == 10 and len(m["groups"]) == 2
    for g in m["groups"]:
        assert g["seeds"] == [0, 1, 2, 3, 4]
        e = g["metrics"]["e_rms_deg"]
        assert e["n"] == 5 and e["ci95"][0] < e["mean"] < e["ci95"][1]
    assert "±" in (out / "table.md").read_text()


def test_dask_local_cluster_matches_process_pool(tmp_path):
    import distributed  # noqa: F401 - in the test extra: a missing install fails here rather than skipping
    runs = expand({"base": {"sim": {"duration": 1.0}, "network": {"hidden_layers": 3, "neurons": 3},
                            "methods": ["composite", "tracking"]}, "grid": {"seed": [0, 1]}})
    a = run_sweep(runs, tmp_path / "pool", workers=2, progress=False, echo=lambda *a: None)
    b = run_sweep(runs, tmp_path / "dask", workers=2, dask="local", progress=False, echo=lambda *a: None)
    c = run_sweep(runs, tmp_path / "serial", workers=0, progress=False, echo=lambda *a: None)
    assert len(a["computed"]) == len(b["computed"]) == len(c["computed"]) == 4
    for r in runs:
        ra, rb, rc = (read_record(run_path(tmp_path / d, r.key), r) for d in ("pool", "dask", "serial"))
        assert ra["metrics"] == rb["metrics"] == rc["metrics"]    # bit for bit: JSON floats round-trip exactly
        assert ra["metrics"]["e_rms_deg"] > 0
    assert (json.loads((tmp_path / "pool" / "metrics.json").read_text())["groups"]
            == json.loads((tmp_path / "dask" / "metrics.json").read_text())["groups"])


def test_corrupt_or_partial_result_is_recomputed(tmp_path):
    runs = expand({"base": {"sim": {"duration": 0.5}, "network": {"hidden_layers": 3, "neurons": 3},
                            "methods": ["tracking"]}, "grid": {"seed": [0, 1, 2, 3]}})
    out = tmp_path / "o"
    first = run_sweep(runs, out, workers=0, progress=False, echo=lambda *a: None)
    assert len(first["computed"]) == 4
    good = {r.key: read_record(run_path(out, r.key), r) for r in runs}
    k0, k1, k2, k3 = (r.key for r in runs)
    p0, p1, p2 = run_path(out, k0), run_path(out, k1), run_path(out, k2)
    p0.write_bytes(p0.read_bytes()[: len(p0.read_bytes()) // 2])          # partial
    rec = json.loads(p1.read_text())
    rec["metrics"]["e_rms_deg"] *= 1.0 + 1e-12                           # tampered, still valid JSON
    p1.write_text(json.dumps(rec))
    p2.write_text(run_path(out, k3).read_text())                         # another run's (intact) result
    (out / "runs" / f".{k3}.json.abc.tmp").write_text("{")               # a write cut short
    assert read_record(p0) is None and read_record(p1) is None and read_record(p2, runs[2]) is None
    msgs = []
    second = run_sweep(runs, out, workers=0, progress=False, echo=msgs.append)
    assert set(second["recomputed_corrupt"]) == {k0, k1, k2} == set(second["computed"])
    assert second["reused"] == [k3]
    assert "3 unreadable" in msgs[0]
    for r in runs:
        assert read_record(run_path(out, r.key), r)["metrics"] == good[r.key]["metrics"]
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted([f"{k}.json" for k in good]
                                                                      + [f"{k}.npz" for k in good])


def test_cli_sweep_errors_and_ablation_small(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[grid]\n"gains.alpha3" = [-1.0]\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "gains.alpha3" in capsys.readouterr().err
    from lbdnn.experiments.ablation import run_ablation

    s = run_ablation(tmp_path / "abl", seeds=2, duration=1.0, workers=0, progress=False,
                     echo=lambda *a: None, architectures=((3, 3),))
    assert len(s["computed"]) == 4 and not s["failed"]
    table = (tmp_path / "abl" / "table.md").read_text()
    assert "% decrease" in table and "Wilcoxon" in table and "0.731" in table   # paper's (3,3) tracking e
    m = json.loads((tmp_path / "abl" / "metrics.json").read_text())
    e = m["ablation"]["3x3"]
    assert e["methods"]["composite"]["e_rms_deg"]["n"] == 2 and e["wilcoxon"]["e_rms_deg"]["n_pairs"] == 2
    assert m["settings"]["steady_start"] == 0.5
    assert (tmp_path / "abl" / "ablation.png").read_bytes()[:4] == b"\x89PNG"


def test_failed_run_is_reported_not_written_and_retried(tmp_path, monkeypatch):
    import lbdnn.experiments.sweeps as sw

    runs = expand({"base": {"sim": {"duration": 0.5}, "network": {"hidden_layers": 3, "neurons": 3},
                            "methods": ["tracking"]}, "grid": {"seed": [0, 1]}})
    real = sw.execute_run

    def flaky(settings, sources=None):
        if settings["seed"] == 1:
            raise RuntimeError("boom")
        return real(settings, sources)

    monkeypatch.setattr(sw, "execute_run", flaky)
    s = run_sweep(runs, tmp_path, workers=0, progress=False, echo=lambda *a: None)
    assert list(s["failed"]) == [runs[1].key] and "boom" in s["failed"][runs[1].key]
    assert not run_path(tmp_path, runs[1].key).exists() and read_record(run_path(tmp_path, runs[0].key))
    assert json.loads((tmp_path / "metrics.json").read_text())["runs_done"] == 1
    monkeypatch.setattr(sw, "execute_run", real)
    s = run_sweep(runs, tmp_path, workers=0, progress=False, echo=lambda *a: None)
    assert s["computed"] == [runs[1].key] and s["reused"] == [runs[0].key] and not s["failed"]


def test_runs_start_longest_first_and_the_results_do_not_depend_on_it(tmp_path, monkeypatch):
    """Pending runs go to the workers in decreasing estimated work (:func:`lbdnn.limits.estimate_work`), so a
    long run never starts last while the other workers idle; the records are those of the sweep's order."""
    import lbdnn.experiments.sweeps as sw
    from lbdnn.limits import estimate_work

    runs = expand({"base": {"sim": {"duration": 0.2}}, "runs": [{"network": {"hidden_layers": 2, "neurons": k}}
                                                                  for k in (3, 6)],
                   "grid": {"methods": [["pd"], ["tracking"], ["composite"]], "seed": [0]}})
    order, real = [], sw.execute_run

    def spy(settings, sources=None):
        order.append((settings["network"]["neurons"], settings["methods"][0]))
        return real(settings, sources)

    monkeypatch.setattr(sw, "execute_run", spy)
    s = run_sweep(runs, tmp_path, workers=0, progress=False, echo=lambda *a: None)
    assert order[:2] == [(6, "composite"), (3, "composite")] and order[-1][1] == "pd"
    work = [estimate_work(r.settings) for r in runs]
    assert sorted(work, reverse=True) == [work[[(r.settings["network"]["neurons"], r.method) for r in runs].index(o)]
                                          for o in order]
    assert set(s["computed"]) == {r.key for r in runs} and not s["failed"]


@pytest.mark.parametrize("told", [True, False])
def test_pool_workers_tell_of_compiling_as_their_parent_does(told):
    """A sweep's workers print the compile notice when the parent would (the CLI without --no-progress)."""
    code = ("import os, lbdnn.jit as j, lbdnn.sweep as s; j.compile_notice = j.print_compile_notice if "
            f"{told} else None; told = s._parent_notices(); j.compile_notice = None; "
            "s._worker_init(os.getppid(), told); print(j.compile_notice is j.print_compile_notice)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert out.stdout.split() == [str(told)]


def test_the_errors_come_back_from_a_worker_process_as_themselves():
    """A process pool pickles a run's exception in the worker and unpickles it in the sweep's process: the
    errors whose constructors take several arguments did not unpickle (a TypeError there breaks the pool,
    reported as dead workers) — a SettingsError a run raises, e.g. test points where f overflows."""
    import pickle

    from lbdnn.errors import DivergenceError, SettingsError, SingularInputMatrixError

    for exc in (SettingsError("test_points", "f is not finite"), DivergenceError(1.5, "‖u‖", 3e16, 1e6),
                SingularInputMatrixError(0.25, 1e17)):
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is type(exc) and str(back) == str(exc) and vars(back) == vars(exc)
