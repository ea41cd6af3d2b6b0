"""Fault models: what can go wrong between the plant, the sensors, the controller and the actuators.

Each model is a small immutable settings dataclass (the ``[faults]`` table of a settings file,
:class:`FaultConfig`); the defaults inject nothing.  The simulator applies them
(:func:`lbdnn.simulator.simulate`) in this order, every control period ``k``:

measurement path (true state → controller)
    ``y = [x, ẋ] + noise`` → **spikes** (outliers added to single entries) → **stuck sensor**
    (entries frozen at the value they showed at ``stuck.start``) → **dropout** (random per sample with
    ``dropout.probability``, and on the scheduled ``dropout.intervals``; the scheduled loss of
    ``sim.feedback_loss`` is a dropout too).  A dropped sample reaches the controller as lost
    feedback (``None``, ``dropout.mode = "lost"``) or as an all-NaN measurement (``"nan"``: the
    controller treats it as lost, :attr:`lbdnn.controllers.base.Controller.nan_is_lost`); both give
    the same run.
actuator path (controller → plant)
    the commanded ``u`` → **saturation** ``|u_i| ≤ actuator.limit`` → **rate limit**
    ``|Δu_i| ≤ actuator.rate · Δt`` (the actuator starts at rest, ``u = 0``).  The plant gets, and
    the log records, the *applied* ``u``; the command is logged as ``u_cmd``.  With
    ``actuator.report_applied`` the controller is told the applied ``u`` after each step
    (anti-windup, :meth:`lbdnn.controllers.base.Controller.report_applied`).
plant
    **drift**: the named plant parameters are multiplied by a factor ramping linearly from 1 at
    ``drift.t_start`` to ``drift.factor`` at ``drift.t_end`` and held after it (the plant is rebuilt
    with :meth:`lbdnn.plants.Plant.with_params` each period while it changes).  The controllers keep
    their nominal model of ``g``.

The random faults (dropout, spikes) are drawn once per run from their own child of the run's seed
(:func:`lbdnn.experiments.common.fault_seed`), independent of θ̂(0) and the noise: adding a fault
does not change the noise realization, and every method of a run sees the same fault realization.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields, replace

import numpy as np

from .errors import SettingsError

SPIKE_UNITS = ("std", "absolute")
DROPOUT_MODES = ("lost", "nan")


def _finite_nonneg(prefix: str, name: str, value: float, allow_inf: bool = False) -> None:
    if math.isnan(value) or value < 0 or (math.isinf(value) and not allow_inf):
        raise SettingsError(f"{prefix}{name}", f"must be ≥ 0{'' if allow_inf else ' and finite'}, got {value!r}")


def check_intervals(prefix: str, name: str, intervals) -> None:
    """Intervals ``[start, end)`` (s): pairs of finite numbers, ``0 ≤ start < end``, ordered and disjoint — or a
    :class:`SettingsError` naming ``prefix + name`` and the interval."""
    if not (isinstance(intervals, (tuple, list)) or (isinstance(intervals, np.ndarray) and intervals.ndim == 2)):
        raise SettingsError(f"{prefix}{name}", f"must be a sequence of [start, end] pairs, got {intervals!r}")
    last = -math.inf
    for i, iv in enumerate(intervals):
        ok = isinstance(iv, (tuple, list, np.ndarray)) and len(iv) == 2
        if ok:
            a, b = (v[()] if isinstance(v, np.ndarray) and v.shape == () else v for v in iv)   # 0-d arrays: numbers
            ok = all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in (a, b))
        if not ok:
            raise SettingsError(f"{prefix}{name}[{i}]", f"must be [start, end] (two numbers), got {iv!r}")
        if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
            raise SettingsError(f"{prefix}{name}[{i}]", f"must satisfy 0 ≤ start < end (finite), got [{a}, {b}]")
        if a < last:
            raise SettingsError(f"{prefix}{name}[{i}]",
                                f"intervals must be ordered and disjoint; [{a}, {b}] starts before the previous ends ({last})")
        last = b


@dataclass(frozen=True)
class Dropout:
    """Sensor dropout: samples that never reach the controller."""

    probability: float = 0.0
    """Probability that a sample is dropped, independently per sample (0 ≤ p < 1)."""
    intervals: tuple[tuple[float, float], ...] = ()
    """Scheduled dropout: intervals ``[start, end)`` (s), ordered and disjoint."""
    mode: str = "lost"
    """How a dropped sample is delivered: ``"lost"`` (``None``, lost feedback) or ``"nan"`` (all-NaN measurement)."""

    def validate(self, prefix: str = "faults.dropout.") -> None:
        if not (0.0 <= self.probability < 1.0):
            raise SettingsError(f"{prefix}probability", f"must satisfy 0 ≤ p < 1, got {self.probability!r}")
        check_intervals(prefix, "intervals", self.intervals)
        if self.mode not in DROPOUT_MODES:
            raise SettingsError(f"{prefix}mode", f"must be one of {list(DROPOUT_MODES)}, got {self.mode!r}")

    @property
    def active(self) -> bool:
        return self.probability > 0 or bool(self.intervals)


@dataclass(frozen=True)
class Spikes:
    """Outliers: a spike of ± ``magnitude`` added to single measurement entries."""

    probability: float = 0.0
    """Probability that an entry of ``[x, ẋ]`` carries a spike, independently per entry and sample (0 ≤ p ≤ 1)."""
    magnitude: float = 0.0
    """Spike size, in the unit of ``units``; the sign is random (±)."""
    units: str = "std"
    """``"std"``: multiples of that entry's measurement-noise standard deviation (needs noise on);
    ``"absolute"``: the measurement's own unit (rad, rad/s, m, …)."""

    def validate(self, prefix: str = "faults.spikes.") -> None:
        if not (0.0 <= self.probability <= 1.0):
            raise SettingsError(f"{prefix}probability", f"must satisfy 0 ≤ p ≤ 1, got {self.probability!r}")
        _finite_nonneg(prefix, "magnitude", self.magnitude)
        if self.units not in SPIKE_UNITS:
            raise SettingsError(f"{prefix}units", f"must be one of {list(SPIKE_UNITS)}, got {self.units!r}")

    @property
    def active(self) -> bool:
        return self.probability > 0 and self.magnitude > 0


