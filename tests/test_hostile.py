"""Hostile inputs, each run as its own ``lbdnn`` process (tests/hostile_corpus.py): exit 1 or 2, the culprit
named, no traceback or warning, bounded time and memory, nothing touched outside the output folder."""
from __future__ import annotations

import concurrent.futures as cf
import os
import resource
import signal
import sys
import time
from pathlib import Path

import pytest

from hostile_corpus import CASES

TIME_LIMIT_S = 120       # per case, under a loaded 2-core CI machine; a case that hangs is killed here
MAX_RSS_MIB = 1500       # per case: a refused run must not have allocated its arrays first
ADDRESS_SPACE = 8 * 2 ** 30   # a safety net: a regression fails with MemoryError instead of eating the machine


def _snapshot(d: Path) -> dict:
    """Everything under ``d`` except ``out/``: path → (kind, size, mtime)."""
    snap = {}
    for root, dirs, files in os.walk(d):
        rel = Path(root).relative_to(d)
        if rel.parts[:1] == ("out",):
            continue
        for name in dirs + files:
            if rel == Path(".") and name == "out":
                continue
            st = os.lstat(Path(root, name))
            snap[str(rel / name)] = (st.st_mode, st.st_size if not Path(root, name).is_dir() else 0, st.st_mtime_ns)
    return snap


def _limit():
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


def run_lbdnn(argv, cwd, env_extra=None, time_limit=TIME_LIMIT_S, preexec=_limit, stdout_path=None):
    """Run ``python -m lbdnn.cli argv`` in ``cwd``; returns rc, stdout, stderr, wall seconds, max RSS (MiB)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("LBDNN_")}
    env.update({"MPLBACKEND": "Agg", "PYTHONWARNINGS": "default"})
    env.update(env_extra or {})
    out_path = Path(stdout_path or Path(cwd).parent / f".{Path(cwd).name}.stdout")
    err_path = out_path.with_suffix(".stderr")
    import subprocess

    with open(out_path, "wb") as so, open(err_path, "wb") as se:
        p = subprocess.Popen([sys.executable, "-m", "lbdnn.cli", *argv], cwd=cwd, env=env, stdout=so, stderr=se,
                             stdin=subprocess.DEVNULL, preexec_fn=preexec, start_new_session=True)
        t0 = time.monotonic()
        while True:
            pid, status, ru = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() - t0 > time_limit:
                os.killpg(p.pid, signal.SIGKILL)
                pid, status, ru = os.wait4(p.pid, 0)
                status = None
                break
            time.sleep(0.05)
        p.returncode = 0   # reaped by wait4 above; keeps Popen from waiting again
    wall = time.monotonic() - t0
    rc = None if status is None else os.waitstatus_to_exitcode(status)
    return {"rc": rc, "stdout": out_path.read_text(errors="replace"), "stderr": err_path.read_text(errors="replace"),
            "wall": wall, "rss_mib": ru.ru_maxrss / 1024}


def _prepare(case, d: Path) -> None:
    for rel, content in case["files"].items():
        path = d / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        if callable(content):
            content(str(d))
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)


@pytest.fixture(scope="module")
def corpus_results(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile")
    home = tmp_path_factory.mktemp("hostile-home")   # caches (matplotlib, …) live outside the case folders
    from lbdnn.jit import cache_dir
    # … but the kernels' is the suite's, which the warm-up below fills: under the case's HOME, without
    # XDG_CACHE_HOME (as in CI), each case that reaches the kernels would compile them again
    kernels = {"LBDNN_CACHE_DIR": str(cache_dir().parent)}

    def one(case):
        d = root / case["id"]
        d.mkdir()
        _prepare(case, d)
        before = _snapshot(d)
        argv = [a.replace("{d}", str(d)) for a in case["argv"]]
        env = {"HOME": str(home), "MPLCONFIGDIR": str(home / "mpl"), **kernels, **case.get("env", {})}
        res = run_lbdnn(argv, d, env)
        res["touched"] = sorted(set(before.items()) ^ set(_snapshot(d).items()))
        out = d / "out"
        res["stray_tmp"] = [str(p) for p in out.rglob("*.tmp")] if out.is_dir() else []
        res["outputs"] = {name: (out / name).is_file() for name in case.get("outputs", [])}
        return case["id"], res

    # The cases' time limit is for lbdnn's own work: the kernels are compiled here first, without a limit (on
    # an empty cache a case would otherwise spend most of its limit compiling, beside the other worker).
    import contextlib
    import io

    from lbdnn.cli import main
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["run", "two-link", "--methods", "composite,tracking,observer,pd", "--duration", "0.2",
                     "--out", str(root / "warm-up"), "--no-progress"]) in (0, None)
    with cf.ThreadPoolExecutor(max_workers=2) as ex:
        return dict(ex.map(one, CASES))


def test_corpus_is_large_and_ids_unique():
    ids = [c["id"] for c in CASES]
    assert len(ids) >= 60 and len(set(ids)) == len(ids)


@pytest.mark.parametrize("case", CASES, ids=[c["id"] for c in CASES])
def test_hostile_input(case, corpus_results):
    r = corpus_results[case["id"]]
    msg = f"{case['id']}: rc={r['rc']} wall={r['wall']:.1f}s\nstderr:\n{r['stderr'][-3000:]}\nstdout:\n{r['stdout'][-1000:]}"
    assert r["rc"] is not None, f"no answer within {TIME_LIMIT_S} s: " + msg
    assert r["rc"] in case["expect"], msg
    for word in case["culprit"]:
        assert word in r["stderr"], f"culprit {word!r} not named: " + msg
    assert "Traceback" not in r["stderr"] + r["stdout"], msg
    assert "Warning" not in r["stderr"], msg
    assert r["rss_mib"] < MAX_RSS_MIB, f"{r['rss_mib']:.0f} MiB: " + msg
    assert not r["touched"], f"files outside out/ changed: {r['touched']}"
    assert not r["stray_tmp"], r["stray_tmp"]
    assert all(r["outputs"].values()), f"missing outputs {r['outputs']}: " + msg


def test_address_space_limit_is_detected(tmp_path):
    """Without LBDNN_MEMORY_LIMIT, a run that does not fit under ``ulimit -v`` is refused before it starts."""
    (tmp_path / "c.toml").write_text("[network]\nneurons = 100\n")
    (tmp_path / "case").mkdir()

    def small():
        resource.setrlimit(resource.RLIMIT_AS, (3 * 2 ** 30, 3 * 2 ** 30))

    r = run_lbdnn(["run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out")], tmp_path / "case", preexec=small)
    assert r["rc"] == 2, r
    assert "network.neurons" in r["stderr"] and "ulimit -v" in r["stderr"] and "Traceback" not in r["stderr"]
