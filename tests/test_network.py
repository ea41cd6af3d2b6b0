"""Φ and Φ' of the MLP: layout, finite differences, and an independent complex-step derivative."""
import numpy as np
import pytest
from hypothesis import given, strategies as st
from jacobian_checks import (assert_forward_matches_reference, assert_matches_complex_step,
                             assert_matches_finite_differences, random_point)

from lbdnn import MLP


def reference_forward(sigma, theta, n_in, n_out, k, L, act):
    """Independent implementation straight from SPEC §2 (works with complex θ)."""
    acts = {"tanh": np.tanh, "sigmoid": lambda z: 1 / (1 + np.exp(-z)), "swish": lambda z: z / (1 + np.exp(-z))}
    shapes = [(n_in + 1, L)] + [(L + 1, L)] * (k - 1) + [(L + 1, n_out)]
    Vs, off = [], 0
    for r, c in shapes:
        # vec stacks columns: V[a, b] = theta[off + b*r + a]
        V = np.empty((r, c), dtype=theta.dtype)
        for b in range(c):
            for a in range(r):
                V[a, b] = theta[off + b * r + a]
        Vs.append(V)
        off += r * c
    assert off == theta.size
    h = np.concatenate([sigma, [1.0]]).astype(theta.dtype)
    out = Vs[0].T @ h
    for V in Vs[1:]:
        out = V.T @ np.concatenate([acts[act](out), [1.0]])
    return out


@pytest.mark.parametrize("n,k,L,p", [(2, 5, 5, 157), (6, 5, 5, 221), (2, 10, 10, 1062)])
def test_num_params_matches_spec(n, k, L, p):
    assert MLP(2 * n, n, k, L).num_params == p


CASES = [(2, 1, 3, "tanh"), (2, 3, 3, "sigmoid"), (2, 5, 5, "tanh"), (3, 4, 2, "swish"), (6, 5, 5, "tanh"),
         (2, 10, 10, "tanh"), (2, 10, 10, "swish"), (2, 5, 10, "sigmoid")]


@pytest.mark.parametrize("n,k,L,act", CASES)
def test_forward_matches_independent_reference(n, k, L, act):
    net = MLP(2 * n, n, k, L, act)
    assert_forward_matches_reference(net, lambda s, th: reference_forward(s, th, 2 * n, n, k, L, act),
                                     seed=k * 100 + L, tol=1e-13)


@pytest.mark.parametrize("n,k,L,act", CASES)
def test_jacobian_matches_complex_step(n, k, L, act):
    """Complex-step differentiation of the independent reference: exact to rounding, no step-size error."""
    net = MLP(2 * n, n, k, L, act)
    x, theta = random_point(net, seed=7 + k + L, bound=1.0)
    assert_matches_complex_step(net, lambda s, th: reference_forward(s, th, 2 * n, n, k, L, act), x, theta)


@given(seed=st.integers(0, 2**31 - 1), act=st.sampled_from(["tanh", "sigmoid", "swish"]),
       k=st.integers(1, 4), L=st.integers(1, 6))
def test_jacobian_matches_finite_differences(seed, act, k, L):
    net = MLP(4, 2, k, L, act)
    x, theta = random_point(net, seed, bound=2.0)
    assert_matches_finite_differences(net, x, theta)


def test_init_is_seeded_uniform():
    net = MLP(4, 2, 5, 5)
    a = net.init_params(np.random.default_rng(3))
    b = net.init_params(np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert a.min() >= -0.5 and a.max() < 0.5


def test_bad_shapes_are_named():
    net = MLP(4, 2, 2, 3)
    with pytest.raises(ValueError, match=r"input must have shape \(4,\)"):
        net.forward(np.zeros(3), np.zeros(net.num_params))
    with pytest.raises(ValueError, match="theta must have shape"):
        net.jacobian(np.zeros(4), np.zeros(5))
    # the batch checks θ too: a short θ was read past its end by the kernel
    with pytest.raises(ValueError, match=rf"MLP: theta must have shape \({net.num_params},\), got \(5,\)"):
        net.forward_batch(np.zeros((3, 4)), np.zeros(5))
    with pytest.raises(ValueError, match=r"inputs must have shape \(N, 4\), got \(2, 3, 4\)"):
        net.forward_batch(np.zeros((2, 3, 4)), np.zeros(net.num_params))
    with pytest.raises(ValueError, match="activation"):
        MLP(4, 2, 2, 3, "relu")
    with pytest.raises(ValueError, match="neurons"):
        MLP(4, 2, 2, 0)


def test_a_network_too_large_for_memory_is_named():
    """ResNet(4, 2, 10⁹, 10⁹) had the process killed for memory; MLP(4, 2, 10⁶, 10⁶) raised a bare MemoryError."""
    from lbdnn.network_resnet import ResNet

    with pytest.raises(ValueError, match=r"ResNet: .*blocks = 1000000000, width = 1000000000 make p = 1e\+27"):
        ResNet(4, 2, 10 ** 9, 10 ** 9)
    with pytest.raises(ValueError, match=r"MLP: .*hidden_layers = 1000000000, neurons = 1 make p = 2e\+09 weights"):
        MLP(4, 2, 10 ** 9, 1)
