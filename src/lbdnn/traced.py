"""Python functions traced once with CasADi symbols and then called through preallocated buffers.

A plant's ``dynamics`` and a reference's ``__call__`` are plain Python over numbers; evaluating them
costs µs of interpreter time per call, thousands of times per simulated second.  Called once with CasADi
symbols instead, the same lines build an expression graph; CasADi's virtual machine then evaluates it
in a fraction of that (:class:`Buffered`: arguments and results live in numpy arrays bound to the graph
once, so a call is one copy in, one trigger, one copy out).  Whoever traces a function also checks the
trace against the Python evaluation before using it (a function that branches on its input, or draws
random numbers, cannot be traced faithfully), and keeps a :func:`fingerprint` of the object's attributes
to notice when they change.
"""
from __future__ import annotations

import hashlib
import pickle
from contextlib import contextmanager

import numpy as np

from . import watch


def as_column(value):
    """A traced result (CasADi matrix, numpy object array of symbols, list of symbols) as a dense SX column."""
    import casadi as ca

    if isinstance(value, (ca.SX, ca.DM)):
        return ca.densify(ca.vec(ca.SX(value)))
    items = np.asarray(value, dtype=object).ravel()
    return ca.densify(ca.vertcat(*[ca.SX(v) for v in items]))


class Buffered:
    """A CasADi function called through numpy buffers (one instance per thread: the buffers are shared)."""

    def __init__(self, fn):
        self.fn = fn
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.results = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._buf, self._trigger = fn.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.results):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args) -> list[np.ndarray]:
        """Evaluate at ``args`` (each copied into its buffer); returns the result buffers themselves."""
        for buf, a in zip(self.args, args):
            buf[:] = a
        self._trigger()
        return self.results

    def stats(self) -> dict:
        """The statistics of the last evaluation through these buffers (a solver's status, iterations)."""
        return self._buf.stats()


class Traceable:
    """What a plant and a reference share: ``compile()`` traces the object once (``_trace``, written by
    each), remembers the result with the :func:`fingerprint` of the attributes it was traced from, and
    leaves copies and pickles untraced.  The trace and its note live in the instance's ``__dict__``."""

    def _trace(self) -> tuple[object | None, str]:
        """``(traced function, "")`` or ``(None, why not)``."""
        raise NotImplementedError

    def compile(self):
        """Trace once (see the class's own docs); idempotent, and again after an attribute changed;
        returns ``self``."""
        fp = fingerprint(self)
        if fp is not None and self.__dict__.get("_compile_fp") == fp:
            return self                     # traced (or found untraceable) as it is now
        if fp is None:
            traced, note = None, f"{type(self).__name__}'s attributes do not pickle, so a change to them could not be noticed"
        else:
            traced, note = self._trace()
        self.__dict__.update(_compiled=traced, _compile_note=note, _compile_fp=fp)
        watch.changed()                     # a controller's compiled step was made from the old trace
        return self

    @property
    def compiled(self):
        """The traced functions, or ``None`` (not compiled, or not traceable)."""
        return self.__dict__.get("_compiled")

    @property
    def compile_note(self) -> str:
        """Why :meth:`compile` left this object as written ("" when traced or never asked)."""
        return self.__dict__.get("_compile_note", "")

    def __getstate__(self):
        # copies and pickles are untraced (a copy may change its parameters; CasADi buffers do not pickle)
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_compile")}


def fingerprint(obj) -> bytes | None:
    """A digest of ``obj``'s pickled state (``None`` when it does not pickle): a trace is stale once it
    changes.  The state is ``__getstate__``'s, so the trace itself never enters it."""
    try:
        return hashlib.sha1(pickle.dumps((type(obj).__qualname__, obj.__getstate__()), protocol=4)).digest()
    except Exception:   # noqa: BLE001 — any unpicklable attribute: not traced, the Python path runs
        return None


@contextmanager
def untraced(objs):
    """Run with the traces of ``objs`` set aside (the Python equations evaluated instead), then put back."""
    saved = [(o, o.__dict__.pop("_compiled")) for o in objs if o.compiled is not None]
    watch.changed()
    try:
        yield
    finally:
        for o, traced in saved:
            o.__dict__["_compiled"] = traced
        watch.changed()


def agrees(a, b, rtol: float) -> bool:
    """``b`` equals ``a`` up to rounding (NaN where ``a`` has NaN)."""
    a = np.asarray(a, dtype=float)
    scale = max(1.0, float(np.max(np.abs(a)))) if a.size and np.all(np.isfinite(a)) else 1.0
    return bool(np.allclose(b, a, rtol=rtol, atol=rtol * scale, equal_nan=True))
