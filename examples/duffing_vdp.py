"""A worked example of your own system: two coupled Duffing–van der Pol oscillators.

    ẍ1 = μ1 (1 − x1²) ẋ1 − k1 x1 − b1 x1³ − kc (x1 − x2) + [g u]_1
    ẍ2 = μ2 (1 − x2²) ẋ2 − k2 x2 − b2 x2³ − kc (x2 − x1) + [g u]_2

The van der Pol damping μ_i (1 − x_i²) ẋ_i (negative near the origin: the open loop is unstable
and settles on a limit cycle), the hardening Duffing stiffness k_i x_i + b_i x_i³ and the coupling
spring kc are the unknown drift f(x, ẋ) that the controller identifies online.  The input matrix g
is a known constant invertible matrix (two actuators, each acting on both masses).

Run it from the repository root::

    lbdnn run examples/duffing_vdp.toml --out results/duffing

Nothing in lbdnn knows this file: the settings name it (``plant = "duffing_vdp.py:DuffingVanDerPol"``).
"""
from __future__ import annotations

import numpy as np

from lbdnn.plants import Plant
from lbdnn.plants.ops import NUMPY
from lbdnn.references import Reference


class DuffingVanDerPol(Plant):
    """Two coupled Duffing–van der Pol oscillators, ``n = m = 2``, constant known ``g``."""

    n = 2
    m = 2
    name = "duffing-vdp"

    def __init__(self, mu=(1.0, 0.6), k=(1.0, 2.0), b=(2.0, 1.0), kc=0.5, g=((1.0, 0.3), (-0.2, 0.8))):
        self.mu, self.k, self.b, self.kc = tuple(mu), tuple(k), tuple(b), float(kc)
        self.gain = tuple(tuple(float(v) for v in row) for row in g)

    def dynamics(self, x, xdot, ops=NUMPY):
        # Written with `ops` only, so the same lines give numeric f, g and the NMPC's CasADi model.
        (mu1, mu2), (k1, k2), (b1, b2), kc = self.mu, self.k, self.b, self.kc
        x1, x2, v1, v2 = x[0], x[1], xdot[0], xdot[1]
        f1 = mu1 * (1 - x1 * x1) * v1 - k1 * x1 - b1 * x1 * x1 * x1 - kc * (x1 - x2)
        f2 = mu2 * (1 - x2 * x2) * v2 - k2 * x2 - b2 * x2 * x2 * x2 - kc * (x2 - x1)
        return ops.vector([f1, f2]), ops.matrix([list(row) for row in self.gain])

    def to_dict(self) -> dict:
        return {"name": self.name, "mu": self.mu, "k": self.k, "b": self.b, "kc": self.kc, "g": self.gain}


class TwoToneReference(Reference):
    """``x_d = [a sin(ω1 t), a cos(ω2 t) sin(ω3 t)]`` with analytic ``ẋ_d`` and ``ẍ_d``."""

    n = 2

    def __init__(self, amplitude=0.25, w1=1.0, w2=0.7, w3=1.3):
        self.a, self.w1, self.w2, self.w3 = float(amplitude), float(w1), float(w2), float(w3)

    def __call__(self, t):
        a, w1, w2, w3 = self.a, self.w1, self.w2, self.w3
        s1, c1 = np.sin(w1 * t), np.cos(w1 * t)
        s2, c2 = np.sin(w2 * t), np.cos(w2 * t)
        s3, c3 = np.sin(w3 * t), np.cos(w3 * t)
        # x2 = a c2 s3;  derivatives by the product rule.
        x2 = a * c2 * s3
        v2 = a * (-w2 * s2 * s3 + w3 * c2 * c3)
        a2 = a * (-(w2 * w2 + w3 * w3) * c2 * s3 - 2 * w2 * w3 * s2 * c3)
        return (np.array([a * s1, x2]), np.array([a * w1 * c1, v2]), np.array([-a * w1 * w1 * s1, a2]))
