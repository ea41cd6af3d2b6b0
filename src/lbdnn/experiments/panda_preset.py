"""The rule the Franka Panda presets' gains come from, and the Panda's reference (docs/robots.md).

The presets themselves are settings (:func:`lbdnn.presets.panda`); this module derives their constants.

**The gain rule** (fixed before any closed-loop comparison, the same for every method).  Every
method shares the feedback law ``u = g⁺(ẍ_d − (α1 + k_r) r + (α1² − 1) e − w)``; with a perfect
``w`` the error obeys ``ė = −α1 e + r``, ``ṙ = −e − k_r r + (f − w)``, so the drift a method fails to
cancel leaves a residual ``e ≈ (f − w)/(α1 k_r + 1)``.  On the Panda the drift (mostly gravity,
RMS ‖f‖ ≈ 55 rad/s² along the reference) is ≈ 22 times the two-link's (≈ 2.5 rad/s²), so:

- every *bandwidth* gain of the paper's two-link preset — α1, k_r (feedback) and α2, k_f (observer) — is
  multiplied by ``c = √(F_panda / F_two-link) = 4.675``, which keeps the residual that an uncompensated
  drift leaves at the paper's relative size (``α1 k_r`` scales with ``c²``), and keeps the observer
  ``Δt·α2 = 0.47`` inside the forward-Euler stability range;
- the adaptation gains (α3, Γ(0), β0, κ0, k_θ, θ̄) and the network are the paper's, unscaled: they act on
  the network's weights, not on a closed-loop time constant;
- the NMPC keeps the paper's horizon, model step and state weights, with the shared α1; its input
  weight is scaled so that effort weighs as much relative to tracking as on the two-link,
  ``r_u = 10⁻⁴ (τ_two-link / τ_panda)² = 1.403e-6`` (τ: RMS ‖torque‖ the reference needs), and its box is
  the arm's own torque limits from the URDF (87 N·m on joints 1–4, 12 N·m on 5–7).

``F`` and ``τ`` are RMS norms along each arm's reference over 100 s (:func:`gain_rule`, which
``tests/test_panda.py`` runs to check the constants of :mod:`lbdnn.presets`; docs/robots.md applies it to a UR5).
"""
from __future__ import annotations

import math

from ..config import MPCConfig
from ..presets import PANDA_HOME

#: Each joint: two sines of 0.2 rad at incommensurate frequencies (0.40–1.18 and 1.10–2.12 rad/s), so
#: all seven joints move at once, within ±0.4 rad of home and at most 0.66 rad/s.
REFERENCE_AMPLITUDE = 0.2


def reference_arrays():
    """``(center, amplitudes, frequencies, phases)`` of the Panda's reference (``MultiSineReference``)."""
    import numpy as np

    j = np.arange(7)
    freqs = np.column_stack([0.4 + 0.13 * j, 1.1 + 0.17 * j])
    phases = np.column_stack([2 * np.pi * j / 7, np.pi / 3 + 4 * np.pi * j / 7])
    return np.array(PANDA_HOME), REFERENCE_AMPLITUDE, freqs, phases


def drift_and_torque_rms(plant, reference, duration: float = 100.0, dt: float = 0.05) -> tuple[float, float]:
    """RMS ‖f‖ and RMS ‖torque‖ (``g⁻¹(ẍ_d − f)``) along ``reference`` over ``[0, duration)``, sampled every ``dt``."""
    import numpy as np

    X, V, A = reference.sample(np.arange(0.0, duration, dt))
    F = np.array([plant.f(x, v) for x, v in zip(X, V)])
    tau = np.array([np.linalg.solve(plant.g(x, v), a - f) for x, v, a, f in zip(X, V, A, F)])
    return math.sqrt(np.mean(np.sum(F ** 2, 1))), math.sqrt(np.mean(np.sum(tau ** 2, 1)))


def gain_rule(plant, reference) -> tuple[float, float]:
    """The rule for any arm (module docstring): ``(c, r_u)`` from its drift and torque along its reference,
    against the paper's two-link on its own; then :func:`lbdnn.presets.panda_gains` ``(c)`` and ``MPCConfig(r_u=r_u)``."""
    from ..plants import TwoLink
    from ..references import TwoLinkReference

    F2, T2 = drift_and_torque_rms(TwoLink(), TwoLinkReference())
    F, T = drift_and_torque_rms(plant, reference)
    return math.sqrt(F / F2), MPCConfig().r_u * (T2 / T) ** 2   # the paper's r_u = 1e-4
