"""What a run changed from its named preset, and whether the paper's numbers apply to it.

A table prints the paper's column only for the paper's experiments: a built-in experiment (two-link,
UUV) run with its preset's settings, changed at most in the seed and the selection of methods.  Any
other change (gains, duration, noise, network, faults, …) is named instead, so a reader never compares
a changed run with the paper's numbers.
"""
from __future__ import annotations

import json

#: changes that keep a run comparable with the paper (the paper reports single runs of every method).
COMPARABLE = ("seed", "methods")
#: the built-in experiments the paper ran (the Panda has presets, but no paper numbers).
PAPER_EXPERIMENTS = ("two-link", "uuv")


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


def overrides(settings: dict) -> list[str] | None:
    """``["gains.k_f = 50.0", …]``: the settings that differ from their preset (``settings`` as
    ``cfg.to_dict()`` saves them), seed and methods left out; ``None`` for a custom experiment (no preset
    to compare with)."""
    from .config import preset

    from .config import EXPERIMENT_PRESETS

    exp = settings.get("experiment")
    if exp not in EXPERIMENT_PRESETS:
        return None
    base = flatten(preset(exp, settings.get("preset", "paper")).to_dict())
    got = flatten(settings)
    out = []
    for path in sorted(set(base) | set(got)):
        if path.split(".")[0] in COMPARABLE:
            continue
        if _norm(base.get(path)) != _norm(got.get(path)):
            out.append(f"{path} = {json.dumps(got.get(path))}")
    return out


def paper_comparable(settings: dict) -> bool:
    """True when the paper's numbers apply: one of the paper's experiments with its preset's settings."""
    return settings.get("experiment") in PAPER_EXPERIMENTS and overrides(settings) == []


def describe(settings: dict) -> str:
    """``preset `paper``` or ``preset `paper` with overrides: …`` for a table's footer."""
    ov = overrides(settings)
    name = f"preset `{settings.get('preset', 'paper')}`"
    if ov is None:
        return f"settings file on {name}'s gains"
    if not ov:
        return name
    return f"{name} with overrides {', '.join(f'`{o}`' for o in ov)} (not the paper's settings: no paper column)"
