"""`lbdnn plot DIR` redraws a saved run's figures without rerunning; saved settings round-trip."""
import json

import numpy as np
import pytest

from lbdnn.cli import main
from lbdnn.errors import SettingsError
from lbdnn.experiments import from_dict, from_saved_dict, preset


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
    err = capsys.readouterr().err
    assert "neither metrics.json nor <method>.npz" in err and "invalid settings" not in err
    assert main(["plot", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert f"no such folder: {tmp_path / 'nope'}" in err and "invalid settings" not in err


def _pngs(paths):
    got = {p.name: p for p in paths if p.suffix == ".png"}
    for p in got.values():
        assert p.stat().st_size > 5000 and p.read_bytes()[:4] == b"\x89PNG"
    return got


def test_plot_of_a_seeds_folder_draws_the_cross_seed_figures(tmp_path, capsys):
    """The issue's check: ``lbdnn run two-link --seeds 3 --duration 10 --out D`` then ``lbdnn plot D``."""
    from lbdnn.experiments import redraw
    from lbdnn.seed_figures import MAX_SAMPLES

    d = tmp_path / "D"
    assert main(["run", "two-link", "--seeds", "3", "--duration", "10", "--methods", "composite,tracking,pd",
                 "--out", str(d), "--no-progress", "--workers", "1"]) == 0
    traces = sorted((d / "runs").glob("*.npz"))
    assert len(traces) == 9
    with np.load(traces[0]) as z:
        assert z["e"].shape == (1000, 2) and len(z["t"]) <= MAX_SAMPLES
    capsys.readouterr()
    assert main(["plot", str(d)]) == 0
    out = capsys.readouterr().out
    for name in ("seeds.png", "seeds.pdf", "seeds_metrics.png", "seeds_metrics.pdf"):
        assert str(d / name) in out and (d / name).stat().st_size > 5000
    # the options: methods, linear axes, a time window, one format, dpi
    got = redraw(d, tmp_path / "lin", _opts(methods=("composite",), yscale="linear", tmin=2.0, tmax=8.0,
                                             formats=("svg",), dpi=80))
    assert sorted(p.name for p in got) == ["seeds.svg", "seeds_metrics.svg"]
    assert "tracking" not in (tmp_path / "lin" / "seeds.svg").read_text()
    assert main(["plot", str(d), "--methods", "observer"]) == 2     # not in this run: said so
    assert "observer not in this run" in capsys.readouterr().err


def _opts(**kw):
    from lbdnn.figure_options import FigureOptions

    return FigureOptions(**kw)


def test_plot_redraws_a_sweep_the_ablation_and_the_outage_study(tmp_path):
    from lbdnn.experiments import preset
    from lbdnn.experiments.outage import run_outage
    from lbdnn.experiments import redraw
    from lbdnn.experiments.sweeps import expand, run_sweep
    from lbdnn.experiments.ablation import run_ablation

    sweep = tmp_path / "sweep"
    runs = expand({"base": {"experiment": "two-link", "sim": {"duration": 1.0}, "methods": ["composite", "pd"]},
                   "grid": {"network.neurons": [3, 5], "seed": [0, 1]}})
    run_sweep(runs, sweep, workers=0, progress=False, echo=lambda *a: None)
    got = _pngs(redraw(sweep))
    assert set(got) == {"seeds.png", "seeds_metrics.png"}

    abl = tmp_path / "ablation"
    run_ablation(abl, seeds=2, duration=1.0, workers=0, progress=False, echo=lambda *a: None,
                 architectures=((3, 3), (4, 3)))
    (abl / "ablation.png").unlink()
    got = _pngs(redraw(abl))
    assert {"seeds.png", "seeds_metrics.png", "ablation.png"} <= set(got)

    outage = tmp_path / "outage"
    run_outage(outage, base=preset("uuv"), methods=("pd",), lengths=(0.0, 0.2), t0=0.5, recovery=0.3,
               workers=0, progress=False, echo=lambda *a: None)
    (outage / "outage.png").unlink()
    got = _pngs(redraw(outage))
    assert {"seeds.png", "seeds_metrics.png", "outage.png"} <= set(got)


def test_plot_redraws_the_faults_folder_and_each_fault_case(tmp_path):
    from lbdnn.experiments import preset
    from lbdnn.experiments.faults import fault_cases, run_faults
    from lbdnn.experiments import redraw
    import dataclasses

    cfg = preset("two-link")
    cfg = dataclasses.replace(cfg, methods=("composite", "pd"), sim=dataclasses.replace(cfg.sim, duration=1.0))
    cases = {k: v for k, v in fault_cases(1.0).items() if k in ("none", "dropout", "saturation")}
    out = tmp_path / "faults"
    run_faults(cfg, out, progress=False, echo=lambda *a: None, cases=cases)
    got = _pngs(redraw(out / "dropout"))                       # a fault case: settings from its logs
    assert "figure1.png" in got and "diagnostics.png" in got
    got = _pngs(redraw(out, tmp_path / "faults_fig"))
    assert {"faults.png", "faults_metrics.png"} <= set(got)
    assert (tmp_path / "faults_fig" / "saturation" / "figure1.png").is_file()


def test_mat_export_loads_in_scipy_with_the_documented_names(tmp_path):
    from scipy.io import loadmat

    from lbdnn.results import SimulationResult

    rng = np.random.default_rng(1)
    N = 50
    res = SimulationResult(method="composite", t=np.arange(N) * 0.01, x=rng.normal(size=(N, 2)),
                           xd=rng.normal(size=(N, 2)), x_ref=rng.normal(size=(N, 2)), xd_ref=rng.normal(size=(N, 2)),
                           u=rng.normal(size=(N, 2)), f_true=rng.normal(size=(N, 2)), f_est=rng.normal(size=(N, 2)),
                           lost=np.arange(N) % 7 == 0, test_t=np.array([0.0, 0.5]), test_err=np.array([2.0, 1.0]),
                           diagnostics={"theta_norm": np.linspace(1, 2, N)}, theta=np.arange(5.0),
                           metadata={"settings": {"seed": 3}})
    res.to_mat(tmp_path / "r.mat")
    S = loadmat(tmp_path / "r.mat")
    for name, field in SimulationResult.MAT_NAMES.items():
        v = getattr(res, field)
        if v is None:
            assert name not in S
            continue
        v = np.asarray(v)
        np.testing.assert_array_equal(S[name], v.reshape(-1, 1) if v.ndim == 1 else v)
    assert S["xdot"].shape == (N, 2) and S["t"].shape == (N, 1) and S["lost"].dtype == np.uint8   # MAT-5 logical: 1 where lost
    np.testing.assert_array_equal(S["diag_theta_norm"].ravel(), res.diagnostics["theta_norm"])
    assert str(S["method"][0]) == "composite"
    assert json.loads(str(S["meta_json"][0]))["settings"] == {"seed": 3}


def _panels(plt, offset_title=False):
    """A figure of the kinds save_figure sees: log axes (one with a title long enough to reach the offset
    text's corner), a linear axes whose data make matplotlib write an offset text, a twin, and log axes
    whose titles matplotlib must lift — no pad, a large font, a descender, a colour bar's extension."""
    from matplotlib.colors import LogNorm

    fig, axes = plt.subplots(2, 4, figsize=(12, 6))
    t = np.linspace(0.0, 1.0, 200)
    a = axes.flat
    a[0].semilogy(t, 1e-3 + t ** 2)
    a[0].set_title("(a) a log axis, its title pinned where matplotlib puts it")
    a[1].plot(t, 1e5 + 1e-2 * t)                         # an offset text above the axis: the title must rise
    a[1].set_title("(b) " + "a long title over an axis with offset text " * offset_title)
    a[2].semilogy(t, 1.0 + t)
    a[2].twinx().plot(t, t)
    a[2].set_title("(c) a twin: left as it is")
    a[3].semilogy(t, 2.0 + t)
    a[3].set_title("(d) no pad", pad=0)
    a[4].semilogy(t, 2.0 + t)
    a[4].set_title("(e) large", fontsize=40)
    a[5].semilogy(t, 2.0 + t)
    a[5].set_title(r"(f) $\frac{a}{b_j}$")
    im = a[6].imshow(np.outer(t, t) + 1e-3, norm=LogNorm())
    cb = fig.colorbar(im, ax=a[6], extend="both")
    cb.ax.set_title("bar")
    a[7].semilogy(t, 2.0 + t)
    a[7].set_title("(h) left only", loc="left", pad=0)
    return fig, list(a) + [cb.ax]


def test_save_figure_pins_only_log_axes_titles_and_draws_the_same_pixels(tmp_path):
    """io.save_figure skips matplotlib's title placement only where its answer is known (a log y axis: no
    offset text; a title clear of the axes' top); the PNG it writes has the pixels of matplotlib's own
    placement, title by title, and the figure is left as matplotlib would place it afterwards."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mimage
    import matplotlib.pyplot as plt

    import lbdnn.io as lio

    for offset_title in (False, True):
        fig, axes = _panels(plt, offset_title)
        assert lio._pin_log_axes_titles(fig) == [axes[0]]   # the rest: linear, twinned, or a title to lift
        for ax in axes:
            ax._autotitlepos = True
        (png,) = lio.save_figure(fig, tmp_path, f"ours{offset_title}", formats=("png",), dpi=80)
        assert all(ax._autotitlepos for ax in axes)         # unpinned after the saves
        plt.close(fig)
        ref, _ = _panels(plt, offset_title)
        ref.savefig(tmp_path / "ref.png", dpi=80)
        plt.close(ref)
        assert np.array_equal(mimage.imread(png), mimage.imread(tmp_path / "ref.png"))


def _metrics_figure(monkeypatch, sizes, keys):
    """The cross-seed metrics figure seed_figures draws for groups of (hidden_layers, neurons) × two methods."""
    import matplotlib

    matplotlib.use("Agg")
    import lbdnn.io as lio
    from lbdnn.seed_figures import seed_figures

    figs = []
    monkeypatch.setattr(lio, "save_figure", lambda fig, out, stem, **kw: figs.append(fig) or [])
    groups = [{"settings": {"methods": [m], "network.hidden_layers": a, "network.neurons": b},
               "metrics": {k: {"n": 2, "values": [1.0 + a, 2.0 + b]} for k in keys}, "seeds": [0, 1], "keys": [],
               "experiment": "two-link", "paper_comparable": False}
              for a, b in sizes for m in ("tracking", "composite")]
    agg = {"groups": groups, "varying": ["methods", "network.hidden_layers", "network.neurons"], "metric_keys": keys}
    seed_figures(agg, "unused", {}, info=lambda experiment: (keys, {}, {}))
    return figs[-1]


def test_seeds_metrics_groups_are_in_the_order_of_their_values(monkeypatch):
    """The cross-seed metrics figure puts its groups along x by value (10 after 5, not before it as text),
    labelled by their values, the settings' names below, each group's methods side by side; five metrics
    fill two rows (3 + 2), not five."""
    fig = _metrics_figure(monkeypatch, [(5, 10), (10, 10), (3, 3), (5, 5), (4, 3), (4, 4)], ["e_rms", "u_rms"])
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["3, 3", "4, 3", "4, 4", "5, 5", "5, 10", "10, 10"]
    assert ax.get_xlabel() == "hidden_layers, neurons"
    assert len(ax.patches) == 12                      # a box per method and group
    fig = _metrics_figure(monkeypatch, [(3, 3), (4, 4)], ["a", "b", "c", "d", "e"])
    shown = [a for a in fig.axes if a.get_visible()]
    assert len(shown) == 5 and len({round(a.get_position().y0, 3) for a in shown}) == 2
    from lbdnn.seed_figures import _facet_order

    mixed = [{"x": "tanh"}, {"x": True}, {"x": 2.5}]       # text and booleans after numbers, without an error
    assert [g["x"] for g in sorted(mixed, key=lambda g: _facet_order(g, ["x"]))] == [2.5, "tanh", True]


@pytest.mark.parametrize("key,label", [("lambda_max_gamma_ub", "ū ≥ λ_max(Γ), certified, per step"),
                                       ("gamma_norm", "‖Γ‖ estimate, per step")])
def test_diagnostics_figure_draws_the_per_step_bound_or_an_old_log_s_estimate(monkeypatch, tmp_path, key, label):
    """Γ's panel draws the per-step certificate ū of today's logs, and the per-step power estimate of logs
    written before it replaced that (``gamma_norm``), each under its own name."""
    from types import SimpleNamespace

    from lbdnn import io, plotting

    figures = []
    monkeypatch.setattr(io, "save_figure", lambda fig, out, stem, **kw: figures.append(fig) or [])
    t = np.arange(200) * 0.01
    diag = {"theta_norm": np.ones(200), "beta": np.ones(200), key: np.linspace(1.0, 1.9, 200),
            "lambda_min_gamma": np.full(200, 0.1), "lambda_max_gamma": np.full(200, 1.9)}
    plotting.diagnostics_figure({"composite": SimpleNamespace(t=t, diagnostics=diag, theta=np.zeros(5))}, tmp_path)
    (fig,) = figures
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert f"composite: {label}" in labels


def test_a_time_window_outside_the_run_is_refused():
    """``lbdnn plot --tmin 1e308`` drew an empty figure with matplotlib's overflow warnings."""
    from lbdnn.errors import SettingsError
    from lbdnn.figure_options import FigureOptions

    FigureOptions(tmin=5.0, tmax=20.0).check_window(100.0)
    with pytest.raises(SettingsError, match=r"^--tmin: must be before the run's last sample, t = 99.99 s, got 1e\+308"):
        FigureOptions(tmin=1e308).check_window(99.99)
    with pytest.raises(SettingsError, match=r"^--tmax: must be after the run's start, t = 0, got -5"):
        FigureOptions(tmax=-5.0).check_window(99.99)


def test_a_sweep_trace_that_is_truncated_or_of_another_length_is_named(tmp_path):
    """`lbdnn plot` of a sweep whose runs/<key>.npz was cut short printed `BadZipFile` and exited 1; a trace
    with a 1-D e an IndexError."""
    from lbdnn.errors import InputError
    from lbdnn.experiments.redraw import _read_trace

    good = tmp_path / "good.npz"
    np.savez(good, t=np.arange(5.0), e=np.zeros((5, 2)), u=np.zeros((5, 2)))
    assert set(_read_trace(good)) == {"t", "e", "u"}
    assert _read_trace(tmp_path / "missing.npz") is None        # a run that kept no trace
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:100])
    with pytest.raises(InputError, match=r"cut\.npz: cannot read the run's time series .*BadZipFile"):
        _read_trace(cut)
    flat = tmp_path / "flat.npz"
    np.savez(flat, t=np.arange(5.0), e=np.zeros(5), u=np.zeros((5, 2)))
    with pytest.raises(InputError, match=r"flat\.npz: e has shape \(5,\), not \(N, columns\) with N = 5"):
        _read_trace(flat)
    no_e = tmp_path / "no_e.npz"
    np.savez(no_e, t=np.arange(5.0), u=np.zeros((5, 2)))
    with pytest.raises(InputError, match=r"no_e\.npz: not an lbdnn trace \(no e\)"):
        _read_trace(no_e)
    no_test_t = tmp_path / "no_test_t.npz"
    np.savez(no_test_t, t=np.arange(5.0), e=np.zeros((5, 2)), u=np.zeros((5, 2)), test_err=np.zeros(3))
    with pytest.raises(InputError, match="holds test_err without its times test_t"):
        _read_trace(no_test_t)


