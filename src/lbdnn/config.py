"""Typed settings, validated once at the boundary, saved with every run.

Defaults are the paper's values (Appendix IX, SPEC §5).  Two named presets
(SPEC §10): ``paper`` (the paper's equations and gains on correct physics) and
``published`` (the settings the published tables were produced with).  TOML
files name a preset as their base and override fields section by section::

    experiment = "two-link"
    preset = "paper"
    seed = 3
    methods = ["composite", "tracking"]
    [gains]
    alpha3 = 10.0
    [sim]
    duration = 20.0

Every field is checked; an error names the field and the rule
(:class:`lbdnn.errors.SettingsError`).
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from .controllers.nmpc_settings import NMPCSettings
from .errors import SettingsError
from .faults import FaultConfig
from .plants.mujoco_engine import MujocoOptions

EXPERIMENTS = ("two-link", "uuv", "panda", "custom")
ARCHITECTURES = ("mlp", "resnet")
METHODS = ("composite", "tracking", "observer", "pd", "mpc")
PRESETS = ("paper", "published", "mujoco")
#: The presets each built-in experiment has.
EXPERIMENT_PRESETS = {"two-link": ("paper", "published"), "uuv": ("paper", "published"), "panda": ("paper", "mujoco")}
#: Number of coordinates of each built-in experiment's plant (a custom plant says its own).
EXPERIMENT_N = {"two-link": 2, "uuv": 6, "panda": 7}
TRUTHS = ("pinocchio", "mujoco")


def _positive(prefix, name, value, allow_zero=False):
    ok = value >= 0 if allow_zero else value > 0
    if not (ok and math.isfinite(value)):
        raise SettingsError(f"{prefix}{name}", f"must be {'≥ 0' if allow_zero else '> 0'} and finite, got {value!r}")


@dataclass(frozen=True)
class Gains:
    """Controller, observer and adaptation gains (SPEC §3, §5)."""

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
    """β0: maximum forgetting rate."""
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

    @property
    def gamma_max_value(self) -> float:
        return 2.0 * self.kappa0 if self.gamma_max is None else self.gamma_max

    def validate(self, prefix="gains.") -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None:
                continue
            _positive(prefix, f.name, v, allow_zero=f.name in ("k_theta",))
        if not self.gamma_min < self.gamma0:
            raise SettingsError(f"{prefix}gamma_min", f"must be < ‖Γ(0)‖ = gamma0 = {self.gamma0}, got {self.gamma_min}")
        if not self.gamma0 < self.kappa0:
            raise SettingsError(f"{prefix}kappa0", f"must be > ‖Γ(0)‖ = gamma0 = {self.gamma0}, got {self.kappa0}")
        if not self.kappa0 <= self.gamma_max_value:
            raise SettingsError(f"{prefix}gamma_max", f"must be ≥ kappa0 = {self.kappa0}, got {self.gamma_max}")


@dataclass(frozen=True)
class NetworkConfig:
    """The DNN Φ (SPEC §2)."""

    architecture: str = "mlp"
    """``mlp`` (the paper's fully connected network) or ``resnet`` (residual blocks, :mod:`lbdnn.network_resnet`)."""
    hidden_layers: int = 5
    """k: number of hidden layers (``resnet``: number of residual blocks)."""
    neurons: int = 5
    """L: neurons per hidden layer."""
    activation: str = "tanh"
    """``tanh``, ``sigmoid`` or ``swish``."""
    init_range: float = 0.5
    """θ̂(0) ~ U(−init_range, init_range) element-wise (paper: 0.5)."""
    theta0_file: str | None = None
    """Load θ̂(0) from this file instead (one value per line, or ``.npy``)."""

    def validate(self, prefix="network.") -> None:
        if self.architecture not in ARCHITECTURES:
            raise SettingsError(f"{prefix}architecture", f"must be one of {list(ARCHITECTURES)}, got {self.architecture!r}"
                                + _did_you_mean(self.architecture, ARCHITECTURES))
        for name in ("hidden_layers", "neurons"):
            if getattr(self, name) < 1:
                raise SettingsError(f"{prefix}{name}", f"must be ≥ 1, got {getattr(self, name)}")
        from .network import ACTIVATIONS

        if self.activation not in ACTIVATIONS:
            raise SettingsError(f"{prefix}activation", f"must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        _positive(prefix, "init_range", self.init_range)
        if self.theta0_file is not None and not Path(self.theta0_file).is_file():
            raise SettingsError(f"{prefix}theta0_file", f"no such file: {self.theta0_file}")


@dataclass(frozen=True)
class SimConfig:
    """Simulation: time, integrator, noise, feedback loss (SPEC §3, §7)."""

    duration: float = 100.0
    """Length of the run (s)."""
    dt: float = 0.01
    """Control period Δt (s)."""
    integrator: str = "rk4"
    """``rk4`` (``substeps`` RK4 steps per period) or ``euler`` (one forward-Euler step per period)."""
    substeps: int = 4
    """RK4 steps per control period."""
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
        _positive(prefix, "duration", self.duration)
        _positive(prefix, "dt", self.dt)
        if self.dt > self.duration:
            raise SettingsError(f"{prefix}dt", f"must not exceed duration = {self.duration}, got {self.dt}")
        if self.integrator not in ("rk4", "euler"):
            raise SettingsError(f"{prefix}integrator", f"must be 'rk4' or 'euler', got {self.integrator!r}")
        if self.substeps < 1:
            raise SettingsError(f"{prefix}substeps", f"must be ≥ 1, got {self.substeps}")
        from .limits import check_count

        check_count(f"{prefix}substeps", self.substeps, "substeps", "RK4 steps per control period")
        steps = self.duration / self.dt
        check_count(f"{prefix}duration" if self.dt >= 0.01 else f"{prefix}dt", math.ceil(steps), "steps",
                    f"control periods of one run (duration / dt = {self.duration:g} / {self.dt:g})")
        if not (math.isfinite(self.snr_db) or self.snr_db == math.inf):
            raise SettingsError(f"{prefix}snr_db", f"must be a finite number of dB, or inf for no noise "
                                f"(noise = false does the same), got {self.snr_db!r}")
        _positive(prefix, "divergence_bound", self.divergence_bound)
        _positive(prefix, "test_every", self.test_every)
        last = -math.inf
        for i, iv in enumerate(self.feedback_loss):
            if len(iv) != 2:
                raise SettingsError(f"{prefix}feedback_loss[{i}]", f"must be [start, end], got {list(iv)}")
            a, b = iv
            if not (0 <= a < b <= self.duration):
                raise SettingsError(f"{prefix}feedback_loss[{i}]",
                                    f"must satisfy 0 ≤ start < end ≤ duration = {self.duration}, got [{a}, {b}]")
            if a < last:
                raise SettingsError(f"{prefix}feedback_loss[{i}]",
                                    f"intervals must be ordered and disjoint; [{a}, {b}] starts before the previous ends ({last})")
            last = b

    @property
    def effective_snr(self) -> float:
        return self.snr_db if self.noise else math.inf


@dataclass(frozen=True)
class MetricsConfig:
    """Metric windows and the generalization test set (SPEC §8)."""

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
            _positive(prefix, "steady_start", self.steady_start, allow_zero=True)
        if self.test_count < 1:
            raise SettingsError(f"{prefix}test_count", f"must be ≥ 1, got {self.test_count}")
        from .limits import check_count

        check_count(f"{prefix}test_count", self.test_count, "test_count", "test points")
        _positive(prefix, "test_half_width", self.test_half_width)
        if self.test_points_file is not None and not Path(self.test_points_file).is_file():
            raise SettingsError(f"{prefix}test_points_file", f"no such file: {self.test_points_file}")


#: Nonlinear MPC baseline (SPEC §4): the NMPC's own settings, so every solver option is configurable.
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
                                + _did_you_mean(self.truth, TRUTHS))
        self.mujoco.validate(prefix + "mujoco.")


@dataclass(frozen=True)
class ExperimentConfig:
    """One experiment: plant, initial state, methods, and every setting above."""

    experiment: str = "two-link"
    """``two-link``, ``uuv``, ``panda`` (a Franka Panda from its URDF, docs/robots.md) or ``custom`` (your own
    plant and reference: set ``plant`` and ``reference``)."""
    preset: str = "paper"
    """The preset these settings started from (recorded for provenance)."""
    seed: int = 0
    """Seed of θ̂(0) and of the measurement noise."""
    methods: tuple[str, ...] = METHODS
    """Methods to run: any of composite, tracking, observer, pd, mpc."""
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
    robot: RobotConfig = field(default_factory=RobotConfig)
    """Panda only: the engine that simulates the arm (Pinocchio or MuJoCo) and MuJoCo's options."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        if self.experiment not in EXPERIMENTS:
            raise SettingsError("experiment", f"must be one of {list(EXPERIMENTS)}, got {self.experiment!r}"
                                + _did_you_mean(self.experiment, EXPERIMENTS))
        if self.preset not in PRESETS:
            raise SettingsError("preset", f"must be one of {list(PRESETS)}, got {self.preset!r}"
                                + _did_you_mean(self.preset, PRESETS))
        if self.seed < 0:
            raise SettingsError("seed", f"must be ≥ 0, got {self.seed}")
        if not self.methods:
            raise SettingsError("methods", "must name at least one method")
        for m in self.methods:
            if m not in METHODS:
                raise SettingsError("methods", f"unknown method {m!r}; choose from {list(METHODS)}" + _did_you_mean(m, METHODS))
        if len(set(self.methods)) != len(self.methods):
            raise SettingsError("methods", f"lists a method twice: {list(self.methods)}")
        if self.experiment == "custom":
            plant = load_plant(self.plant)
            ref = load_reference(self.reference)
            n = plant.n
            if getattr(ref, "n", n) != n:
                raise SettingsError("reference", f"{self.reference} has n = {ref.n}; the plant {self.plant} has n = {n}")
            object.__setattr__(self, "_n", n)
            plant_obj = plant
        else:
            for name in ("plant", "reference"):
                if getattr(self, name) is not None:
                    raise SettingsError(name, f"only for experiment = \"custom\" (this is {self.experiment!r})")
            n = EXPERIMENT_N[self.experiment]
            plant_obj = None
        if self.preset not in EXPERIMENT_PRESETS.get(self.experiment, PRESETS):
            raise SettingsError("preset", f"{self.experiment} has the presets {list(EXPERIMENT_PRESETS[self.experiment])}, "
                                f"got {self.preset!r}")
        if self.experiment != "panda" and self.robot != RobotConfig():
            raise SettingsError("robot", f"only for experiment = \"panda\" (this is {self.experiment!r})")
        self.robot.validate()
        for name in ("x0", "xd0"):
            v = getattr(self, name)
            if len(v) != n:
                raise SettingsError(name, f"must have {n} entries for {self.experiment}, got {len(v)}")
            if not all(math.isfinite(a) for a in v):
                raise SettingsError(name, f"must be finite, got {list(v)}")
        if plant_obj is not None:
            check_plant(plant_obj, self.plant, self.x0, self.xd0)
        self.gains.validate()
        self.network.validate()
        self.sim.validate()
        self.metrics.validate()
        self.mpc.validate()
        self._validate_faults(n, plant_obj)
        # metrics.steady_start ≥ sim.duration is allowed: a shorter run uses its second half (documented).

    def _validate_faults(self, n: int, plant) -> None:
        """``[faults]``: each model's own rules, then what depends on the plant (sizes, parameter names)."""
        from .faults import plant_parameter_names

        fc = self.faults
        fc.validate()
        fc.stuck.check_size(2 * n)
        m = plant.m if plant is not None else n   # the built-in plants are square
        fc.actuator.vector("limit", m)
        fc.actuator.vector("rate", m)
        if fc.drift.parameters:
            if plant is None:
                from .plants import TwoLinkParams, UUVParams

                params = {"two-link": TwoLinkParams, "uuv": UUVParams}.get(self.experiment)
                names = [f.name for f in fields(params)] if params else []   # a URDF arm has no drift parameters
            else:
                names = plant_parameter_names(plant)
            fc.drift.check_plant(names)
        if fc.spikes.active and fc.spikes.units == "std" and not math.isfinite(self.sim.effective_snr):
            raise SettingsError("faults.spikes.units", "\"std\" needs measurement noise (its standard deviation is "
                                "the unit); with noise off use units = \"absolute\"")

    @property
    def n(self) -> int:
        if self.experiment == "custom":
            return self._n   # set by validate() from the plant
        return EXPERIMENT_N[self.experiment]

    def to_dict(self) -> dict:
        """Plain data for JSON (``inf`` written as the string ``"inf"``, which the loader accepts).

        The ``faults`` section is left out when no fault is configured (the default), so the settings of
        a fault-free run, and the sweep engine's run keys derived from them, are what they were before
        fault injection existed.
        """
        d = dataclasses.asdict(self)
        if self.faults == FaultConfig():
            d.pop("faults")
        if self.experiment != "panda":   # likewise: the other experiments' settings (and run keys) are unchanged
            d.pop("robot")
        return _json_safe(d)

    def replace(self, **changes) -> "ExperimentConfig":
        return replace(self, **changes)


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return "inf" if obj > 0 else ("-inf" if obj < 0 else "nan")
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_json_safe(v) for v in obj)
    return obj


