"""A tape as machine code: its instruction list translated one for one into LLVM IR and compiled.

The tape interpreter (:func:`lbdnn.tape.run_tape`) pays a branch on the instruction code and two loads
of work slots for every instruction (≈ 5–8 ns each; the two-link's RK4 period is 1,033 instructions, the
UUV's 5,459).  Here the same list becomes one straight-line function ``void f(double *x, double *y)``:
each instruction the *same* IEEE operation on the same operands, in the same order (``fadd``, ``fmul``, …
without fast-math flags, so LLVM neither reassociates nor contracts them; the elementary functions the
same C library calls numba's interpreter makes), so a native tape gives the interpreter's — CasADi's —
results bit for bit (tested over every instruction and the built-in plants).  No second model: the
instruction list *is* the data; this module only spells it in IR.

Compiled code is kept per process (one LLVM engine) and as object code in the kernel cache
(:func:`lbdnn.jit.cache_dir`, ``tapes/``), named by a digest of the instructions, the CPU and this module,
so another process (a sweep worker) loads it in milliseconds.  Where llvmlite cannot compile (or
``LBDNN_NATIVE_TAPES=0``), :func:`address` returns 0 and the interpreter runs the tape: same numbers.
"""
from __future__ import annotations

import functools
import hashlib
import os
import threading
from pathlib import Path

from . import tape as T
from .io import atomic_write_bytes
from .jit import cache_dir, compile_features

#: False (or LBDNN_NATIVE_TAPES=0): every tape runs in the interpreter
ENABLED = os.environ.get("LBDNN_NATIVE_TAPES", "1") != "0"
#: LLVM's optimization level for a tape (straight-line code: 1, 2 and 3 gave the same object code)
OPT = 2
#: tapes compiled in one process at most (a sweep over plant parameters makes a new tape per run; the
#: code of one stays in memory as long as the process), and object files kept in the cache at most;
#: beyond them a tape runs in the interpreter, or is compiled without being stored
MAX_LOADED = 256
MAX_STORED = 2048

_lock = threading.Lock()
_engine = None
_addresses: dict[str, int] = {}
#: why the last compilation failed ("" when none did)
note = ""
_SOURCE = Path(__file__).read_bytes()    # part of every digest: a change here compiles every tape anew

_BIN = {T.OP_ADD: "fadd", T.OP_SUB: "fsub", T.OP_MUL: "fmul", T.OP_DIV: "fdiv"}
# what numba's lowering of the interpreter's own call calls (llvm.sin … become the C library's sin …)
_CALL1 = {T.OP_SIN: "llvm.sin.f64", T.OP_COS: "llvm.cos.f64", T.OP_EXP: "llvm.exp.f64", T.OP_LOG: "llvm.log.f64",
          T.OP_SQRT: "llvm.sqrt.f64", T.OP_FABS: "llvm.fabs.f64", T.OP_FLOOR: "llvm.floor.f64",
          T.OP_CEIL: "llvm.ceil.f64", T.OP_TAN: "tan", T.OP_ASIN: "asin", T.OP_ACOS: "acos", T.OP_ATAN: "atan",
          T.OP_SINH: "sinh", T.OP_COSH: "cosh", T.OP_TANH: "tanh"}
_CALL2 = {T.OP_POW: "llvm.pow.f64", T.OP_CONSTPOW: "llvm.pow.f64", T.OP_ATAN2: "atan2"}
_CMP = {T.OP_LT: "<", T.OP_LE: "<=", T.OP_EQ: "=="}


