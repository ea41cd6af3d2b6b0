"""The analytic Φ' of every architecture against automatic differentiation (CasADi always, torch / jax where
installed), the AutodiffNetwork adapter as a drop-in in a closed loop, and the backend errors."""
import copy
import dataclasses
import functools
import pickle
import sys
import types

import numpy as np
import pytest
from hypothesis import given, strategies as st

from lbdnn import autodiff
from lbdnn.autodiff import (AutodiffNetwork, BackendUnavailableError, autodiff_jacobian, available_backends,
                            casadi_jacobian)
from lbdnn.experiments import preset
from lbdnn.experiments import common, registry
from lbdnn.network import ACTIVATIONS, MLP, Network
from lbdnn.network_resnet import ResNet
from lbdnn.simulator import simulate

ARCHS = {"mlp": MLP, "resnet": ResNet}


@functools.lru_cache(maxsize=None)
def cached(arch, n_in, n_out, k, L, act):
    """The network and its CasADi Jacobian, built once per architecture."""
    net = ARCHS[arch](n_in, n_out, k, L, act)
    return net, casadi_jacobian(net)


def assert_jacobians_agree(net, jac, x, theta):
    """Φ' of ``forward_and_jacobian`` equals the autodiff one, and both Φ equal the forward pass."""
    y, J = net.forward_and_jacobian(x, theta)
    y_ad, J_ad = jac(x, theta)
    assert J_ad.shape == J.shape == (net.output_size, net.num_params)
    assert J_ad.dtype == np.float64
    scale = max(1.0, float(np.abs(J_ad).max()))
    np.testing.assert_allclose(J, J_ad, rtol=1e-10, atol=1e-12 * scale)
    y_fwd = net.forward(x, theta)
    np.testing.assert_allclose(y, y_fwd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(y_ad, y_fwd, rtol=1e-12, atol=1e-12)


architecture = dict(seed=st.integers(0, 2**31 - 1), n_in=st.integers(1, 4), n_out=st.integers(1, 3),
                    k=st.integers(1, 5), L=st.integers(1, 8), act=st.sampled_from(sorted(ACTIVATIONS)))


def _point(net, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-3, 3, size=net.input_size), net.init_params(rng, -1.0, 1.0)


@given(**architecture)
def test_mlp_jacobian_matches_casadi_autodiff(seed, n_in, n_out, k, L, act):
    net, jac = cached("mlp", n_in, n_out, k, L, act)
    assert_jacobians_agree(net, jac, *_point(net, seed))


@given(**architecture)
def test_resnet_jacobian_matches_casadi_autodiff(seed, n_in, n_out, k, L, act):
    net, jac = cached("resnet", n_in, n_out, k, L, act)
    assert_jacobians_agree(net, jac, *_point(net, seed))


@pytest.mark.parametrize("k,L,p", [(5, 5, 157), (10, 10, 1062)])
def test_two_link_network_matches_casadi_autodiff(k, L, p):
    """The two-link network as the experiments build it: σ = [x, ẋ] (2n = 4 inputs), n = 2 outputs."""
    cfg = preset("two-link", "paper")
    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, hidden_layers=k, neurons=L))
    net = common.build_network(cfg)
    assert (net.input_size, net.output_size, net.num_params) == (4, 2, p)
    jac = casadi_jacobian(net)
    rng = np.random.default_rng(p)
    for _ in range(3):
        assert_jacobians_agree(net, jac, rng.uniform(-2, 2, size=4), common.initial_weights(cfg, net) + 0.1 *
                               rng.normal(size=p))


@pytest.mark.parametrize("backend", available_backends())
@pytest.mark.parametrize("arch", [("mlp", 4, 2, 3, 4, "tanh"), ("mlp", 3, 2, 2, 3, "swish"),
                                  ("resnet", 4, 2, 2, 3, "sigmoid"), ("resnet", 2, 3, 3, 2, "swish")],
                         ids=lambda a: "-".join(map(str, a)))
def test_every_installed_backend_agrees(backend, arch):
    """casadi always; torch and jax too where installed (the list is what this machine can run)."""
    net = ARCHS[arch[0]](*arch[1:])
    jac = autodiff_jacobian(net, backend)
    rng = np.random.default_rng(3)
    x, theta = rng.uniform(-2, 2, size=net.input_size), net.init_params(rng)
    assert_jacobians_agree(net, jac, x, theta)
    for out in (np.empty((net.output_size, net.num_params)), np.empty((net.output_size, net.num_params), order="F")):
        y, J = jac(x, theta, out)
        assert J is out
        np.testing.assert_allclose(out, jac(x, theta)[1], rtol=0, atol=0)


def test_casadi_jacobian_checks_shapes():
    jac = casadi_jacobian(MLP(4, 2, 2, 3))
    with pytest.raises(ValueError, match=r"input must have shape \(4,\)"):
        jac(np.zeros(3), np.zeros(MLP(4, 2, 2, 3).num_params))
    with pytest.raises(ValueError, match="theta must have shape"):
        jac(np.zeros(4), np.zeros(5))