@dataclass(frozen=True)
class StuckSensor:
    """A stuck sensor: entries frozen at the value they showed at ``start``."""

    start: float | None = None
    """Time (s) at which the entries freeze (the first sample at or after it); ``None``: never."""
    duration: float = math.inf
    """How long (s) they stay frozen (``inf``: to the end of the run)."""
    entries: tuple[int, ...] = ()
    """Indices into the measurement ``[x, ẋ]`` that freeze (0-based); empty: all of them."""

    def validate(self, prefix: str = "faults.stuck.") -> None:
        if self.start is not None:
            _finite_nonneg(prefix, "start", self.start)
        if math.isnan(self.duration) or not self.duration > 0:
            raise SettingsError(f"{prefix}duration", f"must be > 0 (inf: to the end), got {self.duration!r}")
        for i, e in enumerate(self.entries):
            if e < 0:
                raise SettingsError(f"{prefix}entries[{i}]", f"must be ≥ 0, got {e}")
        if len(set(self.entries)) != len(self.entries):
            raise SettingsError(f"{prefix}entries", f"lists an entry twice: {list(self.entries)}")

    def check_size(self, size: int, prefix: str = "faults.stuck.") -> None:
        for i, e in enumerate(self.entries):
            if e >= size:
                raise SettingsError(f"{prefix}entries[{i}]", f"must be < 2n = {size} (an index into [x, ẋ]), got {e}")

    @property
    def active(self) -> bool:
        return self.start is not None

    def on(self, t: float) -> bool:
        return self.start is not None and self.start <= t < self.start + self.duration


