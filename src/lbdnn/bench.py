"""``lbdnn bench [--json FILE] [--quick] [--cases …]``: how fast is one composite controller step?

For six cases — two-link 5×5 (p = 157), UUV 5×5 (p = 221), two-link 10×10 (p = 1062), the two-link with
a 5-block ResNet, the Duffing–van der Pol user plant of ``examples/`` (2×10; from a repository checkout
only) and the 7-DOF Franka Panda 5×5 (p = 237, Pinocchio plant, ``lbdnn run panda``; needs the
``robots`` extra) — this measures, on one BLAS thread (as the simulator runs):

* the median and p95 wall time of one full composite ``step()`` (network Φ and
  Φ', Γ update, θ̂ update, observer, control law), and of each of those parts;
* the same step with the network's Jacobian by automatic differentiation
  (:mod:`lbdnn.autodiff`: CasADi always; torch.func and JAX when installed), keyed by backend
  in ``autodiff_step_us_median``;
* ``best_step_path`` / ``best_step_us_median`` / ``best_step_over_floor``: the faster of the two
  ``step()`` a user can call — numpy's, or the compiled one from Python — and its ratio to the floor;
* the machine's floor for the step: the memory traffic of reading and writing
  Γ once (16 p² bytes) at the measured copy bandwidth, and the step's
  O(p²) flops (``(4n + 4) p²``: ``K = ΓΦ'ᵀ``, the rank-n update, ``Γ⁺y`` and
  the power-iteration product) at the measured matmul rate; the floor is the
  larger of the two (a roofline).  Both rates are the best of several tries in thread CPU time, so
  the floor is a lower bound even on a shared machine: a ratio below 1 is printed as a measurement
  fault, not a result.  ``floor_packed_us`` is the same floor with Γ stored as its upper triangle;
* a full 100 s closed-loop simulation on the default engine (controller + the compiled plant's RK4
  integration + logging, no measurement noise, no test-set logging).  For p = 1062 a 10 s run
  is timed and scaled by 10 (reported as ``sim_scaled_from_s``);
* where the optional compiled path (:mod:`lbdnn.compiled`, numba) supports the case
  (the two-link cases): the same step replayed in compiled code, each step timed inside the
  kernel (``compiled_step_us_*``); the same step called from Python one sample at a time
  through :meth:`lbdnn.compiled.CompiledLoop.step`, as a control loop would
  (``compiled_pystep_us_*``: what a user's loop gets, dispatch included); and the same
  simulation by :func:`lbdnn.compiled.simulate_compiled` (``compiled_sim_100s_s``); the one-off compile time is reported separately
  (``compiled.compile_s``); ``compiled_sim_100s_s_no_excitation`` is the same run
  with the controller's excitation diagnostics (a windowed exact eigendecomposition
  once per second, ``adaptation/diagnostics.py``) switched off.  Without numba, or
  for an unsupported case, those fields are null and ``compiled_note`` says why.

Step timings replay the measurements of a recorded closed-loop run, so every
variant sees the same data.  ``--quick`` runs a handful of iterations: it checks
the command, not the timings.
"""
from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass, replace

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits



@dataclass(frozen=True)
class Case:
    name: str
    experiment: str
    hidden_layers: int
    neurons: int
    #: simulated seconds actually timed for the "100 s" simulation (scaled to 100 s).
    sim_seconds: float
    #: control samples recorded and replayed for the step timings.
    steps: int
    #: the network's registered architecture.
    architecture: str = "mlp"
    #: settings file (relative to the repository) instead of the experiment's paper preset.
    toml: str | None = None


#: the user-plant example of docs/own_system.md, as shipped in the repository
DUFFING_TOML = "examples/duffing_vdp.toml"

