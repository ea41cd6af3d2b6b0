"""Controllers built on the common feedback law of the paper's eq. (control input):

    u = g⁺(x, ẋ) (ẍ_d − (α1 + k_r) r + (α1² − 1) e − w),   r = ė + α1 e

with ``w = Φ(X, θ̂)`` for the Lb-DNN methods, ``w = f̂`` for observer-based
disturbance rejection and ``w = 0`` for nonlinear PD.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..adaptation import (BallProjection, CompositeAdaptation, LeastSquaresGain, StateDerivativeObserver,
                          TrackingAdaptation)
from ..adaptation.composite import EulerCompositeAdaptation
from ..adaptation.diagnostics import ExcitationMonitor
from ..adaptation.least_squares import EulerGain, matvec
from ..errors import ControllerError, DivergenceError
from ..network import Network
from ..plants.base import Plant
from ..references import Reference
from ..jit import kernel
from ..adaptation.observer import observer_estimate
from .base import Controller, check_pinv_status, g_pinv_solve

#: The discretizations of the composite law (``gains.adaptation_step``): the Γ gain and θ̂ law of each.
ADAPTATION_STEPS = {"exact": (LeastSquaresGain, CompositeAdaptation), "euler": (EulerGain, EulerCompositeAdaptation)}


def _shaped(t, what: str, value, shape: tuple) -> np.ndarray:
    """``value`` as a contiguous float array of ``shape`` — the kernels below do not check their indices,
    so a reference or a ``g`` of another shape must stop here, named, not be read out of bounds."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape and value.flags.c_contiguous:
        return value                 # the traced functions' results: nothing to convert
    a = np.ascontiguousarray(value, dtype=float)
    if a.shape != shape:
        raise ControllerError(f"t = {t:g} s: {what} must have shape {shape}, got {a.shape}")
    return a


@kernel
def tracking_errors(x, xdot, x_d, xdot_d, alpha1, e, r):
    """``e = x − x_d`` and ``r = ė + α1 e`` into ``e``, ``r``."""
    for i in range(x.shape[0]):
        ei = x[i] - x_d[i]
        e[i] = ei
        r[i] = (xdot[i] - xdot_d[i]) + alpha1 * ei


@kernel
def control_input(xddot_d, e, r, w, alpha1, k_r, g, u, gu):
    """The control law (module docstring): ``v = ẍ_d − (α1 + k_r) r + (α1² − 1) e − w``, ``u = g⁺ v`` and
    ``g u`` into ``u``, ``gu``; returns :func:`~lbdnn.controllers.base.g_pinv_solve`'s status."""
    n = g.shape[0]
    v = np.empty(n)
    c_r = alpha1 + k_r
    c_e = alpha1 * alpha1 - 1.0
    for i in range(n):
        v[i] = xddot_d[i] - c_r * r[i] + c_e * e[i] - w[i]
    status = g_pinv_solve(g, v, u)
    matvec(g, u, gu)   # g u: the same kernel as report_applied's, so reporting the command back is bit for bit
    return status


@kernel
def closed_sample(x, xdot, xr, vr, ar, g, phi, has_net, has_obs, alpha1, k_r,
                  flags, r_f, r_hat, integral, r_tilde0, k_f, r_tilde, f_hat, e, r, gu, xdd_ref, E, u):
    """A sample with feedback, once the states have advanced to it: ``e``, ``r``, the observer's f̂, the
    compensation ``w`` (Φ for a network, else f̂ for an observer, else 0), ``E = f̂ − Φ`` when there are
    both, and the control law into ``u``; ``e``, ``r``, ``g u``, ``ẍ_d`` and ``E`` are the stored sample
    (:class:`Sample`).  ``phi`` is Φ(X, θ̂) (ignored without a network), ``flags`` … ``f_hat`` the observer's
    arrays (ignored without one).  Returns :func:`control_input`'s status."""
    n = e.shape[0]
    tracking_errors(x, xdot, xr, vr, alpha1, e, r)
    if has_obs:
        observer_estimate(r, flags, r_f, r_hat, integral, r_tilde0, k_f, r_tilde, f_hat)
    w = np.empty(n)
    for i in range(n):
        if has_net:
            w[i] = phi[i]
            if has_obs:
                E[i] = f_hat[i] - phi[i]
        elif has_obs:
            w[i] = f_hat[i]
        else:
            w[i] = 0.0
        xdd_ref[i] = ar[i]
    return control_input(ar, e, r, w, alpha1, k_r, g, u, gu)


