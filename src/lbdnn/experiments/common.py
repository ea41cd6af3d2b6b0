"""Building blocks shared by the experiments: plant, reference, network, controllers, data."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import ExperimentConfig
from ..controllers import FeedbackController, ObserverBasedController, composite_controller, tracking_controller
from ..errors import SettingsError
from ..metrics import test_points as make_test_points
from ..network import MLP, Network
from ..noise import measurement_noise, noise_std
from ..references import TwoLinkReference
from ..simulator import FeedbackSchedule, SimulationOptions


def build_plant(cfg: ExperimentConfig):
    if cfg.experiment == "custom":
        from ..config import load_plant

        return load_plant(cfg.plant)
    if cfg.experiment == "two-link":
        from ..plants import TwoLink

        return TwoLink()
    if cfg.experiment == "panda":
        from ..plants import URDFArm

        return URDFArm.from_robot("panda")
    from ..plants import UUV

    return UUV()


def build_reference(cfg: ExperimentConfig):
    if cfg.experiment == "custom":
        from ..config import load_reference

        return load_reference(cfg.reference)
    if cfg.experiment == "two-link":
        return TwoLinkReference()
    if cfg.experiment == "panda":
        from ..references import MultiSineReference
        from .panda_preset import reference_arrays

        return MultiSineReference(*reference_arrays())
    from ..plants.uuv import HelixReference

    return HelixReference(z_rate=cfg.reference_z_rate)


def build_network(cfg: ExperimentConfig) -> Network:
    n = cfg.n
    net = cfg.network
    if net.architecture == "resnet":
        from ..network_resnet import ResNet

        return ResNet(2 * n, n, net.hidden_layers, net.neurons, net.activation)
    return MLP(2 * n, n, net.hidden_layers, net.neurons, net.activation)


def load_vector_file(path: str, field: str) -> np.ndarray:
    """Numbers from ``.npy`` or a text file: one value (or one row of values) per line, separated by
    whitespace or commas (CSV); ``#`` starts a comment."""
    from ..limits import check_file_size

    p = Path(path)
    check_file_size(p, f"file of {field}")
    try:
        if p.suffix == ".npy":
            arr = np.load(p, allow_pickle=False)
        else:
            with open(p, "rb") as fh:
                head = fh.read(65536)
            comma = b"," in head
            arr = np.loadtxt(p, ndmin=1, delimiter="," if comma else None)
        arr = np.asarray(arr, dtype=float)
    except (OSError, ValueError, TypeError, EOFError) as exc:
        raise SettingsError(field, f"cannot read {path}: {type(exc).__name__}: {exc}") from None
    if not np.all(np.isfinite(arr)):
        raise SettingsError(field, f"{path} holds values that are not finite (nan or inf)")
    return arr


def seeds(cfg: ExperimentConfig):
    """Independent generators for θ̂(0) and the noise, derived from ``cfg.seed``."""
    ss = np.random.SeedSequence(cfg.seed)
    a, b = ss.spawn(2)
    return np.random.default_rng(a), np.random.default_rng(b)


def fault_seed(cfg: ExperimentConfig) -> np.random.SeedSequence:
    """The seed of the random faults: the third child of ``SeedSequence(cfg.seed)``.

    The first two children (θ̂(0), noise; :func:`seeds`) are unchanged by it, so adding a fault does not
    change θ̂(0) or the noise realization.
    """
    return np.random.SeedSequence(cfg.seed).spawn(3)[2]


def fault_scale(cfg: ExperimentConfig, reference) -> np.ndarray | None:
    """Each measurement entry's noise standard deviation ``(2n,)`` (the unit of spikes in ``"std"``); ``None``
    without noise."""
    snr = cfg.sim.effective_snr
    if not np.isfinite(snr):
        return None
    steps = int(round(cfg.sim.duration / cfg.sim.dt))
    xr, vr, _ = reference.sample(np.arange(steps) * cfg.sim.dt)
    sp, sv = noise_std(xr, vr, snr)
    return np.concatenate((np.full(cfg.n, sp), np.full(cfg.n, sv)))


def initial_weights(cfg: ExperimentConfig, network) -> np.ndarray:
    rng, _ = seeds(cfg)
    if cfg.network.theta0_file:
        theta0 = load_vector_file(cfg.network.theta0_file, "network.theta0_file").ravel()
        if theta0.shape != (network.num_params,):
            raise SettingsError("network.theta0_file",
                                f"holds {theta0.size} values; the network has p = {network.num_params} parameters")
    else:
        r = cfg.network.init_range
        theta0 = network.init_params(rng, -r, r)
    nrm = float(np.linalg.norm(theta0))
    if not nrm < cfg.gains.theta_bar:
        raise SettingsError("gains.theta_bar", f"must exceed ‖θ̂(0)‖ = {nrm:.4g}, got {cfg.gains.theta_bar}")
    return theta0


