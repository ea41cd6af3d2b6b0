"""Tapes as machine code (lbdnn.tape_native) against the tape interpreter and CasADi: the same numbers, bit
for bit, for every instruction the interpreter runs (NaN, ±inf and −0.0 included) and the built-in plants'
and references' graphs; the object cache; the interpreter as the fallback."""
import ctypes
import pickle

import casadi as ca
import numpy as np
import pytest

from lbdnn import tape_native
from lbdnn.experiments import preset, registry
from lbdnn.tape import OPS, evaluate, make_tape, run_tape
from lbdnn.traced import Buffered


def _every_instruction():
    x = ca.SX.sym("x", 3)
    a, b, c = x[0], x[1], x[2]
    outs = [a + b, a - b, a * b, a / b, -a, ca.exp(a), ca.log(b), b ** a, a ** 3.5, ca.sqrt(b), a * a, 2 * a,
            ca.sin(a), ca.cos(a), ca.tan(a), ca.asin(c), ca.acos(c), ca.atan(a), a < b, a <= b, a == b, a != b,
            ca.logic_not(a), ca.logic_and(a, b), ca.logic_or(a, c), ca.floor(a), ca.ceil(a), ca.fabs(a),
            ca.sign(a), ca.if_else(a, b, 0), ca.fmin(a, b), ca.fmax(a, b), 1 / a, ca.sinh(a), ca.cosh(a),
            ca.tanh(a), ca.atan2(a, b), 0.0 * a + 1.25]
    return ca.Function("every", [x], [ca.vertcat(*outs)])


def _native(tape):
    addr = tape_native.address(tape)
    assert addr != 0, tape_native.note
    fn = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)(addr)
    return lambda x, y: fn(x.ctypes.data, y.ctypes.data)


def _inputs(rng, k):
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.0, 0.5, 1e-310, 1e308])
    return [special[rng.integers(0, special.size, k)] if i % 3 == 0 else rng.normal(0, 2, k) for i in range(60)]


def test_every_instruction_is_the_interpreters_bit_for_bit():
    tape = make_tape(_every_instruction())
    used = {int(q) for q in np.unique(tape.op)}
    missing = {name for name, code in OPS.items() if code not in used} - {"ASSIGN", "TWICE"}   # below
    assert not missing, f"the test graph lacks instructions {sorted(missing)}"
    _same_as_interpreter(tape)


def test_the_instructions_casadi_seldom_emits_too():
    """ASSIGN and TWICE (this CasADi writes ``a + a`` and ``2 a`` otherwise), on a hand-made tape."""
    from lbdnn.tape import OP_ASSIGN, OP_INPUT, OP_OUTPUT, OP_TWICE, Tape

    i = lambda *v: np.array(v, dtype=np.int64)     # noqa: E731
    tape = Tape(op=i(OP_INPUT, OP_TWICE, OP_ASSIGN, OP_OUTPUT, OP_OUTPUT), a=i(0, 0, 1, 2, 1), b=i(0, 0, 0, 0, 0),
                o=i(0, 1, 2, 0, 1), c=np.zeros(5), work=3, sizes_in=(1,), sizes_out=(2,))
    _same_as_interpreter(tape)


def _same_as_interpreter(tape):
    native = _native(tape)
    rng = np.random.default_rng(1)
    w = np.zeros(tape.work)
    for x in _inputs(rng, tape.sizes_in[0]):
        want, got, via = (np.full(sum(tape.sizes_out), 7.0) for _ in range(3))
        assert run_tape(*tape.arrays(), w, x, want) == -1
        native(x, got)
        evaluate(tape.program(tape_native.address(tape)), w, x, via)    # the path the kernels take
        np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64), err_msg=f"x = {x}")
        np.testing.assert_array_equal(via.view(np.int64), want.view(np.int64))


@pytest.mark.parametrize("experiment", ["two-link", "uuv"])
def test_the_plants_and_references_graphs_are_casadis_bit_for_bit(experiment):
    cfg = preset(experiment, "paper")
    plant, ref = registry.build_plant(cfg).compile(), registry.build_reference(cfg).compile()
    n, m = plant.n, plant.m
    rng = np.random.default_rng(0)
    for fn, args in ((plant.compiled._fg_fn, lambda: (rng.normal(0, 0.5, n), rng.normal(0, 0.5, n))),
                     (plant.compiled._build_advance(4),
                      lambda: (rng.normal(0, 0.5, 2 * n), rng.normal(0, 1, m), np.array([2.5e-3]))),
                     (ref.compiled._fn, lambda: (np.array([rng.uniform(0, 100)]),))):
        tape, vm = make_tape(fn), Buffered(fn)
        native = _native(tape)
        for _ in range(20):
            a = args()
            want = np.concatenate([r.copy() for r in vm(*a)])
            got = np.empty(want.size)
            native(np.concatenate(a), got)
            np.testing.assert_array_equal(got, want)


