"""Every setting is documented (a docstring per dataclass field), every CLI option has help."""
import ast
import dataclasses
import inspect

import pytest

from lbdnn import config
from lbdnn.cli import _parser
from lbdnn.results import SimulationResult
from lbdnn.simulator import SimulationOptions

SETTINGS = [config.Gains, config.NetworkConfig, config.SimConfig, config.MetricsConfig, config.MPCConfig,
            config.ExperimentConfig, config.RobotConfig, config.MujocoOptions, SimulationOptions, SimulationResult]


def documented_fields(cls):
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    out = set()
    for a, b in zip(body, body[1:]):
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant) \
                and isinstance(b.value.value, str):
            out.add(a.target.id)
    return out


@pytest.mark.parametrize("cls", SETTINGS, ids=lambda c: c.__name__)
def test_every_field_has_a_docstring(cls):
    names = {f.name for f in dataclasses.fields(cls)}
    if cls is config.ExperimentConfig:
        names -= {"gains", "network", "sim", "metrics", "mpc"}   # documented by their own classes
    missing = names - documented_fields(cls)
    assert not missing, f"{cls.__name__}: fields without a docstring: {sorted(missing)}"


def test_every_cli_option_has_help():
    parser = _parser()
    stack = [parser]
    while stack:
        p = stack.pop()
        for action in p._actions:
            if action.__class__.__name__ == "_SubParsersAction":
                stack.extend(action.choices.values())
                continue
            if action.dest in ("help",):
                continue
            assert action.help, f"{p.prog}: option {action.option_strings or action.dest} has no help"


def test_readme_python_examples_run():
    """The README's Python blocks run as written, in order, in one namespace."""
    import pathlib
    import re

    readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, flags=re.S)
    assert blocks
    ns = {}
    for block in blocks:
        exec(compile(block, "README.md", "exec"), ns)        # noqa: S102 — our own documentation
    np = ns["np"]
    assert ns["u"].shape == (2,) and np.all(np.isfinite(ns["u"]))
    # the step goes on from its own state, and its plant and reference run traced (the fast path)
    assert ns["ctrl"].plant.compiled is not None and ns["ctrl"].reference.compiled is not None
    assert ns["ctrl"].step(0.01, np.array([0.99, -0.98, 0.1, 0.2])).shape == (2,)


def test_the_settings_reference_is_generated_from_the_current_dataclasses(tmp_path):
    """docs/settings.md is written by scripts/settings_doc.py from the settings' field docstrings: a docstring
    changed without regenerating it (β0's rule, once) leaves the reference stale — this fails then."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    (tmp_path / "docs").mkdir()
    subprocess.run([sys.executable, str(root / "scripts" / "settings_doc.py")], cwd=tmp_path, check=True,
                   capture_output=True, timeout=120)
    assert (tmp_path / "docs" / "settings.md").read_text() == (root / "docs" / "settings.md").read_text(), \
        "docs/settings.md is stale: run `python scripts/settings_doc.py`"
