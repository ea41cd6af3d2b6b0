"""Dwell-time conditions for intermittent loss of state feedback (the paper's Appendix X).

From constants you derive for your system and gains (none of them is computed here):

- ``λ1, λ2``: bounds of the Lyapunov function, ``λ1 ‖z‖² ≤ V(z) ≤ λ2 ‖z‖²`` (eq. (Lyap bounds));
- ``λ3, c``: its decay with feedback, ``V̇ ≤ −(λ3/λ2) V + c`` (eq. (Vdot 3-1));
- ``χ``: radius of the set ``𝒟 = {ι : ‖ι‖ ≤ χ}`` on which the analysis holds (eq. (mathcal D));
- ``λ_U, Δ_U``: its growth without feedback, ``V̇ ≤ λ_U V + Δ_U`` (Appendix X, before eq. (z unstable bounds));
- ``‖z‖``: the norm of the error state ``z`` when feedback is lost or regained.

:func:`max_feedback_loss_time` is eq. (max dwell time), the longest interval without feedback after
which ``z`` is back in the set of Theorem 1; :func:`min_feedback_dwell_time` is eq. (min dwell time),
the shortest interval with feedback before it may be lost again (a negative value means no minimum:
the guarantee holds even if feedback stays unavailable).  :func:`min_chi` is the size of ``𝒟`` the
paper requires (for the latter's denominator to be positive); both functions reject a smaller χ.

Each formula is ``(1/rate) · ln(N / D)``; where ``N / D`` is not positive the logarithm is undefined
and a :class:`ValueError` says which quantity is not positive and what it means.
"""
from __future__ import annotations

import math

__all__ = ["max_feedback_loss_time", "min_feedback_dwell_time", "min_chi"]


def _check(**values) -> None:
    for name, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")


def _positive(**values) -> None:
    _check(**values)
    for name, v in values.items():
        if not v > 0:
            raise ValueError(f"{name} must be > 0, got {v!r}")


def max_feedback_loss_time(lambda1: float, lambda2: float, lambda3: float, c: float, chi: float,
                           lambda_u: float, delta_u: float, z_loss: float) -> float:
    """Maximum time without feedback, eq. (max dwell time) of the paper's Appendix X::

        t_{2i+2} − t_{2i+1} ≤ (1/λ_U) ln( (λ1/λ2 χ² + 2Δ_U/(λ1 λ_U) − c/λ3)
                                          / (λ2/λ1 ‖z(t_{2i+1})‖² + 2Δ_U/(λ1 λ_U)) )

    ``z_loss`` is ``‖z(t_{2i+1})‖``, the error-state norm when feedback is lost.  A negative result
    means feedback cannot be lost from that state without leaving the guaranteed set (the paper asks
    for a positive value: ``λ1/λ2 χ² − c/λ3 > λ2/λ1 ‖z‖²``).
    """
    _positive(lambda1=lambda1, lambda2=lambda2, lambda3=lambda3, chi=chi, lambda_u=lambda_u)
    _check(c=c, delta_u=delta_u, z_loss=z_loss)
    if c < 0 or delta_u < 0 or z_loss < 0:
        raise ValueError(f"c, delta_u and z_loss must be ≥ 0, got c={c!r}, delta_u={delta_u!r}, z_loss={z_loss!r}")
    drift = 2.0 * delta_u / (lambda1 * lambda_u)
    num = lambda1 / lambda2 * chi ** 2 + drift - c / lambda3
    den = lambda2 / lambda1 * z_loss ** 2 + drift
    if not num > 0:
        raise ValueError(f"eq. (max dwell time): the numerator λ1/λ2 χ² + 2Δ_U/(λ1 λ_U) − c/λ3 = {num:.6g} is not "
                         "positive, so the logarithm is undefined: the ultimate bound c/λ3 does not fit in 𝒟; "
                         "choose a larger χ (or gains with a smaller c/λ3)")
    chi_min = min_chi(lambda1, lambda2, lambda3, c)
    if not chi > chi_min:   # below it the guaranteed set of Theorem 1 does not fit in 𝒟: no dwell time exists
        raise ValueError(f"eq. (max dwell time): χ = {chi:g} must exceed {chi_min:.6g} (min_chi, Appendix X); "
                         "below it the ultimate bound does not fit in 𝒟 and the formula's value means nothing")
    if not den > 0:
        raise ValueError("eq. (max dwell time): the denominator λ2/λ1 ‖z‖² + 2Δ_U/(λ1 λ_U) is 0 (z_loss = 0 and "
                         "delta_u = 0), so the logarithm is undefined: without growth (Δ_U = 0) from z = 0 the "
                         "state never leaves 𝒟 and no finite bound follows")
    return math.log(num / den) / lambda_u


def min_feedback_dwell_time(lambda1: float, lambda2: float, lambda3: float, c: float, chi: float,
                            z_regain: float) -> float:
    """Minimum time with feedback before it may be lost again, eq. (min dwell time) of Appendix X::

        t_{2i+1} − t_{2i} ≥ (λ2/λ3) ln( (λ2/λ1 ‖z(t_{2i})‖²)
                                        / (λ1²/λ2² χ² − λ2 c/(λ1 λ3) − λ1 c/(λ2 λ3)) )

    ``z_regain`` is ``‖z(t_{2i})‖``, the error-state norm when feedback returns.  A negative result is
    permitted (the paper): no minimum dwell time is needed.  The denominator is positive exactly when
    ``χ > min_chi(λ1, λ2, λ3, c)``.
    """
    _positive(lambda1=lambda1, lambda2=lambda2, lambda3=lambda3, chi=chi)
    _check(c=c, z_regain=z_regain)
    if c < 0:
        raise ValueError(f"c must be ≥ 0, got {c!r}")
    num = lambda2 / lambda1 * z_regain ** 2
    den = lambda1 ** 2 / lambda2 ** 2 * chi ** 2 - lambda2 * c / (lambda1 * lambda3) - lambda1 * c / (lambda2 * lambda3)
    if not den > 0:
        raise ValueError(f"eq. (min dwell time): the denominator λ1²/λ2² χ² − λ2 c/(λ1 λ3) − λ1 c/(λ2 λ3) = {den:.6g} "
                         f"is not positive, so the logarithm is undefined: χ = {chi:g} must exceed "
                         f"{min_chi(lambda1, lambda2, lambda3, c):.6g} (min_chi, Appendix X)")
    if not num > 0:
        raise ValueError("eq. (min dwell time): the numerator λ2/λ1 ‖z(t_{2i})‖² is 0 (z_regain = 0), so the "
                         "logarithm is undefined (its limit is −∞: no minimum dwell time is needed)")
    return lambda2 / lambda3 * math.log(num / den)


def min_chi(lambda1: float, lambda2: float, lambda3: float, c: float) -> float:
    """Smallest admissible size of 𝒟 (Appendix X): ``χ > sqrt(λ2³ c/(λ1³ λ3) + λ2 c/(λ1 λ3))``."""
    _positive(lambda1=lambda1, lambda2=lambda2, lambda3=lambda3)
    _check(c=c)
    if c < 0:
        raise ValueError(f"c must be ≥ 0, got {c!r}")
    return math.sqrt(lambda2 ** 3 * c / (lambda1 ** 3 * lambda3) + lambda2 * c / (lambda1 * lambda3))
