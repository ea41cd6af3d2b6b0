"""A traced CasADi SX function turned into a numba kernel: the same graph, compiled to machine code.

CasADi's virtual machine evaluates a traced plant or reference (:mod:`lbdnn.traced`) instruction by
instruction, and each call from Python costs a few µs of overhead around it.  The instruction list is
also a straight-line program: :func:`numba_function` writes it out as Python source — one assignment per
instruction, ``w3 = w1 * w2`` — and compiles that with numba (:mod:`lbdnn.jit`'s settings, cached in the
user cache directory under a digest of the source, so each distinct graph compiles once per machine).
Nothing is written by hand: the source is the graph the plant's own ``dynamics`` built.

An instruction this translation does not know (a nested function call, a matrix operation) raises
:class:`Untranslatable`; the caller then keeps CasADi's machine.  Whoever uses the result checks it
against the Python evaluation, as for every trace.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile

import numpy as np

from .jit import cache_dir


class Untranslatable(ValueError):
    """The graph holds an instruction :func:`numba_function` does not translate."""


def _ops() -> dict:
    import casadi as ca

    unary = {"NEG": "-{a}", "EXP": "math.exp({a})", "LOG": "_log({a})", "SQRT": "_sqrt({a})", "SQ": "{a} * {a}",
             "TWICE": "2.0 * {a}", "SIN": "math.sin({a})", "COS": "math.cos({a})", "TAN": "math.tan({a})",
             "ASIN": "_asin({a})", "ACOS": "_acos({a})", "ATAN": "math.atan({a})", "FLOOR": "np.floor({a})",
             "CEIL": "np.ceil({a})", "FABS": "abs({a})", "SIGN": "_sign({a})", "INV": "1.0 / {a}",
             "SINH": "math.sinh({a})", "COSH": "math.cosh({a})", "TANH": "math.tanh({a})",
             "ASINH": "math.asinh({a})", "ACOSH": "_acosh({a})", "ATANH": "_atanh({a})", "ERF": "math.erf({a})",
             "LOG1P": "_log1p({a})", "EXPM1": "math.expm1({a})", "NOT": "(1.0 if {a} == 0.0 else 0.0)",
             "ASSIGN": "{a}"}
    binary = {"ADD": "{a} + {b}", "SUB": "{a} - {b}", "MUL": "{a} * {b}", "DIV": "{a} / {b}",
              "POW": "_pow({a}, {b})", "CONSTPOW": "_pow({a}, {b})", "ATAN2": "math.atan2({a}, {b})",
              "LT": "(1.0 if {a} < {b} else 0.0)", "LE": "(1.0 if {a} <= {b} else 0.0)",
              "EQ": "(1.0 if {a} == {b} else 0.0)", "NE": "(1.0 if {a} != {b} else 0.0)",
              "AND": "(1.0 if ({a} != 0.0 and {b} != 0.0) else 0.0)",
              "OR": "(1.0 if ({a} != 0.0 or {b} != 0.0) else 0.0)", "FMIN": "_fmin({a}, {b})",
              "FMAX": "_fmax({a}, {b})", "FMOD": "_fmod({a}, {b})", "COPYSIGN": "math.copysign({a}, {b})",
              "IF_ELSE_ZERO": "({b} if {a} != 0.0 else 0.0)", "HYPOT": "math.hypot({a}, {b})"}
    table = {getattr(ca, f"OP_{k}"): (1, v) for k, v in unary.items()}
    table.update({getattr(ca, f"OP_{k}"): (2, v) for k, v in binary.items()})
    return table


#: Helpers with CasADi's (C's) semantics where Python's math module would raise or differ.
_PRELUDE = '''import math
import numpy as np
from lbdnn.jit import kernel

NAN = float("nan")


@kernel
def _sqrt(a):
    return math.sqrt(a) if a >= 0.0 else NAN


@kernel
def _log(a):
    return math.log(a) if a > 0.0 else (-math.inf if a == 0.0 else NAN)


@kernel
def _log1p(a):
    return math.log1p(a) if a > -1.0 else (-math.inf if a == -1.0 else NAN)


@kernel
def _asin(a):
    return math.asin(a) if -1.0 <= a <= 1.0 else NAN


@kernel
def _acos(a):
    return math.acos(a) if -1.0 <= a <= 1.0 else NAN


@kernel
def _acosh(a):
    return math.acosh(a) if a >= 1.0 else NAN


@kernel
def _atanh(a):
    if -1.0 < a < 1.0:
        return math.atanh(a)
    return math.copysign(math.inf, a) if abs(a) == 1.0 else NAN


@kernel
def _pow(a, b):
    return np.power(a, b)


@kernel
def _fmod(a, b):
    return np.fmod(a, b)


@kernel
def _sign(a):
    return 1.0 if a > 0.0 else (-1.0 if a < 0.0 else (0.0 if a == 0.0 else NAN))


@kernel
def _fmin(a, b):
    if a != a:
        return b
    if b != b:
        return a
    return a if a <= b else b


@kernel
def _fmax(a, b):
    if a != a:
        return b
    if b != b:
        return a
    return a if a >= b else b
'''


def source(fn, name: str = "traced") -> str:
    """Python source of a kernel ``name(in_0, …, out_0, …)`` evaluating the SX function ``fn`` on flat
    float arrays (each input and output by its nonzeros, CasADi's column-major order)."""
    import casadi as ca

    if not fn.is_a("SXFunction"):
        raise Untranslatable(f"{fn.name()} is not an SX function")
    ops = _ops()
    ins = [f"in_{i}" for i in range(fn.n_in())]
    outs = [f"out_{i}" for i in range(fn.n_out())]
    lines = [f"@kernel\ndef {name}({', '.join(ins + outs)}):"]
    for o in outs:            # outputs CasADi never writes are structural zeros
        lines.append(f"    {o}[:] = 0.0")
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        i, o = fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"    w{o[0]} = in_{i[0]}[{i[1]}]")
        elif op == ca.OP_OUTPUT:
            lines.append(f"    out_{o[0]}[{o[1]}] = w{i[0]}")
        elif op == ca.OP_CONST:
            lines.append(f"    w{o[0]} = {_literal(float(fn.instruction_constant(k)))}")
        elif op in ops:
            arity, template = ops[op]
            args = {"a": f"w{i[0]}", "b": f"w{i[1]}" if arity == 2 else ""}
            lines.append(f"    w{o[0]} = {template.format(**args)}")
        else:
            raise Untranslatable(f"{fn.name()}: CasADi instruction {op} has no translation")
    lines.append("    return 0")
    return _PRELUDE + "\n\n" + "\n".join(lines) + "\n"