CASES = (
    Case("two-link 5x5", "two-link", 5, 5, 100.0, 3000),
    Case("uuv 5x5", "uuv", 5, 5, 100.0, 3000),
    Case("two-link 10x10", "two-link", 10, 10, 10.0, 600),
    Case("two-link resnet 5x5", "two-link", 5, 5, 100.0, 3000, architecture="resnet"),
    Case("duffing-vdp 2x10", "custom", 2, 10, 100.0, 3000, toml=DUFFING_TOML),
    Case("panda 5x5", "panda", 5, 5, 100.0, 3000),
)


def _repo_file(rel: str):
    """``rel`` in the repository this lbdnn was installed from (editable install), or ``None``."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / rel
    return path if path.is_file() else None


# ----------------------------------------------------------------------------- building blocks

def _config(case: Case):
    from .experiments import load_toml
    from .experiments.registry import preset

    if case.toml is not None:
        path = _repo_file(case.toml)
        if path is None:
            from .errors import SettingsError

            raise SettingsError("--cases", f"{case.name} needs {case.toml} of lbdnn's repository (not installed here)")
        cfg = replace(load_toml(path), methods=("composite",))
    else:
        cfg = preset(case.experiment, "paper")
    return replace(cfg, network=replace(cfg.network, hidden_layers=case.hidden_layers, neurons=case.neurons,
                                        architecture=case.architecture))


def _controller(cfg, autodiff=None):
    from .experiments.common import build_controller, build_network
    from .experiments.registry import build_plant, build_reference

    plant, ref = build_plant(cfg), build_reference(cfg)
    network = None
    if autodiff is not None:
        from .autodiff import AutodiffNetwork

        network = AutodiffNetwork(build_network(cfg), autodiff)
    ctrl = build_controller(cfg, "composite", plant, ref, network=network)
    return plant, ref, ctrl


def _sim_options(cfg, duration):
    from .experiments.common import sim_options
    from .experiments.registry import build_reference

    return replace(sim_options(cfg, build_reference(cfg)), duration=duration)


def _record(cfg, steps):
    """Measurements ``(t_k, [x, ẋ]_k)`` of a closed-loop run with the composite controller."""
    from .simulator import simulate

    plant, ref, ctrl = _controller(cfg)
    opt = _sim_options(cfg, steps * cfg.sim.dt)
    opt = replace(opt, feedback=type(opt.feedback)())        # closed loop throughout
    res = simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, opt)
    return res.t, np.hstack([res.x, res.xd])


def _stats(us):
    us = np.asarray(us, dtype=float)
    return {"median": float(np.median(us)), "p95": float(np.percentile(us, 95)), "count": int(us.size)}


class _Timer:
    """Wraps an instance's bound method and accumulates its wall time per step."""

    def __init__(self, obj, name, sink):
        self.obj, self.name, self.sink = obj, name, sink
        self.fn = getattr(obj, name)

    def __enter__(self):
        fn, sink, clock = self.fn, self.sink, time.perf_counter_ns

        def wrapped(*a, **k):
            t0 = clock()
            try:
                return fn(*a, **k)
            finally:
                sink[0] += clock() - t0

        setattr(self.obj, self.name, wrapped)
        return self

    def __exit__(self, *exc):
        delattr(self.obj, self.name)   # back to the class's method


def _time_steps(ctrl, T, Y, count, parts=False):
    """Per-step wall time (µs) of ``ctrl.step`` replaying ``(T, Y)``; optionally per part."""
    ctrl.reset()
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    total, split = [], {k: [] for k in ("network", "gamma", "theta", "observer", "control")}
    cpu_total = []
    sinks = {k: [0] for k in ("network", "gamma", "adapt", "observer")}
    timers = []
    if parts:
        timers = [_Timer(ctrl.network, "forward_and_jacobian", sinks["network"]),
                  _Timer(ctrl.adaptation.gain, "update", sinks["gamma"]),
                  _Timer(ctrl.adaptation, "update", sinks["adapt"]),
                  _Timer(ctrl.observer, "estimate", sinks["observer"]),
                  _Timer(ctrl.observer, "advance", sinks["observer"])]
    for tm in timers:
        tm.__enter__()
    try:
        n = min(count, len(T))
        for k in range(n):
            for s in sinks.values():
                s[0] = 0
            c0 = cpu()
            t0 = clock()
            ctrl.step(T[k], Y[k])
            dt_ns = clock() - t0
            c1 = cpu()
            if k == 0:
                continue   # the first sample has no previous one: no adaptation step
            total.append(dt_ns / 1e3)
            cpu_total.append((c1 - c0) / 1e3)
            if parts:
                net, gam, ada, obs = (sinks[k2][0] / 1e3 for k2 in ("network", "gamma", "adapt", "observer"))
                split["network"].append(net)
                split["gamma"].append(gam)
                split["theta"].append(ada - gam)
                split["observer"].append(obs)
                split["control"].append(dt_ns / 1e3 - net - ada - obs)
    finally:
        for tm in reversed(timers):
            tm.__exit__()
    return total, split, cpu_total