@kernel
def open_loop_input(ar, phi, g, u):
    """The open-loop law without feedback, ``u = g⁺(x_d, ẋ_d) (ẍ_d − Φ(X_d, θ̂(t_loss)))`` (paper eq. (open
    loop control); ``phi`` = 0 without a network); returns :func:`~lbdnn.controllers.base.g_pinv_solve`'s status."""
    v = np.empty(ar.shape[0])
    for i in range(ar.shape[0]):
        v[i] = ar[i] - phi[i]
    return g_pinv_solve(g, v, u)


@dataclass
class Sample:
    """What a closed-loop sample leaves for the update of the controller's states at the next sample
    (the controller's arrays, written in place at every sample with feedback)."""

    e: np.ndarray
    """Tracking error ``e = x − x_d``."""
    r: np.ndarray
    """Filtered error ``r = ė + α1 e``."""
    gu: np.ndarray
    """``g u`` of the input held over the period (the applied one after :meth:`Controller.report_applied`)."""
    xdd_ref: np.ndarray
    """Desired acceleration ``ẍ_d``."""
    H: np.ndarray
    """Regressor ``Φ'(X, θ̂)`` (the Lb-DNN laws; 0 × 0 otherwise)."""
    E: np.ndarray
    """Prediction error ``E = f̂ − Φ`` (the composite law; unused otherwise)."""
    g: np.ndarray
    """``g(x, ẋ)``, for the ``g u`` of an applied input."""

    @classmethod
    def zeros(cls, n: int, m: int, p: int = 0) -> "Sample":
        z = np.zeros
        return cls(z(n), z(n), z(n), z(n), z((n, p) if p else (0, 0)), z(n), z((n, m)))


