"""The experiment registry: every system lbdnn runs, in one place.

An :class:`Experiment` holds what the rest of the package needs to know about one system: its name in
the settings (``experiment = "two-link"``), its state dimension, how to build its plant and reference
from the settings, its named presets, and its metrics, table and figures.  Everything that lists
experiments reads :data:`EXPERIMENTS`; an unknown name is a :class:`SettingsError` naming the valid
ones.  Adding a plant is one module (plant, metrics, table, figures) and one :func:`register_experiment`
call (docs/architecture.md).

:func:`check` is the part of the settings' validation that needs the experiment: the preset name, the
method names (:mod:`lbdnn.methods`), the length of ``x0``/``xd0`` against the plant, the settings sections
only some experiments take (``robot``), a user plant evaluated once, and the faults whose sizes or
parameter names depend on the plant.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

from .. import presets
from ..config import OPTIONAL_SECTIONS, ExperimentConfig
from ..errors import SettingsError
from ..faults import plant_parameter_names
from ..methods import get_method
from ..plants import UUV, TwoLink
from ..registries import add, did_you_mean
from ..references import HelixReference, TwoLinkReference
from . import custom, panda, two_link, uuv


@dataclass(frozen=True)
class Experiment:
    """One system: its plant, reference, presets, metrics, table and figures."""

    name: str
    """The name in the settings (``experiment = "..."``) and on the command line (``lbdnn run NAME``)."""
    plant: Callable
    """``plant(cfg) -> Plant``: a fresh plant for the settings."""
    reference: Callable
    """``reference(cfg) -> Reference``: a fresh reference for the settings."""
    presets: Mapping[str, Callable]
    """Preset name → ``() -> ExperimentConfig`` (the settings a file or ``--preset`` starts from)."""
    metric_keys: tuple[str, ...]
    """The keys :attr:`metrics` returns (all ``None`` for a run that failed)."""
    metrics: Callable
    """``metrics(result, cfg, controller) -> dict`` of one method's run."""
    table: Callable
    """``table(cfg, {method: metrics}) -> str``: the Markdown table of a run."""
    figures: Callable
    """``figures(cfg, {method: result or None}, out, opts=None) -> [paths]``: the figures of a run, written into
    ``out`` (``opts``: the :class:`lbdnn.figure_options.FigureOptions` of ``lbdnn plot``)."""
    metric_labels: Mapping[str, str] = field(default_factory=dict)
    """Metric key → its name with units in tables over seeds (:mod:`lbdnn.seed_table`)."""
    paper: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    """Method → metric → the paper's published value (the paper column of a table over seeds)."""
    n: int | None = None
    """State dimension (coordinates of ``x``); ``None``: the plant's own ``n`` (the custom experiment)."""
    user_plant: bool = False
    """True when the settings name the plant and reference (``plant``, ``reference``); otherwise they must not."""
    required: Mapping[str, str] = field(default_factory=dict)
    """Settings a file must give for this experiment (name → the message when it does not)."""
    preset_hint: str | None = None
    """When set, :func:`preset` refuses with this message (the experiment is defined by a settings file)."""
    sections: tuple[str, ...] = ()
    """Optional settings sections this experiment takes (``("robot",)`` for a URDF arm); other experiments refuse them."""
    seed_panels: tuple = ()
    """The time panels of the figures over seeds (:func:`lbdnn.seed_figures.norm_panel`); empty: ‖e‖, ‖u‖ and the
    test-set error in plant units."""
    integrator: Callable | None = None
    """``integrator(cfg, plant) -> engine or None``: an engine that replaces ``sim.integrator`` for a run
    (MuJoCo for a URDF arm with ``robot.truth = "mujoco"``), built afresh for every method; ``None``: none."""


def _presets(make, names) -> dict:
    return {name: (lambda name=name: make(name)) for name in names}


#: name → :class:`Experiment`, in the order they are listed.
EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (
    Experiment("two-link", plant=lambda cfg: TwoLink(), reference=lambda cfg: TwoLinkReference(),
               presets=_presets(presets.two_link, presets.PRESET_NAMES),
               metric_keys=two_link.METRIC_KEYS, metrics=two_link.metrics, table=two_link.table,
               figures=two_link.figures, metric_labels=two_link.METRIC_LABELS, paper=two_link.PAPER, n=2,
               seed_panels=two_link.SEED_PANELS),
    Experiment("uuv", plant=lambda cfg: UUV(), reference=lambda cfg: HelixReference(z_rate=cfg.reference_z_rate),
               presets=_presets(presets.uuv, presets.PRESET_NAMES),
               metric_keys=uuv.METRIC_KEYS, metrics=uuv.metrics, table=uuv.table, figures=uuv.figures,
               metric_labels=uuv.METRIC_LABELS, paper=uuv.PAPER, n=6, seed_panels=uuv.SEED_PANELS),
    Experiment("panda", plant=panda.build_plant, reference=panda.build_reference,
               presets=_presets(presets.panda, presets.PANDA_PRESET_NAMES),
               metric_keys=panda.METRIC_KEYS, metrics=panda.metrics, table=panda.table, figures=panda.figures,
               n=7, sections=("robot",), integrator=panda.integrator),
    Experiment("custom", plant=custom.build_plant, reference=custom.build_reference,
               presets=_presets(custom.preset, presets.PRESET_NAMES),
               metric_keys=custom.METRIC_KEYS, metrics=custom.metrics, table=custom.table, figures=custom.figures,
               metric_labels=custom.METRIC_LABELS, user_plant=True, required=custom.REQUIRED, preset_hint=custom.PRESET_HINT),
)}


