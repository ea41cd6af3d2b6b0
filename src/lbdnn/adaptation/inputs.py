"""The arguments an adaptation law's ``update(dt, H, r, E)`` takes, checked where the laws meet Python.

The laws' kernels take n and p from ``H`` and index θ̂, Γ, ``r`` and ``E`` by them unchecked: a regressor of
another width, or an ``r`` shorter than H's rows, would be read or written out of bounds.  The controllers
pass arrays that fit (their own); a law used directly gets them checked here (a microsecond or two for
arrays that fit already, :func:`lbdnn.errors.check_array`).
"""
from __future__ import annotations

import numpy as np

from ..errors import SettingsError, check_array, check_number


def law_inputs(p: int, dt, H, r, E=None) -> tuple:
    """``(dt, H, r, E)`` as the kernels take them: ``dt`` > 0 and finite, ``H`` (n, p), ``r`` and ``E`` (n,)
    (``E`` may be ``None``), all finite — or a :class:`~lbdnn.errors.SettingsError` naming the argument."""
    dt = check_number("dt", dt)
    H = check_array("H", H, (None, p))
    n = H.shape[0]
    r = check_array("r", r, (n,))
    E = None if E is None else check_array("E", E, (n,))
    return dt, H, r, E


#: the relative slack of :func:`theta_rule`'s ball: the law's radial clip leaves ‖θ̂‖ a rounding error above
#: θ̄ + ε, and a θ̂ read from the law must be writable back
BALL_ROUNDING = 1e-12


def scaled_norm(v: np.ndarray) -> float:
    """‖v‖ of finite entries without overflow (entries near 1e200 squared would be inf)."""
    big = float(np.max(np.abs(v))) if v.size else 0.0
    return big * float(np.linalg.norm(v / big)) if big > 0 else 0.0


def theta_rule(adaptation, value) -> np.ndarray:
    """θ̂ written to an adaptation law from outside (``law.theta = …``; :meth:`reset` writes θ̂(0) itself): a copy
    of ``p`` finite numbers (the kernels index θ̂ by the network's p unchecked, and write it in place) inside the
    projection's ball ‖θ̂‖ ≤ θ̄ + ε (to rounding, :data:`BALL_ROUNDING`), which the law keeps from there on — or
    a :class:`~lbdnn.errors.SettingsError` naming ``adaptation.theta``."""
    th = np.array(check_array("adaptation.theta", value, (adaptation.theta0.size,)), dtype=float)
    radius = adaptation.projection.radius
    norm = scaled_norm(th)
    if not norm <= radius * (1.0 + BALL_ROUNDING):
        raise SettingsError("adaptation.theta", f"must lie in the projection's ball ‖θ̂‖ ≤ θ̄ + ε = {radius:.10g}, got "
                            f"‖θ̂‖ = {norm:.10g}")
    return th
