"""`lbdnn plot DIR` redraws a saved run's figures without rerunning; saved settings round-trip."""
import json

import pytest

from lbdnn.cli import main
from lbdnn.config import SettingsError, from_dict, from_saved_dict, preset


@pytest.mark.parametrize("experiment,name", [("two-link", "paper"), ("two-link", "published"), ("uuv", "paper"),
                                             ("uuv", "published")])
def test_saved_settings_round_trip(experiment, name):
    cfg = preset(experiment, name)
    saved = json.loads(json.dumps(cfg.to_dict()))
    assert from_saved_dict(saved) == cfg
    assert from_dict(saved) == cfg


def test_round_trip_of_changed_settings_and_a_whole_metrics_json():
    cfg = from_dict({"seed": 4, "methods": ["composite", "pd"], "network": {"architecture": "resnet", "neurons": 3},
                     "sim": {"duration": 7.0, "feedback_loss": [[1.0, 2.0]]}, "gains": {"gamma_max": 5.0}})
    summary = {"experiment": "two-link", "methods": {}, "config": json.loads(json.dumps(cfg.to_dict()))}
    assert from_saved_dict(summary) == cfg


def test_missing_input_files_are_dropped(tmp_path):
    f = tmp_path / "theta0.txt"
    f.write_text("0.1\n")
    saved = from_dict({"network": {"theta0_file": str(f)}}).to_dict()
    f.unlink()
    assert from_saved_dict(saved).network.theta0_file is None
    with pytest.raises(SettingsError, match="network.theta0_file"):
        from_dict(saved)


def test_plot_redraws_the_figures(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "two-link", "--methods", "composite,pd", "--duration", "2", "--out", str(out),
                 "--no-progress"]) == 0
    pngs = sorted(out.glob("*.png"))
    assert pngs and (out / "figure1.png") in pngs
    npz = {p: p.stat().st_mtime_ns for p in out.glob("*.npz")}
    for p in pngs:
        p.unlink()
    capsys.readouterr()
    assert main(["plot", str(out)]) == 0
    for p in pngs:
        assert p.stat().st_size > 1000 and p.read_bytes()[:4] == b"\x89PNG"
    assert str(out / "figure1.png") in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in out.glob("*.npz")} == npz      # nothing was rerun
    other = tmp_path / "elsewhere"
    assert main(["plot", str(out), "--out", str(other)]) == 0
    assert (other / "figure1.png").is_file() and (other / "figure1.pdf").is_file()


def test_plot_of_a_folder_without_a_run_exits_2(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    assert "no metrics.json" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "nope")]) == 2
