"""URDF arms: the CasADi RNEA against Pinocchio, Pinocchio against MuJoCo, the plant's f, g against the
engine's forward dynamics, and MuJoCo in the simulator's integrator slot.  Needs the ``robots`` extra
(``make test`` installs it)."""
import numpy as np
import pytest

from lbdnn.errors import SettingsError
from lbdnn.plants.mujoco_engine import MujocoIntegrator, MujocoOptions
from lbdnn.plants.urdf import URDFArm, dynamics_urdf, robot_urdf

ROBOTS = ("panda", "ur5")


@pytest.fixture(scope="module", params=ROBOTS)
def arm(request):
    return URDFArm.from_robot(request.param)


def _states(arm, k=8, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-2.0, 2.0, size=(k, 3, arm.n))


def test_panda_model_from_its_urdf():
    arm = URDFArm.from_robot("panda")
    assert arm.n == arm.m == 7
    assert arm.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    np.testing.assert_allclose(arm.damping, 0.003)        # the URDF's <dynamics damping="0.003">
    full = URDFArm(robot_urdf("panda"))                     # fingers free: two prismatic joints more
    assert full.n == 9 and full.joint_names[-2:] == ("panda_finger_joint1", "panda_finger_joint2")
    np.testing.assert_allclose(full.damping[-2:], 0.3)
    with pytest.raises(SettingsError, match="no joint named 'nope'"):
        URDFArm(robot_urdf("panda"), lock=("nope",))
    with pytest.raises(SettingsError, match="no such file"):
        URDFArm("/nonexistent/arm.urdf")


def test_dynamics_urdf_strips_geometry_and_locks():
    text = robot_urdf("panda").read_text()
    assert "package://" in text
    out = dynamics_urdf(text, ("panda_finger_joint1",))
    assert "package://" not in out and "<visual" not in out and "<collision" not in out
    assert '<joint name="panda_finger_joint1" type="fixed"' in out
    assert '<joint name="panda_finger_joint2" type="prismatic"' in out