def _time_autodiff(cfg, T, Y, count):
    """Median step (µs) with the network's Jacobian by each installed autodiff backend (same θ(0), same data)."""
    from .autodiff import available_backends

    out = {}
    for backend in available_backends():
        _, _, ctrl = _controller(cfg, autodiff=backend)
        with threadpool_limits(limits=1):                      # every pool, OpenMP too (torch): one thread
            _time_steps(ctrl, T, Y, min(count, 20))            # warm-up (jax compiles on its first call)
            total, _, _ = _time_steps(ctrl, T, Y, count)
        out[backend] = float(np.median(total))
    return out


def _time_pystep(loop, T, Y):
    """Per-step wall time (µs) of :meth:`CompiledLoop.step` called from Python, as a control loop would."""
    clock = time.perf_counter_ns
    loop.reset()
    out = []
    for k in range(len(T)):
        t0 = clock()
        loop.step(T[k], Y[k])
        if k:
            out.append((clock() - t0) / 1e3)
    return out


def _time_compiled(cfg, T, Y, sim_seconds, quick):
    """Compiled step (µs, replaying ``T, Y``) and 100 s simulation (s); ``None``s and a note if unsupported."""
    from . import compiled

    plant, ref, ctrl = _controller(cfg)
    try:
        loop = compiled.CompiledLoop(ctrl, plant, ref)
    except compiled.UnsupportedError as exc:
        return {**_NO_COMPILED, "compiled_note": str(exc)}
    loop.replay(T, Y)                                          # warm-up (the kernels are already compiled)
    meds, all_us = [], []
    for _ in range(1 if quick else 3):
        loop.reset()
        _, t_us = loop.replay(T, Y)
        t_us = t_us[1:]                                        # sample 0 has no adaptation step
        meds.append(float(np.median(t_us)))
        all_us.append(t_us)
    all_us = np.concatenate(all_us)
    _time_pystep(loop, T[: min(len(T), 50)], Y)              # warm-up of the Python-called step
    py_us = _time_pystep(loop, T, Y)
    opt = _sim_options(cfg, sim_seconds)
    sims, bare = [], []
    for _ in range(1 if quick else 3):
        for sink in (sims, bare):
            plant, ref, ctrl = _controller(cfg)
            if sink is bare:                  # without the excitation diagnostics (they only observe)
                ctrl.excitation = None
            t0 = time.perf_counter()
            compiled.simulate_compiled(plant, ctrl, ref, cfg.x0, cfg.xd0, opt)
            sink.append(time.perf_counter() - t0)
    note = None if np.all(np.isfinite(all_us)) else "no in-kernel clock: step times unavailable"
    step_med = float(np.median(meds)) if note is None else None
    return {"compiled_step_us_median": step_med,
            "compiled_step_us_p95": float(np.percentile(all_us, 95)) if note is None else None,
            "compiled_pystep_us_median": float(np.median(py_us)), "compiled_pystep_us_p95": float(np.percentile(py_us, 95)),
            "compiled_sim_100s_s": float(np.median(sims)) * (100.0 / sim_seconds),
            "compiled_sim_100s_s_no_excitation": float(np.median(bare)) * (100.0 / sim_seconds),
            "compiled_note": note}