# ----------------------------------------------------------------------------- presets

def preset(experiment: str = "two-link", name: str = "paper") -> ExperimentConfig:
    """The named preset of an experiment (SPEC §5, §6, §10)."""
    if experiment not in EXPERIMENTS:
        raise SettingsError("experiment", f"must be one of {list(EXPERIMENTS)}, got {experiment!r}"
                            + _did_you_mean(experiment, EXPERIMENTS))
    if experiment == "custom":
        raise SettingsError("experiment", "a custom experiment is defined by a settings file: experiment = \"custom\", "
                            "plant = \"file.py:Class\", reference = \"file.py:Class\", x0, xd0 (docs/own_system.md)")
    names = EXPERIMENT_PRESETS[experiment]
    if name not in names:
        raise SettingsError("preset", f"{experiment} has the presets {list(names)}, got {name!r}" + _did_you_mean(name, names))
    if experiment == "panda":
        from .experiments.panda_preset import panda_preset

        return panda_preset(name)
    if experiment == "two-link":
        cfg = ExperimentConfig(experiment="two-link", preset=name)
        if name == "published":
            cfg = replace(cfg, x0=(-1.0, 1.0), gains=replace(cfg.gains, k_f=20.0),
                          mpc=replace(cfg.mpc, horizon=3, u_max=100.0))
        return cfg
    from .experiments.uuv_preset import uuv_preset

    return uuv_preset(name)


