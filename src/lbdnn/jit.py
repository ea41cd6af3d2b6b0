"""The one compiler of lbdnn's kernels: numba, with its cache in a user directory.

Every piece of the control law (network, Γ step, θ̂ step, projection, observer, …) is written once as a
plain function over arrays and scalars, decorated with :func:`kernel`.  numba compiles it on first use;
``kernel_fn.py_func`` is the same source run eagerly by Python, which is all the *reference* engine is.

Compiled machine code is cached across processes under ``$LBDNN_CACHE_DIR`` or else
``$XDG_CACHE_HOME/lbdnn/numba`` (default ``~/.cache/lbdnn/numba``) — never next to the sources — so a
second process, and every sweep worker, loads it instead of compiling again.  ``NUMBA_CACHE_DIR`` must be
set before numba is imported, hence this module is the only place lbdnn imports numba from.

The cache lives in a subfolder named by a digest of every kernel's source file (:func:`kernel_digest`) and
the optimization level (:data:`OPT_LEVEL`).
numba checks only the file of the function it loads, and a cached kernel carries its callees compiled
in: after an edit of ``least_squares.py`` alone, ``composite_step`` (in ``composite.py``) would still run
the old Γ step.  With the digest, changing any file that defines a kernel starts a fresh cache.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path


def kernel_digest() -> str:
    """A digest of the source of every lbdnn module that defines a kernel (``@kernel``)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"@kernel" in text:
            h.update(path.relative_to(root).as_posix().encode() + b"\0" + text)
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """Where compiled kernels are cached: ``$LBDNN_CACHE_DIR`` (else the user cache directory), in the
    subfolder of this version of the kernels' sources."""
    explicit = os.environ.get("LBDNN_CACHE_DIR")
    if explicit:
        base = Path(explicit)
    else:
        home = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        base = Path(home) / "lbdnn" / "numba"
    return base / f"{kernel_digest()}-O{opt_level()}"


#: LLVM's optimization level for numba (``NUMBA_OPT``) unless the user set one before lbdnn imported numba.
#: The kernels' hot loops are blocked by hand; at 1 they compiled in 0.68 of the time of numba's default 3
#: (a cold two-link composite run: 59 against 86 s) and ran as fast (docs/performance.md).
OPT_LEVEL = 1


def opt_level() -> str:
    """The optimization level the kernels are compiled at (part of the cache folder's name: numba's own cache
    does not tell the levels apart)."""
    if "numba" in sys.modules:                  # numba is loaded: its level stands
        level = sys.modules["numba"].config.OPT
        return "max" if level.is_opt_max else str(int(level))
    return os.environ.get("NUMBA_OPT", str(OPT_LEVEL))


#: LLVM's names of the CPUs whose 512-bit vectors run at full clock, for which the kernels are compiled to
#: use them.  On every AVX-512 CPU LLVM prefers 256-bit vectors, for the clock drop 512-bit code caused on
#: Skylake and Cascade Lake servers; on Emerald Rapids, alternating with 256-bit runs, the 100 s simulations
#: ran 0–10 % faster and the UUV's ``step()`` 6–13 % (docs/performance.md).  ``LBDNN_WIDE_VECTORS=0`` keeps
#: LLVM's choice.
WIDE_VECTOR_CPUS = frozenset({"sapphirerapids", "emeraldrapids", "graniterapids", "graniterapids-d"})


def _wide_vectors() -> str | None:
    """The CPU features for numba with 512-bit vectors preferred, on a CPU of :data:`WIDE_VECTOR_CPUS`; None
    elsewhere, when ``NUMBA_CPU_FEATURES`` or ``LBDNN_WIDE_VECTORS=0`` is set, or when numba was imported first
    (its features stand)."""
    if ("NUMBA_CPU_FEATURES" in os.environ or os.environ.get("LBDNN_WIDE_VECTORS", "1") == "0"
            or "numba" in sys.modules):
        return None
    try:
        import llvmlite.binding as llvm

        if llvm.get_host_cpu_name() not in WIDE_VECTOR_CPUS:
            return None
        features = llvm.get_host_cpu_features().flatten()
    except Exception:   # noqa: BLE001 — an LLVM that cannot describe the host: its default choice
        return None
    return features + ",-prefer-256-bit" if "+avx512f" in features.split(",") else None


os.environ.setdefault("NUMBA_OPT", str(OPT_LEVEL))
os.environ.setdefault("NUMBA_CACHE_DIR", str(cache_dir()))
if (_wide := _wide_vectors()) is not None:
    os.environ["NUMBA_CPU_FEATURES"] = _wide   # read by numba at its import, by compile_features, and by children

