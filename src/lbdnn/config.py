"""Typed settings: pure data, parsed and checked field by field, saved with every run.

This module knows no plant and no experiment: :class:`ExperimentConfig` and its sections are
dataclasses whose defaults are the paper's two-link values, each field checked on construction
(an error names the field and the rule, :class:`lbdnn.errors.SettingsError`).  What depends on
the experiment (its presets, the state dimension of its plant, the registered method names) is
checked by the experiment registry (:func:`lbdnn.experiments.check`), and the settings files are
read there too (:func:`lbdnn.experiments.load_toml`); :func:`apply_overrides` is the public way
to change settings from a mapping, as a TOML file or a sweep does::

    cfg = apply_overrides(cfg, {"seed": 3, "gains": {"alpha3": 10.0}, "sim": {"duration": 20.0}})
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from .architectures import NETWORKS, unknown_network
from .controllers.nmpc_settings import NMPCSettings
from .errors import SettingsError, check_integer, check_number
from .registries import did_you_mean
from .faults import FaultConfig, check_intervals
from .plants.mujoco_engine import MujocoOptions, steps_per_period

#: The methods a run compares unless told otherwise (the registry, :mod:`lbdnn.methods`, knows them all).
DEFAULT_METHODS = ("composite", "tracking", "observer", "pd", "mpc")
#: The engines that can simulate a URDF arm (``robot.truth``).
TRUTHS = ("pinocchio", "mujoco")


@dataclass(frozen=True)
class Gains:
    """Controller, observer and adaptation gains."""

    alpha1: float = 5.0
    """α1: filtered-error gain, ``r = ė + α1 e``."""
    alpha2: float = 10.0
    """α2: observer gain."""
    alpha3: float = 20.0
    """α3: weight of the prediction error E in the composite law."""
    k_r: float = 5.0
    """k_r: feedback gain on r."""
    k_f: float = 10.0
    """k_f: observer gain on r̃."""
    k_theta: float = 1e-4
    """k_θ: leakage (σ-modification) gain on θ̂."""
    gamma0: float = 1.0
    """Γ(0) = gamma0 · I (also the tracking-error law's constant Γ)."""
    beta0: float = 10.0
    """β0: maximum forgetting rate; β0 · ``sim.dt`` must be ≤ 1, which the bound ‖Γ‖ < κ0 needs at every step."""
    kappa0: float = 2.0
    """κ0: bound on ‖Γ‖ in the forgetting factor β = β0 (1 − ‖Γ‖/κ0)."""
    gamma_min: float = 1e-5
    """λ_Γ,min: lower eigenvalue bound of Γ (not given in the paper; small enough to stay inactive on the paper's runs)."""
    gamma_max: float | None = None
    """λ_Γ,max: upper eigenvalue bound of Γ; ``None`` means 2·κ0 (not given in the paper)."""
    theta_bar: float = 100.0
    """θ̄: radius of the projection ball for θ̂ (not given in the paper; well above ‖θ̂(0)‖ ≈ √(p/12))."""
    proj_eps: float = 1.0
    """ε: width of the projection's boundary layer; ‖θ̂‖ ≤ θ̄ + ε always."""
    adaptation_step: str = "exact"
    """Discretization of the composite law's Γ and θ̂ steps: ``exact`` (the exact rank-n step of Γ within its
    eigenvalue bounds, then the semi-implicit θ̂ step) or ``euler`` (the authors' code: explicit Euler of Γ̇
    with the exact ‖Γ‖₂ and no eigenvalue bounds, then explicit Euler of θ̂ with the new Γ; an O(p³)
    eigendecomposition per step, and a Γ that loses positive definiteness ends the run as diverged;
    docs/reproducing.md)."""
    observer_timing: str = "same-sample"
    """When the observer forms f̂ (observer-based and composite methods): ``same-sample`` (from r and r̂ of the
    sample where f̂ is used) or ``previous-sample`` (from the previous sample's r, as the authors' code)."""

    @property
    def gamma_max_value(self) -> float:
        return 2.0 * self.kappa0 if self.gamma_max is None else self.gamma_max

    def validate(self, prefix="gains.") -> None:
        from .adaptation.observer import TIMINGS
        from .controllers.feedback import ADAPTATION_STEPS, check_gains

        choices = {"adaptation_step": tuple(ADAPTATION_STEPS), "observer_timing": TIMINGS}
        numbers = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in choices:
                if v not in choices[f.name]:
                    raise SettingsError(f"{prefix}{f.name}", f"must be one of {list(choices[f.name])}, got {v!r}"
                                        + did_you_mean(v, choices[f.name]))
            elif v is not None:
                numbers[f.name] = v
        numbers["gamma_max"] = self.gamma_max_value
        check_gains(prefix, **numbers)      # the rules the controllers' factories apply too


@dataclass(frozen=True)
class NetworkConfig:
    """The DNN Φ."""

    architecture: str = "mlp"
    """A registered architecture (:mod:`lbdnn.architectures`): ``mlp`` (the paper's fully connected network) or ``resnet`` (residual blocks, :mod:`lbdnn.network_resnet`)."""
    hidden_layers: int = 5
    """k: number of hidden layers (``resnet``: number of residual blocks)."""
    neurons: int = 5
    """L: neurons per hidden layer."""
    activation: str = "tanh"
    """``tanh``, ``sigmoid`` or ``swish``."""
    init_range: float = 0.5
    """θ̂(0) ~ U(−init_range, init_range) element-wise (paper: 0.5); > 0, at most 1e300."""
    theta0_file: str | None = None
    """Load θ̂(0) from this file instead (one value per line, or ``.npy``)."""

    def validate(self, prefix="network.") -> None:
        if self.architecture not in NETWORKS:
            raise SettingsError(f"{prefix}architecture", unknown_network(self.architecture))
        for name in ("hidden_layers", "neurons"):
            if getattr(self, name) < 1:
                raise SettingsError(f"{prefix}{name}", f"must be ≥ 1, got {getattr(self, name)}")
        from .network import ACTIVATIONS

        if self.activation not in ACTIVATIONS:
            raise SettingsError(f"{prefix}activation", f"must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        check_number(f"{prefix}init_range", self.init_range)
        if not self.init_range <= MAX_INIT_RANGE:    # numpy's sampler overflows on the span 2r near 1e308
            raise SettingsError(f"{prefix}init_range", f"must be ≤ {MAX_INIT_RANGE:g}, got {self.init_range:g} (θ̂(0) "
                                "must lie inside the projection ball gains.theta_bar anyway)")
        if self.theta0_file is not None and not Path(self.theta0_file).is_file():
            raise SettingsError(f"{prefix}theta0_file", f"no such file: {self.theta0_file}")


#: the largest ``network.init_range`` (U(−r, r) is sampled in floating point)
MAX_INIT_RANGE = 1e300


@dataclass(frozen=True)
class SimConfig:
    """Simulation: time, integrator, noise, feedback loss."""

    duration: float = 100.0
    """Length of the run (s): ``round(duration / dt)`` control periods of ``dt`` (a duration that is not a whole
    number of periods is rounded to the nearest one)."""
    dt: float = 0.01
    """Control period Δt (s)."""
    integrator: str = "rk4"
    """``rk4`` (``substeps`` RK4 steps per period) or ``euler`` (one forward-Euler step per period)."""
    substeps: int = 4
    """RK4 steps per control period."""
    engine: str = "compiled"
    """``compiled``: the plant's f, g and RK4 steps run through functions traced once from its own equations
    (a plant that cannot be traced runs eagerly); ``reference``: the same equations walked in Python.  Both
    give the same results to rounding; ``reference`` is for checking."""
    noise: bool = True
    """Add measurement noise."""
    snr_db: float = 50.0
    """Signal-to-noise ratio (dB) per state group; ``inf`` means no noise (nan and -inf are refused)."""
    feedback_loss: tuple[tuple[float, float], ...] = ()
    """Intervals ``[start, end)`` (s) without state feedback."""
    divergence_bound: float = 1e6
    """A run stops as diverged when ‖[x, ẋ]‖, ‖u‖ or ‖θ̂‖ exceeds this."""
    test_every: float = 0.5
    """Period (s) of the test-set function error history."""

    def validate(self, prefix="sim.") -> None:
        if self.integrator not in ("rk4", "euler"):
            raise SettingsError(f"{prefix}integrator", f"must be 'rk4' or 'euler', got {self.integrator!r}")
        if self.engine not in ("compiled", "reference"):
            raise SettingsError(f"{prefix}engine", f"must be 'compiled' or 'reference', got {self.engine!r}")
        from .simulator import check_timing   # the simulator's own rules (SimulationOptions has the same)

        check_timing(prefix, self.duration, self.dt, self.substeps, self.divergence_bound, self.test_every)
        if not (math.isfinite(self.snr_db) or self.snr_db == math.inf):
            raise SettingsError(f"{prefix}snr_db", f"must be a finite number of dB, or inf for no noise "
                                f"(noise = false does the same), got {self.snr_db!r}")
        check_intervals(prefix, "feedback_loss", self.feedback_loss)     # the simulator's own rule, and:
        for i, (a, b) in enumerate(self.feedback_loss):
            if not b <= self.duration:
                raise SettingsError(f"{prefix}feedback_loss[{i}]",
                                    f"must satisfy 0 ≤ start < end ≤ duration = {self.duration}, got [{a}, {b}]")

    @property
    def effective_snr(self) -> float:
        return self.snr_db if self.noise else math.inf


@dataclass(frozen=True)
class MetricsConfig:
    """Metric windows and the generalization test set."""

    steady_start: float | None = 50.0
    """Start (s) of the steady-state window; a shorter run uses its second half."""
    test_count: int = 100
    """Number of fixed test points."""
    test_half_width: float = 0.25
    """Test points X_i ~ U(−w, w)^{2n}."""
    test_seed: int = 12345
    """Seed of the test points (fixed across runs and seeds, so runs are comparable)."""
    test_points_file: str | None = None
    """Load the test points from this file instead (``.npy`` or text, one point per row, numbers separated by spaces or commas)."""

    def validate(self, prefix="metrics.") -> None:
        if self.steady_start is not None:
            check_number(f"{prefix}steady_start", self.steady_start, allow_zero=True)
        if self.test_count < 1:
            raise SettingsError(f"{prefix}test_count", f"must be ≥ 1, got {self.test_count}")
        from .limits import check_count

        check_count(f"{prefix}test_count", self.test_count, "test_count", "test points")
        check_number(f"{prefix}test_half_width", self.test_half_width)
        if not math.isfinite(2.0 * self.test_half_width):       # U(−w, w) draws from a range of 2w
            raise SettingsError(f"{prefix}test_half_width", f"must be below 8.9e307 (the range 2w must be finite), got "
                                f"{self.test_half_width!r}")
        check_integer(f"{prefix}test_seed", self.test_seed, 0)
        if self.test_points_file is not None and not Path(self.test_points_file).is_file():
            raise SettingsError(f"{prefix}test_points_file", f"no such file: {self.test_points_file}")


#: Nonlinear MPC baseline: the NMPC's own settings, so every solver option is configurable.
MPCConfig = NMPCSettings


@dataclass(frozen=True)
class RobotConfig:
    """A URDF arm (``experiment = "panda"``; docs/robots.md): which engine is the truth."""

    truth: str = "pinocchio"
    """``pinocchio`` (the controller's own model, integrated by the simulator's RK4) or ``mujoco`` (MuJoCo
    integrates the arm at its own step inside each period; ``sim.integrator`` and ``sim.substeps`` then
    do not apply)."""
    mujoco: MujocoOptions = field(default_factory=MujocoOptions)
    """MuJoCo's step, integrator, and the mismatch it adds (friction loss, joint limits); with ``truth = "mujoco"``."""

    def validate(self, prefix="robot.") -> None:
        if self.truth not in TRUTHS:
            raise SettingsError(f"{prefix}truth", f"must be one of {list(TRUTHS)}, got {self.truth!r}"
                                + did_you_mean(self.truth, TRUTHS))
        self.mujoco.validate(prefix + "mujoco.")


@dataclass(frozen=True)
class ExperimentConfig:
    """One experiment: plant, initial state, methods, and every setting above."""

    experiment: str = "two-link"
    """A registered experiment: ``two-link``, ``uuv``, ``panda`` (a Franka Panda from its URDF, docs/robots.md)
    or ``custom`` (your own plant and reference: set ``plant`` and ``reference``; :mod:`lbdnn.experiments.registry`)."""
    preset: str = "paper"
    """The preset these settings started from (recorded for provenance)."""
    seed: int = 0
    """Seed of θ̂(0) and of the measurement noise."""
    methods: tuple[str, ...] = DEFAULT_METHODS
    """Methods to run: any registered method (built in: composite, tracking, observer, pd, mpc; :mod:`lbdnn.methods`)."""
    x0: tuple[float, ...] = (1.0, -1.0)
    """x(0)."""
    xd0: tuple[float, ...] = (0.0, 0.0)
    """ẋ(0)."""
    reference_z_rate: float = 0.1
    """UUV only: heave rate of the helix, z_d = rate·t (m/s)."""
    plant: str | None = None
    """Custom only: the plant class, ``"module:Class"`` or ``"path/to/file.py:Class"`` (a ``lbdnn.plants.Plant`` subclass; in a TOML file a relative path is relative to that file)."""
    reference: str | None = None
    """Custom only: the reference class, ``"module:Class"`` or ``"path/to/file.py:Class"`` (a ``lbdnn.references.Reference`` subclass)."""
    gains: Gains = field(default_factory=Gains)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    """Injected faults: sensor dropout, spikes, a stuck sensor, actuator limits, plant drift (:mod:`lbdnn.faults`; default none)."""
    robot: RobotConfig | None = None
    """A URDF arm only (its presets set it; ``None`` for every other experiment): the engine that simulates the
    arm (Pinocchio or MuJoCo) and MuJoCo's options."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """The rules of each field on its own; what depends on the experiment is :func:`lbdnn.experiments.check`."""
        for name in ("experiment", "preset"):
            v = getattr(self, name)
            if not (isinstance(v, str) and v):
                raise SettingsError(name, f"must be a non-empty string, got {v!r}")
        if self.seed < 0:
            raise SettingsError("seed", f"must be ≥ 0, got {self.seed}")
        if not self.methods:
            raise SettingsError("methods", "must name at least one method")
        for m in self.methods:
            if not (isinstance(m, str) and m):
                raise SettingsError("methods", f"must be method names, got {m!r}")
        if len(set(self.methods)) != len(self.methods):
            raise SettingsError("methods", f"lists a method twice: {list(self.methods)}")
        if not self.x0:
            raise SettingsError("x0", "must have one entry per coordinate, got none")
        if self.robot is not None:
            self.robot.validate()
        for name in ("x0", "xd0"):
            v = getattr(self, name)
            if not all(math.isfinite(a) for a in v):
                raise SettingsError(name, f"must be finite, got {list(v)}")
        self.gains.validate()
        self.network.validate()
        self.sim.validate()
        if not math.isfinite(self.reference_z_rate):
            raise SettingsError("reference_z_rate", f"must be finite, got {self.reference_z_rate!r}")
        if self.robot is not None and self.robot.truth == "mujoco":      # (checked before MuJoCo is loaded)
            steps_per_period(self.sim.dt, self.robot.mujoco.timestep, "robot.mujoco.timestep", "sim.dt")
        if not self.gains.beta0 * self.sim.dt <= 1.0:
            # the bound the stability proof needs, ‖Γ‖ < κ0 at every step, holds for β0 Δt ≤ 1; the Γ step would
            # split every period into ⌈β0 Δt⌉ steps (its remedy for a late sample): a setting says so instead
            raise SettingsError("gains.beta0", f"β0 · sim.dt must be ≤ 1 (the forgetting factor's bound ‖Γ‖ < κ0 "
                                f"needs it), got β0 = {self.gains.beta0:g} with dt = {self.sim.dt:g}")
        self.metrics.validate()
        self.mpc.validate()
        self.faults.validate()
        fc = self.faults
        if fc.spikes.active and fc.spikes.units == "std" and not math.isfinite(self.sim.effective_snr):
            raise SettingsError("faults.spikes.units", "\"std\" needs measurement noise (its standard deviation is "
                                "the unit); with noise off use units = \"absolute\"")
        # metrics.steady_start ≥ sim.duration is allowed: a shorter run uses its second half (documented).

    @property
    def n(self) -> int:
        """The state dimension: one entry of ``x0`` per coordinate (the registry checks it against the plant)."""
        return len(self.x0)

    def to_dict(self) -> dict:
        """Plain data for JSON (``inf`` written as the string ``"inf"``, which the loader accepts).

        The ``faults`` section is left out when no fault is configured (the default), so the settings of
        a fault-free run, and the sweep engine's run keys derived from them, are what they were before
        fault injection existed.
        """
        d = dataclasses.asdict(self)
        if self.faults == FaultConfig():
            d.pop("faults")
        if self.robot is None:   # likewise: the settings (and run keys) of experiments without an arm are unchanged
            d.pop("robot")
        return json_safe(d)

    def replace(self, **changes) -> "ExperimentConfig":
        return replace(self, **changes)


def json_safe(obj):
    """``obj`` with non-finite floats as the strings ``"inf"``, ``"-inf"``, ``"nan"`` (JSON has none)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return "inf" if obj > 0 else ("-inf" if obj < 0 else "nan")
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(json_safe(v) for v in obj)
    return obj


# ----------------------------------------------------------------------------- overrides from a mapping

def _convert(value, tp, path: str):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        for i, a in enumerate(args):
            try:
                return _convert(value, a, path)
            except SettingsError:
                if i == len(args) - 1:
                    raise
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise SettingsError(path, f"must be a table of settings, got {type(value).__name__}")
        return _build(tp, tp(), value, path + ".")
    if tp is bool:
        if not isinstance(value, bool):
            raise SettingsError(path, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SettingsError(path, f"must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            if isinstance(value, str) and value.strip().lower() in ("inf", "+inf", "infinity"):
                return math.inf
            raise SettingsError(path, f"must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise SettingsError(path, f"must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise SettingsError(path, f"must be a list, got {value!r}")
        args = typing.get_args(tp)
        inner = args[0]
        return tuple(_convert(v, inner, f"{path}[{i}]") for i, v in enumerate(value))
    raise SettingsError(path, f"unsupported setting type {tp}")


def _optional_section(tp):
    """``X`` for a settings section typed ``X | None`` (a dataclass only some experiments take), else ``None``."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and dataclasses.is_dataclass(args[0]):
            return args[0]
    return None


#: Settings sections only some experiments take (``None`` unless the experiment's presets set them; the
#: experiment registry refuses them elsewhere): ``robot``.
OPTIONAL_SECTIONS = tuple(f.name for f in fields(ExperimentConfig)
                          if _optional_section(typing.get_type_hints(ExperimentConfig)[f.name]) is not None)


def _build(cls, base, data: dict, prefix: str):
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    changes = {}
    for key, value in data.items():
        if key not in names:
            raise SettingsError(f"{prefix}{key}", "unknown setting" + did_you_mean(key, names)
                                + f"; valid: {', '.join(names)}")
        tp = hints[key]
        section = _optional_section(tp)
        if dataclasses.is_dataclass(tp) or (section is not None and isinstance(value, dict)):
            if not isinstance(value, dict):
                raise SettingsError(f"{prefix}{key}", f"must be a table of settings, got {type(value).__name__}")
            current = getattr(base, key)   # an optional section absent so far starts from its defaults
            changes[key] = _build(section or tp, section() if current is None else current, value, f"{prefix}{key}.")
        else:
            changes[key] = _convert(value, tp, f"{prefix}{key}")
    if cls is ExperimentConfig:
        return replace(base, **changes)
    try:
        obj = replace(base, **changes)
    except SettingsError as exc:   # raised by a __post_init__ that knows only its own field names
        if exc.field.startswith(prefix):
            raise
        raise SettingsError(prefix + exc.field, str(exc).split(": ", 1)[-1]) from None
    obj.validate(prefix)
    return obj


def apply_overrides(base, changes: dict, prefix: str = ""):
    """``base`` (any settings dataclass) with the fields in the mapping ``changes`` replaced, section by section.

    Values are converted and checked as a TOML file's are (``{"sim": {"duration": 20.0}}`` changes one
    field of ``sim``); an unknown or invalid field is a :class:`SettingsError` naming it (after ``prefix``).
    """
    if not dataclasses.is_dataclass(base):
        raise TypeError(f"apply_overrides takes a settings dataclass, got {type(base).__name__}")
    if not isinstance(changes, dict):
        raise SettingsError(prefix.rstrip(".") or "<root>", f"must be a table of settings, got {type(changes).__name__}")
    return _build(type(base), base, changes, prefix)


def read_toml(path, what: str = "settings file") -> dict:
    """A TOML file as a dict; unreadable or invalid files raise :class:`SettingsError` naming the path."""
    path = Path(path)
    from .limits import check_file_size

    check_file_size(path, what)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SettingsError(str(path), f"cannot read {what}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise SettingsError(str(path), f"{what} is not UTF-8 text (byte {exc.start}: {exc.reason}); "
                            "TOML files are UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(str(path), f"not valid TOML: {exc}") from None
    except RecursionError:
        raise SettingsError(str(path), "not valid TOML here: arrays or tables nested too deeply") from None
