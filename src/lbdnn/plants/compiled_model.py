"""A plant's own equations, compiled: ``f``, ``g`` and the period's RK4 advance as CasADi functions.

A plant writes :meth:`~lbdnn.plants.base.Plant.dynamics` once against the ``ops`` namespace.  Evaluated
with numpy, each call walks the Python code of the equations (≈ 20 µs for the two-link; a 100 s run calls
it 170,000 times).  Traced once with CasADi's symbols instead, the same lines become an expression graph
that CasADi's virtual machine evaluates in a few µs; the integrator (:func:`lbdnn.integrate.rk4`, the
same function the eager engine runs) is traced over it too, so one call advances a whole control period.

Nothing here is a second model: the graph *is* the plant's ``dynamics``.  Each compiled plant is
checked against its numpy evaluation at a few random states before it is used; a plant whose equations
cannot be traced (a branch on the state, a numpy call CasADi cannot stand in for; a plant with its own
``fg``) or whose two evaluations disagree stays on the eager path, and :func:`compile_plant` says why.
(A URDF arm is the one plant with two models: its numeric ``fg`` is Pinocchio's, its symbolic
``dynamics`` a recursive Newton–Euler graph, held to Pinocchio by that check and by tests; the graph is
its trace for the compiled loop, while its Python paths keep Pinocchio — ``CompiledPlant.eager``.)

The arrays handed to CasADi are buffers owned by the compiled plant (:class:`lbdnn.traced.Buffered`), so one
compiled plant must not be called from two threads at once (the simulator and each sweep worker hold their
own plant objects).
"""
from __future__ import annotations

import copy

import numpy as np

from .. import watch
from ..integrate import rk4
from ..traced import Buffered, agrees

#: agreement demanded between the compiled and the numpy evaluation (only rounding may differ)
CHECK_RTOL = 1e-9
#: random states at which they are compared
CHECK_POINTS = 3


