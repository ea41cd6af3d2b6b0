"""A toy plant added the way docs/architecture.md says: this one module and one registry entry.

A damped pendulum, ``ẍ = −(g/l) sin x − c ẋ + u / (m l²)`` (n = m = 1), tracking ``x_d = 0.3 sin t``.
Its metrics, table and figures reuse the two-link ones.  ``EXPERIMENT`` is the registry entry: a
test registers it with :func:`lbdnn.experiments.register_experiment` (or monkeypatch on ``EXPERIMENTS``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from lbdnn.config import ExperimentConfig, NetworkConfig, SimConfig
from lbdnn.experiments import Experiment, two_link
from lbdnn.metrics import steady_start, two_link_metrics
from lbdnn.plants import Plant
from lbdnn.plants.ops import NUMPY
from lbdnn.references import Reference


@dataclass(frozen=True)
class PendulumParams:
    mass: float = 1.0
    length: float = 0.5
    damping: float = 0.2
    gravity: float = 9.81


class Pendulum(Plant):
    n = 1
    m = 1
    name = "pendulum"

    def __init__(self, params: PendulumParams | None = None):
        self.params = params or PendulumParams()

    def dynamics(self, x, xdot, ops=NUMPY):
        p = self.params
        f = ops.vector([-(p.gravity / p.length) * ops.sin(x[0]) - p.damping * xdot[0]])
        g = ops.matrix([[1.0 / (p.mass * p.length ** 2)]])
        return f, g


class SineReference(Reference):
    n = 1

    def __call__(self, t):
        return np.array([0.3 * np.sin(t)]), np.array([0.3 * np.cos(t)]), np.array([-0.3 * np.sin(t)])


def preset(name: str) -> ExperimentConfig:
    cfg = ExperimentConfig(experiment="pendulum", preset=name, x0=(0.2,), xd0=(0.0,),
                           network=NetworkConfig(hidden_layers=2, neurons=4), sim=SimConfig(duration=4.0))
    return replace(cfg, seed=1) if name == "seed-one" else cfg


def metrics(res, cfg: ExperimentConfig, ctrl) -> dict:
    return two_link_metrics(res, steady_start(cfg.sim.duration, cfg.metrics.steady_start))


def table(cfg: ExperimentConfig, methods: dict) -> str:
    return two_link.table(cfg, methods, paper=None, system="Pendulum", base=preset(cfg.preset))


def figures(cfg: ExperimentConfig, results: dict, out: Path, opts=None) -> list[Path]:
    return two_link.figures(cfg, results, Path(out), title="Pendulum", stem="figure", opts=opts)


EXPERIMENT = Experiment(
    "pendulum", plant=lambda cfg: Pendulum(), reference=lambda cfg: SineReference(),
    presets={"paper": lambda: preset("paper"), "seed-one": lambda: preset("seed-one")},
    metric_keys=two_link.METRIC_KEYS, metrics=metrics, table=table, figures=figures, n=1)