_NO_COMPILED = {"compiled_step_us_median": None, "compiled_step_us_p95": None, "compiled_pystep_us_median": None,
                "compiled_pystep_us_p95": None, "compiled_sim_100s_s": None, "compiled_sim_100s_s_no_excitation": None}


def _time_sim(cfg, seconds):
    from .simulator import simulate

    plant, ref, ctrl = _controller(cfg)
    opt = _sim_options(cfg, seconds)
    t0 = time.perf_counter()
    simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, opt)
    return time.perf_counter() - t0


# ----------------------------------------------------------------------------- the machine

def _best_cpu_time(fn, reps, inner=1):
    """The shortest thread CPU time of ``inner`` calls of ``fn``, over ``reps`` tries, per call: time the
    machine gave this thread, so preemption on a shared machine cannot lower the rate (and so the floor
    is a lower bound, never above what a step can reach)."""
    best = float("inf")
    for _ in range(reps):
        t0 = time.thread_time()
        for _ in range(inner):
            fn()
        best = min(best, time.thread_time() - t0)
    return best / inner


def machine_rates(sizes, quick=False) -> dict:
    """Copy bandwidth at each Γ size (bytes read + written per second) and the dgemm rate."""
    reps = 5 if quick else 60
    bw = {}
    for p in sizes:
        src = np.random.default_rng(0).random((p, p))
        dst = np.empty_like(src)
        r = max(3, reps if p < 500 else reps // 3)
        inner = max(1, 2_000_000 // src.nbytes)   # ≥ 2 MB per timed try: above the clock's resolution
        t_copy = _best_cpu_time(lambda: np.copyto(dst, src), r, inner)
        t_inplace = _best_cpu_time(lambda: np.multiply(src, 1.0, out=src), r, inner)   # read + write Γ in place
        bw[str(p)] = 2 * src.nbytes / min(t_copy, t_inplace)
    m = 256 if quick else 1024
    A = np.random.default_rng(1).random((m, m))
    B = np.random.default_rng(2).random((m, m))
    t_mm = _best_cpu_time(lambda: A @ B, 3 if quick else 7)
    blas = [{k: d.get(k) for k in ("internal_api", "version", "architecture")} for d in threadpool_info()
            if d.get("user_api") == "blas"]
    return {"copy_bandwidth_GBps": {p: v / 1e9 for p, v in bw.items()}, "matmul_GFLOPs": 2 * m ** 3 / t_mm / 1e9,
            "matmul_size": m, "blas": blas, "blas_threads": 1, "cpu_count": os.cpu_count(),
            "processor": platform.processor() or platform.machine(), "python": platform.python_version(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,   # shared machine?
            "numpy": np.__version__}


def floor_us(p: int, n: int, machine: dict, packed: bool = False) -> tuple[float, float, float]:
    """``(floor, memory part, flop part)`` in µs for one step at ``p`` parameters; ``packed``: with Γ kept as
    its upper triangle (``p (p + 1) / 2`` entries read and written once), the same flops."""
    nbytes = 8.0 * p * (p + 1) if packed else 16.0 * p * p
    mem = nbytes / (machine["copy_bandwidth_GBps"][str(p)] * 1e9) * 1e6
    flops = (4 * n + 4) * p * p
    flop = flops / (machine["matmul_GFLOPs"] * 1e9) * 1e6
    return max(mem, flop), mem, flop


# ----------------------------------------------------------------------------- the command

def bench_case(case: Case, machine: dict, quick: bool, compiled_ok: bool = False,
               compiled_note: str | None = None) -> dict:
    cfg = _config(case)
    steps = 12 if quick else case.steps
    sim_seconds = 0.2 if quick else case.sim_seconds
    with threadpool_limits(limits=1, user_api="blas"):
        T, Y = _record(cfg, steps)
        _, _, ctrl = _controller(cfg)
        p, n = ctrl.network.num_params, ctrl.n
        _time_steps(ctrl, T, Y, min(steps, 50))                 # warm-up
        total, _, cpu_total = _time_steps(ctrl, T, Y, steps)
        _, split, _ = _time_steps(ctrl, T, Y, steps, parts=True)
        autodiff = _time_autodiff(cfg, T, Y, steps)
        fl, fl_mem, fl_flop = floor_us(p, n, machine)
        fl_packed = floor_us(p, n, machine, packed=True)[0]
    sim_s = _time_sim(cfg, sim_seconds) * (100.0 / sim_seconds)
    if compiled_ok:
        with threadpool_limits(limits=1, user_api="blas"):
            comp = _time_compiled(cfg, T, Y, sim_seconds, quick)
    else:
        comp = {**_NO_COMPILED, "compiled_note": compiled_note}
    st = _stats(total)
    # the faster of the paths a user can call step() on: numpy, or the compiled step() from Python
    best_path, best = "numpy", st["median"]
    py = comp.get("compiled_pystep_us_median")
    if py is not None and py < best:
        best_path, best = "compiled", py
    return {
        "name": case.name, "p": p, "n": n,
        "best_step_path": best_path, "best_step_us_median": best, "best_step_over_floor": best / fl,
        "step_us_median": st["median"], "step_us_p95": st["p95"], "step_count": st["count"],
        # thread CPU time of the same steps: unaffected by preemption on a shared machine
        "step_cpu_us_median": float(np.median(cpu_total)), "step_cpu_us_p95": float(np.percentile(cpu_total, 95)),
        "parts_us_median": {k: float(np.median(v)) for k, v in split.items()},
        "parts_us_p95": {k: float(np.percentile(v, 95)) for k, v in split.items()},
        "autodiff_step_us_median": autodiff,
        "floor_us": fl, "floor_memory_us": fl_mem, "floor_flops_us": fl_flop, "floor_packed_us": fl_packed,
        "sim_100s_s": sim_s, "sim_scaled_from_s": sim_seconds,
        **comp,
    }


def _fmt(v, spec=".1f", suffix=""):
    return "—" if v is None else f"{v:{spec}}{suffix}"


def _ratio(v):
    """A time over the floor; below 1 it cannot be a result (the floor is a lower bound), so it says so."""
    if v is None:
        return "—"
    return f"{v:.2f}×" + (" (measurement fault: below the floor)" if v < 1.0 else "")


def format_table(cases: list[dict]) -> str:
    """Two markdown tables: the numpy reference step by part, then every variant against the floor."""
    head = ("| case | p | step median (µs) | p95 | network | Γ | θ̂ | observer | control | floor (µs) "
            "| step/floor | floor, packed Γ (µs) | 100 s sim (s) |\n" + "|---" * 13 + "|\n")
    rows = []
    for c in cases:
        pm = c["parts_us_median"]
        scaled = "" if c["sim_scaled_from_s"] == 100.0 else f" (×{100 / c['sim_scaled_from_s']:g})"
        rows.append(
            f"| {c['name']} | {c['p']} | {c['step_us_median']:.1f} | {c['step_us_p95']:.1f} | {pm['network']:.1f} "
            f"| {pm['gamma']:.1f} | {pm['theta']:.1f} | {pm['observer']:.1f} | {pm['control']:.1f} "
            f"| {c['floor_us']:.1f} | {_ratio(c['step_us_median'] / c['floor_us'])} | {c['floor_packed_us']:.1f} "
            f"| {c['sim_100s_s']:.2f}{scaled} |")
    backends = sorted({b for c in cases for b in c.get("autodiff_step_us_median", {})})
    head2 = ("| case | floor (µs) | numpy step | compiled step() | compiled step()/floor | compiled, in-kernel "
             "| " + "".join(f"autodiff ({b}) step | " for b in backends)
             + "numpy 100 s sim (s) | compiled 100 s sim (s) | compiled sim, no excitation diag (s) |\n"
             + "|---" * (9 + len(backends)) + "|\n")
    rows2 = []
    for c in cases:
        scaled = "" if c["sim_scaled_from_s"] == 100.0 else f" (×{100 / c['sim_scaled_from_s']:g})"
        py = c.get("compiled_pystep_us_median")
        ratio = None if py is None else py / c["floor_us"]
        ad = c.get("autodiff_step_us_median", {})
        rows2.append(
            f"| {c['name']} | {c['floor_us']:.1f} | {c['step_us_median']:.1f} | {_fmt(py)} | {_ratio(ratio)} "
            f"| {_fmt(c.get('compiled_step_us_median'))} | "
            + "".join(f"{_fmt(ad.get(b))} | " for b in backends)
            + f"{c['sim_100s_s']:.2f}{scaled} | {_fmt(c.get('compiled_sim_100s_s'), '.3f', scaled)} "
            f"| {_fmt(c.get('compiled_sim_100s_s_no_excitation'), '.3f', scaled)} |")
    return (head + "\n".join(rows) + "\n\nAll variants, µs per step (medians):\n\n"
            + head2 + "\n".join(rows2) + "\n")


def run_bench(json_path: str | None = None, quick: bool = False, cases: str | None = None) -> int:
    """``lbdnn bench``: time the ``cases`` (comma-separated names, default all), print the table, write
    ``json_path`` if given; ``quick`` runs a few iterations only (checks the command, not the timings)."""
    selected = CASES
    if cases:
        want = {w.strip().replace("-", " ") for w in cases.split(",") if w.strip()}
        selected = tuple(c for c in CASES if c.name.replace("-", " ") in want)
        if not selected:
            from .errors import SettingsError

            raise SettingsError("--cases", f"none of {sorted(want)} is a case")
    quick = bool(quick)
    if json_path:   # before the benchmark, not after it: a bad path wastes no minute of timing
        from .io import check_output_file

        check_output_file(json_path, "--json")
    if not cases:   # the default run leaves out a case whose file this install lacks, and says so
        missing = [c for c in selected if c.toml is not None and _repo_file(c.toml) is None]
        for c in missing:
            print(f"{c.name}: left out, {c.toml} is not here (run lbdnn bench from a repository checkout)")
        selected = tuple(c for c in selected if c not in missing)
    from .experiments.common import build_network
    sizes = [build_network(_config(c)).num_params for c in selected]
    with threadpool_limits(limits=1, user_api="blas"):
        machine = machine_rates(sorted(set(sizes)), quick)
    from . import compiled

    comp_info = {"available": compiled.available(), "numba": None, "compile_s": None, "note": None}
    if comp_info["available"]:
        comp_info["numba"] = compiled.numba_version()
        with threadpool_limits(limits=1, user_api="blas"):
            comp_info["compile_s"] = compiled.compile_kernels()   # the first compile in this process
    else:
        comp_info["note"] = "numba is not importable: compiled timings are null (install lbdnn[fast])"
    results = [bench_case(c, machine, quick, comp_info["available"], comp_info["note"]) for c in selected]
    print(format_table(results))
    if comp_info["available"]:
        print(f"compiled path (numba {comp_info['numba']}): kernels compiled in {comp_info['compile_s']:.1f} s "
              "(once per process, not included in the compiled timings); — = case not supported by it.")
    else:
        print(comp_info["note"] + ".")
    print(f"copy bandwidth (GB/s, at each Γ size): "
          + ", ".join(f"p={p}: {v:.1f}" for p, v in machine["copy_bandwidth_GBps"].items())
          + f"; dgemm {machine['matmul_size']}³: {machine['matmul_GFLOPs']:.1f} GFLOP/s; one BLAS thread."
          + (" --quick: timings are not meaningful." if quick else ""))
    if json_path:
        from .io import atomic_write_bytes

        payload = {"cases": results, "machine": machine, "quick": quick, "compiled": comp_info}
        atomic_write_bytes(json_path, (json.dumps(payload, indent=2) + "\n").encode())
        print(f"written {json_path}")
    return 0
