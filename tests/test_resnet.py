"""The residual network: Φ against an independent implementation, Φ' by finite differences and by
complex-step differentiation, and closed-loop control of the two-link through `lbdnn run`."""
import json

import numpy as np
import pytest
from hypothesis import given, strategies as st
from jacobian_checks import (assert_forward_matches_reference, assert_matches_complex_step,
                             assert_matches_finite_differences, random_point)

from lbdnn.cli import main
from lbdnn.errors import SettingsError
from lbdnn.experiments import from_dict
from lbdnn.experiments.common import build_network
from lbdnn.network import Network
from lbdnn.network_resnet import ResNet

ACTS = {"tanh": np.tanh, "sigmoid": lambda z: 1 / (1 + np.exp(-z)), "swish": lambda z: z / (1 + np.exp(-z))}


def reference_forward(sigma, theta, n_in, n_out, k, L, act):
    """Independent implementation from the module docstring, element by element (works with complex θ)."""
    shapes = [(n_in + 1, L)] + [(L + 1, L)] * k + [(L + 1, n_out)]
    Ws, off = [], 0
    for r, c in shapes:
        W = np.empty((r, c), dtype=theta.dtype)
        for b in range(c):           # vec stacks columns: W[a, b] = θ[off + b·r + a]
            for a in range(r):
                W[a, b] = theta[off + b * r + a]
        Ws.append(W)
        off += r * c
    assert off == theta.size
    s = ACTS[act]
    h = Ws[0].T @ np.concatenate([sigma, [1.0]]).astype(theta.dtype)
    for V in Ws[1:-1]:
        h = h + V.T @ np.concatenate([s(h), [1.0]])
    return Ws[-1].T @ np.concatenate([s(h), [1.0]])


def test_is_a_network_with_the_stated_parameter_count():
    net = ResNet(4, 2, 5, 5)
    assert isinstance(net, Network)
    assert net.num_params == 5 * 5 + 5 * 6 * 5 + 6 * 2 == 187


CASES = [(2, 1, 3, "tanh"), (2, 3, 3, "sigmoid"), (2, 5, 5, "tanh"), (3, 4, 2, "swish"), (6, 5, 5, "tanh"),
         (2, 10, 10, "swish")]


@pytest.mark.parametrize("n,k,L,act", CASES)
def test_forward_matches_independent_reference(n, k, L, act):
    net = ResNet(2 * n, n, k, L, act)
    assert_forward_matches_reference(net, lambda s, th: reference_forward(s, th, 2 * n, n, k, L, act),
                                     seed=k * 100 + L, tol=1e-12)


@pytest.mark.parametrize("n,k,L,act", CASES)
def test_jacobian_matches_complex_step(n, k, L, act):
    """Complex-step derivative of the independent reference: exact to rounding, no step-size error."""
    net = ResNet(2 * n, n, k, L, act)
    x, theta = random_point(net, seed=7 + k + L, bound=1.0)
    assert_matches_complex_step(net, lambda s, th: reference_forward(s, th, 2 * n, n, k, L, act), x, theta)


@given(seed=st.integers(0, 2**31 - 1), act=st.sampled_from(["tanh", "sigmoid", "swish"]),
       k=st.integers(1, 4), L=st.integers(1, 6))
def test_jacobian_matches_finite_differences(seed, act, k, L):
    net = ResNet(4, 2, k, L, act)
    x, theta = random_point(net, seed, bound=2.0)
    assert_matches_finite_differences(net, x, theta)


def test_out_buffers_of_any_layout_are_filled():
    net = ResNet(4, 2, 3, 4)
    rng = np.random.default_rng(0)
    theta, x = net.init_params(rng), rng.normal(size=4)
    _, J = net.forward_and_jacobian(x, theta)
    for out in (np.empty((2, net.num_params)), np.empty((2, net.num_params), order="F")):
        _, J2 = net.forward_and_jacobian(x, theta, out=out)
        assert J2 is out
        np.testing.assert_array_equal(out, J)


def test_bad_shapes_are_named():
    net = ResNet(4, 2, 2, 3)
    with pytest.raises(ValueError, match=r"input must have shape \(4,\)"):
        net.forward(np.zeros(3), np.zeros(net.num_params))
    with pytest.raises(ValueError, match="theta must have shape"):
        net.jacobian(np.zeros(4), np.zeros(5))
    with pytest.raises(ValueError, match="activation"):
        ResNet(4, 2, 2, 3, "relu")
    with pytest.raises(ValueError, match="width"):
        ResNet(4, 2, 2, 0)


def test_architecture_setting_selects_the_network():
    assert isinstance(build_network(from_dict({"network": {"architecture": "resnet"}})), ResNet)
    assert type(build_network(from_dict({}))).__name__ == "MLP"
    with pytest.raises(SettingsError, match="network.architecture"):
        from_dict({"network": {"architecture": "resnt"}})


def test_resnet_controls_the_two_link(tmp_path):
    """`lbdnn run` with [network] architecture = "resnet": the composite law tracks better than PD."""
    cfg = tmp_path / "resnet.toml"
    cfg.write_text('experiment = "two-link"\nmethods = ["composite", "pd"]\n[sim]\nduration = 20.0\n'
                   '[network]\narchitecture = "resnet"\n')
    out = tmp_path / "o"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["config"]["network"]["architecture"] == "resnet"
    comp, pd = m["methods"]["composite"], m["methods"]["pd"]
    assert not comp["diverged"]
    assert comp["e_rms_deg"] < pd["e_rms_deg"], (comp["e_rms_deg"], pd["e_rms_deg"])