# ----------------------------------------------------------------------------- TOML / dict loading

def _did_you_mean(word, choices) -> str:
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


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


def _build(cls, base, data: dict, prefix: str):
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    changes = {}
    for key, value in data.items():
        if key not in names:
            raise SettingsError(f"{prefix}{key}", "unknown setting" + _did_you_mean(key, names)
                                + f"; valid: {', '.join(names)}")
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            if not isinstance(value, dict):
                raise SettingsError(f"{prefix}{key}", f"must be a table of settings, got {type(value).__name__}")
            changes[key] = _build(tp, getattr(base, key), value, f"{prefix}{key}.")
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


def from_dict(data: dict, experiment: str | None = None) -> ExperimentConfig:
    """Settings from a mapping: start from its ``preset`` (default ``paper``) and override."""
    if not isinstance(data, dict):
        raise SettingsError("<root>", f"must be a table of settings, got {type(data).__name__}")
    data = dict(data)
    exp = data.get("experiment", experiment or "two-link")
    name = data.get("preset", "paper")
    if not isinstance(exp, str):
        raise SettingsError("experiment", f"must be a string, got {exp!r}")
    if not isinstance(name, str):
        raise SettingsError("preset", f"must be a string, got {name!r}")
    data.pop("experiment", None)
    data.pop("preset", None)
    if exp == "custom":
        # Your own system starts from the two-link preset's gains and settings (docs/own_system.md);
        # experiment, plant, reference, x0 and ẋ0 are applied together and validated once.
        if name not in PRESETS:
            raise SettingsError("preset", f"must be one of {list(PRESETS)}, got {name!r}" + _did_you_mean(name, PRESETS))
        base = preset("two-link", name)
        data["experiment"] = "custom"
        data.setdefault("plant", None)
        data.setdefault("reference", None)
        if data["plant"] is None:
            raise SettingsError("plant", "required for experiment = \"custom\": \"module:Class\" or \"path/to/file.py:Class\"")
        if data["reference"] is None:
            raise SettingsError("reference", "required for experiment = \"custom\": \"module:Class\" or \"path/to/file.py:Class\"")
        for name_ in ("x0", "xd0"):
            if name_ not in data:
                raise SettingsError(name_, "required for experiment = \"custom\" (one entry per coordinate of the plant)")
        return _build(ExperimentConfig, base, data, "")
    base = preset(exp, name)
    return _build(ExperimentConfig, base, data, "")


