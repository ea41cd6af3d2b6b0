"""Jacobian checks shared by every architecture's tests (MLP, ResNet, …)."""
import numpy as np


def assert_matches_complex_step(net, reference_forward, x, theta, columns=150, seed=0):
    """Φ' against the complex-step derivative of an independent ``reference_forward(x, θ)``."""
    J = net.jacobian(x, theta)
    assert J.shape == (net.output_size, net.num_params)
    h = 1e-30
    rng = np.random.default_rng(seed)
    for i in rng.choice(net.num_params, size=min(net.num_params, columns), replace=False):
        th = theta.astype(complex)
        th[i] += 1j * h
        np.testing.assert_allclose(J[:, i], reference_forward(x, th).imag / h, rtol=1e-10, atol=1e-12)


def assert_matches_finite_differences(net, x, theta, eps=1e-6):
    """Φ' against central finite differences of ``net.forward``, every column."""
    J = net.jacobian(x, theta)
    for i in range(net.num_params):
        d = np.zeros(net.num_params)
        d[i] = eps
        fd = (net.forward(x, theta + d) - net.forward(x, theta - d)) / (2 * eps)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-5, atol=1e-7)


def assert_forward_matches_reference(net, reference_forward, seed, tol):
    """``forward``, ``forward_and_jacobian`` and ``forward_batch`` all equal ``reference_forward(x, θ)``
    at a seeded random θ (the network's own initializer) and x ~ N(0, 1)."""
    rng = np.random.default_rng(seed)
    theta = net.init_params(rng)
    x = rng.normal(size=net.input_size)
    ref = reference_forward(x, theta)
    np.testing.assert_allclose(net.forward(x, theta), ref, rtol=tol, atol=tol)
    y, _ = net.forward_and_jacobian(x, theta)
    np.testing.assert_allclose(y, ref, rtol=tol, atol=tol)
    np.testing.assert_allclose(net.forward_batch(np.stack([x, x]), theta)[1], ref, rtol=tol, atol=tol)


def random_point(net, seed, bound):
    """A seeded random ``(x, θ)``: θ from the network's initializer, x ~ U(−bound, bound)."""
    rng = np.random.default_rng(seed)
    theta = net.init_params(rng)
    return rng.uniform(-bound, bound, size=net.input_size), theta