def register_experiment(experiment: Experiment, replace: bool = False) -> Experiment:
    """Add ``experiment`` to :data:`EXPERIMENTS` (``replace=True`` to redefine a name); returns it."""
    if not isinstance(experiment, Experiment):
        raise TypeError(f"register_experiment takes a lbdnn.experiments.Experiment, got {type(experiment).__name__}")
    return add(EXPERIMENTS, experiment.name, experiment, "an experiment", replace)


def experiment_names() -> tuple[str, ...]:
    """The registered experiment names, in registry order."""
    return tuple(EXPERIMENTS)


def get_experiment(name: str) -> Experiment:
    """The registered experiment ``name``; an unknown name is a :class:`SettingsError` naming the valid ones."""
    try:
        return EXPERIMENTS[name]
    except (KeyError, TypeError):
        raise SettingsError("experiment", f"must be one of {list(EXPERIMENTS)}, got {name!r}"
                            + did_you_mean(name, EXPERIMENTS)) from None


def _preset_builder(exp: Experiment, name: str) -> Callable:
    if not isinstance(name, str):
        raise SettingsError("preset", f"must be a string, got {name!r}")
    try:
        return exp.presets[name]
    except KeyError:
        raise SettingsError("preset", f"{exp.name} has the presets {list(exp.presets)}, got {name!r}"
                            + did_you_mean(name, exp.presets)) from None


def preset(experiment: str = "two-link", name: str = "paper") -> ExperimentConfig:
    """The preset ``name`` of the registered ``experiment``, checked (:func:`check`)."""
    exp = get_experiment(experiment)
    if exp.preset_hint:
        raise SettingsError("experiment", exp.preset_hint)
    return check(_preset_builder(exp, name)())


def base_settings(experiment: str, name: str) -> ExperimentConfig:
    """What a settings file for ``experiment`` with ``preset = name`` starts from (not yet checked)."""
    return _preset_builder(get_experiment(experiment), name)()


def build_plant(cfg: ExperimentConfig):
    """A fresh plant of ``cfg``'s experiment."""
    return get_experiment(cfg.experiment).plant(cfg)


def build_reference(cfg: ExperimentConfig):
    """A fresh reference of ``cfg``'s experiment."""
    return get_experiment(cfg.experiment).reference(cfg)


def check(cfg: ExperimentConfig) -> ExperimentConfig:
    """Check what in ``cfg`` depends on its experiment; returns ``cfg`` (an error is a :class:`SettingsError`).

    The experiment and preset names, every method name, ``plant``/``reference`` (given exactly when
    the experiment takes the user's), the lengths of ``x0``/``xd0`` against the plant's ``n``, and the
    faults whose sizes (stuck entries, actuator vectors) or names (drift parameters) depend on the plant.
    """
    exp = get_experiment(cfg.experiment)
    if cfg.preset not in exp.presets:
        _preset_builder(exp, cfg.preset)
    for m in cfg.methods:
        get_method(m)
    for section in OPTIONAL_SECTIONS:
        if getattr(cfg, section) is not None and section not in exp.sections:
            takers = " or ".join(f'"{e}"' for e, rec in EXPERIMENTS.items() if section in rec.sections)
            raise SettingsError(section, f"only for experiment = {takers} (this is {cfg.experiment!r})")
    plant = None
    if exp.user_plant:
        for name in ("plant", "reference"):
            if getattr(cfg, name) is None:
                raise SettingsError(name, exp.required.get(name, f"required for experiment = {exp.name!r}"))
        plant = exp.plant(cfg)
        ref = exp.reference(cfg)
        if getattr(ref, "n", plant.n) != plant.n:
            raise SettingsError("reference", f"{cfg.reference} has n = {ref.n}; the plant {cfg.plant} has n = {plant.n}")
        n = plant.n
    else:
        for name in ("plant", "reference"):
            if getattr(cfg, name) is not None:
                takers = " or ".join(f'"{e}"' for e, rec in EXPERIMENTS.items() if rec.user_plant)
                raise SettingsError(name, f"only for experiment = {takers} (this is {cfg.experiment!r})")
        n = exp.n if exp.n is not None else exp.plant(cfg).n
    for name in ("x0", "xd0"):
        v = getattr(cfg, name)
        if len(v) != n:
            raise SettingsError(name, f"must have {n} entries for {cfg.experiment}, got {len(v)}")
    if exp.user_plant:
        custom.check_plant(plant, cfg.plant, cfg.x0, cfg.xd0)
    fc = cfg.faults
    fc.stuck.check_size(2 * n)
    if fc.actuator.active or fc.drift.parameters:
        plant = plant or exp.plant(cfg)
        fc.actuator.vector("limit", plant.m)
        fc.actuator.vector("rate", plant.m)
        if fc.drift.parameters:
            fc.drift.check_plant(plant_parameter_names(plant))
    return cfg


def with_overrides(cfg: ExperimentConfig, changes: dict) -> ExperimentConfig:
    """``cfg`` with the settings in ``changes`` applied (:func:`lbdnn.config.apply_overrides`), then :func:`check`-ed."""
    from ..config import apply_overrides

    return check(apply_overrides(cfg, changes))

