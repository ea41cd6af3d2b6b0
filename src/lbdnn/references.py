"""Reference trajectories ``x_d(t)`` with analytic ``ẋ_d`` and ``ẍ_d``."""
from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class Reference(ABC):
    """A desired trajectory; :meth:`__call__` returns ``(x_d, ẋ_d, ẍ_d)`` at ``t``."""

    n: int

    @abstractmethod
    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x_d, ẋ_d, ẍ_d)`` at time ``t`` (s), each of shape ``(n,)``."""

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arrays of shape ``(len(times), n)`` for ``x_d``, ``ẋ_d``, ``ẍ_d``."""
        out = [self(float(t)) for t in times]
        return tuple(np.array([o[i] for o in out]) for i in range(3))


class TwoLinkReference(Reference):
    """``x_d = a·exp(−sin t)·[sin t, cos t]`` rad (paper Appendix IX.1, ``a = amplitude = 0.25``)."""

    n = 2

    def __init__(self, amplitude: float = 0.25):
        self.amplitude = float(amplitude)

    def __call__(self, t):
        s, c = np.sin(t), np.cos(t)
        w = self.amplitude * np.exp(-s)
        wd = -c * w
        wdd = (s + c * c) * w
        x_d = w * np.array([s, c])
        xdot_d = wd * np.array([s, c]) + w * np.array([c, -s])
        xddot_d = wdd * np.array([s, c]) + 2 * wd * np.array([c, -s]) - w * np.array([s, c])
        return x_d, xdot_d, xddot_d


class ConstantReference(Reference):
    """A set-point: ``x_d = value``, ``ẋ_d = ẍ_d = 0`` (a non-exciting reference)."""

    def __init__(self, value):
        self.value = np.asarray(value, dtype=float)
        self.n = self.value.size

    def __call__(self, t):
        z = np.zeros(self.n)
        return self.value.copy(), z, z.copy()


class MultiSineReference(Reference):
    """``x_d,j(t) = c_j + Σ_k a_jk sin(ω_jk t + φ_jk)``: a smooth reference that excites every joint.

    ``center`` (n,) is the posture the motion is centred on (test points are drawn around it,
    :func:`lbdnn.experiments.common.test_set`); ``amplitudes``, ``frequencies`` (rad/s) and ``phases``
    (rad) are ``(n, K)`` arrays, one row per coordinate.
    """

    def __init__(self, center, amplitudes, frequencies, phases):
        self.center = np.asarray(center, dtype=float).ravel()
        self.n = self.center.size
        arrays = [np.atleast_2d(np.asarray(a, dtype=float)) for a in (amplitudes, frequencies, phases)]
        try:
            shape = np.broadcast_shapes((self.n, 1), *(a.shape for a in arrays))
        except ValueError:
            raise ValueError(f"amplitudes, frequencies and phases must broadcast to (n, K) = ({self.n}, K), got "
                             f"{[a.shape for a in arrays]}") from None
        if len(shape) != 2 or shape[0] != self.n:
            raise ValueError(f"amplitudes, frequencies and phases must broadcast to ({self.n}, K), got {shape}")
        self.amplitudes, self.frequencies, self.phases = (np.broadcast_to(a, shape).copy() for a in arrays)

    def __call__(self, t):
        a, w = self.amplitudes, self.frequencies
        arg = w * t + self.phases
        s, c = np.sin(arg), np.cos(arg)
        return self.center + (a * s).sum(1), (a * w * c).sum(1), -(a * w * w * s).sum(1)

    def sample(self, times):
        arg = self.frequencies[None] * np.asarray(times, dtype=float)[:, None, None] + self.phases[None]
        a, w = self.amplitudes[None], self.frequencies[None]
        s, c = np.sin(arg), np.cos(arg)
        return self.center + (a * s).sum(2), (a * w * c).sum(2), -(a * w * w * s).sum(2)


class HelixReference(Reference):
    """Helix ``x_d(t) = [R cos ωt, R sin ωt, ż t, 0, 0, ψ̇ t]`` (the UUV's reference, paper Appendix IX.2).

    Defaults ``R = radius = 2 m``, ``ω = omega = 0.5 rad/s``, ``ż = z_rate = 0.1 m/s`` (the ``published`` preset
    uses 0.25), ``ψ̇ = yaw_rate = −0.125 rad/s``.  Returns ``(x_d, ẋ_d, ẍ_d)``.
    """

    n = 6

    def __init__(self, z_rate: float = 0.1, radius: float = 2.0, omega: float = 0.5, yaw_rate: float = -0.125):
        self.z_rate = float(z_rate)
        self.radius = float(radius)
        self.omega = float(omega)
        self.yaw_rate = float(yaw_rate)

    def __call__(self, t):
        R, w = self.radius, self.omega
        c, s = np.cos(w * t), np.sin(w * t)
        x_d = np.array([R * c, R * s, self.z_rate * t, 0.0, 0.0, self.yaw_rate * t])
        xdot_d = np.array([-R * w * s, R * w * c, self.z_rate, 0.0, 0.0, self.yaw_rate])
        xddot_d = np.array([-R * w * w * c, -R * w * w * s, 0.0, 0.0, 0.0, 0.0])
        return x_d, xdot_d, xddot_d
