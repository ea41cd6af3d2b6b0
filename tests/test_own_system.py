"""Your own system (docs/own_system.md): a plant and a reference from a user's file, run from TOML.

The worked example (examples/duffing_vdp.*) is identified by the composite law, the page's commands
work as written, its code matches the example file, and bad plant/reference settings name the field.
"""
import dataclasses
import re
import shlex
import sys
from pathlib import Path

import numpy as np
import pytest

from lbdnn.cli import main
from lbdnn.errors import SettingsError
from lbdnn.experiments import from_dict, load_toml
from lbdnn.experiments.runner import run_method

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "duffing_vdp.toml"
DOC = ROOT / "docs" / "own_system.md"
PLANT = f"{ROOT / 'examples' / 'duffing_vdp.py'}:DuffingVanDerPol"
REF = f"{ROOT / 'examples' / 'duffing_vdp.py'}:TwoToneReference"


def test_example_loads_with_n_from_the_plant():
    cfg = load_toml(EXAMPLE)
    assert cfg.experiment == "custom" and cfg.n == 2
    assert cfg.plant == PLANT and cfg.reference == REF       # relative to the TOML file, made absolute


def test_composite_identifies_the_unknown_dynamics():
    cfg = load_toml(EXAMPLE)
    cfg = dataclasses.replace(cfg, methods=("composite", "pd"), sim=dataclasses.replace(cfg.sim, duration=40.0))
    res, met = run_method(cfg, "composite")
    assert res is not None and not met["diverged"]
    assert res.test_err[-1] < 0.5 * res.test_err[0], (res.test_err[0], res.test_err[-1])
    assert met["f_err_test"] == pytest.approx(res.test_err[-1])
    _, pd = run_method(cfg, "pd")
    assert met["e_rms"] < pd["e_rms"]


def _doc_commands():
    text = DOC.read_text()
    lines = [ln.strip() for block in re.findall(r"```sh\n(.*?)```", text, re.S) for ln in block.splitlines()]
    return [ln for ln in lines if ln.startswith("lbdnn ")]


def test_doc_commands_work_as_written(tmp_path, monkeypatch, capsys):
    cmds = _doc_commands()
    assert any(c.startswith("lbdnn run") for c in cmds) and any(c.startswith("lbdnn plot") for c in cmds)
    monkeypatch.chdir(ROOT)
    for cmd in cmds:
        argv = shlex.split(cmd)[1:]
        argv = [str(tmp_path / a) if a.startswith("results/") else a for a in argv]    # write under tmp
        if argv[0] == "run":   # short: the page's runs are 60 s and 20 s
            if "--duration" in argv:
                argv[argv.index("--duration") + 1] = "1"
            else:
                argv += ["--duration", "1"]
            argv.append("--no-progress")
        assert main(argv) == 0, cmd
        out = Path(argv[argv.index("--out") + 1] if "--out" in argv else argv[1])
        assert (out / "figure.png").read_bytes()[:4] == b"\x89PNG", cmd
        assert (out / "metrics.json").is_file()
    printed = capsys.readouterr().out
    assert "Custom system `duffing-vdp`" in printed and "| Composite Lb-DNN" in printed


def test_plot_redraws_a_custom_run(tmp_path):
    out = tmp_path / "o"
    assert main(["run", str(EXAMPLE), "--methods", "composite", "--duration", "1", "--out", str(out),
                 "--no-progress"]) == 0
    (out / "figure.png").unlink()
    assert main(["plot", str(out)]) == 0
    assert (out / "figure.png").stat().st_size > 1000


