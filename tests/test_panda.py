"""``lbdnn run panda``: presets, the gain rule's constants, the reference, the test set, and a short end-to-end
run of every method on both truths."""
import json

import numpy as np
import pytest

from lbdnn.cli import main
from lbdnn.experiments import from_dict, preset
from lbdnn.errors import SettingsError
from lbdnn.experiments import common, registry
from lbdnn.experiments.panda_preset import gain_rule, reference_arrays
from lbdnn.presets import BANDWIDTH_SCALE, MPC_R_U, PANDA_EFFORT, PANDA_HOME, PAPER
from lbdnn.references import MultiSineReference


def test_gain_rule_constants_follow_from_the_plants():
    """c = √(F_panda / F_two-link) and r_u = 1e-4 (τ_two-link / τ_panda)², recomputed from both arms."""
    cfg = preset("panda")
    c, r_u = gain_rule(registry.build_plant(cfg), registry.build_reference(cfg))
    assert BANDWIDTH_SCALE == pytest.approx(c, rel=2e-4)
    assert MPC_R_U == pytest.approx(r_u, rel=5e-4)
    g = cfg.gains
    for name in ("alpha1", "k_r", "alpha2", "k_f"):
        assert getattr(g, name) == pytest.approx(BANDWIDTH_SCALE * getattr(PAPER, name))
    for name in ("alpha3", "gamma0", "beta0", "kappa0", "k_theta", "theta_bar"):
        assert getattr(g, name) == getattr(PAPER, name)
    assert cfg.mpc.u_max == PANDA_EFFORT and cfg.mpc.r_u == MPC_R_U
    np.testing.assert_array_equal(registry.build_plant(cfg).model.effortLimit, PANDA_EFFORT)   # the URDF's limits
    assert (cfg.mpc.horizon, cfg.mpc.dt_model, cfg.mpc.q_e, cfg.mpc.q_r) == (5, 0.01, 1.0, 1.0)


def test_presets_and_their_errors():
    assert preset("panda").robot.truth == "pinocchio" and preset("panda").n == 7
    mj = preset("panda", "mujoco").robot
    assert mj.truth == "mujoco" and mj.mujoco.friction_loss == 0.5 and mj.mujoco.joint_limits
    with pytest.raises(SettingsError, match="panda has the presets"):
        preset("panda", "published")
    with pytest.raises(SettingsError, match="two-link has the presets"):
        preset("two-link", "mujoco")
    with pytest.raises(SettingsError, match="robot"):
        from_dict({"experiment": "two-link", "robot": {"truth": "mujoco"}})
    with pytest.raises(SettingsError, match="robot.truth"):
        from_dict({"experiment": "panda", "robot": {"truth": "bullet"}})
    with pytest.raises(SettingsError, match="robot.mujoco.friction_loss"):
        from_dict({"experiment": "panda", "robot": {"mujoco": {"friction_loss": -1.0}}})
    with pytest.raises(SettingsError, match="x0"):
        from_dict({"experiment": "panda", "x0": [0.0, 0.0]})
    # the other experiments' saved settings (and sweep keys) do not grow a robot section
    assert "robot" not in preset("two-link").to_dict() and "robot" in preset("panda").to_dict()
    cfg = from_dict({"experiment": "panda", "preset": "mujoco", "robot": {"mujoco": {"timestep": 0.001}}})
    assert cfg.robot.mujoco.timestep == 0.001 and cfg.robot.mujoco.friction_loss == 0.5
    assert from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_reference_is_smooth_exciting_and_inside_the_limits():
    ref = MultiSineReference(*reference_arrays())
    t = np.arange(0.0, 100.0, 0.01)
    X, V, A = ref.sample(t)
    for k in (0, 1234, 9000):   # sample() and __call__ agree; derivatives are the analytic ones
        x, v, a = ref(t[k])
        np.testing.assert_allclose((x, v, a), (X[k], V[k], A[k]), atol=1e-12)
        h = 1e-5
        np.testing.assert_allclose((ref(t[k] + h)[0] - ref(t[k] - h)[0]) / (2 * h), v, atol=1e-8)
        np.testing.assert_allclose((ref(t[k] + h)[1] - ref(t[k] - h)[1]) / (2 * h), a, atol=1e-8)
    assert np.all(X.max(0) - X.min(0) > 0.6)      # every joint moves by more than 0.6 rad
    lower = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    upper = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    assert np.all(X.min(0) > lower + 0.2) and np.all(X.max(0) < upper - 0.2)
    assert np.all(np.abs(V).max(0) < 2.175)
    np.testing.assert_array_equal(ref.center, PANDA_HOME)
    with pytest.raises(ValueError, match="broadcast"):
        MultiSineReference([0.0, 0.0], np.ones((3, 2)), 1.0, 0.0)


def test_test_points_are_around_the_home_posture():
    pts = common.test_set(preset("panda"), registry.build_reference(preset("panda")))
    assert pts.shape == (100, 14)
    assert np.all(np.abs(pts[:, :7] - np.array(PANDA_HOME)) <= 0.25) and np.all(np.abs(pts[:, 7:]) <= 0.25)
    two = common.test_set(preset("two-link"), registry.build_reference(preset("two-link")))   # unchanged for a reference without a centre
    assert np.all(np.abs(two) <= 0.25)


@pytest.mark.parametrize("preset_name", ["paper", "mujoco"])
def test_cli_runs_every_method_on_both_truths(tmp_path, preset_name, capsys):
    out = tmp_path / preset_name
    rc = main(["run", "panda", "--preset", preset_name, "--duration", "0.3", "--out", str(out), "--no-progress"])
    assert rc == 0
    data = json.loads((out / "metrics.json").read_text())
    assert data["experiment"] == "panda" and data["config"]["robot"]["truth"] == (
        "mujoco" if preset_name == "mujoco" else "pinocchio")
    methods = data["methods"]
    assert set(methods) == {"composite", "tracking", "observer", "pd", "mpc"}
    for name, met in methods.items():
        assert not met["diverged"], name
        assert np.isfinite(met["e_rms_deg"]) and len(met["e_rms_deg_joint"]) == 7
        assert met["u_peak_ratio"] > 0
    assert methods["mpc"]["u_peak_ratio"] <= 1.0 + 1e-9     # the NMPC's box is the Panda's torque limits
    for f in ("table.md", "figure1.png", "joints.png", "diagnostics.png", "composite.npz"):
        assert (out / f).is_file(), f
    table = (out / "table.md").read_text()
    assert "Franka Panda" in table and "peak |u|/limit" in table
    assert ("MuJoCo truth" in table) == (preset_name == "mujoco")