def _ir(tape: T.Tape, name: str) -> str:
    """The LLVM IR of ``tape`` as one function ``void name(double* x, double* y)``."""
    import llvmlite.ir as ir

    d = ir.DoubleType()
    i64 = ir.IntType(64)
    mod = ir.Module(name=name)
    fn = ir.Function(mod, ir.FunctionType(ir.VoidType(), [d.as_pointer(), d.as_pointer()]), name=name)
    x, y = fn.args
    b = ir.IRBuilder(fn.append_basic_block())
    zero, one = ir.Constant(d, 0.0), ir.Constant(d, 1.0)
    callees: dict[str, ir.Function] = {}

    def call(fname, *args):
        if fname not in callees:
            callees[fname] = ir.Function(mod, ir.FunctionType(d, [d] * len(args)), name=fname)
        return b.call(callees[fname], args)

    def truth(v):                      # the interpreter's "!= 0.0" (NaN is true)
        return b.fcmp_unordered("!=", v, zero)

    def nan(v):
        return b.fcmp_unordered("uno", v, v)

    for i in range(sum(tape.sizes_out)):          # the interpreter zeroes y first (structural zeros)
        b.store(zero, b.gep(y, [ir.Constant(i64, i)]))
    w: dict[int, ir.Value] = {}
    for k in range(tape.op.shape[0]):
        q, ia, ib, o = int(tape.op[k]), int(tape.a[k]), int(tape.b[k]), int(tape.o[k])
        if q == T.OP_INPUT:
            w[o] = b.load(b.gep(x, [ir.Constant(i64, ia)]))
        elif q == T.OP_OUTPUT:
            b.store(w[ia], b.gep(y, [ir.Constant(i64, o)]))
        elif q == T.OP_CONST:
            w[o] = ir.Constant(d, float(tape.c[k]))
        elif q in _BIN:
            w[o] = getattr(b, _BIN[q])(w[ia], w[ib])
        elif q == T.OP_NEG:
            w[o] = b.fneg(w[ia])
        elif q == T.OP_SQ:
            w[o] = b.fmul(w[ia], w[ia])
        elif q == T.OP_TWICE:
            w[o] = b.fmul(ir.Constant(d, 2.0), w[ia])
        elif q == T.OP_INV:
            w[o] = b.fdiv(one, w[ia])
        elif q == T.OP_ASSIGN:
            w[o] = w[ia]
        elif q in _CALL1:
            w[o] = call(_CALL1[q], w[ia])
        elif q in _CALL2:
            w[o] = call(_CALL2[q], w[ia], w[ib])
        elif q in _CMP:                 # ordered: a comparison with NaN is false, as in Python
            w[o] = b.select(b.fcmp_ordered(_CMP[q], w[ia], w[ib]), one, zero)
        elif q == T.OP_NE:
            w[o] = b.select(b.fcmp_unordered("!=", w[ia], w[ib]), one, zero)
        elif q == T.OP_NOT:
            w[o] = b.select(b.fcmp_ordered("==", w[ia], zero), one, zero)
        elif q == T.OP_AND:
            w[o] = b.select(b.and_(truth(w[ia]), truth(w[ib])), one, zero)
        elif q == T.OP_OR:
            w[o] = b.select(b.or_(truth(w[ia]), truth(w[ib])), one, zero)
        elif q == T.OP_IF_ELSE_ZERO:
            w[o] = b.select(truth(w[ia]), w[ib], zero)
        elif q == T.OP_SIGN:            # 1, −1, 0 (keeping −0.0), NaN
            v = w[ia]
            w[o] = b.select(b.fcmp_ordered(">", v, zero), one,
                            b.select(b.fcmp_ordered("<", v, zero), ir.Constant(d, -1.0),
                                     b.select(b.fcmp_ordered("==", v, zero), zero, v)))
        elif q in (T.OP_FMIN, T.OP_FMAX):   # as lbdnn.tape._fmin/_fmax: a NaN operand gives the other
            u, v = w[ia], w[ib]
            pick = b.fcmp_ordered("<=" if q == T.OP_FMIN else ">=", u, v)
            w[o] = b.select(nan(u), v, b.select(nan(v), u, b.select(pick, u, v)))
        else:
            raise T.Untranslatable(f"instruction {q} has no native form")
    b.ret_void()
    return str(mod)


@functools.cache
def _host() -> tuple[str, str, tuple]:
    """``(cpu, features, LLVM version)``: what the machine code is compiled for (asked of LLVM once): the
    features numba compiles the kernels for (:func:`lbdnn.jit.compile_features`)."""
    import llvmlite.binding as llvm

    return llvm.get_host_cpu_name(), compile_features(), tuple(llvm.llvm_version_info)


def _machine():
    import llvmlite.binding as llvm

    global _engine
    if _engine is None:
        cpu, features, _ = _host()
        tm = llvm.Target.from_default_triple().create_target_machine(cpu=cpu, features=features, opt=OPT)
        _engine = (llvm.create_mcjit_compiler(llvm.parse_assembly(""), tm), tm)
    return _engine


@functools.cache
def _salt() -> bytes:
    """What every digest shares: the compile target and this module's source (hashed once a process, not at
    every call: an MPC's reference asks for its program at every step)."""
    return hashlib.sha1(repr((OPT, _host())).encode() + _SOURCE).digest()


def _digest(tape: T.Tape) -> str:
    return hashlib.sha1(T.content_key(tape) + _salt()).hexdigest()[:24]


def _compile(tape: T.Tape, name: str) -> None:
    """Add ``tape``'s code to the engine: from the object cache, else compiled (and cached)."""
    import llvmlite.binding as llvm

    engine, tm = _machine()
    path = cache_dir() / "tapes" / f"{name}.o"
    try:
        stored = path.read_bytes()
    except OSError:
        stored = b""
    # LLVM crashes the process on a damaged object file: only one whose checksum holds is loaded
    obj = stored[20:] if hashlib.sha1(stored[20:]).digest() == stored[:20] and stored[20:24] == b"\x7fELF" else None
    if obj is None:
        mod = llvm.parse_assembly(_ir(tape, name))
        mod.verify()
        pb = llvm.create_pass_builder(tm, llvm.create_pipeline_tuning_options(speed_level=OPT))
        pb.getModulePassManager().run(mod, pb)
        obj = tm.emit_object(mod)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if sum(1 for _ in os.scandir(path.parent)) < MAX_STORED:
                atomic_write_bytes(path, hashlib.sha1(obj).digest() + obj)
        except OSError:                 # an unwritable cache costs a compile per process, nothing else
            pass
    engine.add_object_file(llvm.ObjectFileRef.from_data(obj))
    engine.finalize_object()


def program(tape: T.Tape) -> tuple:
    """``tape.program(address(tape))``: what :func:`lbdnn.tape.evaluate` takes.  Made for this process:
    never pickle it (the address means nothing in another)."""
    return tape.program(address(tape))


def address(tape: T.Tape) -> int:
    """The address of ``tape``'s native function in this process, or 0 (then the interpreter runs it)."""
    global note
    if not ENABLED:
        return 0
    key = _digest(tape)
    with _lock:
        if key not in _addresses:
            if sum(1 for a in _addresses.values() if a) >= MAX_LOADED:
                note = f"{MAX_LOADED} tapes are compiled in this process already (MAX_LOADED); the interpreter runs the rest"
                return 0
            name = f"lbdnn_tape_{key}"
            try:
                _compile(tape, name)
                _addresses[key] = _machine()[0].get_function_address(name)
            except Exception as exc:    # noqa: BLE001 — any failure leaves the interpreter, which is exact
                note = f"{type(exc).__name__}: {exc}"
                _addresses[key] = 0
        return _addresses[key]