def test_plot_of_a_sweep_folder_draws_its_last_sweep_only(tmp_path, monkeypatch):
    """A folder that held a 3-seed sweep and then a 2-seed one: `lbdnn plot` drew all five runs stored in runs/
    ("over 3 seeds" beside a table of 2); it now draws the runs the folder's sweep.json lists."""
    import importlib

    redraw = importlib.import_module("lbdnn.experiments.redraw")    # (the package's `redraw` is its function)
    out = tmp_path / "s"
    base = ["run", "two-link", "--methods", "pd", "--duration", "0.05", "--workers", "0", "--no-progress", "--out", str(out)]
    assert main(base + ["--seeds", "3"]) == 0
    assert main(base + ["--seeds", "2"]) == 0
    seen = {}

    def capture(agg, out_dir, traces, opts, **kw):
        seen["seeds"], seen["traces"] = [g["seeds"] for g in agg["groups"]], len(traces)
        return []

    monkeypatch.setattr(redraw, "seed_figures", capture)
    redraw._sweep(out, tmp_path / "figs", redraw.DEFAULT)
    assert seen == {"seeds": [[0, 1]], "traces": 2}
    from lbdnn.errors import InputError

    for bad in ('{"runs": 5}', '{"runs": null}', '{"runs": [{"key": ["a"]}]}'):
        (out / "sweep.json").write_text(bad)
        with pytest.raises(InputError, match=r"sweep\.json: its runs must be a list"):
            redraw._sweep(out, tmp_path / "figs", redraw.DEFAULT)