def from_saved_dict(data: dict) -> ExperimentConfig:
    """Settings from what a run saved: ``metrics.json`` (its ``config``) or ``cfg.to_dict()``.

    Round-trips: ``from_saved_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg``.  Files the run read
    (``network.theta0_file``, ``metrics.test_points_file``) are dropped when they no longer exist, as
    they do not change what was logged; the plant and reference of a custom run must still be importable.
    """
    if not isinstance(data, dict):
        raise SettingsError("<root>", f"must be a table of settings, got {type(data).__name__}")
    if "config" in data and isinstance(data["config"], dict) and "methods" in data:
        data = data["config"]
    data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for section, key in (("network", "theta0_file"), ("metrics", "test_points_file")):
        sec = data.get(section)
        if isinstance(sec, dict) and isinstance(sec.get(key), str) and not Path(sec[key]).is_file():
            sec[key] = None
    return from_dict(data)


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


def resolve_file_specs(data: dict, folder) -> dict:
    """``data`` with a relative ``plant``/``reference`` file path made absolute against ``folder`` (the folder
    of the settings or sweep file that holds it, not the current one)."""
    data = dict(data)
    for key in ("plant", "reference"):
        v = data.get(key)
        if isinstance(v, str) and _is_file_spec(v):
            file, _, cls = v.rpartition(":")
            if not Path(file).is_absolute():
                data[key] = f"{(Path(folder) / file).resolve()}:{cls}"
    return data


