"""The one compiler of lbdnn's kernels: numba, with its cache in a user directory.

Every piece of the control law (network, Γ step, θ̂ step, projection, observer, …) is written once as a
plain function over arrays and scalars, decorated with :func:`kernel`.  numba compiles it on first use;
``kernel_fn.py_func`` is the same source run eagerly by Python, which is all the *reference* engine is.

Compiled machine code is cached across processes under ``$LBDNN_CACHE_DIR`` or else
``$XDG_CACHE_HOME/lbdnn/numba`` (default ``~/.cache/lbdnn/numba``) — never next to the sources — so a
second process, and every sweep worker, loads it instead of compiling again.  ``NUMBA_CACHE_DIR`` must be
set before numba is imported, hence this module is the only place lbdnn imports numba from.

The cache lives in a subfolder named by a digest of every kernel's source file (:func:`kernel_digest`).
numba checks only the file of the function it loads, and a cached kernel carries its callees compiled
in: after an edit of ``least_squares.py`` alone, ``composite_step`` (in ``composite.py``) would still run
the old Γ step.  With the digest, changing any file that defines a kernel starts a fresh cache.
"""
from __future__ import annotations

import hashlib
import os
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
    return base / kernel_digest()


os.environ.setdefault("NUMBA_CACHE_DIR", str(cache_dir()))

import numba  # noqa: E402 — after NUMBA_CACHE_DIR
from numba.core import cgutils as _cgutils, types as _types  # noqa: E402
from numba.extending import intrinsic, overload  # noqa: E402 — for the few kernels that speak LLVM
from numba.experimental import structref  # noqa: E402 — a record of arrays, one argument to unbox
from numba import config as _numba_config  # noqa: E402

if not getattr(_numba_config, "CACHE_DIR", ""):   # numba was imported before us: point it at the cache anyway
    _numba_config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

#: reassociation and contraction only: LLVM may vectorize reductions; NaN/inf semantics are kept (faults and
#: divergence checks rely on them).
_FLAGS = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract", "reassoc"})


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
    0.6 µs call)."""
    if fn is None:
        return lambda f: kernel(f, hold_lock=hold_lock)
    return numba.njit(**dict(_FLAGS, nogil=not hold_lock))(fn)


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


__all__ = ["borrowed", "borrowed_fields", "cache_dir", "compile_features", "entry_point", "kernel", "eager", "intrinsic",
           "numba", "record_fields", "structref"]