import numba  # noqa: E402 — after NUMBA_CACHE_DIR
from numba.core import cgutils as _cgutils, event as _event, types as _types  # noqa: E402
from numba.extending import intrinsic, lower_builtin, overload, type_callable  # noqa: E402 — for the few kernels that speak LLVM
from numba.experimental import structref  # noqa: E402 — a record of arrays, one argument to unbox
from numba import config as _numba_config  # noqa: E402
import numpy as np  # noqa: E402

if not getattr(_numba_config, "CACHE_DIR", ""):   # numba was imported before us: point it at the cache anyway
    _numba_config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


def cache_writable(folder: Path) -> bool:
    """Whether kernels can be cached in ``folder`` (made if missing)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError:
        return False
    return True


# numba, denied its cache folder, would write next to the sources (``__pycache__``): compile in memory instead
CACHE_OK = cache_writable(Path(_numba_config.CACHE_DIR))
if not CACHE_OK:
    import warnings

    warnings.warn(f"lbdnn: the kernel cache folder {_numba_config.CACHE_DIR} cannot be written (set "
                  "LBDNN_CACHE_DIR to a writable folder): every process compiles the kernels anew", RuntimeWarning,
                  stacklevel=2)

#: reassociation and contraction only: LLVM may vectorize reductions; NaN/inf semantics are kept (faults and
#: divergence checks rely on them).
_FLAGS = dict(cache=CACHE_OK, nogil=True, error_model="numpy", fastmath={"contract", "reassoc"})


def compile_features() -> str:
    """The CPU features numba compiles the kernels for (LLVM's ``+avx2,+fma,…`` string): the host's,
    unless ``NUMBA_CPU_FEATURES`` names others.  A kernel may pick a variant by them at compile time; the
    cache is per CPU and features, so a variant never runs on a machine it was not chosen for."""
    explicit = os.environ.get("NUMBA_CPU_FEATURES")
    if explicit:
        return explicit
    import llvmlite.binding as llvm

    try:
        return llvm.get_host_cpu_features().flatten()
    except RuntimeError:     # LLVM cannot tell on some hosts: no feature is assumed (the portable variants)
        return ""


def kernel(fn=None, *, hold_lock: bool = False):
    """Compile ``fn`` with numba (nopython, cached); ``fn.py_func`` stays the eager reference.

    A kernel releases Python's interpreter lock while it runs (another thread — the diagnostics' — runs
    Python meanwhile), except with ``hold_lock=True`` (``@kernel(hold_lock=True)``): for a kernel of well
    under a microsecond called from Python, where the release only hands the lock to the waiting thread,
    which may keep it for microseconds of its own Python before the caller gets it back (measured on
    ``step()``'s measurement check while the diagnostics thread worked: 13 µs on average, up to 2 ms, for a
    0.6 µs call).

    Its compiling (or loading from the cache) holds the kernel's file lock: another process asking for the
    same kernel meanwhile waits, then loads it (below)."""
    if fn is None:
        return lambda f: kernel(f, hold_lock=hold_lock)
    dispatcher = numba.njit(**dict(_FLAGS, nogil=not hold_lock))(fn)
    dispatcher.compile = _one_compiler_at_a_time(dispatcher.compile, dispatcher)
    return dispatcher


# -- one process compiles a kernel at a time ---------------------------------------------------------------
# Two processes on a cold cache (the test suite's workers, a sweep's pool) would otherwise compile the same
# kernels side by side, each for itself: on two cores, twice the work and no sooner done.  A process about to
# compile or load a kernel for a signature takes an OS file lock of that kernel and signature in the cache
# folder, held until it is in; another process asking for the same kernel waits, then finds it in the cache.
# Different kernels still compile side by side.  numba compiles callees while it types their caller, so a
# process holds the locks of one chain of calls, caller first; the calls between kernels form no cycle, so
# neither do the waits.  The OS drops a lock when its holder exits, however it exits.

LOCK_FOLDER = "locks"
_depth = 0          # nesting of lbdnn kernels being compiled in this process (under numba's compiler lock)
_told: set[str] = set()   # the notices this process has given

#: called at most once per process with ``"compile"`` when it first compiles (not loads) a kernel, and once
#: with ``"wait"`` when it first waits for another process's compiling; the CLI prints them unless
#: ``--no-progress`` (:func:`print_compile_notice`).  ``None``: silent.
compile_notice = None


def lock_path(fn, args) -> Path:
    """The lock file of kernel ``fn`` compiled for the numba types ``args``."""
    key = f"{fn.__module__}.{fn.__qualname__}{tuple(args)!r}".encode()
    return Path(_numba_config.CACHE_DIR) / LOCK_FOLDER / f"{hashlib.sha1(key).hexdigest()[:20]}.lock"


def _one_compiler_at_a_time(compile_, dispatcher):
    from numba.core import sigutils
    from numba.core.compiler_lock import global_compiler_lock

    overloads, fn = dispatcher.overloads, dispatcher.py_func

    def compile(sig):
        args, _ = sigutils.normalize_signature(sig)
        if tuple(args) in overloads:          # compiled or loaded already: numba's own quick return
            return compile_(sig)
        global _depth
        with global_compiler_lock:            # numba's lock first, the file's second: one order in a process
            fd = _lock(lock_path(fn, args))
            _depth += 1
            try:
                return compile_(sig)
            finally:
                _depth -= 1
                if fd is not None:
                    os.close(fd)              # closing the file drops its lock

    return compile


def _lock(path: Path) -> int | None:
    try:
        import fcntl

        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except (ImportError, OSError):   # no lock to be had (no fcntl, a read-only cache): compile unshared
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            _notify("wait")
            fcntl.flock(fd, fcntl.LOCK_EX)
    except OSError:
        os.close(fd)
        return None
    return fd


def _notify(what: str) -> None:
    if what in _told:
        return
    _told.add(what)
    if compile_notice is not None:
        try:
            compile_notice(what)
        except Exception:             # a notice must never break a compile
            pass


class _FirstCompile(_event.Listener):
    """Tells of this process's first real compile of a kernel (numba's event fires on a cache miss only)."""

    def on_start(self, event):
        if _depth:
            _notify("compile")

    def on_end(self, event):
        pass


_event.register("numba:compile", _FirstCompile())


def print_compile_notice(what: str, stream=None) -> None:
    """The CLI's :data:`compile_notice`: a line on standard error."""
    if what == "wait":
        text = "waiting for another process to finish compiling the control law's kernels …"
    else:
        text = (f"compiling the control law's kernels for this machine: a minute or two, once "
                f"(cached in {_numba_config.CACHE_DIR}) …")
    print(f"lbdnn: {text}", file=stream or sys.stderr, flush=True)