def load_toml(path) -> ExperimentConfig:
    """Settings from a TOML file (see the module docstring)."""
    path = Path(path)
    return from_dict(resolve_file_specs(read_toml(path), path.parent))


# ----------------------------------------------------------------------------- your own plant and reference

def _is_file_spec(spec: str) -> bool:
    file = spec.rpartition(":")[0]
    return file.endswith(".py") or "/" in file or "\\" in file


_FILE_MODULES: dict = {}


def load_object(spec, field: str):
    """The object named by ``"module:Name"`` or ``"path/to/file.py:Name"`` (a file is imported by path)."""
    import importlib
    import importlib.util
    import sys

    if not isinstance(spec, str) or ":" not in spec:
        raise SettingsError(field, f"must be \"module:Class\" or \"path/to/file.py:Class\", got {spec!r}")
    where, _, name = spec.rpartition(":")
    if not where or not name.isidentifier():
        raise SettingsError(field, f"must be \"module:Class\" or \"path/to/file.py:Class\", got {spec!r}")
    if _is_file_spec(spec):
        file = Path(where).resolve()
        if not file.is_file():
            raise SettingsError(field, f"no such file: {where}")
        key = (str(file), file.stat().st_mtime_ns)
        module = _FILE_MODULES.get(key)
        if module is None:
            mod_name = f"lbdnn_user_{file.stem}_{abs(hash(str(file)))}"
            try:
                ispec = importlib.util.spec_from_file_location(mod_name, file)
                module = importlib.util.module_from_spec(ispec)
                sys.modules[mod_name] = module   # dataclasses and pickling look the module up by name
                saved, sys.dont_write_bytecode = sys.dont_write_bytecode, True   # no __pycache__ beside the user's file
                try:
                    ispec.loader.exec_module(module)
                finally:
                    sys.dont_write_bytecode = saved
            except Exception as exc:
                sys.modules.pop(mod_name, None)
                raise SettingsError(field, f"cannot import {where}: {type(exc).__name__}: {exc}") from None
            _FILE_MODULES[key] = module
    else:
        try:
            module = importlib.import_module(where)
        except Exception as exc:
            raise SettingsError(field, f"cannot import module {where!r}: {type(exc).__name__}: {exc}") from None
    try:
        return getattr(module, name)
    except AttributeError:
        names = [k for k in vars(module) if not k.startswith("_")]
        raise SettingsError(field, f"{where} has no {name!r}" + _did_you_mean(name, names)) from None


