"""The method registry: every control method lbdnn runs, in one place.

A :class:`Method` holds what the rest of the package needs to know about a method: its name in the
settings (``methods = [...]``), its label and colour in tables and figures, how to build its controller
from the settings, and whether it identifies the dynamics (the function-error metrics apply).
Everything that lists methods reads :data:`METHODS`; an unknown name is a :class:`SettingsError`
naming the valid ones.  Adding a method is one :func:`register_method` call (docs/architecture.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .config import ExperimentConfig
from .controllers import PDController, ObserverBasedController, composite_controller, tracking_controller
from .errors import SettingsError
from .registries import add, did_you_mean


@dataclass(frozen=True)
class Method:
    """One control method: its names, its look, and how to build it."""

    name: str
    """The name in the settings (``methods = ["composite", ...]``) and in the results."""
    label: str
    """Its name in legends and table rows."""
    short: str
    """A short name for annotations in figures and column headers."""
    color: str
    """Its matplotlib colour in every figure."""
    build: Callable
    """``build(cfg, plant, reference, network, theta0) -> Controller``: a fresh controller with the settings'
    gains (``network`` and ``theta0`` are the run's shared DNN and θ̂(0); methods without a DNN ignore them)."""
    identifies: bool = False
    """True when the controller carries a model of ``f`` (Φ or f̂): the function-error metrics apply."""
    zorder: float = 2.0
    """Drawing order in the figures (higher on top)."""
    linestyle: object = "-"
    """Its matplotlib line style in every figure."""


def _composite(cfg: ExperimentConfig, plant, reference, network, theta0):
    g = cfg.gains
    return composite_controller(plant, reference, network, theta0, alpha1=g.alpha1, alpha2=g.alpha2, alpha3=g.alpha3,
                                k_r=g.k_r, k_f=g.k_f, k_theta=g.k_theta, gamma0=g.gamma0, beta0=g.beta0,
                                kappa0=g.kappa0, gamma_min=g.gamma_min, gamma_max=g.gamma_max_value,
                                theta_bar=g.theta_bar, proj_eps=g.proj_eps, adaptation_step=g.adaptation_step,
                                observer_timing=g.observer_timing)


def _tracking(cfg: ExperimentConfig, plant, reference, network, theta0):
    g = cfg.gains
    return tracking_controller(plant, reference, network, theta0, alpha1=g.alpha1, k_r=g.k_r, k_theta=g.k_theta,
                               gamma0=g.gamma0, theta_bar=g.theta_bar, proj_eps=g.proj_eps)


def _observer(cfg: ExperimentConfig, plant, reference, network, theta0):
    g = cfg.gains
    return ObserverBasedController(plant, reference, g.alpha1, g.k_r, g.alpha2, g.k_f, g.observer_timing)


def _pd(cfg: ExperimentConfig, plant, reference, network, theta0):
    return PDController(plant, reference, cfg.gains.alpha1, cfg.gains.k_r)


def _mpc(cfg: ExperimentConfig, plant, reference, network, theta0):
    from .controllers.nmpc import NMPC   # CasADi is imported only when the MPC runs

    return NMPC(plant, reference, cfg.mpc, alpha1=cfg.gains.alpha1)


#: name → :class:`Method`, in the order tables and figures list them by default.
METHODS: dict[str, Method] = {m.name: m for m in (
    Method("composite", "Composite Lb-DNN (this paper)", "composite", "tab:blue", _composite, True, 2.5),
    Method("tracking", "Tracking-error-based Lb-DNN", "tracking", "tab:orange", _tracking, True, 2.4),
    # the observer dashed, so that it stays visible where its curve coincides with the composite law's
    Method("observer", "Observer-based", "observer", "tab:green", _observer, True, 2.45, (0, (4, 2))),
    Method("pd", "Nonlinear PD", "PD", "tab:red", _pd, False, 2.1),
    Method("mpc", "Nonlinear MPC", "MPC", "tab:purple", _mpc, False, 2.2),
)}


def register_method(method: Method, replace: bool = False) -> Method:
    """Add ``method`` to :data:`METHODS` (``replace=True`` to redefine a name); returns it."""
    if not isinstance(method, Method):
        raise TypeError(f"register_method takes a lbdnn.methods.Method, got {type(method).__name__}")
    return add(METHODS, method.name, method, "a method", replace)


def method_names() -> tuple[str, ...]:
    """The registered method names, in registry order."""
    return tuple(METHODS)


def get_method(name: str, field: str = "methods") -> Method:
    """The registered method ``name``; an unknown name is a :class:`SettingsError` on ``field`` naming the valid ones."""
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise SettingsError(field, f"unknown method {name!r}; choose from {list(METHODS)}"
                            + did_you_mean(name, METHODS)) from None


def label(name: str) -> str:
    """The legend label of ``name`` (the name itself for an unregistered one, e.g. in an old results file)."""
    m = METHODS.get(name)
    return m.label if m else name


def color(name: str) -> str | None:
    """The colour of ``name`` (``None``, matplotlib's next colour, for an unregistered one)."""
    m = METHODS.get(name)
    return m.color if m else None


def short(name: str) -> str:
    """The short name of ``name`` (the name itself for an unregistered one)."""
    m = METHODS.get(name)
    return m.short if m else name


def style(name: str, **extra) -> dict:
    """Matplotlib keywords of ``name``'s curves: colour, line style, z-order and label (``extra`` added)."""
    m = METHODS.get(name)
    base = {"color": m.color, "ls": m.linestyle, "zorder": m.zorder, "label": m.label} if m else \
        {"color": None, "ls": "-", "zorder": 2.0, "label": name}
    return {**base, **extra}


def ordered(names, first=()) -> list[str]:
    """``names`` with those in ``first`` first (in that order), the rest in registry order, unknown ones last."""
    names = list(names)
    rank = {n: i for i, n in enumerate(list(first) + [m for m in METHODS if m not in first])}
    return sorted(names, key=lambda n: (rank.get(n, len(rank)), names.index(n)))