@dataclass(frozen=True)
class Actuator:
    """Actuator limits between the controller's command and the plant."""

    limit: float | tuple[float, ...] | None = None
    """Saturation ``|u_i| ≤ limit`` (one value for every input, or one per input); ``None``: none."""
    rate: float | tuple[float, ...] | None = None
    """Rate limit ``|Δu_i|/Δt ≤ rate`` (per second; one value or one per input); ``None``: none.
    The actuator starts at rest (``u = 0`` before the first sample)."""
    report_applied: bool = False
    """Anti-windup: after each step the simulator tells the controller the input actually applied
    (:meth:`lbdnn.controllers.base.Controller.report_applied`), so the observer integrates what the
    plant got.  ``false``: the controller knows only its command (the paper's setting)."""

    def validate(self, prefix: str = "faults.actuator.") -> None:
        for name in ("limit", "rate"):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, (list, np.ndarray)):
                raise SettingsError(f"{prefix}{name}", f"must be a number or a tuple of numbers (one per input), got "
                                    f"{type(v).__name__} {v!r:.60}")
            vals = v if isinstance(v, tuple) else (v,)
            if isinstance(v, tuple) and not v:
                raise SettingsError(f"{prefix}{name}", "must be a number or a non-empty list (omit it for no limit)")
            for a in vals:
                if math.isnan(a) or not a > 0:
                    raise SettingsError(f"{prefix}{name}", f"must be > 0 (inf: no limit), got {v!r}")

    def vector(self, name: str, m: int, prefix: str = "faults.actuator.") -> np.ndarray | None:
        """The limit ``name`` as an ``(m,)`` array (``None`` when unset)."""
        v = getattr(self, name)
        if v is None:
            return None
        if isinstance(v, tuple):
            if len(v) != m:
                raise SettingsError(f"{prefix}{name}", f"needs one value or m = {m} values (one per input), got {len(v)}")
            return np.asarray(v, dtype=float)
        return np.full(m, float(v))

    @property
    def active(self) -> bool:
        return self.limit is not None or self.rate is not None