def test_doc_code_matches_the_example_file(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    import duffing_vdp as ex

    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    ns = {}
    exec(blocks[0], ns)
    exec(blocks[1], ns)
    p, q = ns["DuffingVanDerPol"](), ex.DuffingVanDerPol()
    r, s = ns["TwoToneReference"](), ex.TwoToneReference()
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, v, t = rng.normal(size=2), rng.normal(size=2), rng.uniform(0, 50)
        for a, b in zip(p.fg(x, v), q.fg(x, v)):
            np.testing.assert_allclose(a, b, rtol=1e-14)
        for a, b in zip(r(t), s(t)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)


def test_reference_derivatives_are_consistent():
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import duffing_vdp as ex
    finally:
        sys.path.remove(str(ROOT / "examples"))
    ref, h = ex.TwoToneReference(), 1e-5
    for t in (0.3, 2.0, 17.1):
        (xp, vp, _), (xm, vm, _), (_, v, a) = ref(t + h), ref(t - h), ref(t)
        np.testing.assert_allclose((xp - xm) / (2 * h), v, atol=1e-8)
        np.testing.assert_allclose((vp - vm) / (2 * h), a, atol=1e-8)


def test_module_form_and_the_nmpc_model(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "examples"))
    cfg = from_dict({"experiment": "custom", "plant": "duffing_vdp:DuffingVanDerPol",
                     "reference": "duffing_vdp:TwoToneReference", "x0": [0.1, 0.2], "xd0": [0.0, 0.0]})
    assert cfg.n == 2
    from lbdnn.experiments.registry import build_plant
    from lbdnn.plants.ops import casadi_ops

    plant = build_plant(cfg)
    ops = casadi_ops()
    x, v = ops.ca.SX.sym("x", 2), ops.ca.SX.sym("v", 2)
    f, g = plant.dynamics(x, v, ops)
    fn = ops.ca.Function("fg", [x, v], [f, g])
    fs, gs = fn([0.3, -0.2], [0.1, 0.4])
    fn_, gn = plant.fg(np.array([0.3, -0.2]), np.array([0.1, 0.4]))
    np.testing.assert_allclose(np.array(fs).ravel(), fn_, rtol=1e-14)
    np.testing.assert_allclose(np.array(gs), gn, rtol=1e-14)


BASE = {"experiment": "custom", "plant": PLANT, "reference": REF, "x0": [0.5, -0.5], "xd0": [0.0, 0.0]}


def _with(**changes):
    d = dict(BASE)
    for k, v in changes.items():
        if v is None:
            d.pop(k)
        else:
            d[k] = v
    return d


@pytest.mark.parametrize("data,field,msg", [
    (_with(plant=None), "plant", "required"),
    (_with(reference=None), "reference", "required"),
    (_with(x0=None), "x0", "required"),
    (_with(plant="no_such_module_xyz:Plant"), "plant", "cannot import module"),
    (_with(plant="/no/such/file.py:Plant"), "plant", "no such file"),
    (_with(plant=PLANT.replace("DuffingVanDerPol", "DufingVanDerPol")), "plant", "did you mean"),
    (_with(plant=REF), "plant", "subclass of lbdnn.plants.Plant"),
    (_with(reference=PLANT), "reference", "subclass of lbdnn.references.Reference"),
    (_with(plant="DuffingVanDerPol"), "plant", "module:Class"),
    (_with(x0=[0.5, -0.5, 0.0]), "x0", "must have 2 entries"),
    (_with(xd0=[0.0]), "xd0", "must have 2 entries"),
    ({"experiment": "two-link", "plant": PLANT}, "plant", "only for experiment"),
])
def test_bad_custom_settings_name_the_field(data, field, msg):
    with pytest.raises(SettingsError) as exc:
        from_dict(data)
    assert exc.value.field == field
    assert msg in str(exc.value)


def test_reference_of_another_size_and_a_broken_file(tmp_path):
    f = tmp_path / "mine.py"
    f.write_text("import numpy as np\nfrom lbdnn.references import Reference\n"
                 "class R3(Reference):\n    n = 3\n    def __call__(self, t):\n        z = np.zeros(3)\n"
                 "        return z, z, z\n")
    with pytest.raises(SettingsError, match=r"reference: .* has n = 3; the plant .* has n = 2"):
        from_dict(_with(reference=f"{f}:R3"))
    bad = tmp_path / "broken.py"
    bad.write_text("def broken(:\n")
    with pytest.raises(SettingsError, match=r"plant: cannot import .*broken.py: SyntaxError"):
        from_dict(_with(plant=f"{bad}:P"))


def test_cli_custom_without_a_file_exits_2(capsys):
    assert main(["run", "custom"]) == 2
    assert "settings file" in capsys.readouterr().err