def entry_point(dispatcher, *args):
    """The compiled code of the kernel ``dispatcher`` for the numba types of ``args`` (compiled, or loaded from
    the cache, if need be; nothing is run), as a function to call directly.

    A call through numba's dispatcher works out the type of every argument first and looks the compiled
    code up by them: for ``step()``'s five arguments, one a record of 61 fields, 2.9 of a lost sample's
    6.0 µs.  A caller that always passes arguments of the same types — same dtype, dimensions and layout
    for arrays, the same record type — may call the entry point instead; any other argument would be read
    as if it had those types."""
    sig = tuple(numba.typeof(a, numba.core.typing.typeof.Purpose.argument) for a in args)
    return dispatcher.compile(sig)


def borrowed(x):
    """``x`` itself; in a kernel, ``x``'s arrays (``x`` an array or a tuple, nested) as views that carry no
    reference count.

    numba counts references to an array atomically each time one is passed to a call; the closed loop
    passes some sixty per period (≈ 40 % of a PD period went to ``NRT_incref``/``NRT_decref``).  A view
    without a count is what ``numba.carray`` makes: the same data, shape and strides.  Use it only on
    arrays the kernel's caller owns for the whole call (its arguments), never on one the kernel allocates.
    """
    return x


def _borrow(context, builder, ty, val):
    if isinstance(ty, _types.Array):
        src = context.make_array(ty)(context, builder, val)
        view = context.make_array(ty)(context, builder)
        for field in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(view, field, getattr(src, field))
        view.meminfo = _cgutils.get_null_value(view.meminfo.type)
        view.parent = _cgutils.get_null_value(view.parent.type)
        return view._getvalue()
    if isinstance(ty, _types.BaseTuple):
        return context.make_tuple(builder, ty, [_borrow(context, builder, t, builder.extract_value(val, i))
                                                for i, t in enumerate(ty.types)])
    return val


@intrinsic
def _borrowed(typingctx, x):
    return x(x), lambda context, builder, sig, args: _borrow(context, builder, sig.args[0], args[0])


