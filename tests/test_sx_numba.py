"""The traced-graph-to-numba translation (lbdnn.sx_numba) against CasADi's own evaluation of the graph."""
import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from lbdnn.sx_numba import Compiled, Untranslatable, _ops, source
from lbdnn.traced import Buffered

x = ca.SX.sym("x", 3)
a, b, c = x[0], x[1], x[2]
#: one expression per translated instruction, on inputs that reach their edge cases (NaN, ±inf, domain ends)
EXPRS = [a + b, a - b, a * b, a / b, -a, ca.exp(a), ca.log(a), ca.sqrt(a), a ** 2, 2 * a, ca.sin(a), ca.cos(a),
         ca.tan(a), ca.asin(a), ca.acos(a), ca.atan(a), ca.floor(a), ca.ceil(a), ca.fabs(a), ca.sign(a), 1 / a,
         ca.sinh(a), ca.cosh(a), ca.tanh(a), ca.asinh(a), ca.acosh(a), ca.atanh(a), ca.erf(a), ca.log1p(a),
         ca.expm1(a), ca.logic_not(a), a ** b, a ** 3.5, ca.atan2(a, b), a < b, a <= b, a == b, a != b,
         ca.logic_and(a, b), ca.logic_or(a, b), ca.fmin(a, b), ca.fmax(a, b), ca.fmod(a, b), ca.copysign(a, b),
         ca.if_else(a > 0, b, c), ca.hypot(a, b), 3.25 * c + 1e300 * c, ca.SX(np.inf) * c]
FN = ca.Function("every_op", [x], [ca.vertcat(*EXPRS), ca.SX(2, 1)])
COMPILED = Compiled(FN)
VM = Buffered(FN)
values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1.0, -1.0, 0.5, -2.0]))


def test_every_translated_instruction_appears_in_the_check():
    used = {FN.instruction_id(k) for k in range(FN.n_instructions())}
    missing = set(_ops()) - used - {ca.OP_ASSIGN, ca.OP_CONSTPOW, ca.OP_TWICE, ca.OP_SQ, ca.OP_INV, ca.OP_NOT}
    assert not missing, f"translated but never checked: {missing}"


@settings(max_examples=300, deadline=None)
@given(st.tuples(values, values, values))
def test_the_compiled_graph_equals_casadi_everywhere(v):
    X = np.array(v, dtype=float)
    want = [r.copy() for r in VM(X)]
    got = COMPILED(X)
    for w, g in zip(want, got):
        np.testing.assert_allclose(g, w, rtol=1e-13, atol=0.0, equal_nan=True)


def test_what_it_does_not_translate_is_said():
    m = ca.MX.sym("m", 2)
    with pytest.raises(Untranslatable, match="not an SX function"):
        source(ca.Function("mx", [m], [ca.sin(m)]))
    inner = ca.Function("inner", [x], [ca.sin(x)], {"never_inline": True})
    y = ca.SX.sym("y", 3)
    try:
        outer = ca.Function("outer", [y], [inner(y)])
    except RuntimeError:   # this CasADi inlines SX calls anyway: nothing to refuse
        return
    if any(outer.instruction_id(k) == ca.OP_CALL for k in range(outer.n_instructions())):
        with pytest.raises(Untranslatable, match="instruction"):
            source(outer)
