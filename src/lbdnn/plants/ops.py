"""Array namespaces in which a plant writes its equations once.

A plant's dynamics are written against a tiny namespace (``sin``, ``cos``,
``abs``, ``matrix``, ``solve`` ...).  :data:`NUMPY` evaluates them numerically;
:data:`CASADI` builds the same expressions symbolically, so the NMPC's internal
model is the plant's own equations, never a hand-written copy.
"""
from __future__ import annotations

import numpy as np


class NumpyOps:
    """Numeric evaluation with numpy (the default)."""

    name = "numpy"
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    tan = staticmethod(np.tan)
    abs = staticmethod(np.abs)

    @staticmethod
    def matrix(rows):
        """Build a 2-D array from a nested list of scalars."""
        return np.array(rows, dtype=float)

    @staticmethod
    def vector(items):
        return np.array(items, dtype=float)

    @staticmethod
    def diag(items):
        return np.diag(np.asarray(items, dtype=float))

    @staticmethod
    def solve(a, b):
        if a.shape == (2, 2):
            # Closed form: np.linalg.solve's call overhead dominates at this size.
            det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
            if det == 0.0 or not np.isfinite(det):
                raise np.linalg.LinAlgError("Singular matrix")
            adj = np.array([[a[1, 1], -a[0, 1]], [-a[1, 0], a[0, 0]]])
            return (adj @ b) / det
        return np.linalg.solve(a, b)

    @staticmethod
    def eye(n):
        return np.eye(n)

    @staticmethod
    def matmul(a, b):
        return a @ b

    @staticmethod
    def transpose(a):
        return a.T

    @staticmethod
    def index(v, i):
        return v[i]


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