@dataclass(frozen=True)
class Drift:
    """Plant-parameter drift: a multiplicative ramp on named plant parameters."""

    parameters: tuple[str, ...] = ()
    """Names of the plant's parameters that drift (e.g. ``["f1", "f2"]`` for the two-link's friction,
    ``["d1"]`` for the UUV's linear damping: every entry of a vector parameter is scaled)."""
    factor: float = 1.0
    """Multiplier reached at ``t_end`` (1: no drift)."""
    t_start: float = 0.0
    """Time (s) the ramp starts (factor 1 before it)."""
    t_end: float = 0.0
    """Time (s) the ramp ends (``factor`` from then on); ``t_end = t_start`` is a step."""

    def validate(self, prefix: str = "faults.drift.") -> None:
        if len(set(self.parameters)) != len(self.parameters):
            raise SettingsError(f"{prefix}parameters", f"lists a parameter twice: {list(self.parameters)}")
        if not (math.isfinite(self.factor) and self.factor > 0):
            raise SettingsError(f"{prefix}factor", f"must be > 0 and finite, got {self.factor!r}")
        _finite_nonneg(prefix, "t_start", self.t_start)
        if not (math.isfinite(self.t_end) and self.t_end >= self.t_start):
            raise SettingsError(f"{prefix}t_end", f"must be finite and ≥ t_start = {self.t_start}, got {self.t_end!r}")
        if self.factor != 1.0 and not self.parameters:
            raise SettingsError(f"{prefix}parameters", "name at least one plant parameter to drift (factor ≠ 1)")

    def check_plant(self, names, prefix: str = "faults.drift.") -> None:
        """Every drifting name is one of the plant's parameter ``names``."""
        import difflib

        names = list(names)
        for p in self.parameters:
            if p not in names:
                close = difflib.get_close_matches(p, names, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise SettingsError(f"{prefix}parameters", f"the plant has no parameter {p!r}{hint}; "
                                    f"its parameters: {', '.join(names) or 'none'}")

    @property
    def active(self) -> bool:
        return bool(self.parameters) and self.factor != 1.0

    def multiplier(self, t: float) -> float:
        """The factor at time ``t``."""
        if t < self.t_start:
            return 1.0
        if t >= self.t_end:
            return self.factor
        return 1.0 + (self.factor - 1.0) * (t - self.t_start) / (self.t_end - self.t_start)


def _culprit(section, prefix: str) -> str:
    """The field of ``section`` (a fault's settings) whose value its ``validate`` cannot compare: the first that
    fails alone, the others at their defaults — else the section's own name."""
    for f in fields(section):
        try:
            replace(type(section)(), **{f.name: getattr(section, f.name)}).validate(prefix)
        except SettingsError:
            continue
        except (TypeError, ValueError):
            return prefix + f.name
    return prefix.rstrip(".")


@dataclass(frozen=True)
class FaultConfig:
    """The ``[faults]`` settings table; the defaults inject no fault."""

    dropout: Dropout = field(default_factory=Dropout)
    """Sensor dropout (random and scheduled)."""
    spikes: Spikes = field(default_factory=Spikes)
    """Measurement outliers."""
    stuck: StuckSensor = field(default_factory=StuckSensor)
    """A stuck sensor."""
    actuator: Actuator = field(default_factory=Actuator)
    """Actuator saturation and rate limit."""
    drift: Drift = field(default_factory=Drift)
    """Plant-parameter drift."""

    def validate(self, prefix: str = "faults.") -> None:
        for f in fields(self):
            try:
                getattr(self, f.name).validate(f"{prefix}{f.name}.")
            except (TypeError, ValueError) as exc:      # a value of the wrong type, from Python (a file's are typed)
                if isinstance(exc, SettingsError):
                    raise
                raise SettingsError(_culprit(getattr(self, f.name), f"{prefix}{f.name}."),
                                    f"holds a value of the wrong type: {exc}") from None

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name).active for f in fields(self))

    @property
    def measurement_active(self) -> bool:
        return self.dropout.active or self.spikes.active or self.stuck.active

    def describe(self) -> str:
        """One line naming the active faults (``"none"`` without any)."""
        parts = []
        d, s, k, a, r = self.dropout, self.spikes, self.stuck, self.actuator, self.drift
        if d.probability > 0:
            parts.append(f"dropout p = {d.probability:g} per sample ({d.mode})")
        if d.intervals:
            parts.append(f"dropout on {len(d.intervals)} interval(s) ({d.mode})")
        if s.active:
            unit = "σ" if s.units == "std" else ""
            parts.append(f"spikes p = {s.probability:g} per entry, ±{s.magnitude:g}{unit}")
        if k.active:
            ent = list(k.entries) if k.entries else "all entries"
            parts.append(f"stuck {ent} from {k.start:g} s for {k.duration:g} s")
        if a.limit is not None:
            parts.append(f"|u_i| ≤ {a.limit}")
        if a.rate is not None:
            parts.append(f"|du_i/dt| ≤ {a.rate} /s")
        if a.active and a.report_applied:
            parts.append("applied u reported (anti-windup)")
        if r.active:
            parts.append(f"{', '.join(r.parameters)} × 1 → {r.factor:g} over [{r.t_start:g}, {r.t_end:g}] s")
        return "; ".join(parts) or "none"


def plant_parameter_names(plant) -> tuple[str, ...]:
    """Names a drift can change on ``plant`` (the fields of its ``params`` dataclass)."""
    import dataclasses

    params = getattr(plant, "params", None)
    if params is None or not dataclasses.is_dataclass(params):
        return ()
    return tuple(f.name for f in dataclasses.fields(params))