class PDController(Controller):
    """The nonlinear PD law, ``w = 0``; the observer-based and Lb-DNN controllers extend it with their
    compensation term ``w`` and internal states.

    ``plant`` provides ``g`` (and ``n``), ``reference`` the desired trajectory; ``alpha1`` is α1 in
    ``r = ė + α1 e`` and ``k_r`` the gain on ``r``.
    """

    method = "pd"
    #: the observer of f̂ (the observer-based and composite laws), None for PD and the tracking-error law
    observer: StateDerivativeObserver | None = None

    def __init__(self, plant: Plant, reference: Reference, alpha1: float, k_r: float):
        super().__init__(plant, reference)
        self.alpha1 = float(alpha1)
        self.k_r = float(k_r)
        self._pending = False   # previous sample was closed-loop: its data advance the states
        z = np.zeros(self.n)
        self._no_obs = (np.zeros(2, dtype=np.int64), z, z, z, z, 0.0, z, z)   # closed_sample's, without observer
        self._prev = Sample.zeros(self.n, plant.m, self._num_params())
        self._zero_phi = np.zeros(self.n)

    def _num_params(self) -> int:
        return 0

    def reset(self) -> None:
        super().reset()
        self._pending = False

    def errors(self, t, x, xdot):
        """``e, r`` and the reference ``(x_d, ẋ_d, ẍ_d)`` at ``t`` for the state ``x`` and its derivative ``xdot``."""
        xr, vr, ar = self._reference_at(t)
        e, r = np.empty(self.n), np.empty(self.n)
        tracking_errors(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(xdot, dtype=float), xr, vr,
                        self.alpha1, e, r)
        return e, r, xr, vr, ar

    def _reference_at(self, t):
        n = (self.n,)
        return tuple(_shaped(t, what, v, n) for what, v in zip(("x_d", "ẋ_d", "ẍ_d"), self.reference.at(t)))

    def _g_at(self, t, x, xdot):
        return _shaped(t, "g", self.plant.g(x, xdot), (self.n, self.plant.m))

    def _phi(self, X, H_out) -> np.ndarray:
        """Φ(X, θ̂), with Φ' into ``H_out`` (0 without a network)."""
        return self._zero_phi

    def _phi_open_loop(self, X) -> np.ndarray:
        """Φ(X_d, θ̂) of the open-loop law (0 without a network)."""
        return self._zero_phi

    def _advance(self, dt: float) -> None:
        """Step internal states over ``dt`` with the data stored at the previous sample."""

    def _closed_loop(self, t, dt, x, xdot):
        if self._pending and dt is not None:
            self._advance(dt)
        xr, vr, ar = self._reference_at(t)
        g = self._g_at(t, x, xdot)
        s = self._prev
        phi = self._phi(np.concatenate((x, xdot)), s.H)
        obs = self.observer.kernel_args() if self.observer is not None else self._no_obs
        u = np.empty(self.plant.m)
        status = closed_sample(x, xdot, xr, vr, ar, g, phi, self._num_params() > 0, self.observer is not None,
                               self.alpha1, self.k_r, *obs, s.e, s.r, s.gu, s.xdd_ref, s.E, u)
        check_pinv_status(status, g, t)
        s.g[:, :] = g
        self._pending = True
        return u

    def _open_loop(self, t):
        xr, vr, ar = self._reference_at(t)
        phi = self._phi_open_loop(np.concatenate((xr, vr)))
        g = self._g_at(t, xr, vr)
        u = np.empty(self.plant.m)
        check_pinv_status(open_loop_input(ar, phi, g, u), g, t)
        return u

    def _applied(self, u):
        # anti-windup: the stored sample's g u becomes g u_applied
        if self._pending:
            matvec(self._prev.g, np.ascontiguousarray(u, dtype=float), self._prev.gu)

    def _catch_up(self, dt):
        # The last sample with feedback advances the states over its own period before the outage (or the
        # run's end): the open-loop law runs on θ̂(t_loss), the final test-set error uses θ̂(T).
        if self._pending and dt is not None:
            self._advance(dt)
            self._pending = False

    def _on_lost(self, t):
        self._pending = False   # freeze: the outage's samples never advance the states


class ObserverBasedController(PDController):
    """Observer-based disturbance rejection (Han 2009): ``w = f̂`` from the observer.

    ``plant``, ``reference``, ``alpha1``, ``k_r``: as for :class:`PDController`; ``alpha2`` and ``k_f``:
    the state-derivative observer's gains α2 and k_f; ``observer_timing`` the sample whose ``r`` forms f̂
    (:data:`lbdnn.adaptation.observer.TIMINGS`).
    """

    method = "observer"
    has_model = True

    def __init__(self, plant, reference, alpha1, k_r, alpha2, k_f, observer_timing: str = "same-sample"):
        super().__init__(plant, reference, alpha1, k_r)
        self.observer = StateDerivativeObserver(plant.n, alpha1, alpha2, k_f, observer_timing)

    def reset(self):
        super().reset()
        self.observer.reset()

    def _advance(self, dt):
        s = self._prev
        self.observer.advance(dt, s.e, s.r, s.gu, s.xdd_ref)

    def f_estimate(self, X):
        """On-trajectory estimate of ``f``: the observer's ``f̂`` (independent of ``X``)."""
        return self.observer.f_hat.copy()


