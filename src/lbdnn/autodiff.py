"""Jacobians ``Φ' = ∂Φ/∂θ`` of the networks by automatic differentiation.

What it is for
--------------
:mod:`lbdnn.network` and :mod:`lbdnn.network_resnet` differentiate Φ by hand (the block structure
of eq. (Phiprime_j)).  This module differentiates the *same* networks mechanically, from a separate
transcription of their forward passes, so that

* the analytic Jacobian has an independent check (``tests/test_autodiff.py``), and
* a controller can run with an autodiff Jacobian (:class:`AutodiffNetwork`) — ``lbdnn bench``
  times "the same controller step with an autodiff Jacobian" against the analytic one.

Nothing here touches the analytic code: the forward passes are re-implemented per backend, and the
only thing taken from the numpy classes is the θ layout, read off ``net.weights`` applied to the
index vector ``[0, 1, …, p−1]`` (whatever order ``weights`` uses is, by construction, the order here;
the analytic Jacobian writes its columns with its own block views, so a layout mismatch between the
two shows up as a Jacobian mismatch).  Supported: :class:`~lbdnn.network.MLP` and
:class:`~lbdnn.network_resnet.ResNet`, every activation of ``ACTIVATIONS`` (tanh, sigmoid, swish).

Backends
--------
``"casadi"``
    Always available (CasADi is a dependency).  The forward pass is built symbolically with
    ``casadi.SX``, ``casadi.jacobian(Φ, θ)`` is taken, and a ``casadi.Function`` evaluates both
    through a preallocated buffer (no DM conversion per call).  Building and differentiating the
    expression graph costs once per network (milliseconds for 5×5, well under a second for 10×10);
    keep the returned callable (or one :class:`AutodiffNetwork`) rather than rebuilding it per step.
``"torch"``
    ``torch.func.jacrev`` of a float64 torch transcription.  Optional: ``pip install torch``.
``"jax"``
    ``jax.jit(jax.jacrev(...))`` of a float64 jax transcription; compiled on the first call per
    network.  Optional: ``pip install jax``.  JAX computes in float32 unless ``jax_enable_x64`` is
    set, so :func:`jax_jacobian` sets it (a process-wide JAX setting).

torch and jax are imported only when their backend is asked for, and are not dependencies of
lbdnn; a missing one raises :class:`BackendUnavailableError` (an :class:`ImportError`) naming the
package and how to install it.  :func:`available_backends` lists what can run here.

Every backend returns ``(Φ, Φ')`` as float64 numpy arrays of shapes ``(n,)`` and ``(n, p)``, the same
as ``Network.forward_and_jacobian``.  The callables are not thread-safe (the CasADi one reuses its
buffers); build one per thread.
"""
from __future__ import annotations

import importlib

import numpy as np

from .network import ACTIVATIONS, MLP, Network
from .network_resnet import ResNet

__all__ = ["BACKENDS", "AutodiffNetwork", "BackendUnavailableError", "autodiff_jacobian", "available_backends",
           "casadi_jacobian", "jax_jacobian", "torch_jacobian"]

#: Backend name → the Python package it needs.
BACKENDS = {"casadi": "casadi", "torch": "torch", "jax": "jax"}


class BackendUnavailableError(ImportError):
    """An optional autodiff backend (torch, jax) is not installed."""


def _import_optional(package: str, backend: str):
    try:
        return importlib.import_module(package)
    except ImportError as exc:
        raise BackendUnavailableError(
            f"the {backend!r} autodiff backend needs the optional package {package!r}, which is not installed "
            f"(pip install {package}); it is not a dependency of lbdnn — the 'casadi' backend is always available"
        ) from exc


def available_backends() -> list[str]:
    """The backends that can run here: ``"casadi"`` always, ``"torch"`` / ``"jax"`` when importable."""
    out = []
    for name, package in BACKENDS.items():
        try:
            importlib.import_module(package)
        except ImportError:
            continue
        out.append(name)
    return out


# ----------------------------------------------------------------------------- architecture description

def _spec(net: Network):
    """``(kind, index matrices of the layers, activation)`` of a supported network.

    The index matrices are ``net.weights(arange(p))``: entry ``[a, b]`` of layer ``j`` is the position in
    θ of ``V_j[a, b]`` — the layout exactly as the numpy class reads it.
    """
    if isinstance(net, AutodiffNetwork):
        net = net.network
    if isinstance(net, MLP):
        kind = "mlp"
    elif isinstance(net, ResNet):
        kind = "resnet"
    else:
        raise TypeError(f"autodiff Jacobians support MLP and ResNet networks, got {type(net).__name__}")
    if net.activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {net.activation!r}")
    p = net.num_params
    idx = [np.asarray(W).astype(np.int64) for W in net.weights(np.arange(p, dtype=float))]
    if sorted(np.concatenate([i.ravel() for i in idx]).tolist()) != list(range(p)):
        raise ValueError(f"{type(net).__name__}.weights does not use every parameter exactly once")
    return kind, idx, net.activation


