"""Issue 15's cases that need more than one process, a real deployment or a broken environment: two
sweeps into one folder, a killed sweep followed by another, a Dask scheduler and worker started by hand,
a script without the ``__main__`` guard, a full disk, a closed pipe, the Makefile's interpreter choice,
and what the atomic writer refuses."""
from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lbdnn.cli import main
from lbdnn.errors import SettingsError
from lbdnn.io import OutputError, atomic_write_json, check_output_file
from lbdnn.experiments.sweeps import load_sweep, run_sweep
from lbdnn.sweep import read_record, run_path

LBDNN = str(Path(sys.executable).parent / "lbdnn")
ROOT = Path(__file__).resolve().parents[1]


def _sweep_file(path, seeds, duration=1.0, method="pd"):
    path.write_text(f'[base]\nmethods = ["{method}"]\nsim = {{ duration = {duration} }}\n[grid]\nseed = {list(seeds)}\n'
                    f'"gains.k_r" = [4.0, 5.0]\n')
    return path


def _consistent(out: Path):
    """sweep.json, metrics.json and runs/ describe one sweep: every listed run done, intact, aggregated."""
    sweep = json.loads((out / "sweep.json").read_text())
    keys = [r["key"] for r in sweep["runs"]]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["runs_expected"] == len(keys) == metrics["runs_done"]
    assert sorted(k for g in metrics["groups"] for k in g["keys"]) == sorted(keys)
    for k in keys:
        assert read_record(run_path(out, k)) is not None
    assert not list(out.rglob("*.tmp"))
    return keys


