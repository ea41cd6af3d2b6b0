"""Metrics of Tables I–III. Each is a plain function of a :class:`SimulationResult`."""
from __future__ import annotations

import numpy as np

from .results import SimulationResult


def fmt_metric(v, digits: int = 3) -> str:
    """A metric for a table: fixed digits, ``N/A`` where it does not apply."""
    return "N/A" if v is None else f"{v:.{digits}f}"


def rms_norm(v: np.ndarray) -> float:
    """RMS over time of the Euclidean norm of each row: ``sqrt(mean_k ‖v_k‖²)``."""
    return float(np.sqrt(np.mean(np.sum(np.asarray(v) ** 2, axis=1))))


def window_mask(t: np.ndarray, start: float, end: float | None = None) -> np.ndarray:
    mask = t >= start - 1e-9
    if end is not None:
        mask &= t < end - 1e-9
    if not mask.any():
        raise ValueError(f"metrics window [{start}, {end}) holds no samples of a run ending at t = {t[-1]:g}")
    return mask


def steady_start(duration: float, configured: float | None) -> float:
    """Start of the steady-state window: as configured (paper: 50 s of 100 s), else half the run."""
    if configured is not None and configured < duration:
        return float(configured)
    return 0.5 * duration


def two_link_metrics(res: SimulationResult, steady: float) -> dict:
    """Table I columns: ``e_rms_deg`` and function errors over [steady, end], ``u_rms`` over the whole run."""
    w = window_mask(res.t, steady)
    out = {
        "e_rms_deg": float(np.degrees(rms_norm(res.e[w]))),
        "u_rms": rms_norm(res.u),
        "f_err_traj": None if res.f_est is None else rms_norm(res.f_true[w] - res.f_est[w]),
        "f_err_test": None if res.test_err is None else float(res.test_err[-1]),
    }
    return out


def test_points(rng: np.random.Generator, count: int, dim: int, half_width: float) -> np.ndarray:
    """``count`` fixed test points ``X_i ~ U(−half_width, half_width)^dim``."""
    return rng.uniform(-half_width, half_width, size=(count, dim))
