"""Reference trajectories ``x_d(t)`` with analytic ``ẋ_d`` and ``ẍ_d``."""
from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from .traced import Traceable


class Reference(Traceable, ABC):
    """A desired trajectory; :meth:`__call__` returns ``(x_d, ẋ_d, ẍ_d)`` at ``t``.

    Controllers and the simulator evaluate it through :meth:`at` and :meth:`sample`, which use the
    trajectory traced once with CasADi symbols after :meth:`compile` (the same lines as ``__call__``,
    checked against it; ≈ 1 µs a call instead of ≈ 10) and ``__call__`` itself otherwise.
    """

    n: int

    @abstractmethod
    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x_d, ẋ_d, ẍ_d)`` at time ``t`` (s), each of shape ``(n,)``."""

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x_d, ẋ_d, ẍ_d)`` at ``t``: the traced trajectory when compiled, else :meth:`__call__`."""
        c = self.__dict__.get("_compiled")
        return self(t) if c is None else c(t)

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arrays of shape ``(len(times), n)`` for ``x_d``, ``ẋ_d``, ``ẍ_d``."""
        c = self.__dict__.get("_compiled")
        if c is not None:
            return c.sample(np.asarray(times, dtype=float))
        out = [self(float(t)) for t in times]
        n = getattr(self, "n", None)
        for t, o in zip(times, out):     # a custom trajectory's mistake, named here rather than by numpy
            if not (isinstance(o, (tuple, list, np.ndarray)) and len(o) == 3 and all(np.shape(v) == (n,) for v in o)):
                from .errors import SettingsError

                got = (f"{len(o)} values of shapes {[np.shape(v) for v in o]}" if isinstance(o, (tuple, list))
                       else f"{type(o).__name__} {o!r:.40}")
                raise SettingsError("reference", f"{type(self).__name__}({float(t):g}) must return (x_d, ẋ_d, ẍ_d), "
                                    f"each of shape ({n},); got {got}")
        return tuple(np.array([o[i] for o in out], dtype=float) for i in range(3))

    def compile(self) -> "Reference":
        """Trace :meth:`__call__` once with a CasADi symbol for ``t`` and use the trace in :meth:`at` and
        :meth:`sample` (a trajectory that cannot be traced, or whose trace disagrees with it at a few
        times, stays as it is; :attr:`compile_note` says why).  Idempotent; returns ``self``."""
        return super().compile()

    def _trace(self):
        try:
            traced = TracedReference(self)
        except Exception as exc:  # noqa: BLE001 — an untraceable trajectory runs as written; the reason is kept
            return None, f"could not be traced with CasADi: {type(exc).__name__}: {exc}"
        return traced.check(self)


class TracedReference:
    """``(x_d, ẋ_d, ẍ_d)`` of a :class:`Reference` through a CasADi function traced from its ``__call__``."""

    #: agreement demanded with ``__call__`` at the check times (rounding only)
    CHECK_RTOL = 1e-9
    CHECK_TIMES = (0.0, 0.37, 1.9, 13.1, 71.3)

    def __init__(self, reference: Reference):
        import casadi as ca

        from .traced import Buffered, as_column

        n = reference.n
        t = ca.SX.sym("t")
        outs = [as_column(v) for v in reference(t)]
        if len(outs) != 3 or any(o.numel() != n for o in outs):
            raise ValueError(f"traced (x_d, ẋ_d, ẍ_d) have {[o.numel() for o in outs]} entries; n = {n}")
        self.n = n
        self._fn = ca.Function("reference", [t], outs)
        self._call = Buffered(self._fn)
        self._maps: dict[int, object] = {}   # sample's mapped functions by size (an MPC asks for one size each step)
        self._untranslatable = False         # the graph has an instruction the tape does not run

    def __call__(self, t):
        return tuple(r.copy() for r in self._call(t))

    def sample(self, times: np.ndarray):
        """The three signals at every time of ``times`` at once, each ``(len(times), n)``: the trace's tape run
        once per time in compiled code (the numbers of CasADi's own evaluation, bit for bit), or, for a
        graph the tape cannot run, CasADi's evaluation mapped over the times."""
        if times.size == 0:
            return tuple(np.zeros((0, self.n)) for _ in range(3))
        from . import tape_native
        from .tape import Untranslatable, evaluate_rows, traced_tape

        tape = None
        if not self._untranslatable:
            try:
                tape = traced_tape(self, "at", lambda: self._fn)
            except Untranslatable:
                self._untranslatable = True        # asked once: an MPC samples at every step
        if tape is not None:
            n = self.n
            out = np.empty((times.size, 3 * n))
            evaluate_rows(tape_native.program(tape), np.zeros(max(1, tape.work)),
                          np.ascontiguousarray(times, dtype=float).reshape(times.size, 1), out)
            return out[:, :n].copy(), out[:, n:2 * n].copy(), out[:, 2 * n:].copy()
        from .traced import Buffered

        fn = self._maps.get(times.size)
        if fn is None:
            if len(self._maps) >= 8:
                self._maps.clear()
            fn = self._maps[times.size] = Buffered(self._fn.map(times.size))
        # each result is n × size, column-major: time i's n values are contiguous
        return tuple(r.reshape(times.size, self.n).copy() for r in fn(times))

    def check(self, reference: Reference):
        """``(self, "")`` when the trace equals ``__call__`` at the check times, else ``(None, why)``."""
        from .traced import agrees

        compared = 0
        for t in self.CHECK_TIMES:
            try:
                want = [np.asarray(a, dtype=float).reshape(self.n) for a in reference(t)]
            except Exception:  # noqa: BLE001 — a time the reference refuses (or a malformed result) is no evidence
                continue
            for name, a, b in zip(("x_d", "ẋ_d", "ẍ_d"), want, self(t)):
                if not agrees(a, b, self.CHECK_RTOL):
                    return None, f"its traced {name} differs from __call__ at t = {t}"
            compared += 1
        return (self, "") if compared else (None, "__call__ failed at every check time")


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
        ones = np.ones(a.shape[1])   # row sums as a product: a CasADi matrix (the trace) has no ``sum``
        return self.center + (a * s) @ ones, (a * w * c) @ ones, -(a * w * w * s) @ ones

    def sample(self, times):
        arg = self.frequencies[None] * np.asarray(times, dtype=float)[:, None, None] + self.phases[None]
        a, w = self.amplitudes[None], self.frequencies[None]
        s, c = np.sin(arg), np.cos(arg)
        ones = np.ones(a.shape[2])   # the row sums of __call__, the same numbers
        return self.center + (a * s) @ ones, (a * w * c) @ ones, -(a * w * w * s) @ ones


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