def test_casadi_rnea_matches_pinocchio(arm):
    import casadi as ca
    import pinocchio as pin

    from lbdnn.plants.ops import casadi_ops
    from lbdnn.plants.rnea_casadi import mass_bias_function, rnea_function

    rnea, mb = rnea_function(arm.model), mass_bias_function(arm.model)
    x, xd = ca.SX.sym("x", arm.n), ca.SX.sym("xd", arm.n)
    fg = ca.Function("fg", [x, xd], list(arm.dynamics(x, xd, casadi_ops())))   # what the NMPC builds
    for q, v, a in _states(arm):
        tau = np.asarray(rnea(q, v, a)).ravel()
        np.testing.assert_allclose(tau, pin.rnea(arm.model, arm.data, q, v, a), rtol=1e-10, atol=1e-10)
        M, nle = (np.asarray(z) for z in mb(q, v))
        np.testing.assert_allclose(M, arm.mass_matrix(q), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(nle.ravel(), pin.nonLinearEffects(arm.model, arm.data, q, v), rtol=1e-10, atol=1e-10)
        f, g = (np.asarray(z) for z in fg(q, v))
        f0, g0 = arm.fg(q, v)
        np.testing.assert_allclose(f.ravel(), f0, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(g, g0, rtol=1e-8, atol=1e-8)


def test_plant_includes_urdf_damping_explicitly(arm):
    """``f = −M⁻¹(nle + B q̇)``: Pinocchio's aba alone would leave ``B`` out."""
    import pinocchio as pin

    B = np.linspace(0.5, 2.0, arm.n)
    damped = URDFArm(arm.urdf_path, lock=arm.lock, damping=B)
    for q, v, _ in _states(arm, 4):
        M = arm.mass_matrix(q)
        nle = pin.nonLinearEffects(arm.model, arm.data, q, v)
        np.testing.assert_allclose(damped.f(q, v), -np.linalg.solve(M, nle + B * v), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(damped.g(q, v), np.linalg.inv(M), rtol=1e-9, atol=1e-9)
        assert np.linalg.norm(damped.f(q, v) - arm.f(q, v)) > 1e-3


def test_accel_in_one_pass_is_f_plus_g_u(arm):
    """The integrator's ``ẍ`` from one articulated-body pass equals ``f + g u`` from ``fg``, damping included."""
    damped = URDFArm(arm.urdf_path, lock=arm.lock, damping=np.linspace(0.5, 2.0, arm.n))
    for q, v, u in _states(arm, 6, seed=3):
        u = 20.0 * u
        f, g = damped.fg(q, v)
        want = f + g @ u
        np.testing.assert_allclose(damped.accel(q, v, u), want, rtol=1e-10, atol=1e-10 * np.abs(want).max())


def test_pinocchio_and_mujoco_agree_on_mass_matrix_and_bias(arm):
    eng = MujocoIntegrator(arm.urdf_text, joint_names=arm.joint_names)
    for q, v, _ in _states(arm, 6, seed=1):
        M, bias = eng.mass_bias(q, v)
        M0 = arm.mass_matrix(q)
        np.testing.assert_allclose(M, M0, rtol=0, atol=1e-12 * max(1.0, np.abs(M0).max()))
        b0 = arm.bias(q, v)
        np.testing.assert_allclose(bias, b0, rtol=0, atol=1e-11 * max(1.0, np.abs(b0).max()))


def test_plant_f_g_match_finite_differences_of_mujoco_forward_dynamics(arm):
    """``q̈ = f + g u``: f is MuJoCo's q̈ at u = 0, g its central difference in u (exact: q̈ is affine in u)."""
    eng = MujocoIntegrator(arm.urdf_text, joint_names=arm.joint_names)
    h = 1e-3
    for q, v, _ in _states(arm, 4, seed=2):
        f, g = arm.fg(q, v)
        np.testing.assert_allclose(eng.forward(q, v), f, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(f).max()))
        G = np.column_stack([(eng.forward(q, v, h * e) - eng.forward(q, v, -h * e)) / (2 * h)
                             for e in np.eye(arm.n)])
        np.testing.assert_allclose(G, g, rtol=1e-6, atol=1e-6 * np.abs(g).max())


def test_mujoco_mismatch_switches():
    arm = URDFArm.from_robot("panda")
    q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    v = np.full(7, 0.2)
    plain = MujocoIntegrator(arm.urdf_text)
    rough = MujocoIntegrator(arm.urdf_text, MujocoOptions(friction_loss=0.5))
    assert np.all(plain.model.dof_frictionloss == 0) and np.all(rough.model.dof_frictionloss == 0.5)
    assert np.all(plain.model.jnt_limited == 0)
    assert np.all(MujocoIntegrator(arm.urdf_text, MujocoOptions(joint_limits=True)).model.jnt_limited == 1)
    # dry friction opposes the motion: it changes q̈ by a bounded, non-zero amount
    dq = rough.forward(q, v) - plain.forward(q, v)
    assert 1e-3 < np.linalg.norm(dq) < 1e3
    with pytest.raises(SettingsError, match="mujoco.integrator"):
        MujocoOptions(integrator="leapfrog").validate()
    with pytest.raises(SettingsError, match="mujoco.timestep"):
        MujocoOptions(timestep=0.0).validate()
    with pytest.raises(SettingsError, match="differ from the plant"):
        MujocoIntegrator(arm.urdf_text, joint_names=("a",) * 7)


def test_mujoco_in_the_simulators_integrator_slot():
    """The same closed loop integrated by the built-in RK4 on Pinocchio and by MuJoCo agrees closely without
    mismatch; with friction loss the trajectories part."""
    from lbdnn.controllers import PDController
    from lbdnn.references import ConstantReference
    from lbdnn.simulator import SimulationOptions, simulate

    arm = URDFArm.from_robot("panda")
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    ref = ConstantReference(q0 + 0.1)

    def run(integrator):
        ctrl = PDController(arm, ref, alpha1=10.0, k_r=10.0)
        return simulate(arm, ctrl, ref, q0, np.zeros(7),
                        SimulationOptions(duration=1.0, dt=0.01, integrator=integrator))

    pin_rk4 = run("rk4")
    muj = run(MujocoIntegrator(arm.urdf_text, MujocoOptions(timestep=0.001)))
    rough = run(MujocoIntegrator(arm.urdf_text, MujocoOptions(timestep=0.001, friction_loss=2.0)))
    assert np.abs(muj.x - pin_rk4.x).max() < 1e-5
    assert np.abs(rough.x - pin_rk4.x).max() > 1e-3
    # the log keeps the controller's model's f (Pinocchio), whatever integrates the truth
    np.testing.assert_allclose(muj.f_true[0], arm.f(q0, np.zeros(7)))
    with pytest.raises(SettingsError, match="integrator"):
        run("verlet")
    with pytest.raises(SettingsError, match="integrator"):
        run(object())


def test_a_urdf_arm_is_traced_for_the_compiled_loop_and_integrates_with_pinocchio_in_python(monkeypatch):
    """The arm's trace is its RNEA graph (checked against Pinocchio when made), so the compiled loop and the
    compiled controller step run it: a PD and a composite closed loop on the Panda give the Python loop's
    numbers to rounding.  The simulator's Python loop still integrates with Pinocchio: with the arm traced,
    its period's RK4 is the eager one through ``accel``, bit for bit."""
    from lbdnn import loop, simulator
    from lbdnn.controllers import PDController, composite_controller
    from lbdnn.network import MLP
    from lbdnn.references import ConstantReference
    from lbdnn.simulator import SimulationOptions, simulate

    arm = URDFArm.from_robot("panda")
    arm.compile()
    assert arm.compiled is not None and arm.compile_note == "" and not arm.compiled.eager
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    X, u = np.r_[q0, np.linspace(-0.3, 0.3, 7)], np.linspace(-2.0, 2.0, 7)
    opt = SimulationOptions(duration=0.5, dt=0.01)
    f, g = arm.fg(X[:7], X[7:])
    h = opt.dt / opt.substeps
    np.testing.assert_array_equal(simulator._integrator(opt, None, opt.dt)(arm, X, u, f, g),
                                  simulator._rk4(arm, X, u, h, opt.substeps, fg0=(f, g)))
    ref = ConstantReference(q0 + 0.1)
    net = MLP(2 * 7, 7, hidden_layers=2, neurons=5)
    theta0 = np.random.default_rng(0).uniform(-0.1, 0.1, net.num_params)
    makers = {"pd": lambda: PDController(arm, ref, alpha1=10.0, k_r=10.0),
              "composite": lambda: composite_controller(arm, ref, net, theta0, alpha1=10.0, alpha2=10.0, alpha3=20.0,
                                                        k_r=10.0, k_f=10.0, k_theta=1e-4, gamma0=1.0, beta0=10.0,
                                                        kappa0=2.0, gamma_min=1e-6, gamma_max=4.0, theta_bar=100.0,
                                                        proj_eps=1.0)}
    runs = {}
    for name, make in makers.items():
        assert loop.unsupported(arm, make(), ref, opt, None, None) == "", name
        runs[name] = [simulate(arm, make(), ref, q0, np.zeros(7), opt)]
    monkeypatch.setattr(loop, "ENABLED", False)
    for name, make in makers.items():
        runs[name].append(simulate(arm, make(), ref, q0, np.zeros(7), opt))
        fast, slow = runs[name]
        for a, b in ((fast.x, slow.x), (fast.xd, slow.xd), (fast.u, slow.u)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-11 * np.abs(b).max(), err_msg=name)


def test_a_traced_arm_is_traced_again_after_its_damping_changes_and_a_subclass_s_accel_is_kept():
    """A change of damping after the first trace re-traces from a graph with the new damping (the symbolic
    model had kept the old one: the check then refused it and the run fell to the Python loop); an arm
    subclass with its own ``accel`` is not traced (the graph would not be its model)."""
    from lbdnn.plants.ops import casadi_ops

    arm = URDFArm.from_robot("panda")
    arm.compile()
    assert arm.compiled is not None
    arm.damping = arm.damping + 0.5
    arm.compile()
    assert arm.compile_note == "" and arm.compiled is not None
    q, v = np.linspace(-1, 1, 7), np.linspace(0.5, -0.5, 7)
    f1, g1 = arm.compiled.fg(q, v)
    f0, g0 = arm.fg(q, v)
    np.testing.assert_allclose(f1, f0, rtol=0, atol=1e-9 * np.abs(f0).max())
    import casadi as ca
    fs, _ = arm.dynamics(ca.DM(q), ca.DM(v), casadi_ops())       # the NMPC's model follows too
    np.testing.assert_allclose(np.asarray(fs, dtype=float).ravel(), f0, rtol=0, atol=1e-9 * np.abs(f0).max())

    class Custom(URDFArm):
        def accel(self, x, xdot, u):
            return super().accel(x, xdot, u)

    other = Custom(arm.urdf_path, lock=arm.lock)
    other.compile()
    assert other.compiled is None and "accel" in other.compile_note


def test_urdf_arm_pickles():
    import pickle

    arm = URDFArm.from_robot("panda")
    arm2 = pickle.loads(pickle.dumps(arm))
    q = np.linspace(-1, 1, 7)
    np.testing.assert_array_equal(arm2.f(q, q), arm.f(q, q))


def test_docs_robots_recipe_runs(capsys):
    """docs/robots.md's "bring your own arm" block (a UR5) runs as written and prints what the page says."""
    import pathlib
    import re

    page = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "robots.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", page, flags=re.S)
    assert len(blocks) == 1
    exec(compile(blocks[0], "docs/robots.md", "exec"), {})
    printed = capsys.readouterr().out
    assert "c = 3.852: alpha1 = k_r = 19.26, alpha2 = k_f = 38.52; NMPC r_u = 1.31e-06" in printed


_ONE_LINK = """<robot name="a"><link name="base"/>
<link name="l1"><inertial><mass value="MASS"/><origin xyz="0 0 0.5"/>
<inertia ixx="I" iyy="I" izz="I" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
<limit lower="-3" upper="3" effort="10" velocity="10"/></joint></robot>"""


@pytest.mark.parametrize("mass,inertia,kw,field,message", [
    # urdfdom dropped an inertial it could not parse (a warning on stdout) and built the arm without it
    ("nan", "0.1", {}, "urdf", "link 'l1' has mass 'nan': must be a finite number ≥ 0"),
    ("-1", "0.1", {}, "urdf", "link 'l1' has mass '-1'"),
    ("0", "0", {}, "urdf", "M\\(q\\) at q = 0 is not positive definite"),       # f and g were NaN
    ("1", "0.1", {"lock": ("j1",)}, "urdf", "no joint moves"),                 # n = m = 0
    ("1", "0.1", {"lock": "j1"}, "lock", "must be a list of joint names"),     # "no joint named 'j'"
    ("1", "0.1", {"damping": "ab"}, "damping", "must be 1 finite values ≥ 0, got 'ab'"),
])
def test_an_arm_the_dynamics_cannot_use_is_refused_naming_why(tmp_path, mass, inertia, kw, field, message):
    path = tmp_path / "arm.urdf"
    path.write_text(_ONE_LINK.replace("MASS", mass).replace('"I"', f'"{inertia}"'))
    with pytest.raises(SettingsError, match=rf"^{field}: .*{message}"):
        URDFArm(path, **kw)
    # single quotes and comments are XML too: the mass is read as the parser reads it
    path.write_text(_ONE_LINK.replace('"MASS"', "'nan'").replace('"I"', '"0.1"').replace(
        '<link name="base"/>', '<link name="base"><!-- <mass value="TBD"/> --></link>'))
    with pytest.raises(SettingsError, match="link 'l1' has mass 'nan'"):
        URDFArm(path)
    path.write_bytes(b"\xff\xfe<robot/>")
    with pytest.raises(SettingsError, match="^urdf: cannot read .* as UTF-8 text"):
        URDFArm(path)


def test_a_good_one_link_arm_builds(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(_ONE_LINK.replace("MASS", "1").replace('"I"', '"0.1"'))
    arm = URDFArm(path)
    assert arm.n == arm.m == 1 and np.all(np.isfinite(arm.fg(np.zeros(1), np.zeros(1))[1]))


def test_mujoco_from_python_refuses_a_step_that_does_not_divide_the_period():
    """The settings refuse it; MujocoIntegrator used directly rounded Δt / timestep silently (0.003 s steps
    over 0.01 s periods ran the plant's clock at 0.9×)."""
    arm = URDFArm.from_robot("panda")
    good = MujocoIntegrator(arm.urdf_text, MujocoOptions(timestep=0.0025), arm.joint_names)
    assert good.advance(arm, np.zeros(14), np.zeros(7), 0.01).shape == (14,) and good._steps == {0.01: 4}
    bad = MujocoIntegrator(arm.urdf_text, MujocoOptions(timestep=0.003), arm.joint_names)
    with pytest.raises(SettingsError, match=r"^timestep: must divide the period = 0\.01 s into whole MuJoCo steps, "
                                            r"got 0\.003 s"):
        bad.advance(arm, np.zeros(14), np.zeros(7), 0.01)
