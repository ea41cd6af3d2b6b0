"""Building blocks shared by the experiments: plant, reference, network, controllers, data."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import ExperimentConfig
from ..controllers.feedback import check_theta0
from ..errors import SettingsError
from ..methods import get_method
from ..metrics import test_points as make_test_points
from ..architectures import NETWORKS
from ..network import Network
from ..noise import measurement_noise, noise_std
from ..simulator import FeedbackSchedule, SimulationOptions


def build_network(cfg: ExperimentConfig) -> Network:
    """The registered architecture ``cfg.network.architecture`` (:mod:`lbdnn.architectures`), ``2n`` inputs, ``n`` outputs."""
    net = cfg.network
    return NETWORKS[net.architecture](2 * cfg.n, cfg.n, net.hidden_layers, net.neurons, net.activation)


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
    try:
        return check_theta0(theta0, network.num_params, cfg.gains.theta_bar, "gains.")
    except SettingsError as exc:
        if cfg.network.theta0_file or exc.field != "gains.theta_bar":
            raise
        raise SettingsError(exc.field, f"{exc.message} (θ̂(0) is drawn from U(−r, r)^p with "
                            f"network.init_range = r = {r:g}: lower it, or raise gains.theta_bar)") from None


def test_set(cfg: ExperimentConfig, reference) -> np.ndarray:
    """The fixed test points: ``metrics.test_points_file``, else ``U(−w, w)^{2n}`` around ``x = 0`` or, for a
    ``reference`` with a ``center`` posture (a URDF arm's), around ``(center, ẋ = 0)``."""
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
    center = getattr(reference, "center", None)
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
    bad = ~(np.all(np.isfinite(xr), axis=1) & np.all(np.isfinite(vr), axis=1))
    if bad.any():                   # the noise is scaled by the reference's RMS: NaN noise would be blamed on x
        raise SettingsError("reference", f"x_d or ẋ_d is not finite at t = {t[np.argmax(bad)]:g} s (the "
                            "measurement noise is scaled by the reference's RMS over the run)")
    sp, sv = noise_std(xr, vr, snr)
    _, rng = seeds(cfg)
    return measurement_noise(rng, steps, cfg.n, sp, sv)


def sim_options(cfg: ExperimentConfig, reference, integrator=None) -> SimulationOptions:
    """The simulator's options for ``cfg``: timing, feedback loss, faults (seeded from ``cfg.seed``; spikes in
    noise units are scaled by the noise of ``reference``) and the settings as provenance for every saved log.
    ``integrator``: an engine that replaces ``sim.integrator`` (an experiment's own, e.g. MuJoCo for a URDF arm)."""
    from .._version import __version__

    s = cfg.sim
    fc = cfg.faults
    scale = fault_scale(cfg, reference) if (fc.spikes.active and fc.spikes.units == "std") else None
    return SimulationOptions(duration=s.duration, dt=s.dt, integrator=integrator or s.integrator, substeps=s.substeps,
                             engine=s.engine,
                             divergence_bound=s.divergence_bound, test_every=s.test_every,
                             feedback=FeedbackSchedule(tuple(tuple(iv) for iv in s.feedback_loss)),
                             faults=fc, fault_seed=fault_seed(cfg), fault_scale=scale,
                             metadata={"settings": cfg.to_dict(), "lbdnn_version": __version__})


def build_controller(cfg: ExperimentConfig, method: str, plant, reference, network=None, theta0=None):
    """A fresh controller for the registered ``method`` with the experiment's gains (:mod:`lbdnn.methods`);
    ``network`` and ``theta0`` default to the settings' DNN and θ̂(0)."""
    builder = get_method(method).build
    network = network or build_network(cfg)
    theta0 = initial_weights(cfg, network) if theta0 is None else theta0
    return builder(cfg, plant, reference, network, theta0)