class LbDNNController(PDController):
    """Lb-DNN control with ``w = Φ(X, θ̂)`` and an adaptation law for θ̂.

    The composite law also needs the observer (for ``E = f̂ − Φ``); the
    tracking-error law does not.  ``excitation`` is an optional
    :class:`~lbdnn.adaptation.diagnostics.ExcitationMonitor`, fed the same ``Φ'`` and ``Δt`` as the
    adaptation at every closed-loop step; its held values join :meth:`diagnostics`.  It only
    observes: the control and adaptation are identical with or without it.
    
    ``plant``, ``reference``, ``alpha1``, ``k_r``: as for :class:`PDController`; ``network`` is Φ,
    ``adaptation`` the law that updates θ̂, ``observer`` the state-derivative observer (composite law),
    ``method`` the name in the results.
    """

    has_model = True

    def __init__(self, plant, reference, network: Network, adaptation, alpha1, k_r,
                 observer: StateDerivativeObserver | None = None, method: str = "lbdnn",
                 excitation: ExcitationMonitor | None = None):
        if network.input_size != 2 * plant.n or network.output_size != plant.n:
            raise ValueError(f"network maps {network.input_size} → {network.output_size}, "
                             f"the plant needs {2 * plant.n} → {plant.n}")
        self.network = network
        super().__init__(plant, reference, alpha1, k_r)
        self.adaptation = adaptation
        self.observer = observer
        self.method = method
        self.excitation = excitation

    def _num_params(self) -> int:
        return self.network.num_params

    @property
    def theta(self) -> np.ndarray:
        return self.adaptation.theta

    def reset(self):
        super().reset()
        self.adaptation.reset()
        if self.observer is not None:
            self.observer.reset()
        if self.excitation is not None:
            self.excitation.reset()

    def _phi(self, X, H_out):
        phi, H = self.network.forward_and_jacobian(X, self.adaptation.theta, out=H_out)
        if H is not H_out:              # a network of one's own may not fill the buffer it is given
            H_out[...] = H
        return _shaped(0.0, "Φ", phi, (self.n,))

    def _phi_open_loop(self, X):
        return _shaped(0.0, "Φ", self.network.forward(X, self.adaptation.theta), (self.n,))

    def _advance(self, dt):
        s = self._prev
        if self.observer is not None:
            self.observer.advance(dt, s.e, s.r, s.gu, s.xdd_ref)
        try:
            self.adaptation.update(dt, s.H, s.r, s.E)
        except DivergenceError as exc:   # the law knows its step, not the clock: the time is this sample's
            raise DivergenceError(self._t_prev + dt, exc.quantity, exc.value, exc.bound, exc.rule) from None
        if self.excitation is not None:
            self.excitation.add(s.H, dt)

    def model_estimate(self, X):
        X = np.asarray(X, dtype=float)
        if X.ndim == 2:
            return self.network.forward_batch(X, self.adaptation.theta)
        return self.network.forward(X, self.adaptation.theta)

    def f_estimate(self, X):
        """On-trajectory estimate of ``f`` at ``X = [x, ẋ]``: ``Φ(X, θ̂)``."""
        return self.model_estimate(X)

    def diagnostics(self):
        d = self.adaptation.diagnostics()
        if self.excitation is not None:
            d.update(self.excitation.values())
        return d

    def settle_diagnostics(self, diag):
        if self.excitation is not None:
            self.excitation.settle(diag)


