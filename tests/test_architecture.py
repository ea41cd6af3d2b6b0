"""The package's shape: the import-layer contracts (import-linter) and the recipes of docs/architecture.md."""
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_import_layers_and_no_cycles():
    """`lint-imports` with the contracts in pyproject.toml: every module in its layer, no cycle anywhere."""
    exe = pathlib.Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(exe), "--config", str(ROOT / "pyproject.toml")], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Contracts: 3 kept, 0 broken." in proc.stdout


def test_a_layer_violation_breaks_the_contract(tmp_path):
    """The check can fail: the same contracts on a copy of the package with config importing the experiments."""
    import shutil

    src = tmp_path / "src"
    shutil.copytree(ROOT / "src" / "lbdnn", src / "lbdnn", ignore=shutil.ignore_patterns("__pycache__"))
    cfg = src / "lbdnn" / "config.py"
    cfg.write_text(cfg.read_text() + "\n\ndef _upward():\n    from .experiments import registry  # noqa: F401\n")
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    exe = pathlib.Path(sys.executable).with_name("lint-imports")
    env = {"PYTHONPATH": str(src), "PATH": str(exe.parent)}
    proc = subprocess.run([str(exe)], cwd=tmp_path, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode != 0
    assert "lbdnn.config is not allowed to import lbdnn.experiments" in proc.stdout


def _recipes():
    text = (ROOT / "docs" / "architecture.md").read_text()
    parts = re.split(r"^## Recipe: ", text, flags=re.M)[1:]
    return {p.splitlines()[0]: re.findall(r"```python\n(.*?)```", p, flags=re.S) for p in parts}


def test_the_three_recipes_are_there():
    assert sorted(_recipes()) == ["add a method", "add a network", "add a plant"]


@pytest.mark.parametrize("recipe", ["add a plant", "add a method", "add a network"])
def test_recipe_runs_as_written(recipe):
    from lbdnn.architectures import NETWORKS
    from lbdnn.experiments.registry import EXPERIMENTS
    from lbdnn.methods import METHODS

    saved = [(reg, dict(reg)) for reg in (NETWORKS, EXPERIMENTS, METHODS)]
    try:
        (block,) = _recipes()[recipe]
        exec(compile(block, f"docs/architecture.md ({recipe})", "exec"), {})   # noqa: S102 — our own docs
        assert any(len(reg) == len(before) + 1 for reg, before in saved), "the recipe registered nothing"
    finally:
        for reg, before in saved:
            reg.clear()
            reg.update(before)
