"""Settings: presets, TOML loading, and bad settings rejected with the field named."""
import dataclasses
import math

import pytest
from hypothesis import given, strategies as st

from lbdnn.config import ExperimentConfig
from lbdnn.experiments import from_dict, load_toml, preset
from lbdnn.errors import SettingsError


def test_paper_defaults_are_appendix_ix():
    cfg = preset("two-link", "paper")
    g = cfg.gains
    assert (g.alpha1, g.alpha2, g.alpha3, g.k_r, g.k_f, g.k_theta, g.gamma0, g.beta0, g.kappa0) == \
        (5, 10, 20, 5, 10, 1e-4, 1, 10, 2)
    assert cfg.x0 == (1.0, -1.0) and cfg.sim.duration == 100 and cfg.sim.snr_db == 50
    assert (cfg.network.hidden_layers, cfg.network.neurons) == (5, 5)


def test_published_preset_differs_only_where_spec_says():
    a, b = preset("two-link", "paper"), preset("two-link", "published")
    assert b.gains.k_f == 20 and b.x0 == (-1.0, 1.0) and b.mpc.horizon == 3 and b.mpc.u_max == 100
    assert dataclasses.replace(b.gains, k_f=a.gains.k_f) == a.gains
    assert b.sim == a.sim and b.network == a.network


def test_toml_overrides(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('experiment = "two-link"\npreset = "published"\nseed = 4\nmethods = ["composite", "pd"]\n'
                 '[gains]\nalpha3 = 10\n[sim]\nduration = 5.0\nsnr_db = "inf"\n')
    cfg = load_toml(p)
    assert cfg.seed == 4 and cfg.methods == ("composite", "pd") and cfg.gains.alpha3 == 10.0
    assert cfg.gains.k_f == 20 and cfg.sim.duration == 5.0 and math.isinf(cfg.sim.effective_snr)


BAD = [
    ({"gains": {"alpha1": -1}}, "gains.alpha1"),
    ({"gains": {"alpha1": "five"}}, "gains.alpha1"),
    ({"gains": {"alpha11": 1}}, "gains.alpha11"),
    ({"gains": {"gamma0": 3.0}}, "gains.kappa0"),
    ({"gains": {"gamma_min": 2.0}}, "gains.gamma_min"),
    ({"gains": {"gamma_max": 1.0}}, "gains.gamma_max"),
    ({"gains": 3}, "gains"),
    ({"network": {"neurons": 0}}, "network.neurons"),
    ({"network": {"neurons": 2.5}}, "network.neurons"),
    ({"network": {"activation": "relu"}}, "network.activation"),
    ({"network": {"theta0_file": "/nonexistent"}}, "network.theta0_file"),
    ({"sim": {"dt": 0}}, "sim.dt"),
    ({"sim": {"duration": -1}}, "sim.duration"),
    ({"sim": {"integrator": "rk45"}}, "sim.integrator"),
    ({"sim": {"substeps": 0}}, "sim.substeps"),
    ({"sim": {"noise": "yes"}}, "sim.noise"),
    ({"sim": {"feedback_loss": [[2.0, 1.0]]}}, "sim.feedback_loss[0]"),
    ({"sim": {"feedback_loss": [[1.0, 3.0], [2.0, 4.0]]}}, "sim.feedback_loss[1]"),
    ({"sim": {"feedback_loss": [[1.0, 300.0]]}}, "sim.feedback_loss[0]"),
    ({"metrics": {"test_count": 0}}, "metrics.test_count"),
    ({"mpc": {"horizon": 0}}, "mpc.horizon"),
    ({"mpc": {"u_max": -5}}, "mpc.u_max"),
    ({"methods": ["composit"]}, "methods"),
    ({"methods": []}, "methods"),
    ({"methods": ["pd", "pd"]}, "methods"),
    ({"x0": [1.0]}, "x0"),
    ({"seed": -1}, "seed"),
    ({"seed": 1.5}, "seed"),
    ({"experiment": "three-link"}, "experiment"),
    ({"preset": "papr"}, "preset"),
    ({"unknown": 1}, "unknown"),
]


@pytest.mark.parametrize("data,field", BAD)
def test_bad_settings_name_the_field(data, field):
    with pytest.raises(SettingsError) as info:
        from_dict(data)
    assert info.value.field == field, str(info.value)


def test_did_you_mean():
    with pytest.raises(SettingsError, match="did you mean 'alpha1'"):
        from_dict({"gains": {"alpha11": 1}})


def test_unreadable_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[gains\nalpha1 = ")
    with pytest.raises(SettingsError, match="not valid TOML"):
        load_toml(p)


@given(st.dictionaries(st.sampled_from(["seed", "gains", "sim", "methods", "x0", "network", "bogus"]),
                       st.one_of(st.integers(-3, 3), st.floats(allow_nan=True), st.text(max_size=5),
                                 st.lists(st.integers(-2, 2), max_size=3),
                                 st.dictionaries(st.sampled_from(["alpha1", "dt", "neurons", "noise", "x"]),
                                                 st.one_of(st.integers(-2, 5), st.floats(), st.booleans(),
                                                           st.text(max_size=3)), max_size=3)),
                       max_size=4))
def test_loader_fuzz_only_raises_settings_errors(data):
    try:
        cfg = from_dict(data)
    except SettingsError:
        return
    assert isinstance(cfg, ExperimentConfig)


def test_theta_bar_must_exceed_initial_weights_norm():
    from lbdnn.experiments.runner import prepare

    cfg = from_dict({"gains": {"theta_bar": 0.1}})
    with pytest.raises(SettingsError, match=r"gains.theta_bar: must exceed ‖θ̂\(0\)‖ = 3\.\d+"):
        prepare(cfg)


def test_a_fault_table_lists_only_the_fields_it_changes_as_overrides(tmp_path):
    """A run with one [faults.…] table listed every fault field as an override ("faults.drift.factor = 1.0",
    …): the preset's settings leave the default, fault-free section out."""
    from lbdnn.provenance import overrides

    p = tmp_path / "c.toml"
    p.write_text('experiment = "two-link"\n[sim]\nduration = 0.5\n[faults.actuator]\nrate = 5.0\n')
    cfg = load_toml(p)
    assert overrides(cfg.to_dict()) == ["faults.actuator.rate = 5.0", "sim.duration = 0.5"]


@pytest.mark.parametrize("timestep,ok", [(0.001, True), (0.002, True), (0.0025, True), (0.1 * 0.1, True),
                                         (0.01 / 7, True), (0.003, False), (0.02, False)])
def test_a_mujoco_step_must_divide_the_period_to_rounding(timestep, ok):
    """0.1 · 0.1 (one step of 0.010000000000000002 s) was refused with "got 0.01 s (1 steps a period)"."""
    data = {"experiment": "panda", "robot": {"truth": "mujoco", "mujoco": {"timestep": timestep}}}
    if ok:
        from_dict(data)
    else:
        with pytest.raises(SettingsError, match=r"^robot\.mujoco\.timestep: must divide sim\.dt"):
            from_dict(data)