def composite_controller(plant, reference, network, theta0, *, alpha1, alpha2, alpha3, k_r, k_f, k_theta,
                         gamma0, beta0, kappa0, gamma_min, gamma_max, theta_bar, proj_eps,
                         excitation_window: float | None = 1.0,
                         excitation_threshold: float = 1e-6,
                         excitation_gamma: bool = True, adaptation_step: str = "exact",
                         observer_timing: str = "same-sample", excitation_background: bool = True) -> LbDNNController:
    """The paper's composite Lb-DNN controller.

    ``plant`` and ``reference``: the system and its desired trajectory; ``network`` is Φ and ``theta0`` θ̂(0).
    Gains (lbdnn.config.Gains documents each): ``alpha1`` (r = ė + α1 e), ``alpha2`` and ``k_f`` (the
    observer), ``alpha3`` (weight of the prediction error), ``k_r`` (feedback on r), ``k_theta`` (leakage),
    ``gamma0`` (Γ(0) = γ0 I), ``beta0`` and ``kappa0`` (the forgetting factor β = β0 (1 − ‖Γ‖/κ0)),
    ``gamma_min`` and ``gamma_max`` (the bounds imposed on the eigenvalues of Γ), ``theta_bar`` and
    ``proj_eps`` (the projection ball ‖θ̂‖ ≤ θ̄ and its boundary layer).

    ``excitation_window`` (s; ``None`` turns the diagnostics off) and ``excitation_threshold`` set up
    its :class:`~lbdnn.adaptation.diagnostics.ExcitationMonitor` (windowed ``∫ Φ'ᵀΦ'`` and exact
    λ_min/λ_max(Γ), once per window; docs/diagnostics.md).  ``excitation_gamma=False`` leaves out
    the exact λ(Γ) — an O(p³) ``eigvalsh`` per window, ≈ 80 ms at p = 1062, too long for a hard
    real-time step — keeping the per-step certified bounds ``gamma_norm`` and ``lambda_min_gamma_lb``.
    ``excitation_background`` (default True) runs each window's decompositions on the diagnostics
    thread instead of in the step that closes the window (the logged values are the same).

    ``adaptation_step`` (a key of :data:`ADAPTATION_STEPS`) picks the discretization of the Γ and θ̂
    steps: ``exact`` (the rank-n step of Γ with its bounds, the semi-implicit θ̂ step) or ``euler`` (the
    authors' explicit Euler with the exact ‖Γ‖₂, no eigenvalue bounds; a Γ that loses definiteness ends
    the run as diverged).  ``observer_timing``: as for :class:`ObserverBasedController`.
    """
    if adaptation_step not in ADAPTATION_STEPS:
        raise ValueError(f"adaptation_step must be one of {list(ADAPTATION_STEPS)}, got {adaptation_step!r}")
    gain_cls, law_cls = ADAPTATION_STEPS[adaptation_step]
    gain = gain_cls(network.num_params, gamma0, beta0, kappa0, gamma_min, gamma_max)
    adapt = law_cls(theta0, gain, alpha3, k_theta, BallProjection(theta_bar, proj_eps))
    obs = StateDerivativeObserver(plant.n, alpha1, alpha2, k_f, observer_timing)
    mon = None if excitation_window is None else ExcitationMonitor(
        network.num_params, excitation_window, excitation_threshold, gain=gain if excitation_gamma else None,
        background=excitation_background)
    return LbDNNController(plant, reference, network, adapt, alpha1, k_r, observer=obs, method="composite",
                           excitation=mon)


def tracking_controller(plant, reference, network, theta0, *, alpha1, k_r, k_theta, gamma0, theta_bar,
                        proj_eps, excitation_window: float | None = 1.0,
                        excitation_threshold: float = 1e-6, excitation_background: bool = True) -> LbDNNController:
    """The tracking-error-based Lb-DNN baseline (constant Γ = γ0 I).

    ``plant``, ``reference``, ``network``, ``theta0``, ``alpha1``, ``k_r``, ``k_theta``, ``gamma0``,
    ``theta_bar``, ``proj_eps``: as for :func:`composite_controller` (``gamma0`` is the constant Γ's scale).

    ``excitation_window`` / ``excitation_threshold`` / ``excitation_background``: its regressor's
    excitation diagnostics, as for :func:`composite_controller` (no Γ extremes: Γ = γ0 I is constant).
    """
    adapt = TrackingAdaptation(theta0, gamma0, k_theta, BallProjection(theta_bar, proj_eps))
    mon = None if excitation_window is None else ExcitationMonitor(network.num_params, excitation_window,
                                                                   excitation_threshold,
                                                                   background=excitation_background)
    return LbDNNController(plant, reference, network, adapt, alpha1, k_r, observer=None, method="tracking",
                           excitation=mon)


#: The former name of :class:`PDController` (kept so that code written against it runs unchanged).
FeedbackController = PDController
