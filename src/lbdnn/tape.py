"""A traced CasADi graph as data: its instruction list ("tape"), run by one compiled interpreter.

CasADi evaluates a traced SX function by walking its instructions (``w[o] = w[a] * w[b]`` …).  The same
list, stored as integer and float arrays, is run here by :func:`run_tape`, a numba kernel: the plant's
and the reference's graphs can then be evaluated inside compiled code (the simulator's compiled loop)
with no kernel compiled per plant — the interpreter is compiled once, the graph is its data.  Each
instruction is the same IEEE operation CasADi performs, in the same order, so the results are CasADi's
bit for bit (tested).  A graph with an instruction not listed in :data:`OPS` has no tape
(:class:`Untranslatable`); its owner keeps CasADi's own evaluation.

Kernels run a tape through :func:`evaluate`, which takes :meth:`Tape.program`: where the tape has machine
code (:mod:`lbdnn.tape_native`: the same instructions, translated one for one, 2–9× faster) it calls that,
else the interpreter.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from .jit import intrinsic, kernel

# The instruction codes of CasADi 3.6–3.7 (``casadi.OP_*``), checked against the installed CasADi when a
# tape is made; as literals here so that the interpreter's branches are compile-time constants.
OP_ASSIGN, OP_ADD, OP_SUB, OP_MUL, OP_DIV, OP_NEG, OP_EXP, OP_LOG, OP_POW, OP_CONSTPOW = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9
OP_SQRT, OP_SQ, OP_TWICE, OP_SIN, OP_COS, OP_TAN, OP_ASIN, OP_ACOS, OP_ATAN = 10, 11, 12, 13, 14, 15, 16, 17, 18
OP_LT, OP_LE, OP_EQ, OP_NE, OP_NOT, OP_AND, OP_OR, OP_FLOOR, OP_CEIL = 19, 20, 21, 22, 23, 24, 25, 26, 27
OP_FABS, OP_SIGN, OP_IF_ELSE_ZERO, OP_FMIN, OP_FMAX, OP_INV = 29, 30, 32, 34, 35, 36
OP_SINH, OP_COSH, OP_TANH, OP_ATAN2, OP_CONST, OP_INPUT, OP_OUTPUT = 37, 38, 39, 43, 44, 45, 46

#: the instructions :func:`run_tape` executes, by their ``casadi.OP_*`` names
OPS = {"ASSIGN": OP_ASSIGN, "ADD": OP_ADD, "SUB": OP_SUB, "MUL": OP_MUL, "DIV": OP_DIV, "NEG": OP_NEG,
       "EXP": OP_EXP, "LOG": OP_LOG, "POW": OP_POW, "CONSTPOW": OP_CONSTPOW, "SQRT": OP_SQRT, "SQ": OP_SQ,
       "TWICE": OP_TWICE, "SIN": OP_SIN, "COS": OP_COS, "TAN": OP_TAN, "ASIN": OP_ASIN, "ACOS": OP_ACOS,
       "ATAN": OP_ATAN, "LT": OP_LT, "LE": OP_LE, "EQ": OP_EQ, "NE": OP_NE, "NOT": OP_NOT, "AND": OP_AND,
       "OR": OP_OR, "FLOOR": OP_FLOOR, "CEIL": OP_CEIL, "FABS": OP_FABS, "SIGN": OP_SIGN,
       "IF_ELSE_ZERO": OP_IF_ELSE_ZERO, "FMIN": OP_FMIN, "FMAX": OP_FMAX, "INV": OP_INV, "SINH": OP_SINH,
       "COSH": OP_COSH, "TANH": OP_TANH, "ATAN2": OP_ATAN2, "CONST": OP_CONST, "INPUT": OP_INPUT,
       "OUTPUT": OP_OUTPUT}


class Untranslatable(ValueError):
    """The graph holds an instruction :func:`run_tape` does not execute."""


@dataclass(frozen=True)
class Tape:
    """One SX function as arrays: instruction ``k`` is ``op[k]`` on work slots ``a[k]``, ``b[k]`` into
    ``o[k]`` (for an input, ``a`` indexes the flat input vector; for an output, ``o`` the flat output
    vector), with the constant ``c[k]``.  ``sizes_in`` / ``sizes_out``: the nonzeros of each argument."""

    op: np.ndarray
    a: np.ndarray
    b: np.ndarray
    o: np.ndarray
    c: np.ndarray
    work: int
    sizes_in: tuple[int, ...]
    sizes_out: tuple[int, ...]

    def arrays(self) -> tuple:
        """``(op, a, b, o, c)`` — what :func:`run_tape` takes before its work, input and output vectors."""
        return self.op, self.a, self.b, self.o, self.c

    def program(self, native: int = 0) -> tuple:
        """``(op, a, b, o, c, native)`` — what :func:`evaluate` takes: the arrays and the address of the
        tape's machine code in this process (:func:`lbdnn.tape_native.program` fills it; 0: none)."""
        return self.op, self.a, self.b, self.o, self.c, int(native)


