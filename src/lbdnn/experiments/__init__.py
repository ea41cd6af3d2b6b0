"""The experiments: the registry of systems, the settings files, and running every method on one system.

Layers inside (lowest first): the systems' own modules (:mod:`.two_link`, :mod:`.uuv`, :mod:`.custom`,
sharing :mod:`.common`) → the registry (:mod:`.registry`) → settings files (:mod:`.load`) → the runner
(:mod:`.runner`) → sweeps of runs (:mod:`.sweeps`) → the studies built on them (:mod:`.ablation`,
:mod:`.outage`, :mod:`.faults`) → redrawing any folder they write (:mod:`.redraw`).
"""
from .load import from_dict, from_saved_dict, load_toml
from .registry import (EXPERIMENTS, Experiment, build_plant, build_reference, check, experiment_names, get_experiment,
                       preset, register_experiment, with_overrides)
from .redraw import load_run, redraw
from .runner import prepare, run_experiment, run_method

__all__ = ["EXPERIMENTS", "Experiment", "build_plant", "build_reference", "check", "experiment_names", "from_dict",
           "from_saved_dict", "get_experiment", "load_run", "load_toml", "prepare", "preset", "redraw",
           "register_experiment", "run_experiment", "run_method", "with_overrides"]
