"""`lbdnn run outage`: longest feedback outage within a position-error bound (issue 8)."""
import json
import math

import pytest

from lbdnn.cli import main
from lbdnn.experiments import preset
from lbdnn.errors import SettingsError
from lbdnn.experiments.outage import outage_configs, run_outage, summarize


def test_tiny_grid_writes_table_metrics_figure_and_resumes(tmp_path):
    out = tmp_path / "outage"
    kw = dict(methods=("composite", "pd"), lengths=(0.0, 0.5, 1.5), t0=1.0, recovery=1.0, workers=0,
              progress=False, echo=lambda *a: None)
    res = run_outage(out, **kw)
    s = json.loads((out / "metrics.json").read_text())
    assert s["experiment"] == "outage" and s["lengths_s"] == [0.0, 0.5, 1.5] and s["duration_s"] == 3.5
    assert s["runs_done"] == s["runs_expected"] == 6
    for m in ("composite", "pd"):
        peaks = s["methods"][m]["peak_e_pos"]
        assert all(isinstance(peaks[k], float) and peaks[k] > 0 for k in ("0", "0.5", "1.5"))
        assert peaks["1.5"] > peaks["0"]                     # losing feedback for longer costs tracking
        longest = s["methods"][m]["max_outage_s"]
        ok = [L for L in (0.0, 0.5, 1.5) if peaks[f"{L:g}"] < s["bound_m"]]
        assert longest is None or longest in ok
    md = (out / "table.md").read_text()
    assert "L = 1.5 s" in md and "Composite Lb-DNN" in md and "bound 0.25 m" in md
    assert (out / "outage.png").read_bytes()[:4] == b"\x89PNG"
    assert len(res["sweep"]["computed"]) == 6
    again = run_outage(out, **kw)                             # resumable: nothing recomputed
    assert again["sweep"]["computed"] == [] and len(again["sweep"]["reused"]) == 6
    assert again["summary"]["methods"] == res["summary"]["methods"]


def test_configs_one_interval_and_shared_run_length():
    base = preset("uuv")
    plan = outage_configs(base, lengths=(2.0, 0.0, 1.0), t0=10.0, recovery=5.0)
    assert [L for L, _, _ in plan] == [0.0, 1.0, 2.0]
    assert [cfg.sim.feedback_loss for _, _, cfg in plan] == [(), ((10.0, 11.0),), ((10.0, 12.0),)]
    assert {cfg.sim.duration for _, _, cfg in plan} == {17.0}
    assert {cfg.metrics.steady_start for _, _, cfg in plan} == {10.0}
    with pytest.raises(SettingsError, match="duration"):
        outage_configs(base, lengths=(0.0, 6.0), t0=10.0, recovery=5.0, duration=20.0)
    with pytest.raises(SettingsError, match="lengths"):
        outage_configs(base, lengths=(-1.0,))


def _rec(method, L, peak, seed=0, diverged=False):
    loss = [] if L == 0 else [[10.0, 10.0 + L]]
    return {"method": method, "settings": {"seed": seed, "sim": {"feedback_loss": loss}},
            "metrics": {"e_pos_max": None if diverged else peak, "diverged": diverged}}


def test_longest_outage_needs_every_shorter_one_to_pass_and_takes_the_worst_seed():
    recs = [_rec("a", 0, 0.01), _rec("a", 1, 0.1), _rec("a", 2, 0.3), _rec("a", 3, 0.2),   # 3 passes, 2 fails
            _rec("b", 0, 0.01), _rec("b", 1, 0.1), _rec("b", 1, 0.4, seed=1), _rec("b", 2, 0.1), _rec("b", 3, 0.1),
            _rec("c", 0, 0.3), _rec("c", 1, 0.1), _rec("c", 2, 0.1), _rec("c", 3, 0.1),
            _rec("d", 0, 0.01), _rec("d", 1, 0.01), _rec("d", 2, 0.01), _rec("d", 3, 0.0, diverged=True)]
    s = summarize(recs, ["a", "b", "c", "d", "e"], [0, 1, 2, 3], bound=0.25, t0=10.0, recovery=5.0)["methods"]
    assert s["a"]["max_outage_s"] == 1.0 and not s["a"]["passes_whole_grid"]
    assert s["b"]["max_outage_s"] == 0.0 and s["b"]["peak_e_pos"]["1"] == 0.4
    assert s["c"]["max_outage_s"] is None
    assert s["d"]["max_outage_s"] == 2.0 and s["d"]["diverged_at"] == [3.0] and s["d"]["peak_e_pos"]["3"] is None
    assert s["e"]["complete"] is False
    assert all(math.isfinite(v) for v in s["a"]["peak_e_pos"].values())


def test_cli_runs_the_default_grid(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["run", "outage", "--methods", "pd", "--workers", "0", "--no-progress", "--out", str(out)]) == 0
    s = json.loads((out / "metrics.json").read_text())
    assert s["lengths_s"] == [0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0] and list(s["methods"]) == ["pd"]
    assert s["duration_s"] == 21.0 and s["config"]["seed"] == 0
    assert "longest outage within bound" in capsys.readouterr().out
    assert main(["run", "outage", "--methods", "pd", "--duration", "5", "--out", str(out), "--no-progress"]) == 2
