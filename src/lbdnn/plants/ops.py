"""Array namespaces in which a plant writes its equations once.

A plant's dynamics are written against a tiny namespace (``sin``, ``cos``,
``abs``, ``matrix``, ``solve`` ...).  :data:`NUMPY` evaluates them numerically;
:data:`CASADI` builds the same expressions symbolically, so the NMPC's internal
model is the plant's own equations, never a hand-written copy.
"""
from __future__ import annotations

import math

import numpy as np


class NumpyOps:
    """Numeric evaluation with numpy (the default).

    A plant's equations are mostly scalar arithmetic on a handful of entries, where
    numpy's per-call overhead (≈ 1 µs) dwarfs the work, and the simulator evaluates
    them 17 times per control period.  So scalars stay Python floats (``math``
    functions, :meth:`index` returns a float), and the 2×2 solve is written out.
    The arithmetic is the same IEEE double arithmetic; only the last bit of a
    ``sin``/``cos`` may differ from numpy's.  Arrays still go through numpy.
    """

    name = "numpy"

    @staticmethod
    def sin(x):
        return math.sin(x) if isinstance(x, float) else np.sin(x)

    @staticmethod
    def cos(x):
        return math.cos(x) if isinstance(x, float) else np.cos(x)

    @staticmethod
    def tan(x):
        return math.tan(x) if isinstance(x, float) else np.tan(x)

    @staticmethod
    def abs(x):
        return abs(x) if isinstance(x, float) else np.abs(x)

    @staticmethod
    def matrix(rows):
        """Build a 2-D array from a nested list of scalars."""
        return np.array(rows, dtype=float)

    @staticmethod
    def vector(items):
        return np.array(items, dtype=float)

    @staticmethod
    def diag(items):
        d = np.asarray(items, dtype=float)
        if d.ndim != 1:
            return np.diag(d)
        out = np.zeros((d.size, d.size))
        out.flat[:: d.size + 1] = d
        return out

    @staticmethod
    def solve(a, b):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if a.shape == (2, 2) and 1 <= b.ndim <= 2 and b.shape[0] == 2:
            # Closed form (Cramer): np.linalg.solve's call overhead dominates at this size.
            (a00, a01), (a10, a11) = a.tolist()
            det = a00 * a11 - a01 * a10
            if det == 0.0 or not math.isfinite(det):
                raise np.linalg.LinAlgError("Singular matrix")
            if b.ndim == 1:
                b0, b1 = b.tolist()
                return np.array([(a11 * b0 - a01 * b1) / det, (a00 * b1 - a10 * b0) / det])
            if b.shape == (2, 2):
                (b00, b01), (b10, b11) = b.tolist()
                return np.array([[(a11 * b00 - a01 * b10) / det, (a11 * b01 - a01 * b11) / det],
                                 [(a00 * b10 - a10 * b00) / det, (a00 * b11 - a10 * b01) / det]])
            b0, b1 = b.tolist()
            return np.array([[(a11 * u - a01 * v) / det for u, v in zip(b0, b1)],
                             [(a00 * v - a10 * u) / det for u, v in zip(b0, b1)]])
        return np.linalg.solve(a, b)

    _eyes: dict = {}

    @classmethod
    def eye(cls, n):
        e = cls._eyes.get(n)
        if e is None:
            e = cls._eyes[n] = np.eye(n)
        return e.copy()                    # a fresh array: callers may write to it

    @staticmethod
    def matmul(a, b):
        return a @ b

    @staticmethod
    def transpose(a):
        return a.T

    @staticmethod
    def index(v, i):
        r = v[i]
        return float(r) if type(r) is np.float64 else r


class CasadiOps:
    """Symbolic construction with CasADi (imported lazily)."""

    name = "casadi"

    def __init__(self):
        import casadi as ca

        self.ca = ca
        self.sin = ca.sin
        self.cos = ca.cos
        self.tan = ca.tan
        self.abs = ca.fabs

    def matrix(self, rows):
        ca = self.ca
        return ca.vertcat(*[ca.horzcat(*row) for row in rows])

    def vector(self, items):
        return self.ca.vertcat(*items)

    def diag(self, items):
        return self.ca.diag(self.ca.vertcat(*items))

    def solve(self, a, b):
        return self.ca.solve(a, b)

    def eye(self, n):
        return self.ca.DM.eye(n)

    def matmul(self, a, b):
        return self.ca.mtimes(a, b)

    def transpose(self, a):
        return a.T

    def index(self, v, i):
        return v[i]


NUMPY = NumpyOps()


def casadi_ops() -> CasadiOps:
    return CasadiOps()
