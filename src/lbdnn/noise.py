"""Measurement noise at a given SNR.

Per group (positions, velocities), the noise variance is the mean square of
that group's reference signal over the run divided by ``10^(SNR/10)``.
"""
from __future__ import annotations

import numpy as np


def noise_std(xr: np.ndarray, vr: np.ndarray, snr_db: float) -> tuple[float, float]:
    """Standard deviations for the position and velocity groups."""
    if not np.isfinite(snr_db):
        return 0.0, 0.0
    scale = 10.0 ** (-snr_db / 10.0)
    return float(np.sqrt(np.mean(xr ** 2) * scale)), float(np.sqrt(np.mean(vr ** 2) * scale))


def measurement_noise(rng: np.random.Generator, steps: int, n: int, std_pos: float, std_vel: float) -> np.ndarray:
    """Additive white Gaussian noise for every sample, shape ``(steps, 2n)``."""
    w = rng.standard_normal((steps, 2 * n))
    w[:, :n] *= std_pos
    w[:, n:] *= std_vel
    return w
