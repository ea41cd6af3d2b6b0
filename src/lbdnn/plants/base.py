"""The plant protocol: ``ẍ = f(x, ẋ) + g(x, ẋ) u``.

Implement your own plant by subclassing :class:`Plant` and writing
:meth:`Plant.dynamics` once against the ``ops`` namespace (see
:mod:`lbdnn.plants.ops`).  Numeric ``f``/``g`` and the symbolic model used by
the NMPC both come from that one method.
"""
from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ..traced import Traceable
from .ops import NUMPY


class Plant(Traceable, ABC):
    """A second-order, fully actuated plant.

    Attributes
    ----------
    n : int
        Number of generalized coordinates (``x ∈ Rⁿ``).
    m : int
        Number of inputs (``u ∈ Rᵐ``); ``g`` is ``n × m`` with full row rank.
    name : str
        Short identifier used in results.
    """

    n: int
    m: int
    name: str = "plant"

    @abstractmethod
    def dynamics(self, x, xdot, ops=NUMPY):
        """Return ``(f, g)`` at ``(x, ẋ)``, written with ``ops`` functions only.

        ``x`` and ``xdot`` are indexable length-``n`` vectors (numpy arrays or
        CasADi symbols).  Must return ``f`` of shape ``(n,)`` and ``g`` of shape
        ``(n, m)`` (CasADi column vector / matrix in symbolic mode).
        """

    def f(self, x, xdot) -> np.ndarray:
        """Drift ``f(x, ẋ)`` at the state ``x`` and its derivative ``xdot``, shape ``(n,)``."""
        return self.fg(x, xdot)[0]

    def g(self, x, xdot) -> np.ndarray:
        """Input matrix ``g(x, ẋ)`` at the state ``x`` and its derivative ``xdot``, shape ``(n, m)``."""
        return self.fg(x, xdot)[1]

    def compile(self) -> "Plant":
        """Evaluate ``fg`` and the simulator's RK4 steps through CasADi functions traced from :meth:`dynamics`
        (:mod:`lbdnn.plants.compiled_model`), ≈ 10× faster than walking the equations in Python, and give the
        compiled loop its tapes; returns ``self``.  A plant whose equations cannot be traced stays eager
        (:attr:`compile_note` says why); a URDF arm's trace serves the compiled loop alone (its Python paths
        keep Pinocchio: ``CompiledPlant.eager``).

        Idempotent; compiling again after an attribute changed rebuilds.  The simulator and the
        controllers call it; ``engine = "reference"`` runs without it.
        """
        return super().compile()

    def _trace(self):
        if type(self).fg is not Plant.fg:   # its own fg (e.g. Pinocchio's): nothing of ours to compile
            return None, f"{type(self).__name__} evaluates fg itself"
        from .compiled_model import compile_plant

        return compile_plant(self)

    def fg(self, x, xdot) -> tuple[np.ndarray, np.ndarray]:
        """Both ``f`` and ``g`` at ``x`` and ``xdot`` in one evaluation (what the simulator uses)."""
        c = self.__dict__.get("_compiled")
        if c is not None and c.eager:
            return c.fg(x, xdot)
        f, g = self.dynamics(np.asarray(x, dtype=float), np.asarray(xdot, dtype=float), NUMPY)
        f, g = np.asarray(f, dtype=float), np.asarray(g, dtype=float)
        if f.size != self.n or g.size != self.n * self.m:
            raise ValueError(f"{type(self).__name__}.dynamics returned f of shape {f.shape} and g of shape {g.shape}; "
                             f"the plant has n = {self.n}, m = {self.m}: f must be ({self.n},), g ({self.n}, {self.m})")
        return f.reshape(self.n), g.reshape(self.n, self.m)

    def accel(self, x, xdot, u) -> np.ndarray:
        """``ẍ = f + g u`` at the state ``x``, its derivative ``xdot`` and the input ``u`` — what the eager
        integrator evaluates at each stage.  A plant that has ``ẍ`` cheaper than ``f`` and ``g`` may override it
        (:class:`~lbdnn.plants.urdf.URDFArm`: one articulated-body pass)."""
        f, g = self.fg(x, xdot)
        return f + g @ u

    def f_batch(self, X: np.ndarray) -> np.ndarray:
        """``f`` at each row of ``X = [x, ẋ]`` (shape ``(N, 2n)``) → ``(N, n)``."""
        n = self.n
        return np.array([self.f(row[:n], row[n:]) for row in np.atleast_2d(X)])

    def with_params(self, **changes) -> "Plant":
        """A copy of this plant with some of its ``params`` (a dataclass) changed, e.g. ``f1=6.0``.

        Used for plant-parameter drift (:mod:`lbdnn.faults`).  The default copies the plant and
        replaces ``params``; a plant that caches values derived from its parameters overrides it.
        """
        import copy
        import dataclasses

        params = getattr(self, "params", None)
        if params is None or not dataclasses.is_dataclass(params):
            raise TypeError(f"{type(self).__name__} has no `params` dataclass; override with_params() to change it")
        new = copy.copy(self)
        new.params = dataclasses.replace(params, **changes)
        return new

    def to_dict(self) -> dict:
        """Parameters, for saving with a run."""
        return {"name": self.name}
