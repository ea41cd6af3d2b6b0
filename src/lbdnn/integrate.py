"""The plant integrator, written once over any array type that has ``+`` and scalar ``*``.

The simulator runs :func:`rk4` on numpy arrays (the eager engine); :mod:`lbdnn.plants.compiled` runs the
same function on CasADi symbols to build the compiled advance of a plant, so both engines take the same
steps in the same order.
"""
from __future__ import annotations


def rk4(deriv, X, h, steps: int, k1=None):
    """``steps`` classical RK4 steps of ``Ẋ = deriv(X)`` of size ``h``.

    ``k1`` is ``deriv(X)`` when the caller has it already (the simulator logs ``f`` at ``X``), which saves
    one evaluation; it is used for the first step only.
    """
    for i in range(steps):
        if i > 0 or k1 is None:
            k1 = deriv(X)
        k2 = deriv(X + 0.5 * h * k1)
        k3 = deriv(X + 0.5 * h * k2)
        k4 = deriv(X + h * k3)
        X = X + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return X