def _forward(kind, Ws, x, act, aug, mv):
    """Φ(x, θ) written once for every backend.

    ``Ws`` are the layer matrices (rows include the bias row), ``act`` the activation,
    ``aug(h) = [h; 1]`` and ``mv(W, h) = Wᵀ h``.
    """
    if kind == "mlp":                      # Φ_0 = V_0ᵀ[x; 1],  Φ_j = V_jᵀ[ς(Φ_{j−1}); 1]
        h = mv(Ws[0], aug(x))
        for W in Ws[1:]:
            h = mv(W, aug(act(h)))
        return h
    h = mv(Ws[0], aug(x))                  # ResNet: h_0 = W_inᵀ[x; 1]
    for V in Ws[1:-1]:                     # h_j = h_{j−1} + V_jᵀ[ς(h_{j−1}); 1]
        h = h + mv(V, aug(act(h)))
    return mv(Ws[-1], aug(act(h)))         # Φ = W_outᵀ[ς(h_k); 1]


def _check_args(net, x, theta):
    x = np.ascontiguousarray(x, dtype=np.float64)
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    if x.shape != (net.input_size,):
        raise ValueError(f"{type(net).__name__}: input must have shape ({net.input_size},), got {x.shape}")
    if theta.shape != (net.num_params,):
        raise ValueError(f"{type(net).__name__}: theta must have shape ({net.num_params},), got {theta.shape}")
    return x, theta


def _deliver(J, out):
    if out is None:
        return J
    out[...] = J
    return out


# ----------------------------------------------------------------------------- CasADi

def casadi_jacobian(net: Network):
    """``f(x, θ, out=None) → (Φ, Φ')`` by CasADi AD of a symbolic (``SX``) transcription of ``net``.

    The function is built once here; each call evaluates it into preallocated buffers (``out``, an
    optional ``(n, p)`` array, receives Φ' and is returned).
    """
    import casadi as ca

    kind, idx, activation = _spec(net)
    n_in, n, p = net.input_size, net.output_size, net.num_params
    x = ca.SX.sym("x", n_in)
    theta = ca.SX.sym("theta", p)
    Ws = [ca.reshape(theta[i.ravel(order="F").tolist()], i.shape[0], i.shape[1]) for i in idx]

    def act(z):
        sig = 0.5 * (1.0 + ca.tanh(0.5 * z))            # logistic, overflow-free
        return {"tanh": ca.tanh(z), "sigmoid": sig, "swish": z * sig}[activation]

    phi = _forward(kind, Ws, x, act, aug=lambda h: ca.vertcat(h, 1.0), mv=lambda W, h: ca.mtimes(W.T, h))
    jac = ca.densify(ca.jacobian(phi, theta))
    # Φ'ᵀ (p × n) in CasADi's column-major storage is Φ' (n × p) in numpy's C order.
    fun = ca.Function(f"jac_{kind}", [x, theta], [ca.densify(phi), jac.T])
    buf, evaluate = fun.buffer()
    xb, thb = np.empty(n_in), np.empty(p)
    yb, Jb = np.empty(n), np.empty((n, p))
    buf.set_arg(0, memoryview(xb))
    buf.set_arg(1, memoryview(thb))
    buf.set_res(0, memoryview(yb))

    def jacobian(x, theta, out=None):
        x, theta = _check_args(net, x, theta)
        xb[...] = x
        thb[...] = theta
        direct = out is not None and out.shape == (n, p) and out.dtype == np.float64 and out.flags.c_contiguous
        J = out if direct else Jb
        buf.set_res(1, memoryview(J))
        evaluate()
        if direct:
            return yb.copy(), out
        if out is not None:
            out[...] = Jb
            return yb.copy(), out
        return yb.copy(), Jb.copy()

    jacobian.function = fun
    return jacobian


# ----------------------------------------------------------------------------- torch