def test_the_object_cache_is_used_and_a_damaged_entry_is_compiled_again(tmp_path, monkeypatch):
    monkeypatch.setattr(tape_native, "cache_dir", lambda: tmp_path)
    monkeypatch.setattr(tape_native, "_addresses", {})
    tape = make_tape(_every_instruction())
    obj = tmp_path / "tapes" / f"lbdnn_tape_{tape_native._digest(tape)}.o"
    assert tape_native.address(tape) != 0
    assert obj.is_file() and not list(obj.parent.glob("*.tmp"))
    stored = obj.read_bytes()

    def fresh_process():            # a new engine, nothing compiled in it yet
        tape_native._addresses.clear()
        monkeypatch.setattr(tape_native, "_engine", None)

    # from the cache: compiling is not even possible now
    fresh_process()
    with monkeypatch.context() as mp:
        mp.setattr(tape_native, "_ir", lambda *a: (_ for _ in ()).throw(AssertionError("compiled again")))
        assert tape_native.address(tape) != 0, tape_native.note
    _same_as_interpreter(tape)
    # a damaged entry (LLVM would crash on it) is compiled again and rewritten
    for damaged in (stored[:-7], stored[:30] + b"x" + stored[31:], b"garbage"):
        obj.write_bytes(damaged)
        fresh_process()
        assert tape_native.address(tape) != 0, tape_native.note
        assert obj.read_bytes() == stored
        _same_as_interpreter(tape)


def test_without_machine_code_the_interpreter_runs_the_same_numbers(monkeypatch):
    tape = make_tape(_every_instruction())
    monkeypatch.setattr(tape_native, "ENABLED", False)
    prog = tape_native.program(tape)
    assert prog[-1] == 0
    x = np.array([0.3, 1.7, -0.2])
    want, got = np.empty(sum(tape.sizes_out)), np.empty(sum(tape.sizes_out))
    run_tape(*tape.arrays(), np.zeros(tape.work), x, want)
    evaluate(prog, np.zeros(tape.work), x, got)
    np.testing.assert_array_equal(got, want)


def test_a_copied_controller_makes_its_compiled_arguments_again():
    """The compiled sample's cached arguments hold addresses of this process: never pickled."""
    from lbdnn.experiments import common

    cfg = preset("two-link", "paper")
    plant, ref = registry.build_plant(cfg), registry.build_reference(cfg)
    ctrl = common.build_controller(cfg, "pd", plant, ref)
    ctrl.step(0.0, np.zeros(2 * plant.n))
    assert ctrl._ctl is not None
    assert pickle.loads(pickle.dumps(ctrl))._ctl is None


def test_the_number_of_compiled_and_of_stored_tapes_is_bounded(tmp_path, monkeypatch):
    """A sweep over plant parameters makes a new tape per run: the process's code and the cache stay bounded."""
    monkeypatch.setattr(tape_native, "cache_dir", lambda: tmp_path)
    monkeypatch.setattr(tape_native, "_addresses", {})
    monkeypatch.setattr(tape_native, "MAX_LOADED", 3)
    monkeypatch.setattr(tape_native, "MAX_STORED", 2)
    x = ca.SX.sym("x", 1)
    tapes = [make_tape(ca.Function("f", [x], [x * (1.0 + k)])) for k in range(5)]
    addresses = [tape_native.address(t) for t in tapes]
    assert all(a != 0 for a in addresses[:3]) and addresses[3:] == [0, 0]
    assert "MAX_LOADED" in tape_native.note
    assert len(list((tmp_path / "tapes").glob("*.o"))) == 2
    y = np.empty(1)
    for k, t in enumerate(tapes):       # compiled or interpreted, the same numbers
        evaluate(tape_native.program(t), np.zeros(t.work), np.array([2.0]), y)
        assert y[0] == 2.0 * (1.0 + k)