class CompiledPlant:
    """``fg`` and ``advance`` of one plant instance through CasADi functions traced from its ``dynamics``.

    ``names``: fields of ``plant.params`` traced as symbols, an extra last input ``P`` of every function
    (for drift: :class:`ParametricTrace`); none by default, the parameters then folded in as constants.
    """

    def __init__(self, plant, names=()):
        import casadi as ca

        from .ops import casadi_ops

        self.n, self.m = n, m = plant.n, plant.m
        self.names = tuple(names)
        syms, cols = {}, []
        for name in self.names:
            v = getattr(plant.params, name)
            s = ca.SX.sym(name, len(v)) if isinstance(v, (tuple, list)) else ca.SX.sym(name)
            syms[name] = tuple(s[i] for i in range(len(v))) if isinstance(v, (tuple, list)) else s
            cols.append(s)
        self._P = [ca.vertcat(*cols)] if cols else []     # the parameter input, when there is one
        self.size = int(self._P[0].numel()) if cols else 0
        x, xd = ca.SX.sym("x", n), ca.SX.sym("xdot", n)
        f, g = (plant.with_params(**syms) if syms else plant).dynamics(x, xd, casadi_ops())
        f, g = ca.densify(ca.SX(f)), ca.densify(ca.SX(g))   # the buffers hold every entry, structural zeros too
        if f.numel() != n or g.shape != (n, m):
            raise ValueError(f"traced f has {f.numel()} entries and g shape {g.shape}; the plant says n = {n}, m = {m}")
        self._ca = ca
        self._fg_fn = ca.Function("fg_p" if cols else "fg", [x, xd, *self._P], [ca.reshape(f, n, 1), g])
        self._fg = Buffered(self._fg_fn)          # g comes out column-major, CasADi's layout
        self._advance: dict[int, Buffered] = {}
        self._extra: tuple = ()                   # the value of P in fg and advance (see ParametricTrace.at)

    def fg(self, x, xdot) -> tuple[np.ndarray, np.ndarray]:
        """``(f, g)`` at ``x`` and ``xdot`` (fresh arrays, shapes ``(n,)`` and ``(n, m)``)."""
        f, g = self._fg(x, xdot, *self._extra)
        return f.copy(), g.reshape(self.m, self.n).T.copy()

    #: up to this many RK4 steps are traced as one function; more (``sim.substeps`` allows 1000) repeat
    #: the one-step function, so that a large count cannot blow up the graph or the time to build it
    UNROLL = 8
    #: whether the Python paths — ``Plant.fg`` and the simulator's Python loop's RK4 — evaluate through this
    #: trace, on CasADi's virtual machine; False for a plant whose own Python evaluation is the faster one
    #: there (a URDF arm's Pinocchio), whose trace then serves the compiled loop's machine code alone
    eager = True

    def advance(self, X, u, h: float, steps: int) -> np.ndarray:
        """``[x, ẋ]`` after ``steps`` RK4 steps of size ``h`` from ``X`` with ``u`` held (a fresh array)."""
        unrolled = steps if steps <= self.UNROLL else 1
        call = self._advance.get(unrolled)
        if call is None:
            call = self._advance[unrolled] = Buffered(self._build_advance(unrolled))
        for _ in range(steps // unrolled):
            X = call(X, u, h, *self._extra)[0]
        return X.copy()

    def _build_advance(self, steps: int):
        ca, n, fg, P = self._ca, self.n, self._fg_fn, self._P
        X, u, h = ca.SX.sym("X", 2 * n), ca.SX.sym("u", self.m), ca.SX.sym("h")

        def deriv(Z):
            f, g = fg(Z[:n], Z[n:], *P)
            return ca.vertcat(Z[n:], f + ca.mtimes(g, u))

        return ca.Function(f"advance{steps}" + ("_p" if P else ""), [X, u, h, *P],
                           [ca.densify(rk4(deriv, X, h, steps))])


class ParametricTrace(CompiledPlant):
    """A plant traced once with some of its parameters as inputs (:class:`CompiledPlant` with ``names``).

    For plant drift (:mod:`lbdnn.faults`, :func:`drift_trace`): a drifting plant is a new plant every
    period of the ramp, and tracing each costs milliseconds.  Traced with the drifting fields of
    ``plant.params`` as CasADi symbols (``plant.with_params`` given symbols), the graph serves every
    drifted copy: :meth:`bind` gives one of them the trace at its own values (:meth:`at`).
    ``values(params)`` flattens those fields in the graph's order (a vector parameter entry by entry).
    Raises where the plant cannot take symbols for them (e.g. a ``with_params`` that inverts a matrix
    numerically) or the traced graph disagrees with the plant's numpy evaluation.
    """

    def __init__(self, plant, names):
        super().__init__(plant, names)
        self.trace = self
        reason = _check(plant, self.at(self.values(plant.params)))
        if reason:
            raise ValueError(reason)

    def values(self, params) -> np.ndarray:
        """The drifting fields of ``params``, flattened in the graph's order."""
        out = []
        for name in self.names:
            v = getattr(params, name)
            out.extend(float(a) for a in v) if isinstance(v, (tuple, list)) else out.append(float(v))
        return np.array(out)

    def at(self, values: np.ndarray) -> "ParametricTrace":
        """This trace at the parameter values ``values`` (it shares the graph, its buffers and its RK4
        functions; ``trace`` is this one)."""
        view = copy.copy(self)
        view._extra = (values,)
        return view

    def bind(self, plant):
        """``plant`` (a copy of the traced one with other values of the drifting fields) with this graph as its
        trace at its values; returns ``plant``."""
        from ..traced import fingerprint

        plant.__dict__.update(_compiled=self.at(self.values(plant.params)), _compile_note="",
                              _compile_fp=fingerprint(plant))
        watch.changed()
        return plant


def drift_trace(plant, names) -> tuple[ParametricTrace | None, str]:
    """``(trace, "")``: ``plant`` traced with its parameters ``names`` as inputs (kept with its own trace, so
    the runs of one plant share it), or ``(None, why not)`` — the plant is not traced (the reference
    engine, equations that do not trace) or its parameters cannot be traced as inputs."""
    cp = plant.compiled
    if cp is None:
        return None, "its nominal model is not traced"
    cache = cp.__dict__.setdefault("_drift_traces", {})
    key = tuple(names)
    if key not in cache:
        try:
            cache[key] = (ParametricTrace(plant, key), "")
        except Exception as exc:  # noqa: BLE001 — a plant whose parameters do not trace drifts untraced
            cache[key] = (None, f"its parameters could not be traced as inputs: {type(exc).__name__}: {exc}")
    return cache[key]


def compile_plant(plant, kind=CompiledPlant) -> tuple[CompiledPlant | None, str]:
    """Compile ``plant`` (or explain why not): ``(compiled, "")`` or ``(None, reason)``; ``kind``: the
    :class:`CompiledPlant` class to trace it with."""
    try:
        cp = kind(plant)
    except Exception as exc:  # noqa: BLE001 — a plant that cannot be traced runs eagerly; the reason is kept
        return None, f"its dynamics could not be traced with CasADi: {type(exc).__name__}: {exc}"
    reason = _check(plant, cp)
    return (cp, "") if not reason else (None, reason)


def _check(plant, cp: CompiledPlant) -> str:
    from .ops import NUMPY

    rng = np.random.default_rng(0)
    n, compared = plant.n, 0
    for _ in range(CHECK_POINTS):
        x, xd = rng.normal(0.0, 0.3, n), rng.normal(0.0, 0.3, n)
        try:
            with np.errstate(all="ignore"):
                f0, g0 = plant.dynamics(x, xd, NUMPY)
                f0 = np.asarray(f0, dtype=float).reshape(n)
                g0 = np.asarray(g0, dtype=float).reshape(n, plant.m)
        except Exception:  # noqa: BLE001 — a state the plant refuses is no evidence either way
            continue
        f1, g1 = cp.fg(x, xd)
        for name, a, b in (("f", f0, f1), ("g", g0, g1)):
            if not agrees(a, b, CHECK_RTOL):
                return f"its compiled {name} differs from its numpy evaluation at x = {x.tolist()}, ẋ = {xd.tolist()}"
        compared += 1
    return "" if compared else "its numpy evaluation failed at every check point"