def torch_jacobian(net: Network):
    """``f(x, θ, out=None) → (Φ, Φ')`` by ``torch.func.jacrev`` (reverse mode, float64).

    Needs the optional package torch (``pip install torch``).
    """
    torch = _import_optional("torch", "torch")
    from torch.func import jacrev

    kind, idx, activation = _spec(net)
    idx_t = [torch.as_tensor(i) for i in idx]
    acts = {"tanh": torch.tanh, "sigmoid": torch.sigmoid, "swish": lambda z: z * torch.sigmoid(z)}
    one = torch.ones(1, dtype=torch.float64)

    def phi(theta, x):
        y = _forward(kind, [theta[i] for i in idx_t], x, acts[activation],
                     aug=lambda h: torch.cat((h, one)), mv=lambda W, h: h @ W)
        return y, y

    jac = jacrev(phi, argnums=0, has_aux=True)

    def jacobian(x, theta, out=None):
        x, theta = _check_args(net, x, theta)
        J, y = jac(torch.from_numpy(theta), torch.from_numpy(x))
        return y.numpy().copy(), _deliver(J.numpy().copy(), out)

    return jacobian


# ----------------------------------------------------------------------------- jax

def jax_jacobian(net: Network):
    """``f(x, θ, out=None) → (Φ, Φ')`` by ``jax.jit(jax.jacrev(...))`` (float64; compiled on the first call).

    Needs the optional package jax (``pip install jax``); turns on JAX's process-wide ``jax_enable_x64``.
    """
    jax = _import_optional("jax", "jax")
    jax.config.update("jax_enable_x64", True)
    jnp = jax.numpy

    kind, idx, activation = _spec(net)
    idx_j = [jnp.asarray(i) for i in idx]
    acts = {"tanh": jnp.tanh, "sigmoid": jax.nn.sigmoid, "swish": lambda z: z * jax.nn.sigmoid(z)}

    def phi(theta, x):
        y = _forward(kind, [theta[i] for i in idx_j], x, acts[activation],
                     aug=lambda h: jnp.concatenate((h, jnp.ones(1, dtype=h.dtype))), mv=lambda W, h: h @ W)
        return y, y

    jac = jax.jit(jax.jacrev(phi, argnums=0, has_aux=True))

    def jacobian(x, theta, out=None):
        x, theta = _check_args(net, x, theta)
        J, y = jac(theta, x)
        return np.array(y, dtype=np.float64), _deliver(np.array(J, dtype=np.float64), out)

    return jacobian


# ----------------------------------------------------------------------------- dispatch and adapter

_BUILDERS = {"casadi": casadi_jacobian, "torch": torch_jacobian, "jax": jax_jacobian}


def autodiff_jacobian(net: Network, backend: str = "casadi"):
    """The autodiff Jacobian callable ``f(x, θ, out=None) → (Φ, Φ')`` of ``net`` by ``backend``."""
    try:
        build = _BUILDERS[backend]
    except (KeyError, TypeError):
        raise ValueError(f"unknown autodiff backend {backend!r}; choose one of {list(_BUILDERS)}") from None
    return build(net)


class AutodiffNetwork(Network):
    """``net`` with its Jacobian computed by automatic differentiation — a drop-in for a controller.

    ``forward_and_jacobian(x, θ, out=None)`` (and ``jacobian``) use the ``backend``'s autodiff
    Jacobian; ``out`` is honoured as by the wrapped class (filled and returned).  Everything else
    (``forward``, ``forward_batch``, ``init_params``, ``num_params``, ``shapes``, …) is the wrapped
    network's own.  Example::

        ctrl = build_controller(cfg, "composite", plant, ref, network=AutodiffNetwork(build_network(cfg)))
    """

    def __init__(self, network: Network, backend: str = "casadi"):
        if isinstance(network, AutodiffNetwork):
            network = network.network
        self.network = network
        self.backend = backend
        self._jacobian = autodiff_jacobian(network, backend)

    def __getattr__(self, name):
        # Only reached for names not found normally: delegate to the wrapped network.
        try:
            network = self.__dict__["network"]
        except KeyError:
            raise AttributeError(name) from None
        return getattr(network, name)

    def __reduce__(self):        # the compiled callable is not picklable: rebuild it
        return (type(self), (self.network, self.backend))

    def __repr__(self):
        return f"AutodiffNetwork({self.network!r}, backend={self.backend!r})"

    def forward(self, x, theta):
        return self.network.forward(x, theta)

    def forward_batch(self, X, theta):
        return self.network.forward_batch(X, theta)

    def forward_and_jacobian(self, x, theta, out=None):
        return self._jacobian(x, theta, out)

    def weights(self, theta):
        return self.network.weights(theta)

    def init_params(self, rng, low=-0.5, high=0.5):
        return self.network.init_params(rng, low, high)

    def describe(self) -> dict:
        return {**self.network.describe(), "jacobian": f"autodiff ({self.backend})"}
