"""Dwell-time calculator (paper Appendix X, eqs. (max dwell time), (min dwell time)) against hand-computed values."""
import math

import pytest

from lbdnn.dwell import max_feedback_loss_time, min_chi, min_feedback_dwell_time

# λ1 = 0.5, λ2 = 1, λ3 = 2, c = 0.1, χ = 3 throughout.
L1, L2, L3, C, CHI = 0.5, 1.0, 2.0, 0.1, 3.0


def test_max_feedback_loss_time_by_hand():
    # λ_U = 4, Δ_U = 1, ‖z(t_{2i+1})‖ = 0.5:
    #   2Δ_U/(λ1 λ_U) = 2/(0.5·4) = 1
    #   numerator   = (0.5/1)·9 + 1 − 0.1/2 = 4.5 + 1 − 0.05 = 5.45
    #   denominator = (1/0.5)·0.25 + 1 = 1.5
    #   t = ln(5.45/1.5)/4 = ln(3.63333…)/4 = 1.290150…/4 = 0.322538
    t = max_feedback_loss_time(L1, L2, L3, C, CHI, lambda_u=4.0, delta_u=1.0, z_loss=0.5)
    assert t == pytest.approx(0.3225376251417, rel=1e-12)
    assert t == pytest.approx(math.log(5.45 / 1.5) / 4.0, rel=1e-14)


def test_max_time_is_negative_when_the_state_is_already_too_large():
    # numerator 5.45, denominator 2·z² + 1 > 5.45 for z = 2: ln(5.45/9)/4 < 0
    t = max_feedback_loss_time(L1, L2, L3, C, CHI, 4.0, 1.0, 2.0)
    assert t == pytest.approx(math.log(5.45 / 9.0) / 4.0) and t < 0


def test_max_time_shrinks_with_faster_growth_and_larger_error():
    base = max_feedback_loss_time(L1, L2, L3, C, CHI, 4.0, 1.0, 0.5)
    assert max_feedback_loss_time(L1, L2, L3, C, CHI, 8.0, 1.0, 0.5) < base
    assert max_feedback_loss_time(L1, L2, L3, C, CHI, 4.0, 1.0, 1.0) < base


def test_min_feedback_dwell_time_by_hand():
    # ‖z(t_{2i})‖ = 2:
    #   numerator   = (1/0.5)·4 = 8
    #   denominator = (0.25/1)·9 − 1·0.1/(0.5·2) − 0.5·0.1/(1·2) = 2.25 − 0.1 − 0.025 = 2.125
    #   t = (1/2) ln(8/2.125) = 0.5 · ln(3.7647…) = 0.662835
    t = min_feedback_dwell_time(L1, L2, L3, C, CHI, z_regain=2.0)
    assert t == pytest.approx(0.6628348696517, rel=1e-12)


def test_min_dwell_time_may_be_negative():
    # z = 0.5: numerator 0.5 < 2.125 → negative: no minimum needed (the paper allows it)
    t = min_feedback_dwell_time(L1, L2, L3, C, CHI, 0.5)
    assert t == pytest.approx(0.5 * math.log(0.5 / 2.125)) and t < 0


def test_min_chi_by_hand_and_it_is_the_feasibility_threshold():
    # sqrt(λ2³c/(λ1³λ3) + λ2c/(λ1λ3)) = sqrt(0.1/(0.125·2) + 0.1/(0.5·2)) = sqrt(0.4 + 0.1) = sqrt(0.5)
    chi = min_chi(L1, L2, L3, C)
    assert chi == pytest.approx(math.sqrt(0.5), rel=1e-14)
    assert min_feedback_dwell_time(L1, L2, L3, C, chi * 1.01, 1.0) > -math.inf
    with pytest.raises(ValueError, match=r"min dwell time.*denominator.*not positive.*must exceed 0\.70710"):
        min_feedback_dwell_time(L1, L2, L3, C, chi * 0.99, 1.0)


def test_chi_below_its_minimum_is_rejected_not_a_negative_time():
    # χ = 0.6 < min_chi = 0.7071: the numerator 0.5·0.36 + 1 − 0.05 = 1.13 > 0, so the bare formula would
    # return ln(1.13/1.5)/4 = −0.071 s; the paper's analysis needs χ > min_chi
    assert math.log((0.5 * 0.36 + 1 - 0.05) / 1.5) < 0
    with pytest.raises(ValueError, match=r"max dwell time.*χ = 0\.6 must exceed 0\.70710"):
        max_feedback_loss_time(L1, L2, L3, C, 0.6, 4.0, 1.0, 0.5)
    assert max_feedback_loss_time(L1, L2, L3, C, math.sqrt(0.5) * 1.01, 4.0, 1.0, 0.0) > 0


def test_log_argument_not_positive_is_a_clear_error():
    # numerator of (max dwell time): λ1/λ2 χ² + 2Δ_U/(λ1λ_U) − c/λ3 = 0.5·0.01 + 0 − 0.05 < 0
    with pytest.raises(ValueError, match=r"max dwell time.*numerator.*not positive"):
        max_feedback_loss_time(L1, L2, L3, C, 0.1, 4.0, 0.0, 0.5)
    with pytest.raises(ValueError, match=r"max dwell time.*denominator"):
        max_feedback_loss_time(L1, L2, L3, C, CHI, 4.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"min dwell time.*numerator.*z_regain = 0"):
        min_feedback_dwell_time(L1, L2, L3, C, CHI, 0.0)


@pytest.mark.parametrize("kwargs,msg", [
    ({"lambda1": 0.0}, "lambda1 must be > 0"),
    ({"lambda_u": -1.0}, "lambda_u must be > 0"),
    ({"c": -0.1}, "must be ≥ 0"),
    ({"chi": float("nan")}, "chi must be a finite number"),
])
def test_bad_constants_are_named(kwargs, msg):
    args = dict(lambda1=L1, lambda2=L2, lambda3=L3, c=C, chi=CHI, lambda_u=4.0, delta_u=1.0, z_loss=0.5)
    args.update(kwargs)
    with pytest.raises(ValueError, match=msg):
        max_feedback_loss_time(**args)