def make_tape(fn) -> Tape:
    """The tape of the CasADi SX function ``fn`` (:class:`Untranslatable` when it cannot be run here)."""
    import casadi as ca

    if not fn.is_a("SXFunction"):
        raise Untranslatable(f"{fn.name()} is not an SX function")
    for name, code in OPS.items():
        if getattr(ca, f"OP_{name}") != code:
            raise Untranslatable(f"this CasADi numbers OP_{name} differently ({getattr(ca, f'OP_{name}')})")
    known = set(OPS.values())
    K = fn.n_instructions()
    op, a, b, o = (np.zeros(K, dtype=np.int64) for _ in range(4))
    c = np.zeros(K)
    sizes_in = tuple(fn.nnz_in(i) for i in range(fn.n_in()))
    sizes_out = tuple(fn.nnz_out(i) for i in range(fn.n_out()))
    off_in, off_out = np.cumsum((0,) + sizes_in), np.cumsum((0,) + sizes_out)
    for k in range(K):
        code = fn.instruction_id(k)
        if code not in known:
            raise Untranslatable(f"{fn.name()}: CasADi instruction {code} is not run by the tape interpreter")
        i, out = fn.instruction_input(k), fn.instruction_output(k)
        op[k] = code
        if code == OP_INPUT:
            a[k], o[k] = off_in[i[0]] + i[1], out[0]
        elif code == OP_OUTPUT:
            a[k], o[k] = i[0], off_out[out[0]] + out[1]
        elif code == OP_CONST:
            c[k], o[k] = fn.instruction_constant(k), out[0]
        else:
            a[k], o[k] = i[0], out[0]
            b[k] = i[1] if len(i) > 1 else 0
    return Tape(op, a, b, o, c, int(fn.sz_w()), sizes_in, sizes_out)


def traced_tape(traced, key, function) -> Tape:
    """The tape of the CasADi function ``function()`` of the trace ``traced``, made once and kept with the
    trace under ``key``."""
    cache = traced.__dict__.setdefault("_tapes", {})
    if key not in cache:
        cache[key] = make_tape(function())
    return cache[key]


def content_key(tape: Tape) -> bytes:
    """A digest of what ``tape`` computes: its instructions, constants and sizes (kept with the tape, which
    never changes: an MPC asks for its reference's tape at every step)."""
    key = tape.__dict__.get("_content_key")
    if key is None:
        h = hashlib.sha1()
        for arr in tape.arrays():
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(repr((tape.work, tape.sizes_in, tape.sizes_out)).encode())
        key = tape.__dict__["_content_key"] = h.digest()   # frozen: past __setattr__, into the instance
    return key


#: tapes of graphs built from another traced graph alone (a plant's RK4 period from its ``f`` and ``g``), by
#: the content of that graph: every run builds its plant anew, and its period's graph is the last run's
_DERIVED: dict = {}
#: at most this many kept (then the cache starts again)
MAX_DERIVED = 64


def derived_tape(traced, key, base: Tape, function) -> Tape:
    """:func:`traced_tape` for a function built from ``base``'s graph alone (and ``key``): made once per
    process for each content of ``base`` — building the graph and its tape costs milliseconds per run."""
    cache = traced.__dict__.setdefault("_tapes", {})
    if key not in cache:
        shared = (content_key(base), key)
        tape = _DERIVED.get(shared)
        if tape is None:
            if len(_DERIVED) >= MAX_DERIVED:
                _DERIVED.clear()
            tape = _DERIVED[shared] = make_tape(function())
        cache[key] = tape
    return cache[key]


@kernel
def _sign(x):
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else (0.0 if x == 0.0 else x))


@kernel
def _fmin(x, y):
    if x != x:
        return y
    if y != y:
        return x
    return x if x <= y else y


@kernel
def _fmax(x, y):
    if x != x:
        return y
    if y != y:
        return x
    return x if x >= y else y