def scaled_params(params, names, factor: float) -> dict:
    """``{name: value × factor}`` for a parameter dataclass (vector parameters scaled entry-wise)."""
    out = {}
    for name in names:
        v = getattr(params, name)
        out[name] = tuple(float(a) * factor for a in v) if isinstance(v, (tuple, list)) else float(v) * factor
    return out


class FaultInjector:
    """The run-time side of a :class:`FaultConfig`: draws the random events once, then filters
    measurements and inputs sample by sample and records per-sample flags.

    ``scale`` is each measurement entry's noise standard deviation (``(2n,)``), needed for spikes in
    ``"std"`` units; ``seed`` seeds the random faults (``None``: 0).
    """

    def __init__(self, faults: FaultConfig, plant, steps: int, dt: float, t0: float = 0.0, seed=None,
                 scale=None):
        self.cfg = faults
        n, m = plant.n, plant.m
        self.n, self.m, self.steps, self.dt = n, m, steps, dt
        faults.stuck.check_size(2 * n)
        self.limit = faults.actuator.vector("limit", m)
        self.rate = faults.actuator.vector("rate", m)
        if faults.drift.active:
            faults.drift.check_plant(plant_parameter_names(plant))
        self.nominal = plant
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(0 if seed is None else seed)
        # children 0 (dropout) and 1 (spikes), derived without mutating ``ss`` (every method gets the same)
        rng_drop, rng_spike = (np.random.default_rng(np.random.SeedSequence(
            ss.entropy, spawn_key=tuple(ss.spawn_key) + (i,), pool_size=ss.pool_size)) for i in range(2))
        t = t0 + np.arange(steps) * dt
        d = faults.dropout
        drop = np.zeros(steps, dtype=bool)
        if d.probability > 0:
            drop |= rng_drop.random(steps) < d.probability
        for a, b in d.intervals:
            drop |= (t >= a) & (t < b)
        self.drop = drop
        sp = faults.spikes
        self.spike = None
        if sp.active:
            if sp.units == "std":
                sc = None if scale is None else np.asarray(scale, dtype=float).reshape(-1)
                if sc is None or sc.shape != (2 * n,) or not np.any(sc > 0):
                    raise SettingsError("faults.spikes.units", "\"std\" needs measurement noise (its standard "
                                        "deviation is the unit); with noise off use units = \"absolute\"")
            else:
                sc = np.ones(2 * n)
            hit = rng_spike.random((steps, 2 * n)) < sp.probability
            sign = np.where(rng_spike.random((steps, 2 * n)) < 0.5, -1.0, 1.0)
            self.spike = np.where(hit, sign * sp.magnitude * sc, 0.0)
        self._stuck_idx = (np.asarray(faults.stuck.entries, dtype=int) if faults.stuck.entries
                           else np.arange(2 * n))
        self._stuck_val = None
        self._u_prev = np.zeros(m)
        self._drift_factor = 1.0
        self.plant = plant
        #: the nominal plant traced with the drifting parameters as inputs, which every drifted copy is bound
        #: to (:class:`~lbdnn.plants.compiled_model.ParametricTrace`; set by the simulator where the plant
        #: traces, :func:`~lbdnn.plants.compiled_model.drift_trace`); ``None``: the copies run untraced
        self.drift_trace = None
        #: why there is no drift trace ("" when there is one or no drift)
        self.drift_trace_note = ""
        self.flags = {}
        if faults.dropout.active:
            self.flags["dropout"] = np.zeros(steps, dtype=bool)
        if self.spike is not None:
            self.flags["spike"] = np.zeros(steps, dtype=bool)
        if faults.stuck.active:
            self.flags["stuck"] = np.zeros(steps, dtype=bool)
        if self.limit is not None:
            self.flags["saturated"] = np.zeros(steps, dtype=bool)
        if self.rate is not None:
            self.flags["rate_limited"] = np.zeros(steps, dtype=bool)
        if faults.drift.active:
            self.flags["drift_factor"] = np.ones(steps)

    # ---- measurement path --------------------------------------------------------------------
    def dropped(self, k: int, t: float) -> bool:
        """Sample ``k`` is dropped by ``faults.dropout`` (random or scheduled)."""
        lost = bool(self.drop[k])
        if lost:
            self.flags["dropout"][k] = True
        return lost

    def measure(self, k: int, t: float, y: np.ndarray) -> np.ndarray:
        """The sensor's output at sample ``k`` from ``y = [x, ẋ] + noise``: spikes, then stuck entries."""
        if self.spike is not None:
            s = self.spike[k]
            if s.any():
                y = y + s
                self.flags["spike"][k] = True
        st = self.cfg.stuck
        if st.active:
            if st.on(t):
                if self._stuck_val is None:
                    self._stuck_val = y[self._stuck_idx].copy()
                y = y.copy()
                y[self._stuck_idx] = self._stuck_val
                self.flags["stuck"][k] = True
            else:
                self._stuck_val = None
        return y

    def deliver(self, y: np.ndarray):
        """What a dropped sample looks like to the controller (``None`` or all-NaN)."""
        return np.full_like(y, np.nan) if self.cfg.dropout.mode == "nan" else None

    # ---- actuator path -----------------------------------------------------------------------
    def actuate(self, k: int, u: np.ndarray) -> np.ndarray:
        """The applied input from the commanded ``u``: saturation, then rate limit."""
        applied = u
        if self.limit is not None:
            applied = np.clip(applied, -self.limit, self.limit)
            self.flags["saturated"][k] = bool(np.any(applied != u))
        if self.rate is not None:
            step = self.rate * self.dt
            target = applied
            delta = target - self._u_prev
            # limited where the change exceeds the step; elsewhere the command passes unchanged (u_prev + Δ
            # would differ from it in the last bit, and the flag would record rounding, not a limit)
            limited = np.abs(delta) > step
            applied = np.where(limited, self._u_prev + np.clip(delta, -step, step), target)
            self.flags["rate_limited"][k] = bool(np.any(limited))
        self._u_prev = applied
        return applied

    # ---- plant drift -------------------------------------------------------------------------
    def plant_at(self, k: int, t: float):
        """The (drifted) plant for the period starting at ``t``; the same object while the factor holds."""
        dr = self.cfg.drift
        if not dr.active:
            return self.plant
        c = dr.multiplier(t)
        self.flags["drift_factor"][k] = c
        if c != self._drift_factor:
            self._drift_factor = c
            self.plant = self.nominal.with_params(**scaled_params(self.nominal.params, dr.parameters, c))
            if self.drift_trace is not None:       # traced once for the run, not once per drifted copy
                self.drift_trace.bind(self.plant)
        return self.plant

    def drift_factors(self, t) -> np.ndarray:
        """The drift's factor at each time of ``t`` (what :meth:`plant_at` logs as ``drift_factor``)."""
        dr = self.cfg.drift
        return np.array([dr.multiplier(float(tk)) for tk in t])

    def drift_table(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(factors, rows, table)`` for the periods starting at the times ``t``: the drift's factor of each,
        the row of ``table`` holding its drifted parameters (−1 where the factor is 1: the nominal plant) and
        one row per distinct factor, the values of :meth:`plant_at`'s copy (:func:`scaled_params`) in the
        order of ``drift_trace`` — what the compiled loop binds the drifting plant's graph to."""
        fac = self.drift_factors(t)
        rows = np.full(fac.size, -1, dtype=np.int64)
        names, nominal, seen, table = self.cfg.drift.parameters, self.nominal, {}, []
        for k, c in enumerate(fac.tolist()):
            if c != 1.0:
                if c not in seen:
                    seen[c] = len(table)
                    copy = nominal.with_params(**scaled_params(nominal.params, names, c))
                    table.append(self.drift_trace.values(copy.params))
                rows[k] = seen[c]
        width = table[0].size if table else 0
        return fac, rows, np.ascontiguousarray(np.reshape(table, (len(table), width)), dtype=float)
