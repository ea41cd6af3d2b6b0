"""Settings from a mapping, a TOML file or a saved run: each starts from its experiment's preset.

A TOML file names its experiment and a preset as its base and overrides fields section by section::

    experiment = "two-link"
    preset = "paper"
    seed = 3
    methods = ["composite", "tracking"]
    [gains]
    alpha3 = 10.0
    [sim]
    duration = 20.0

Every field is checked (:mod:`lbdnn.config`), then what depends on the experiment
(:func:`lbdnn.experiments.registry.check`); an error names the field and the rule.
"""
from __future__ import annotations

from pathlib import Path

from ..config import ExperimentConfig, apply_overrides, read_toml
from ..errors import SettingsError
from .custom import is_file_spec
from .registry import base_settings, check, get_experiment


def from_dict(data: dict, experiment: str | None = None) -> ExperimentConfig:
    """Settings from a mapping: start from its experiment's ``preset`` (default ``paper``) and override.

    ``experiment`` is the experiment when ``data`` names none (default ``two-link``).
    """
    if not isinstance(data, dict):
        raise SettingsError("<root>", f"must be a table of settings, got {type(data).__name__}")
    data = dict(data)
    exp = data.pop("experiment", experiment or "two-link")
    name = data.pop("preset", "paper")
    if not isinstance(exp, str):
        raise SettingsError("experiment", f"must be a string, got {exp!r}")
    if not isinstance(name, str):
        raise SettingsError("preset", f"must be a string, got {name!r}")
    record = get_experiment(exp)
    base = base_settings(exp, name)
    for key, message in record.required.items():
        if data.get(key) is None:
            raise SettingsError(key, message)
    return check(apply_overrides(base, data))


def from_saved_dict(data: dict) -> ExperimentConfig:
    """Settings from ``data``, what a run saved: ``metrics.json`` (its ``config``) or ``cfg.to_dict()``.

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


def resolve_file_specs(data: dict, folder) -> dict:
    """``data`` with a relative ``plant``/``reference`` file path made absolute against ``folder`` (the folder
    of the settings or sweep file that holds it, not the current one)."""
    data = dict(data)
    for key in ("plant", "reference"):
        v = data.get(key)
        if isinstance(v, str) and is_file_spec(v):
            file, _, cls = v.rpartition(":")
            if not Path(file).is_absolute():
                data[key] = f"{(Path(folder) / file).resolve()}:{cls}"
    return data


def load_toml(path) -> ExperimentConfig:
    """Settings from a TOML file (see the module docstring); a relative plant or reference file path in it is
    relative to the file."""
    path = Path(path)
    return from_dict(resolve_file_specs(read_toml(path), path.parent))