@overload(borrowed)
def _borrowed_overload(x):
    return lambda x: _borrowed(x)


#: the longest :func:`scratch` vector put on the stack (32 KiB); a longer one is a heap array, as ``np.empty``'s
SCRATCH_STACK_MAX = 4096


def scratch(n):
    """A float64 work vector of length ``n``; in a kernel, on the calling kernel's stack instead of the heap
    (a heap array costs ≈ 55 ns to make and free, and counts its references; the closed loop made eight a
    period) while ``n ≤`` :data:`SCRATCH_STACK_MAX`.  Its contents start undefined, as ``np.empty``'s, and it
    lives until the kernel that made it returns: for buffers used inside that kernel only — never returned
    or stored, and never made in a loop (each call takes more stack until the kernel returns)."""
    return np.empty(n)


@type_callable(scratch)
def _scratch_type(context):
    return lambda n: _types.Array(_types.float64, 1, "C") if isinstance(n, _types.Integer) else None


@lower_builtin(scratch, _types.Integer)
def _scratch_lower(context, builder, sig, args):
    # lowered into the calling kernel itself (an overload would be a function of its own, whose stack
    # is gone when it returns)
    from numba.np.arrayobj import populate_array

    n = context.cast(builder, args[0], sig.args[0], _types.intp)
    out = _cgutils.alloca_once(builder, context.get_value_type(sig.return_type))
    small = builder.icmp_signed("<=", n, context.get_constant(_types.intp, SCRATCH_STACK_MAX))
    with builder.if_else(small) as (on_stack, on_heap):
        with on_stack:                  # no reference count: nothing to free but the stack, at return
            view = context.make_array(sig.return_type)(context, builder)
            data = builder.alloca(context.get_value_type(_types.float64), size=n)
            itemsize = context.get_constant(_types.intp, 8)
            populate_array(view, data=data, shape=[n], strides=[itemsize], itemsize=itemsize, meminfo=None)
            builder.store(view._getvalue(), out)
        with on_heap:                   # a size no stack should take (a negative one: np.empty's error)
            heap = context.compile_internal(builder, lambda n: np.empty(n), sig.return_type(_types.intp), [n])
            builder.store(heap, out)
    return builder.load(out)


def record_fields(record):
    """The fields of a ``structref`` record as a tuple, in their order (in a kernel: one read of each)."""
    return _fields_kernel(record)       # from Python: a record's fields are only readable compiled


def borrowed_fields(record):
    """:func:`record_fields`; in a kernel, the arrays borrowed (:func:`borrowed`) straight from the record's
    storage.

    Reading a record's field in a kernel counts a reference to it (and the end of its use another): two
    atomic operations per array, 1.6 µs for the sixty of ``step()``'s record.  Here none is counted; the
    caller must hold the record for the whole call (its argument), and nothing borrowed may leave the
    kernel (return :func:`record_fields` instead)."""
    return record_fields(record)


def _fields_intrinsic(borrow):
    def typer(typingctx, record):
        fields = tuple(record.field_dict.items())

        def codegen(context, builder, sig, args):
            data = structref._Utils(context, builder, sig.args[0]).get_data_struct(args[0])
            values = []
            for name, ty in fields:
                val = getattr(data, name)
                if borrow:
                    val = _borrow(context, builder, ty, val)
                else:                                   # the tuple returned owns a reference
                    context.nrt.incref(builder, ty, val)
                values.append(val)
            return context.make_tuple(builder, sig.return_type, values)

        return _types.Tuple([ty for _, ty in fields])(record), codegen

    return intrinsic(typer)


_record_fields, _borrowed_fields_of = _fields_intrinsic(False), _fields_intrinsic(True)


@overload(record_fields)
def _record_fields_overload(record):
    if isinstance(record, _types.StructRef):
        return lambda record: _record_fields(record)


@overload(borrowed_fields)
def _borrowed_fields_overload(record):
    if isinstance(record, _types.StructRef):
        return lambda record: _borrowed_fields_of(record)


def _fields(record):
    return record_fields(record)


_fields_kernel = kernel(_fields)


def eager(fn):
    """The eagerly run Python source of a kernel (itself for a plain function)."""
    return getattr(fn, "py_func", fn)


__all__ = ["borrowed", "borrowed_fields", "cache_dir", "compile_features", "compile_notice", "entry_point", "kernel",
           "eager", "intrinsic", "numba", "print_compile_notice", "record_fields", "scratch", "structref"]