def _wait_for(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def test_two_sweeps_into_one_folder(tmp_path):
    """A running sweep holds its folder: another writer is refused naming the folder and the holder, and with
    --wait runs once the holder lets go.  (The refusals are checked against holders that cannot finish
    first: timing a second process against a running sweep raced — a fast machine finished the sweep
    before the waiting process started.)"""
    from lbdnn.folder_lock import FolderBusyError, locked_folder

    a = _sweep_file(tmp_path / "a.toml", range(3), duration=3.0, method="composite")
    b = _sweep_file(tmp_path / "b.toml", range(10, 12), duration=0.5)
    out = tmp_path / "out"
    first = subprocess.Popen([LBDNN, "sweep", str(a), "--out", str(out), "--workers", "0", "--no-progress"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: str(first.pid) in (out / ".lbdnn.lock").read_text() if (out / ".lbdnn.lock").is_file()
                  else False, 60, "the first sweep to hold the folder")
        with pytest.raises(FolderBusyError, match=f"is being written by another lbdnn process \\(pid {first.pid}"):
            with locked_folder(out):        # in this process: microseconds after the sweep took the folder
                pass
        assert first.wait(300) == 0, first.stderr.read()
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    with locked_folder(out):                # this process holds the folder until the waiting sweep has said so
        refused = subprocess.run([LBDNN, "sweep", str(b), "--out", str(out), "--workers", "0", "--no-progress"],
                                 capture_output=True, text=True, timeout=120)
        assert refused.returncode == 1, refused.stderr
        assert f"{out} is being written by another lbdnn process (pid {os.getpid()}" in refused.stderr
        assert "Traceback" not in refused.stderr
        waited = subprocess.Popen([LBDNN, "sweep", str(b), "--out", str(out), "--workers", "0", "--no-progress",
                                   "--wait"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            said = []                           # its stderr up to the wait (readline blocks until a line)
            while not (said and "waiting for" in said[-1]) and (line := waited.stderr.readline()):
                said.append(line)
            assert said and said[-1].startswith(f"lbdnn: waiting for {out}, held by pid {os.getpid()}"), said
        except BaseException:
            waited.kill()
            raise
    assert waited.wait(300) == 0, waited.stderr.read()
    keys = _consistent(out)                                   # the last writer's sweep, whole
    assert set(keys) == {r.key for r in load_sweep(b)}
    assert len(list((out / "runs").glob("*.json"))) == 6 + 4  # both sweeps' runs kept, each once


def test_killed_sweep_then_another(tmp_path):
    """A complete 4-run sweep, then a 12-run one into the same folder killed mid-way: no aggregate of the first
    is left beside the second's sweep.json; a third, different sweep then leaves consistent files."""
    out = tmp_path / "out"
    small = _sweep_file(tmp_path / "small.toml", range(2), duration=0.5)
    assert main(["sweep", str(small), "--out", str(out), "--workers", "0", "--no-progress"]) == 0
    _consistent(out)
    # 100 s runs (≈ 0.2 s each): the kill must land mid-way, a few polls after the first result
    big = _sweep_file(tmp_path / "big.toml", range(100, 106), duration=100.0, method="composite")
    proc = subprocess.Popen([LBDNN, "sweep", str(big), "--out", str(out), "--workers", "0", "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    big_keys = {r.key for r in load_sweep(big)}
    try:
        _wait_for(lambda: any((out / "runs" / f"{k}.json").is_file() for k in big_keys), 300,
                  "the big sweep's first result")
        assert proc.poll() is None
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    sweep = json.loads((out / "sweep.json").read_text())
    assert {r["key"] for r in sweep["runs"]} == big_keys
    assert not (out / "metrics.json").exists() and not (out / "table.md").exists()   # no stale "6/6 done"
    other = _sweep_file(tmp_path / "other.toml", [100, 200], duration=0.5, method="composite")
    assert main(["sweep", str(other), "--out", str(out), "--workers", "0", "--no-progress"]) == 0
    keys = _consistent(out)
    assert set(keys) == {r.key for r in load_sweep(other)}


def test_run_seeds_removes_a_stale_aggregate(tmp_path, capsys):
    out = tmp_path / "out"
    (out).mkdir()
    (out / "metrics.json").write_text('{"runs_done": 6, "runs_expected": 6}')

    def boom(*a, **k):
        raise KeyboardInterrupt

    import lbdnn.sweep as sw

    real = sw._compute
    sw._compute = boom
    try:
        assert main(["run", "two-link", "--methods", "pd", "--duration", "0.2", "--seeds", "2", "--out", str(out),
                     "--no-progress", "--workers", "0"]) == 130
    finally:
        sw._compute = real
    assert not (out / "metrics.json").exists() and (out / "sweep.json").is_file()


# ----------------------------------------------------------------------------- plants in sweeps, Dask

PLANT = """from lbdnn.plants import Plant
from lbdnn.plants.ops import NUMPY
class P(Plant):
    n = 2
    m = 2
    name = "p"
    def dynamics(self, x, xd, ops=NUMPY):
        return ops.vector([{a} * x[0], -x[1]]), ops.matrix([[1.0, 0.0], [0.0, 1.0]])
"""
REF = """import numpy as np
from lbdnn.references import Reference
class R(Reference):
    n = 2
    def __call__(self, t):
        return np.array([np.sin(t), 0.0]), np.array([np.cos(t), 0.0]), np.array([-np.sin(t), 0.0])
"""


def _custom_sweep(folder: Path, a: float) -> Path:
    folder.mkdir(parents=True)
    (folder / "plant.py").write_text(PLANT.format(a=a))
    (folder / "ref.py").write_text(REF)
    path = folder / "s.toml"
    path.write_text('[base]\nexperiment = "custom"\nplant = "plant.py:P"\nreference = "ref.py:R"\n'
                    'x0 = [0.1, 0.0]\nxd0 = [0.0, 0.0]\nmethods = ["pd"]\nsim = { duration = 0.3 }\n'
                    '[grid]\nseed = [0, 1]\n')
    return path


def test_sweep_plant_path_is_relative_to_the_sweep_file_and_its_content_is_in_the_key(tmp_path, monkeypatch):
    s1 = _custom_sweep(tmp_path / "one", a=-1.0)
    s2 = _custom_sweep(tmp_path / "two", a=-3.0)            # same file names, other dynamics
    monkeypatch.chdir(tmp_path)                               # neither sweep file's folder
    r1, r2 = load_sweep(s1), load_sweep(s2)
    assert r1[0].settings["plant"] == f"{tmp_path / 'one' / 'plant.py'}:P"
    assert {r.key for r in r1}.isdisjoint(r.key for r in r2)
    out = tmp_path / "out"
    a = run_sweep(r1, out, workers=0, progress=False, echo=lambda *a: None)
    b = run_sweep(r2, out, workers=0, progress=False, echo=lambda *a: None)
    assert len(a["computed"]) == len(b["computed"]) == 2      # no result shared between the two plants
    e1 = read_record(run_path(out, r1[0].key))["metrics"]["e_rms"]
    e2 = read_record(run_path(out, r2[0].key))["metrics"]["e_rms"]
    assert e1 != e2
    # editing the plant file changes the key: the old result is not reused for the new dynamics
    (tmp_path / "one" / "plant.py").write_text(PLANT.format(a=-2.0))
    assert {r.key for r in load_sweep(s1)}.isdisjoint(r.key for r in r1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_custom_plant_sweep_on_a_separately_started_dask_cluster(tmp_path):
    """``dask scheduler`` and ``dask worker`` as separate processes on loopback, the worker in another
    working folder: a custom-plant sweep runs there and matches the in-process numbers."""
    import distributed  # noqa: F401 - in the test extra: a missing install fails here rather than skipping
    dask = str(Path(sys.executable).parent / "dask")
    sweep_file = _custom_sweep(tmp_path / "proj", a=-1.0)
    runs = load_sweep(sweep_file)
    port = _free_port()
    elsewhere = tmp_path / "worker-home"
    elsewhere.mkdir()
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = []
    try:
        procs.append(subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                       "--no-dashboard"], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, start_new_session=True))
        procs.append(subprocess.Popen([dask, "worker", f"tcp://127.0.0.1:{port}", "--host", "127.0.0.1",
                                       "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                                       "--local-directory", str(elsewhere)], cwd=elsewhere, env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        from distributed import Client

        deadline = time.monotonic() + 120
        while True:   # the worker registers with the scheduler
            try:
                with Client(f"tcp://127.0.0.1:{port}", timeout="5s") as c:
                    if c.scheduler_info()["workers"]:
                        break
            except OSError:
                pass
            assert time.monotonic() < deadline, "the Dask worker did not register"
            time.sleep(0.5)
        # the plant's folder is moved away: only the source inside the run can reach the worker
        moved = tmp_path / "moved"
        shutil.copytree(tmp_path / "proj", moved)
        shutil.rmtree(tmp_path / "proj")
        s = run_sweep(runs, tmp_path / "out-dask", dask=f"tcp://127.0.0.1:{port}", progress=False,
                      echo=lambda *a: None)
        assert not s["failed"], s["failed"]
        assert len(s["computed"]) == 2
        hosts = {read_record(run_path(tmp_path / "out-dask", r.key))["worker"]["pid"] for r in runs}
        assert os.getpid() not in hosts
    finally:
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    shutil.copytree(moved, tmp_path / "proj")                # back where the settings say, for the local oracle
    local = run_sweep(runs, tmp_path / "out-local", workers=0, progress=False, echo=lambda *a: None)
    for r in runs:
        assert (read_record(run_path(tmp_path / "out-dask", r.key))["metrics"]
                == read_record(run_path(tmp_path / "out-local", r.key))["metrics"])
    assert len(local["computed"]) == 2


def test_run_sweep_without_main_guard_explains_it(tmp_path):
    script = tmp_path / "my_sweep.py"
    script.write_text("from lbdnn.experiments.sweeps import expand, run_sweep\n"
                      "runs = expand({'base': {'methods': ['pd'], 'sim': {'duration': 0.1}}, 'grid': {'seed': [0, 1]}})\n"
                      f"run_sweep(runs, {str(tmp_path / 'out')!r}, workers=1, progress=False)\n")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert r.returncode != 0
    assert "BrokenProcessPool" in r.stderr and 'if __name__ == "__main__":' in r.stderr


# ----------------------------------------------------------------------------- output paths, disks, pipes

def test_atomic_writer_refuses_what_is_not_a_regular_file(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    (tmp_path / "dir").mkdir()
    for target, kind in ((fifo, "a FIFO"), (tmp_path / "dir", "a folder")):
        with pytest.raises(OutputError, match=kind):
            atomic_write_json(target, {"a": 1})
        with pytest.raises(SettingsError, match=kind):
            check_output_file(target, "--json")
    assert fifo.is_fifo() and (tmp_path / "dir").is_dir()      # left as they were
    with pytest.raises(SettingsError, match="a character device"):
        check_output_file("/dev/full", "--json")                # checked only: never written
    sock = socket.socket(socket.AF_UNIX)
    try:
        sock.bind(str(tmp_path / "s.sock"))
        with pytest.raises(OutputError, match="a socket"):
            atomic_write_json(tmp_path / "s.sock", {})
    finally:
        sock.close()
    atomic_write_json(tmp_path / "ok.json", {"a": 1})
    assert json.loads((tmp_path / "ok.json").read_text()) == {"a": 1}


def test_full_disk_during_the_run_exits_1_naming_the_file(tmp_path, monkeypatch, capsys):
    import lbdnn.io as lio

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(lio.os, "fsync", full)
    rc = main(["run", "two-link", "--methods", "pd", "--duration", "0.1", "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 1 and "No space left on device" in err and str(tmp_path / "o") in err and "Traceback" not in err
    assert not list((tmp_path / "o").glob(".*.tmp")) and not (tmp_path / "o" / "metrics.json").exists()


def test_closed_stdout_pipe(tmp_path):
    """``lbdnn run … | head -c 10``: the results are written, exit 1 with one line, no BrokenPipeError."""
    p = subprocess.Popen(f"{LBDNN} run two-link --methods pd --duration 0.2 --no-progress --out {tmp_path / 'o'} "
                         "| head -c 10 > /dev/null; exit ${PIPESTATUS[0]}", shell=True, executable="/bin/bash",
                         stderr=subprocess.PIPE, text=True)
    err = p.communicate(timeout=120)[1]
    assert p.returncode in (0, 1), err
    assert "Traceback" not in err and "BrokenPipeError" not in err and "Exception ignored" not in err
    assert (tmp_path / "o" / "metrics.json").is_file()


def test_csv_test_points(tmp_path):
    import numpy as np

    pts = np.random.default_rng(0).uniform(-0.25, 0.25, (6, 4))
    (tmp_path / "p.csv").write_text("# x1,x2,xd1,xd2\n" + "\n".join(",".join(f"{v:.17g}" for v in row) for row in pts))
    np.save(tmp_path / "p.npy", pts)
    from lbdnn.experiments import build_reference, preset
    from lbdnn.experiments.common import test_set

    base = preset("two-link")
    ref = build_reference(base)
    a = test_set(base.replace(metrics=base.metrics.__class__(test_points_file=str(tmp_path / "p.csv"))), ref)
    b = test_set(base.replace(metrics=base.metrics.__class__(test_points_file=str(tmp_path / "p.npy"))), ref)
    np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------------- the Makefile's interpreter

def _fake_python(folder: Path, name: str) -> None:
    folder.mkdir(exist_ok=True)
    (folder / name).write_text("#!/bin/sh\necho fake\n")
    (folder / name).chmod(0o755)


@pytest.mark.parametrize("present,chosen", [(["python3.12"], "python3.12"), (["python3.13", "python3.12"], "python3.12"),
                                            (["python3.13"], "python3.13"), ([], None)])
def test_makefile_picks_a_supported_python(tmp_path, present, chosen):
    make = shutil.which("make")
    assert make, "make is needed by `make test` itself"
    work = tmp_path / "w"
    work.mkdir()
    shutil.copy(ROOT / "Makefile", work / "Makefile")
    (work / "pyproject.toml").write_text("")
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    for name in present + ["python3.10"]:
        _fake_python(bin_, name)
    r = subprocess.run([make, "-n", "demo"], cwd=work, env={"PATH": str(bin_)}, capture_output=True, text=True,
                       timeout=30)
    if chosen is None:
        r = subprocess.run([make, "demo"], cwd=work, env={"PATH": str(bin_)}, capture_output=True, text=True, timeout=30)
        assert r.returncode != 0 and "3.11, 3.12 or 3.13" in r.stderr
    else:
        assert r.returncode == 0, r.stderr
        assert f"{bin_ / chosen} -m venv .venv" in r.stdout
