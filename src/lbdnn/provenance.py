"""What a run changed from its named preset, and whether the paper's numbers apply to it.

A table prints the paper's column only for the paper's experiments: an experiment with the paper's
numbers (two-link, UUV; the Panda has presets but no paper numbers) run with its preset's settings,
changed at most in the seed and the selection of methods.  Any
other change (gains, duration, noise, network, faults, …) is named instead, so a reader never compares
a changed run with the paper's numbers.
"""
from __future__ import annotations

import dataclasses
import json

from . import presets
from .config import json_safe
from .errors import SettingsError
from .faults import FaultConfig

#: changes that keep a run comparable with the paper (the paper reports single runs of every method).
COMPARABLE = ("seed", "methods")


def flatten(d: dict, prefix="") -> dict:
    """Nested settings as one level of dotted keys (``{"gains": {"k_f": 10}}`` → ``{"gains.k_f": 10}``)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _norm(v):
    return json.dumps(v, sort_keys=True, default=str).replace("[", "(").replace("]", ")")


def overrides(settings: dict, base: dict | None = None) -> list[str] | None:
    """``["gains.k_f = 50.0", …]``: the settings that differ from their preset (``settings`` as
    ``cfg.to_dict()`` saves them), seed and methods left out; ``None`` for an experiment without a preset
    to compare with (a custom one).  ``base``: the preset's settings (``cfg.to_dict()``); by default the
    built-in plant's preset (:data:`lbdnn.presets.BUILT_IN`)."""
    if base is None:
        make = presets.BUILT_IN.get(settings.get("experiment"))
        if make is None:
            return None
        try:
            base = make(settings.get("preset", "paper")).to_dict()
        except SettingsError:
            return None
    if "faults" in settings and "faults" not in base:   # to_dict leaves the default (no faults) out
        base = {**base, "faults": json_safe(dataclasses.asdict(FaultConfig()))}
    base = flatten(base)
    got = flatten(settings)
    out = []
    for path in sorted(set(base) | set(got)):
        if path.split(".")[0] in COMPARABLE:
            continue
        if _norm(base.get(path)) != _norm(got.get(path)):
            out.append(f"{path} = {json.dumps(got.get(path))}")
    return out


def paper_comparable(settings: dict, base: dict | None = None) -> bool:
    """True when the paper's numbers apply: a built-in experiment with its preset's settings (``base``: as for
    :func:`overrides`)."""
    return overrides(settings, base) == []


def describe(settings: dict, base: dict | None = None) -> str:
    """``preset `paper``` or ``preset `paper` with overrides: …`` for a table's footer (``base``: the preset's
    settings, as for :func:`overrides`)."""
    ov = overrides(settings, base)
    name = f"preset `{settings.get('preset', 'paper')}`"
    if ov is None:
        return f"settings file on {name}'s gains"
    if not ov:
        return name
    return f"{name} with overrides {', '.join(f'`{o}`' for o in ov)} (not the paper's settings: no paper column)"