def test_set(cfg: ExperimentConfig) -> np.ndarray:
    """The fixed test points: ``metrics.test_points_file``, else ``U(−w, w)^{2n}`` around ``x = 0`` or, for a
    reference with a ``center`` posture (a URDF arm's), around ``(center, ẋ = 0)``."""
    m = cfg.metrics
    if m.test_points_file:
        pts = load_vector_file(m.test_points_file, "metrics.test_points_file")
        pts = np.atleast_2d(pts)
        if pts.ndim != 2 or pts.shape[1] != 2 * cfg.n:
            raise SettingsError("metrics.test_points_file", f"must hold rows of 2n = {2 * cfg.n} numbers, got shape "
                                f"{pts.shape}")
        from ..limits import check_count

        check_count("metrics.test_points_file", pts.shape[0], "test_count", "test points")
        if pts.shape[1] != 2 * cfg.n:
            raise SettingsError("metrics.test_points_file", f"rows must have 2n = {2 * cfg.n} entries, got {pts.shape[1]}")
        return pts
    pts = make_test_points(np.random.default_rng(m.test_seed), m.test_count, 2 * cfg.n, m.test_half_width)
    center = getattr(build_reference(cfg), "center", None)
    if center is not None:
        pts[:, :cfg.n] += center
    return pts


def noise_for(cfg: ExperimentConfig, reference) -> np.ndarray | None:
    snr = cfg.sim.effective_snr
    if not np.isfinite(snr):
        return None
    steps = int(round(cfg.sim.duration / cfg.sim.dt))
    t = np.arange(steps) * cfg.sim.dt
    xr, vr, _ = reference.sample(t)
    sp, sv = noise_std(xr, vr, snr)
    _, rng = seeds(cfg)
    return measurement_noise(rng, steps, cfg.n, sp, sv)


def sim_options(cfg: ExperimentConfig) -> SimulationOptions:
    """The simulator's options for ``cfg``: timing, feedback loss, faults (seeded from ``cfg.seed``) and the
    settings as provenance for every saved log."""
    from .. import __version__

    s = cfg.sim
    fc = cfg.faults
    scale = fault_scale(cfg, build_reference(cfg)) if (fc.spikes.active and fc.spikes.units == "std") else None
    integrator = s.integrator
    if cfg.experiment == "panda" and cfg.robot.truth == "mujoco":   # MuJoCo integrates the same URDF
        from ..plants.mujoco_engine import MujocoIntegrator

        plant = build_plant(cfg)
        integrator = MujocoIntegrator(plant.urdf_text, cfg.robot.mujoco, joint_names=plant.joint_names)
    return SimulationOptions(duration=s.duration, dt=s.dt, integrator=integrator, substeps=s.substeps,
                             divergence_bound=s.divergence_bound, test_every=s.test_every,
                             feedback=FeedbackSchedule(tuple(tuple(iv) for iv in s.feedback_loss)),
                             faults=fc, fault_seed=fault_seed(cfg), fault_scale=scale,
                             metadata={"settings": cfg.to_dict(), "lbdnn_version": __version__})


def build_controller(cfg: ExperimentConfig, method: str, plant, reference, network=None, theta0=None):
    """A fresh controller for ``method`` with the experiment's gains (common gains shared)."""
    g = cfg.gains
    if method in ("composite", "tracking"):
        network = network or build_network(cfg)
        theta0 = initial_weights(cfg, network) if theta0 is None else theta0
        if method == "composite":
            return composite_controller(plant, reference, network, theta0, alpha1=g.alpha1, alpha2=g.alpha2,
                                        alpha3=g.alpha3, k_r=g.k_r, k_f=g.k_f, k_theta=g.k_theta, gamma0=g.gamma0,
                                        beta0=g.beta0, kappa0=g.kappa0, gamma_min=g.gamma_min,
                                        gamma_max=g.gamma_max_value, theta_bar=g.theta_bar, proj_eps=g.proj_eps)
        return tracking_controller(plant, reference, network, theta0, alpha1=g.alpha1, k_r=g.k_r,
                                   k_theta=g.k_theta, gamma0=g.gamma0, theta_bar=g.theta_bar, proj_eps=g.proj_eps)
    if method == "observer":
        return ObserverBasedController(plant, reference, g.alpha1, g.k_r, g.alpha2, g.k_f)
    if method == "pd":
        return FeedbackController(plant, reference, g.alpha1, g.k_r)
    if method == "mpc":
        from ..controllers.nmpc import NMPC

        return NMPC(plant, reference, cfg.mpc, alpha1=g.alpha1)
    raise SettingsError("methods", f"unknown method {method!r}")