def _literal(c: float) -> str:
    if c != c:
        return "NAN"
    if c in (float("inf"), float("-inf")):
        return "math.inf" if c > 0 else "-math.inf"
    return repr(c)


def numba_function(fn):
    """The compiled kernel of the SX function ``fn`` (see :func:`source`), loaded from a module file named
    by the digest of its source, so that numba's cache finds it again in the next process."""
    text = source(fn)
    digest = hashlib.sha1(text.encode()).hexdigest()[:20]
    folder = cache_dir() / "traced"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"traced_{digest}.py"
    if not path.is_file():   # written atomically: another process may be reading or writing it too
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    modname = f"lbdnn_traced_{digest}"
    module = sys.modules.get(modname)
    if module is None:
        spec = importlib.util.spec_from_file_location(modname, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules[modname] = module
    return module.traced


class Compiled:
    """A CasADi SX function run as its numba kernel, with :class:`lbdnn.traced.Buffered`'s interface:
    arguments copied into preallocated arrays, results returned in arrays reused by the next call."""

    def __init__(self, fn):
        self.fn = fn
        self.kernel = numba_function(fn)
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.results = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.kernel(*self.args, *self.results)   # compile (or load) now, not in the first step

    def __call__(self, *args) -> list[np.ndarray]:
        for buf, a in zip(self.args, args):
            buf[:] = a
        self.kernel(*self.args, *self.results)
        return self.results
