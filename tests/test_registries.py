"""The registries: a method or a plant added in one place runs through `lbdnn run`, tables, figures, sweeps."""
import json

import pytest

from lbdnn.cli import main
from lbdnn.controllers import PDController
from lbdnn.errors import SettingsError
from lbdnn.experiments import EXPERIMENTS, from_dict, get_experiment, preset, register_experiment, two_link, uuv
from lbdnn.experiments.sweeps import expand, run_sweep
from lbdnn.methods import METHODS, Method, get_method, register_method

import toy_pendulum


def _toy_pd(cfg, plant, reference, network, theta0):
    return PDController(plant, reference, cfg.gains.alpha1, 2.0 * cfg.gains.k_r)


TOY = Method("toy-pd", "Toy PD (k_r doubled)", "Toy PD", "tab:brown", _toy_pd)


@pytest.fixture
def toy_method():
    register_method(TOY)          # the one place a new method is added
    yield TOY
    del METHODS[TOY.name]


@pytest.fixture
def toy_plant():
    register_experiment(toy_pendulum.EXPERIMENT)   # the one registry entry of the toy plant's module
    yield toy_pendulum.EXPERIMENT
    del EXPERIMENTS["pendulum"]


def test_toy_method_runs_through_lbdnn_run_tables_and_figures(toy_method, tmp_path, capsys):
    out = tmp_path / "two-link"
    rc = main(["run", "two-link", "--duration", "2", "--methods", "pd,toy-pd", "--out", str(out), "--no-progress"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())["methods"]
    assert set(m) == {"pd", "toy-pd"} and not m["toy-pd"]["diverged"]
    assert m["toy-pd"]["e_rms_deg"] < m["pd"]["e_rms_deg"]        # twice the gain, a smaller error
    assert m["toy-pd"]["f_err_traj"] is None                       # no model of f: the metric does not apply
    table = (out / "table.md").read_text()
    assert "| Toy PD (k_r doubled) |" in table and "| Nonlinear PD |" in table
    assert (out / "figure1.png").read_bytes()[:4] == b"\x89PNG" and (out / "toy-pd.npz").is_file()
    capsys.readouterr()
    assert main(["plot", str(out), "--out", str(tmp_path / "redrawn")]) == 0   # the saved run redraws
    assert (tmp_path / "redrawn" / "figure1.png").is_file()
    # the UUV's Table III layout gives it a column of its own, after the paper's methods
    text = uuv.table(preset("uuv"), {"composite": {}, "toy-pd": {"e_pos_rms": 0.5}})
    assert text.splitlines()[0] == "| | Composite | paper | Toy PD | paper |"


def test_toy_method_in_a_figure_legend(toy_method, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lbdnn.experiments.runner import prepare, run_method

    cfg = from_dict({"methods": ["toy-pd"], "sim": {"duration": 1.0}})
    res, _ = run_method(cfg, "toy-pd", context=prepare(cfg))
    seen = {}
    real = plt.Figure.legend

    def spy(self, *args, **kwargs):
        seen["labels"] = list(args[1]) if len(args) > 1 else None
        return real(self, *args, **kwargs)

    plt.Figure.legend = spy
    try:
        two_link.figures(cfg, {"toy-pd": res}, tmp_path)
    finally:
        plt.Figure.legend = real
    assert seen["labels"] == ["Toy PD (k_r doubled)"]


def test_unknown_names_are_errors_naming_the_valid_ones(capsys):
    with pytest.raises(SettingsError, match=r"unknown method 'pdd'; choose from \['composite'.*did you mean 'pd'"):
        get_method("pdd")
    with pytest.raises(SettingsError, match=r"experiment: must be one of \['two-link', 'uuv', 'panda', 'custom'\]"):
        get_experiment("pendulum")
    assert main(["run", "two-link", "--methods", "composite,bogus", "--duration", "1"]) == 2
    assert "unknown method 'bogus'; choose from ['composite', 'tracking', 'observer', 'pd', 'mpc']" \
        in capsys.readouterr().err
    with pytest.raises(SettingsError, match="methods: unknown method 'bogus'"):
        from_dict({"methods": ["bogus"]})
    with pytest.raises(ValueError, match="already registered"):
        register_method(METHODS["pd"])


def test_tables_never_drop_a_method():
    """Every method given to a table gets a row, registered or not (an old results file, a plug-in)."""
    cfg = preset("two-link")
    text = two_link.table(cfg, {"composite": {"e_rms_deg": 0.3}, "someone-elses": {"e_rms_deg": 0.4}})
    rows = [r for r in text.splitlines() if r.startswith("| ") and not r.startswith("| Method")]
    assert [r.split(" | ")[0] for r in rows] == ["| Composite Lb-DNN (this paper)", "| someone-elses"]
    assert rows[1].split(" | ")[1:3] == ["0.400", "—"]          # no paper value to compare with


def test_toy_plant_runs_through_lbdnn_run_and_a_sweep(toy_plant, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", "pendulum", "--methods", "composite,pd", "--duration", "2", "--out", str(out), "--no-progress"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["experiment"] == "pendulum" and m["config"]["x0"] == [0.2]
    assert all(not v["diverged"] for v in m["methods"].values())
    assert m["methods"]["composite"]["f_err_test"] is not None
    assert "Pendulum, preset `paper`" in (out / "table.md").read_text() and (out / "figure.png").is_file()
    (out / "figure.png").unlink()
    assert main(["plot", str(out), "--format", "png"]) == 0 and (out / "figure.png").is_file()   # it redraws
    # a sweep over the toy plant: settings files name it like a built-in one
    runs = expand({"base": {"experiment": "pendulum", "sim": {"duration": 1.0}},
                   "grid": {"seed": [0, 1], "methods": [["composite"], ["pd"]]}})
    assert len(runs) == 4 and {r.settings["experiment"] for r in runs} == {"pendulum"}
    s = run_sweep(runs, tmp_path / "sweep", workers=0, progress=False, echo=lambda *a: None)
    assert len(s["computed"]) == 4 and not s["failed"]
    groups = json.loads((tmp_path / "sweep" / "metrics.json").read_text())["groups"]
    assert sorted(tuple(g["settings"]["methods"]) for g in groups) == [("composite",), ("pd",)]
    assert all(g["seeds"] == [0, 1] and g["metrics"]["e_rms_deg"]["n"] == 2 for g in groups)
    # its own presets, its own dimension check
    assert preset("pendulum", "seed-one").seed == 1
    with pytest.raises(SettingsError, match="x0: must have 1 entries for pendulum, got 2"):
        from_dict({"experiment": "pendulum", "x0": [0.1, 0.2], "xd0": [0.0, 0.0]})
    with pytest.raises(SettingsError, match=r"preset: pendulum has the presets \['paper', 'seed-one'\], got 'published'"):
        preset("pendulum", "published")
