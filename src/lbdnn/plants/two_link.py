"""Two-link planar manipulator (paper Appendix IX.1).

``M(x) ẍ + C(x, ẋ) ẋ + F ẋ = u``, so ``f = −M⁻¹ (C ẋ + F ẋ)`` and ``g = M⁻¹``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from .base import Plant
from .ops import NUMPY


@dataclass(frozen=True)
class TwoLinkParams:
    """Physical parameters (kg·m² and N·m·s)."""

    p1: float = 3.473
    """Inertia term of link 1 plus link 2 (kg·m²)."""
    p2: float = 0.196
    """Inertia of link 2 (kg·m²)."""
    p3: float = 0.242
    """Coupling inertia (kg·m²)."""
    f1: float = 5.3
    """Viscous friction of joint 1 (N·m·s)."""
    f2: float = 1.1
    """Viscous friction of joint 2 (N·m·s)."""


class TwoLink(Plant):
    """The paper's two-link manipulator; ``n = m = 2``; ``params``: its :class:`TwoLinkParams` (default the paper's)."""

    n = 2
    m = 2
    name = "two-link"

    def __init__(self, params: TwoLinkParams | None = None):
        self.params = params or TwoLinkParams()

    def mass_matrix(self, x, ops=NUMPY):
        """The inertia matrix ``M(x)`` (2×2) at the joint angles ``x``, written with ``ops``."""
        p = self.params
        c2 = ops.cos(x[1])
        return ops.matrix([[p.p1 + 2 * p.p3 * c2, p.p2 + p.p3 * c2], [p.p2 + p.p3 * c2, p.p2]])

    def dynamics(self, x, xdot, ops=NUMPY):
        p = self.params
        s2 = ops.sin(x[1])
        M = self.mass_matrix(x, ops)
        C = ops.matrix([[-p.p3 * s2 * xdot[1], -p.p3 * s2 * (xdot[0] + xdot[1])], [p.p3 * s2 * xdot[0], 0.0]])
        F = ops.diag([p.f1, p.f2])
        xdot_vec = ops.vector([xdot[0], xdot[1]])
        f = -ops.solve(M, ops.matmul(C, xdot_vec) + ops.matmul(F, xdot_vec))
        g = ops.solve(M, ops.eye(2))
        return f, g

    def with_params(self, **changes) -> "TwoLink":
        """A two-link with some parameters changed, e.g. ``with_params(f1=10.6, f2=2.2)``."""
        return type(self)(replace(self.params, **changes))

    def to_dict(self) -> dict:
        return {"name": self.name, **asdict(self.params)}