def _instance(spec, field: str, base, what: str):
    cls = load_object(spec, field)
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise SettingsError(field, f"{spec} must be a subclass of {what}, got {cls!r}")
    if getattr(cls, "__abstractmethods__", None):
        raise SettingsError(field, f"{spec} does not implement {', '.join(sorted(cls.__abstractmethods__))}")
    try:
        return cls()
    except Exception as exc:
        raise SettingsError(field, f"cannot construct {spec}() with no arguments: {type(exc).__name__}: {exc}") from None


def load_plant(spec):
    """A fresh instance of the plant class named by ``spec`` (checked: a Plant with integer n, m ≥ 1)."""
    from .plants.base import Plant

    plant = _instance(spec, "plant", Plant, "lbdnn.plants.Plant")
    for attr in ("n", "m"):
        v = getattr(plant, attr, None)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise SettingsError("plant", f"{spec}: attribute {attr} must be a positive integer, got {v!r}")
    return plant


def check_plant(plant, spec, x0, xd0) -> None:
    """Evaluate a user plant once, at ``(x0, ẋ0)``: ``dynamics`` must run and give a finite ``f`` of ``n`` and
    a finite ``g`` of ``n × m`` entries (caught here, at load, rather than as a reshape error mid-run)."""
    import numpy as np

    from .plants.ops import NUMPY

    n, m = plant.n, plant.m
    try:
        f, g = plant.dynamics(np.asarray(x0, dtype=float), np.asarray(xd0, dtype=float), NUMPY)
        f = np.asarray(f, dtype=float)
        g = np.asarray(g, dtype=float)
    except Exception as exc:  # noqa: BLE001 - the user's code: any failure is a settings error naming it
        raise SettingsError("plant", f"{spec}: dynamics(x0, xd0) failed: {type(exc).__name__}: {exc}") from None
    if f.size != n or f.ndim > 2 or (f.ndim == 2 and 1 not in f.shape):
        raise SettingsError("plant", f"{spec}: dynamics must return f with n = {n} entries, got shape {f.shape}")
    if g.size != n * m or not (g.shape == (n, m) or (g.ndim <= 1 and min(n, m) == 1)):
        raise SettingsError("plant", f"{spec}: dynamics must return g of shape (n, m) = ({n}, {m}), got {g.shape}")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(g))):
        raise SettingsError("plant", f"{spec}: dynamics(x0, xd0) is not finite: f = {f.ravel().tolist()}, "
                            f"g = {g.tolist()}")


def load_reference(spec):
    """A fresh instance of the reference class named by ``spec`` (a ``lbdnn.references.Reference``)."""
    from .references import Reference

    return _instance(spec, "reference", Reference, "lbdnn.references.Reference")