def test_returned_arrays_are_not_reused_buffers():
    net, jac = cached("mlp", 4, 2, 2, 3, "tanh")
    rng = np.random.default_rng(0)
    y1, J1 = jac(rng.normal(size=4), net.init_params(rng))
    keep = (y1.copy(), J1.copy())
    jac(rng.normal(size=4), net.init_params(rng))
    np.testing.assert_array_equal(y1, keep[0])
    np.testing.assert_array_equal(J1, keep[1])


# ----------------------------------------------------------------------------- the adapter

def test_autodiff_network_is_a_drop_in_network():
    net = ResNet(4, 2, 2, 3, "swish")
    ad = AutodiffNetwork(net)
    assert isinstance(ad, Network) and ad.backend == "casadi" and ad.network is net
    assert (ad.input_size, ad.output_size, ad.num_params, ad.shapes, ad.blocks) == \
        (net.input_size, net.output_size, net.num_params, net.shapes, net.blocks)
    assert ad.describe() == {**net.describe(), "jacobian": "autodiff (casadi)"}
    rng = np.random.default_rng(1)
    theta, x = ad.init_params(np.random.default_rng(5)), rng.normal(size=4)
    np.testing.assert_array_equal(theta, net.init_params(np.random.default_rng(5)))
    np.testing.assert_array_equal(ad.forward(x, theta), net.forward(x, theta))
    np.testing.assert_array_equal(ad.forward_batch(np.stack([x, x]), theta), net.forward_batch(np.stack([x, x]), theta))
    y, J = ad.forward_and_jacobian(x, theta)
    y0, J0 = net.forward_and_jacobian(x, theta)
    np.testing.assert_allclose(J, J0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ad.jacobian(x, theta), J0, rtol=1e-10, atol=1e-12)
    out = np.empty_like(J0)
    assert ad.forward_and_jacobian(x, theta, out=out)[1] is out
    with pytest.raises(AttributeError):
        ad.no_such_attribute
    for clone in (copy.deepcopy(ad), pickle.loads(pickle.dumps(ad))):
        assert clone.backend == "casadi" and clone.num_params == net.num_params
        np.testing.assert_array_equal(clone.forward_and_jacobian(x, theta)[1], J)
    assert AutodiffNetwork(ad).network is net       # wrapping twice does not nest


def test_closed_loop_with_autodiff_jacobian_equals_analytic():
    """0.5 s of the composite law on the two-link: the same log with the autodiff Φ' as with the analytic one."""
    cfg = preset("two-link", "paper")
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, duration=0.5),
                              network=dataclasses.replace(cfg.network, hidden_layers=3, neurons=4))
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    results = []
    for network in (common.build_network(cfg), AutodiffNetwork(common.build_network(cfg), "casadi")):
        ctrl = common.build_controller(cfg, "composite", plant, ref, network=network)
        res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, common.sim_options(cfg, ref))
        results.append((res, ctrl.theta.copy(), ctrl.adaptation.gain.Gamma.copy()))
    (a, th_a, G_a), (b, th_b, G_b) = results
    assert len(a.t) == 50 and not np.allclose(th_a, common.initial_weights(cfg, common.build_network(cfg)))
    for name in ("x", "xd", "u", "f_est", "final_state"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-9, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(th_b, th_a, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(G_b, G_a, rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- backends and errors

def test_unknown_backend_is_a_value_error():
    net = MLP(4, 2, 1, 2)
    for bad in ("tensorflow", "CasADi", None):
        with pytest.raises(ValueError, match=r"unknown autodiff backend .*'casadi', 'torch', 'jax'"):
            autodiff_jacobian(net, bad)
        with pytest.raises(ValueError, match="unknown autodiff backend"):
            AutodiffNetwork(net, bad)


def test_unsupported_architecture_is_named():
    class Linear(Network):
        input_size, output_size, num_params = 2, 1, 3

        def forward(self, x, theta):
            return np.array([theta[:2] @ x + theta[2]])

        def forward_and_jacobian(self, x, theta, out=None):
            return self.forward(x, theta), np.append(x, 1.0)[None, :]

    with pytest.raises(TypeError, match="MLP and ResNet.*Linear"):
        casadi_jacobian(Linear())


@pytest.mark.parametrize("backend", ["torch", "jax"])
def test_missing_optional_backend_has_a_clear_error(monkeypatch, backend):
    """Whether or not torch / jax is installed here: make its import fail and check the message."""
    monkeypatch.setitem(sys.modules, backend, None)          # `import <backend>` now raises ImportError
    net = MLP(4, 2, 1, 2)
    builder = {"torch": autodiff.torch_jacobian, "jax": autodiff.jax_jacobian}[backend]
    for call in (lambda: builder(net), lambda: autodiff_jacobian(net, backend), lambda: AutodiffNetwork(net, backend)):
        message = rf"optional package '{backend}'.*pip install {backend}"
        with pytest.raises(BackendUnavailableError, match=message) as ei:
            call()
        assert isinstance(ei.value, ImportError)
        assert isinstance(ei.value.__cause__, ImportError)
    assert backend not in available_backends()
    assert "casadi" in available_backends()


def test_available_backends_lists_what_imports(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)
    monkeypatch.setitem(sys.modules, "jax", types.ModuleType("jax"))      # importable (a stand-in)
    assert available_backends() == ["casadi", "jax"]
    monkeypatch.setitem(sys.modules, "jax", None)
    assert available_backends() == ["casadi"]
