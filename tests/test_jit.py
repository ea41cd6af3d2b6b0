"""The kernels' compiler: cached in the user cache directory, and the reference engine is the same source run eagerly."""
import subprocess
import sys
from pathlib import Path

import numpy as np

import lbdnn
from lbdnn.jit import cache_dir, eager
from lbdnn.network import MLP, mlp_forward_jacobian

PKG = Path(lbdnn.__file__).resolve().parent


def test_cache_lives_outside_the_sources(tmp_path):
    assert PKG not in cache_dir().resolve().parents
    code = ("import os, lbdnn.network as n, numpy as np; m = n.MLP(4, 2, 2, 3); m.forward(np.zeros(4), np.zeros("
            "m.num_params)); print(os.environ['NUMBA_CACHE_DIR'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"LBDNN_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"})
    from lbdnn.jit import kernel_digest

    assert out.stdout.strip() == str(tmp_path / f"{kernel_digest()}-O1")
    assert any(tmp_path.rglob("*.nbi")), "the compiled kernels were not cached in LBDNN_CACHE_DIR"
    assert not list(PKG.rglob("*.nbi")), "numba cache files next to the sources"


def test_editing_a_callee_kernel_starts_a_fresh_cache(tmp_path):
    """numba would reuse a caller's cached code after its callee's file changed; the digest prevents it."""
    import shutil

    from lbdnn.jit import kernel_digest

    copy = tmp_path / "lbdnn"
    shutil.copytree(PKG, copy, ignore=shutil.ignore_patterns("__pycache__"))
    code = "import lbdnn.jit as j; print(j.kernel_digest())"
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin", "LBDNN_CACHE_DIR": str(tmp_path / "c")}
    first = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    assert first.strip() == kernel_digest()
    ls = copy / "adaptation" / "least_squares.py"
    ls.write_text(ls.read_text() + "\n# an edit\n")
    second = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    assert second.strip() != first.strip()


def test_reference_engine_is_the_same_kernel_run_eagerly():
    rng = np.random.default_rng(0)
    net = MLP(4, 2, 2, 5)
    x, theta = rng.normal(size=4), rng.normal(size=net.num_params)
    y, J = net.forward_and_jacobian(x, theta)
    y2, J2 = np.empty(2), np.empty((2, net.num_params))
    eager(mlp_forward_jacobian)(x, theta, *net.kernel_args(), net._B, net._Bn, y2, J2)
    np.testing.assert_allclose(y2, y, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(J2, J, rtol=1e-13, atol=1e-13)
    assert eager(mlp_forward_jacobian) is not mlp_forward_jacobian


def test_borrowed_arrays_are_the_owners_data_without_a_reference_count():
    """lbdnn.jit.borrowed: in Python the object itself; in a kernel views of the same memory (writes reach
    the owner, shapes and strides kept, nested tuples and scalars passed through) that numba's reference
    counting skips (a view with no meminfo: ``numba.carray``'s kind)."""
    import sys as _sys

    from lbdnn.jit import borrowed, numba

    @numba.njit
    def write_through(tup):
        a, (b, s), c = borrowed(tup)
        a[0] += s
        b[1, 0] = b.shape[0] * 10 + b.shape[1]
        c[:] = 7.0                     # a strided view: its strides are kept
        return a.sum()

    a, b, base = np.zeros(3), np.zeros((2, 3)), np.zeros(6)
    c = base[::2]
    tup = (a, (b, 2.5), c)
    assert borrowed(tup) is tup
    counts = [_sys.getrefcount(x) for x in (a, b, base)]
    assert write_through(tup) == 2.5
    assert a[0] == 2.5 and b[1, 0] == 23.0 and base.tolist() == [7.0, 0.0, 7.0, 0.0, 7.0, 0.0]
    assert [_sys.getrefcount(x) for x in (a, b, base)] == counts


def test_record_fields_and_borrowed_fields_give_the_records_arrays():
    """lbdnn.jit.record_fields / borrowed_fields: a structref record's fields in their order, the record's
    own arrays (writes reach them); borrowed ones count no reference (the arrays' Python reference counts
    are what they were, after a kernel read and wrote through them a thousand times)."""
    import sys as _sys

    from lbdnn.jit import borrowed_fields, numba, record_fields, structref

    @structref.register
    class QuadType(numba.core.types.StructRef):
        pass

    class Quad(structref.StructRefProxy):
        pass

    structref.define_proxy(Quad, QuadType, ["a", "b", "k", "x"])

    @numba.njit
    def bump(rec, times):
        for _ in range(times):
            a, b, k, x = borrowed_fields(rec)
            a[1] += x
            b[0, 1] = k
        return a[1]

    args = (np.zeros(3), np.zeros((2, 2)), 4, 1.5)
    rec = Quad(*args)
    counts = [_sys.getrefcount(x) for x in args[:2]]
    assert bump(rec, 1000) == 1500.0
    assert args[0][1] == 1500.0 and args[1][0, 1] == 4.0
    assert [_sys.getrefcount(x) for x in args[:2]] == counts
    back = record_fields(rec)
    assert len(back) == 4 and back[2:] == (4, 1.5)
    assert all(np.shares_memory(x, y) and x.shape == y.shape for x, y in zip(back[:2], args[:2]))


def test_a_host_llvm_cannot_describe_gets_the_portable_variants(monkeypatch):
    """Where LLVM cannot report the host's CPU features (it raises on some hosts), lbdnn assumes none: the
    kernels' variants chosen by features fall back to the portable ones, and the tapes' machine code is
    compiled for the CPU name alone — no import or first call fails."""
    import llvmlite.binding as llvm

    from lbdnn import jit, tape_native

    def cannot():
        raise RuntimeError("failed to get host cpu features")

    monkeypatch.setattr(llvm, "get_host_cpu_features", cannot)
    monkeypatch.delenv("NUMBA_CPU_FEATURES", raising=False)
    assert jit.compile_features() == ""
    host = getattr(tape_native._host, "__wrapped__", tape_native._host)
    assert host()[1] == ""


def test_512_bit_vectors_only_where_they_run_at_full_clock(monkeypatch):
    """:func:`lbdnn.jit._wide_vectors`: the host's features with LLVM's 256-bit preference turned off on a CPU
    of WIDE_VECTOR_CPUS with AVX-512, nothing elsewhere, nor when the user chose features, opted out, or
    numba was imported before lbdnn (its features stand then)."""
    import llvmlite.binding as llvm

    from lbdnn import jit

    class Features:
        def __init__(self, text):
            self.text = text

        def flatten(self):
            return self.text

    features = "+avx2,+avx512f,+fma"
    monkeypatch.setattr(llvm, "get_host_cpu_features", lambda: Features(features))
    monkeypatch.delenv("NUMBA_CPU_FEATURES", raising=False)
    monkeypatch.delenv("LBDNN_WIDE_VECTORS", raising=False)
    monkeypatch.delitem(sys.modules, "numba")          # as before lbdnn's first import of numba
    monkeypatch.setattr(llvm, "get_host_cpu_name", lambda: "emeraldrapids")
    assert jit._wide_vectors() == features + ",-prefer-256-bit"
    for name in ("skylake-avx512", "cascadelake", "znver3"):
        monkeypatch.setattr(llvm, "get_host_cpu_name", lambda name=name: name)
        assert jit._wide_vectors() is None
    monkeypatch.setattr(llvm, "get_host_cpu_name", lambda: "sapphirerapids")
    features = "+avx2,+fma"                            # no AVX-512 (a hypervisor hid it)
    assert jit._wide_vectors() is None
    features = "+avx2,+avx512f,+fma"
    monkeypatch.setenv("LBDNN_WIDE_VECTORS", "0")
    assert jit._wide_vectors() is None
    monkeypatch.delenv("LBDNN_WIDE_VECTORS")
    monkeypatch.setenv("NUMBA_CPU_FEATURES", "+avx2")
    assert jit._wide_vectors() is None
    monkeypatch.delenv("NUMBA_CPU_FEATURES")
    monkeypatch.setitem(sys.modules, "numba", object())
    assert jit._wide_vectors() is None


def _spin(n):
    x = 1.0
    for _ in range(n):
        x = x * 1.0000001 + 1e-9
    return x


def _spin_held(n):      # its own function: numba's cache keys compiled code by function, not by its options
    x = 1.0
    for _ in range(n):
        x = x * 1.0000001 + 1e-9
    return x


def test_a_kernel_that_holds_the_lock_lets_no_python_run_meanwhile():
    """``@kernel`` releases the interpreter lock for its call (another thread's Python goes on), ``@kernel(
    hold_lock=True)`` keeps it: another thread's Python is paused for the whole call."""
    import sys
    import threading
    import time

    from lbdnn.jit import kernel

    released, held = kernel(_spin), kernel(hold_lock=True)(_spin_held)
    n = 150_000_000                     # 0.3–0.8 s: a stray millisecond of scheduling is a small part of it
    released(10), held(10)              # compiled before the clock runs
    pauses, stop = [], threading.Event()

    def watcher():                      # its pauses of over 1 ms: (from, to)
        prev = time.perf_counter()
        while not stop.is_set():
            now = time.perf_counter()
            if now - prev > 1e-3:
                pauses.append((prev, now))
            prev = now

    def paused(t0, t1):                 # the largest part of [t0, t1] one pause covers
        return max([min(b, t1) - max(a, t0) for a, b in pauses] + [0.0]) / (t1 - t0)

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)         # the interpreter's own hand-overs: short against the call
    thread = threading.Thread(target=watcher)
    thread.start()
    try:
        calls = {}
        for name, fn in (("released", released), ("held", held), ("held again", held), ("released again", released)):
            time.sleep(0.01)
            t0 = time.perf_counter()
            fn(n)
            calls[name] = (t0, time.perf_counter())
    finally:
        stop.set()
        thread.join()
        sys.setswitchinterval(interval)
    share = {name: paused(*c) for name, c in calls.items()}
    # held: the other thread did not run at all during the call; released: it did (on a loaded machine the
    # scheduler may pause it for a while, but not for nine tenths of the call).  Held twice, the better of
    # the two: the clock starts before the call takes the lock, and on a loaded machine the hand-over can
    # leave the other thread a scheduler slice first (0.8994 once in a fresh-clone `make test`)
    assert max(share["held"], share["held again"]) > 0.9, share
    assert share["released"] < 0.9 and share["released again"] < 0.9, share


def test_two_processes_on_a_cold_cache_compile_a_kernel_once(tmp_path):
    """While one process compiles, another waits (and says so), then loads what the first compiled."""
    import fcntl
    import os
    import time

    from lbdnn.controllers.base import all_finite
    from lbdnn.jit import lock_path, numba

    code = ("import numpy as np, lbdnn.jit as j; from lbdnn.controllers.base import all_finite as k; "
            "j.compile_notice = j.print_compile_notice; k(np.zeros(3)); s = k.stats; "
            "print(sum(s.cache_misses.values()), sum(s.cache_hits.values()))")
    env = {"LBDNN_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin"}
    folder = Path(subprocess.run([sys.executable, "-c", "import lbdnn.jit as j; print(j.numba.config.CACHE_DIR)"],
                                 env=env, capture_output=True, text=True, check=True).stdout.strip())
    lock = lock_path(all_finite.py_func, (numba.float64[::1],)).relative_to(Path(numba.config.CACHE_DIR))
    (folder / lock).parent.mkdir(parents=True)
    fd = os.open(folder / lock, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)                      # as if a third process were compiling
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    other = ("from lbdnn.adaptation.least_squares import forgetting as k; k(1.0, 2.0, 0.5); "
             "print(sum(k.stats.cache_misses.values()))")
    try:
        # another kernel compiles meanwhile: the lock is the kernel's, not the cache's
        assert subprocess.run([sys.executable, "-c", other], env=env, capture_output=True, text=True, check=True,
                              timeout=120).stdout.split() == ["1"]
        time.sleep(3)                                   # both have imported and reached the lock by now
        assert all(p.poll() is None for p in procs), "a process compiled past the lock"
        assert not list(folder.rglob("base.all_finite-*.nbi")), "a kernel was compiled while its lock was held"
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
    results = [p.communicate(timeout=120) for p in procs]
    counts = sorted(tuple(map(int, out.split())) for out, _ in results)
    assert counts == [(0, 1), (1, 0)], results          # one compiled it, the other loaded it
    for _, err in results:
        assert "waiting for another process to finish compiling" in err
    assert sum("kernels for this machine" in err for _, err in results) == 1


def test_a_kernel_that_calls_itself_compiles_under_its_own_lock(tmp_path):
    """numba types a recursive call without compiling the kernel again: its lock is asked for once (no wait on
    itself)."""
    (tmp_path / "rec.py").write_text("from lbdnn.jit import kernel\n\n\n@kernel\ndef fact(n):\n"
                                     "    return 1 if n <= 1 else n * fact(n - 1)\n")
    code = "import rec; print(rec.fact(5))"
    env = {"LBDNN_CACHE_DIR": str(tmp_path / "c"), "PATH": "/usr/bin:/bin", "PYTHONPATH": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.split() == ["120"], out.stderr


def test_scratch_vectors_live_on_the_callers_stack_and_are_given_back_at_its_return(tmp_path):
    """:func:`lbdnn.jit.scratch` in a kernel that another calls 200,000 times in a loop: each call's vector is
    its own (the sums are right) and the stack it took is given back (kept, 200,000 × 8 kB would overflow the
    8 MB stack: a crash); two vectors of one kernel do not overlap; a vector of 32 MB, 50 times, is a heap
    array (on the stack: a crash); from Python it is ``np.empty``."""
    (tmp_path / "scr.py").write_text(
        "import numpy as np\nfrom lbdnn.jit import kernel, scratch\n\n\n@kernel\ndef one(k):\n"
        "    a = scratch(1000)\n    b = scratch(3)\n    for i in range(1000):\n        a[i] = k + i\n"
        "    for i in range(3):\n        b[i] = -1.0\n    return a.sum() + b.sum()\n\n\n"
        "@kernel\ndef many(n):\n    s = 0.0\n    for k in range(n):\n        s += one(k)\n    return s\n")
    (tmp_path / "big.py").write_text(
        "from lbdnn.jit import kernel, scratch\n\n\n@kernel\ndef big(n):\n    a = scratch(n)\n"
        "    for i in range(n):\n        a[i] = 1.0\n    return a.sum()\n\n\n"
        "@kernel\ndef many_big(k, n):\n    s = 0.0\n    for _ in range(k):\n        s += big(n)\n    return s\n")
    code = ("import scr, big, numpy as np; n = 200_000; print(scr.many(n) == sum(1000 * k + 499500 - 3 for k in range(n)),"
            " scr.one.py_func(2) == 2000 + 499500 - 3, big.many_big(50, 4_000_000) == 2e8)")
    env = {"LBDNN_CACHE_DIR": str(tmp_path / "c"), "PATH": "/usr/bin:/bin", "PYTHONPATH": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.split() == ["True"] * 3, (out.returncode, out.stdout, out.stderr)


def test_an_unwritable_cache_folder_compiles_in_memory_not_next_to_the_sources(tmp_path):
    """numba, denied its cache folder, would fall back to ``__pycache__`` beside the sources."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    before = set(PKG.rglob("*.nb[ic]"))
    code = "import numpy as np; from lbdnn.controllers.base import all_finite as k; print(k(np.zeros(3)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={"LBDNN_CACHE_DIR": str(blocker / "cache"), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0 and out.stdout.split() == ["True"], out.stderr
    assert f"the kernel cache folder {blocker / 'cache'}" in out.stderr and "LBDNN_CACHE_DIR" in out.stderr
    assert set(PKG.rglob("*.nb[ic]")) == before, "numba cache files next to the sources"