@kernel
def run_tape(op, a, b, o, c, w, x, y):
    """Run a tape: ``x`` the inputs' nonzeros end to end, ``y`` the outputs' (zeroed first: CasADi never
    writes a structural zero), ``w`` a work vector of the tape's ``work`` slots.  Returns the number of
    the first instruction it could not run, or −1."""
    for i in range(y.shape[0]):
        y[i] = 0.0
    for k in range(op.shape[0]):
        q = op[k]
        # the common ones first: a graph of f, g and RK4 is mostly products and sums
        if q == OP_MUL:
            w[o[k]] = w[a[k]] * w[b[k]]
        elif q == OP_ADD:
            w[o[k]] = w[a[k]] + w[b[k]]
        elif q == OP_SUB:
            w[o[k]] = w[a[k]] - w[b[k]]
        elif q == OP_CONST:
            w[o[k]] = c[k]
        elif q == OP_INPUT:
            w[o[k]] = x[a[k]]
        elif q == OP_OUTPUT:
            y[o[k]] = w[a[k]]
        elif q == OP_DIV:
            w[o[k]] = w[a[k]] / w[b[k]]
        elif q == OP_NEG:
            w[o[k]] = -w[a[k]]
        elif q == OP_SQ:
            w[o[k]] = w[a[k]] * w[a[k]]
        elif q == OP_SIN:
            w[o[k]] = math.sin(w[a[k]])
        elif q == OP_COS:
            w[o[k]] = math.cos(w[a[k]])
        elif q == OP_TWICE:
            w[o[k]] = 2.0 * w[a[k]]
        elif q == OP_INV:
            w[o[k]] = 1.0 / w[a[k]]
        elif q == OP_ASSIGN:
            w[o[k]] = w[a[k]]
        elif q == OP_TANH:
            w[o[k]] = math.tanh(w[a[k]])
        elif q == OP_EXP:
            w[o[k]] = math.exp(w[a[k]])
        elif q == OP_SQRT:
            w[o[k]] = np.sqrt(w[a[k]])
        elif q == OP_FABS:
            w[o[k]] = abs(w[a[k]])
        elif q == OP_POW or q == OP_CONSTPOW:
            w[o[k]] = np.power(w[a[k]], w[b[k]])
        elif q == OP_LOG:
            w[o[k]] = np.log(w[a[k]])
        elif q == OP_TAN:
            w[o[k]] = math.tan(w[a[k]])
        elif q == OP_ASIN:
            w[o[k]] = np.arcsin(w[a[k]])
        elif q == OP_ACOS:
            w[o[k]] = np.arccos(w[a[k]])
        elif q == OP_ATAN:
            w[o[k]] = math.atan(w[a[k]])
        elif q == OP_ATAN2:
            w[o[k]] = math.atan2(w[a[k]], w[b[k]])
        elif q == OP_SINH:
            w[o[k]] = math.sinh(w[a[k]])
        elif q == OP_COSH:
            w[o[k]] = math.cosh(w[a[k]])
        elif q == OP_LT:
            w[o[k]] = 1.0 if w[a[k]] < w[b[k]] else 0.0
        elif q == OP_LE:
            w[o[k]] = 1.0 if w[a[k]] <= w[b[k]] else 0.0
        elif q == OP_EQ:
            w[o[k]] = 1.0 if w[a[k]] == w[b[k]] else 0.0
        elif q == OP_NE:
            w[o[k]] = 1.0 if w[a[k]] != w[b[k]] else 0.0
        elif q == OP_NOT:
            w[o[k]] = 1.0 if w[a[k]] == 0.0 else 0.0
        elif q == OP_AND:
            w[o[k]] = 1.0 if (w[a[k]] != 0.0 and w[b[k]] != 0.0) else 0.0
        elif q == OP_OR:
            w[o[k]] = 1.0 if (w[a[k]] != 0.0 or w[b[k]] != 0.0) else 0.0
        elif q == OP_FLOOR:
            w[o[k]] = np.floor(w[a[k]])
        elif q == OP_CEIL:
            w[o[k]] = np.ceil(w[a[k]])
        elif q == OP_SIGN:
            w[o[k]] = _sign(w[a[k]])
        elif q == OP_IF_ELSE_ZERO:
            w[o[k]] = w[b[k]] if w[a[k]] != 0.0 else 0.0
        elif q == OP_FMIN:
            w[o[k]] = _fmin(w[a[k]], w[b[k]])
        elif q == OP_FMAX:
            w[o[k]] = _fmax(w[a[k]], w[b[k]])
        else:
            return k
    return -1


@intrinsic
def _call_native(typingctx, fn, x, y):
    """Call the machine code at address ``fn`` as ``void f(double *x, double *y)`` on the arrays' data."""
    from llvmlite import ir
    from numba.core import types

    vec = types.Array(types.float64, 1, "C")
    if not (isinstance(fn, types.Integer) and x == vec and y == vec):   # the code reads x and y densely
        return None

    def codegen(context, builder, sig, args):
        ptr = ir.DoubleType().as_pointer()
        f = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [ptr, ptr]).as_pointer())
        xs = context.make_array(sig.args[1])(context, builder, args[1])
        ys = context.make_array(sig.args[2])(context, builder, args[2])
        builder.call(f, [xs.data, ys.data])
        return context.get_dummy_value()

    return types.void(fn, x, y), codegen


@kernel
def evaluate(program, w, x, y):
    """Run a tape given as :meth:`Tape.program`: its machine code where it has one, else :func:`run_tape`
    (the same numbers: the machine code performs the same operations in the same order)."""
    op, a, b, o, c, native = program
    if native != 0:
        _call_native(native, x, y)
    else:
        run_tape(op, a, b, o, c, w, x, y)


@kernel
def evaluate_rows(program, w, X, Y):
    """:func:`evaluate` once per row: row ``i`` of ``Y`` (the flat outputs) at row ``i`` of ``X`` (the flat
    inputs)."""
    for i in range(X.shape[0]):
        evaluate(program, w, X[i], Y[i])
