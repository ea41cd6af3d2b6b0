"""``lbdnn bench [--json FILE] [--quick] [--cases …]``: how fast is one composite controller step?

For six cases — two-link 5×5 (p = 157), UUV 5×5 (p = 221), two-link 10×10 (p = 1062), the two-link with
a 5-block ResNet, the Duffing–van der Pol user plant of ``examples/`` (2×10; from a repository checkout
only) and the 7-DOF Franka Panda 5×5 (p = 237, a URDF arm: Pinocchio, traced; ``lbdnn run panda``; needs the
``robots`` extra) — this measures, on one BLAS thread (as the simulator runs):

* the median and p95 wall time of one full composite ``step()`` (network Φ and
  Φ', Γ update, θ̂ update, observer, control law: one compiled sample), and, through its Python methods
  (``compiled_step = False``, ``step_python_us_median``), each of those parts;
* the same step with the network's Jacobian by automatic differentiation
  (:mod:`lbdnn.autodiff`: CasADi always; torch.func and JAX when installed), keyed by backend
  in ``autodiff_step_us_median``;
* the machine's floor for the step: the memory traffic of reading and writing
  Γ once (16 p² bytes) at the measured copy bandwidth, and the step's
  O(p²) flops (``(4n + 2) p²``: ``K = ΓΦ'ᵀ``, the rank-n update and ``Γ⁺y``)
  at the measured matmul rate; the floor is the
  larger of the two (a roofline).  Both rates are the best of several tries in thread CPU time, so
  the floor is a lower bound even on a shared machine: a ratio below 1 is printed as a measurement
  fault, not a result.  ``floor_packed_us`` is the same floor with Γ stored as its upper triangle;
* the excitation diagnostics' work per window — the window's decomposition and Γ's Lanczos estimate, which
  run on the diagnostics thread and so escape the step's timing — in thread CPU time, and per step: one real
  window alone, best of several tries (``diagnostics_window_ms``, ``diagnostics_per_step_us``), and as the
  windows of the simulations below ran, beside the loop, their median (``diagnostics_run_window_ms``,
  ``diagnostics_run_per_step_us``: fresh data each window, the other core busy — what a run pays);
* a full 100 s closed-loop simulation on the default engine (controller + the compiled plant's RK4
  integration + logging, no measurement noise, no test-set logging), wall time, the median of
  :data:`SIM_RUNS` runs (each in ``sim_100s_runs_s``).  For p = 1062 a 10 s run is timed and scaled by
  10 (reported as ``sim_scaled_from_s``);
* in a full run (no ``--quick``, no ``--cases``), the wall time of a whole ``lbdnn run two-link`` in a
  fresh process (``run_two_link_s``).

The default engine is what is timed: every law is one numba kernel (:mod:`lbdnn.jit`), the plant and the
reference are traced CasADi functions (:meth:`lbdnn.plants.Plant.compile`).  The ``gamma`` part stays in
the JSON for its readers but is 0 for the composite law, whose Γ step runs inside its θ̂ kernel: the
table shows ``Γ + θ̂`` as one.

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

#: runs of each case's simulation; their median is ``sim_100s_s``
SIM_RUNS = 3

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
    total, split = [], {k: [] for k in ("network", "gamma", "theta", "observer", "diagnostics", "control")}
    cpu_total = []
    sinks = {k: [0] for k in ("network", "gamma", "adapt", "observer", "diagnostics")}
    timers = []
    if parts:
        timers = [_Timer(ctrl.network, "forward_and_jacobian", sinks["network"]),
                  _Timer(ctrl.adaptation.gain, "update", sinks["gamma"]),
                  _Timer(ctrl.adaptation, "update", sinks["adapt"]),
                  _Timer(ctrl.observer, "estimate", sinks["observer"]),
                  _Timer(ctrl.observer, "advance", sinks["observer"])]
        if getattr(ctrl, "excitation", None) is not None:
            timers.append(_Timer(ctrl.excitation, "add", sinks["diagnostics"]))
    for tm in timers:
        tm.__enter__()
    compiled = ctrl.compiled_step
    if parts:
        ctrl.compiled_step = False      # the parts are the Python methods': the compiled sample is one call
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
                net, gam, ada, obs, dia = (sinks[k2][0] / 1e3
                                           for k2 in ("network", "gamma", "adapt", "observer", "diagnostics"))
                split["network"].append(net)
                split["gamma"].append(gam)
                split["theta"].append(ada - gam)
                split["observer"].append(obs)
                split["diagnostics"].append(dia)
                split["control"].append(dt_ns / 1e3 - net - ada - obs - dia)
    finally:
        ctrl.compiled_step = compiled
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


def _time_sim(cfg, seconds):
    """``(wall seconds, work)``: one simulation's wall time, and the thread CPU seconds of each of its
    excitation windows' work where it ran, beside the loop (empty without a monitor)."""
    from .simulator import simulate

    plant, ref, ctrl = _controller(cfg)
    opt = _sim_options(cfg, seconds)
    t0 = time.perf_counter()
    simulate(plant, ctrl, ref, cfg.x0, cfg.xd0, opt)
    wall = time.perf_counter() - t0
    mon = getattr(ctrl, "excitation", None)
    return wall, ([] if mon is None else list(mon.work_seconds))


def _time_window(ctrl, T, Y, dt, reps):
    """``(ms, samples)``: thread CPU time of one excitation window's work — the window's decomposition and
    Γ's Lanczos estimate, which the diagnostics thread does once per window and the step's timing does not
    see — best of ``reps``; ``None`` without a monitor.

    The work depends on the window's data (its low-rank part takes as many pivots as the window excited
    directions), so the window is a real one: the last to close in a replay of the recorded run, and
    Γ's estimate starts from the vector the monitor had then (each try from that same vector, on a copy
    of Γ as the replay left it; the copy, made by the step in a run, is timed here too).  A replay too
    short to close a window (``--quick``) times random rows, of full rank: the work's upper end."""
    from .adaptation.diagnostics import _window_values

    mon = getattr(ctrl, "excitation", None)
    if mon is None:
        return None
    seen = []
    close = mon._close

    def grab():                      # the window's rows and the Lanczos vectors, as the monitor closes it
        if mon._history:
            mon._history[-1].result()  # the previous window's job has left its vectors (it may still run)
        seen.append((mon._Z[: mon._rows].copy(), mon._ritz.copy(), mon._ritz_top.copy()))
        close()

    mon._close = grab
    try:
        ctrl.reset()
        for k in range(len(T)):
            ctrl.step(T[k], Y[k])
    finally:
        del mon._close
    mon._publish(wait=True)          # no job of the replay may still move the Lanczos start
    if seen:
        Z, x0, xt0 = seen[-1]
    else:
        samples = max(1, int(round(mon.window / dt)))
        Z = np.random.default_rng(0).standard_normal((ctrl.n * samples, mon.p))
        x0, xt0 = mon._ritz.copy(), mon._ritz_top.copy()
    rows = Z.shape[0]

    def window():
        mon._ritz[:] = x0            # the job's start (it leaves its Ritz vectors there)
        mon._ritz_top[:] = xt0
        _window_values(Z, rows, mon.p, mon.rel_threshold, mon._gamma_job() if mon.gain is not None else None)

    return _best_cpu_time(window, reps) * 1e3, rows // ctrl.n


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
    flops = (4 * n + 2) * p * p      # K = ΓΦ'ᵀ (2np²), the rank-n update (2np²), Γ⁺y (2p²)
    flop = flops / (machine["matmul_GFLOPs"] * 1e9) * 1e6
    return max(mem, flop), mem, flop


# ----------------------------------------------------------------------------- the command

def bench_case(case: Case, machine: dict, quick: bool) -> dict:
    cfg = _config(case)
    steps = 12 if quick else case.steps
    sim_seconds = 0.2 if quick else case.sim_seconds
    with threadpool_limits(limits=1, user_api="blas"):
        T, Y = _record(cfg, steps)
        _, _, ctrl = _controller(cfg)
        p, n = ctrl.network.num_params, ctrl.n
        _time_steps(ctrl, T, Y, min(steps, 50))                 # warm-up
        total, _, cpu_total = _time_steps(ctrl, T, Y, steps)
        python_total, split, _ = _time_steps(ctrl, T, Y, steps, parts=True)
        autodiff = _time_autodiff(cfg, T, Y, steps)
        # best of 30 below p = 500 (≈ 0.3 ms a window: five tries moved the two-link's result by half between
        # runs), of 8 above (≈ 10 ms a window)
        win = _time_window(ctrl, T, Y, cfg.sim.dt, 2 if quick else (30 if p < 500 else 8))
        fl, fl_mem, fl_flop = floor_us(p, n, machine)
        fl_packed = floor_us(p, n, machine, packed=True)[0]
    with threadpool_limits(limits=1, user_api="blas"):
        # three runs, their median: one run's wall time moves by 20 % on a shared machine
        sims = [_time_sim(cfg, sim_seconds) for _ in range(1 if quick else SIM_RUNS)]
    sim_runs = [wall * (100.0 / sim_seconds) for wall, _ in sims]
    sim_s = float(np.median(sim_runs))
    in_run = [w for _, work in sims for w in work]
    run_ms = 1e3 * float(np.median(in_run)) if in_run and win is not None else None
    st = _stats(total)
    return {
        "name": case.name, "p": p, "n": n,
        "step_us_median": st["median"], "step_us_p95": st["p95"], "step_count": st["count"],
        # thread CPU time of the same steps: unaffected by preemption on a shared machine
        "step_cpu_us_median": float(np.median(cpu_total)), "step_cpu_us_p95": float(np.percentile(cpu_total, 95)),
        # the parts are timed on step() through the Python methods (compiled_step = False), whose total this is
        "step_python_us_median": float(np.median(python_total)),
        "parts_us_median": {k: float(np.median(v)) for k, v in split.items()},
        "parts_us_p95": {k: float(np.percentile(v, 95)) for k, v in split.items()},
        # the excitation diagnostics' cost is once per window: their mean, not their median, is their share
        "parts_us_mean": {k: float(np.mean(v)) for k, v in split.items()},
        "autodiff_step_us_median": autodiff,
        "floor_us": fl, "floor_memory_us": fl_mem, "floor_flops_us": fl_flop, "floor_packed_us": fl_packed,
        "sim_100s_s": sim_s, "sim_100s_runs_s": sim_runs, "sim_scaled_from_s": sim_seconds,
        # the diagnostics thread's work per window, and per step: what the step's own timing leaves out
        "diagnostics_window_ms": None if win is None else win[0],
        "diagnostics_window_samples": None if win is None else win[1],
        "diagnostics_per_step_us": None if win is None else 1e3 * win[0] / win[1],
        # … and as it ran in the simulations above, beside the loop: the median over their windows
        "diagnostics_run_window_ms": run_ms,
        "diagnostics_run_per_step_us": None if run_ms is None else 1e3 * run_ms / win[1],
    }


def _fmt(v, spec=".1f", suffix=""):
    return "—" if v is None else f"{v:{spec}}{suffix}"


def _ratio(v):
    """A time over the floor; below 1 it cannot be a result (the floor is a lower bound), so it says so."""
    if v is None:
        return "—"
    return f"{v:.2f}×" + (" (measurement fault: below the floor)" if v < 1.0 else "")


def format_table(cases: list[dict]) -> str:
    """Two markdown tables: the step by part, then the step (wall and thread CPU) and its variants against the floor."""
    head = ("| case | p | step median (µs) | p95 | step, Python methods | network | Γ + θ̂ | observer "
            "| excitation diag. (mean) | the rest | floor (µs) | step/floor | floor, packed Γ (µs) | 100 s sim (s) |\n"
            + "|---" * 14 + "|\n")
    rows = []
    for c in cases:
        pm = c["parts_us_median"]
        scaled = "" if c["sim_scaled_from_s"] == 100.0 else f" (×{100 / c['sim_scaled_from_s']:g})"
        rows.append(
            f"| {c['name']} | {c['p']} | {c['step_us_median']:.1f} | {c['step_us_p95']:.1f} "
            f"| {_fmt(c.get('step_python_us_median'))} | {pm['network']:.1f} "
            f"| {pm['gamma'] + pm['theta']:.1f} | {pm['observer']:.1f} | {c['parts_us_mean']['diagnostics']:.1f} "
            f"| {pm['control']:.1f} "
            f"| {c['floor_us']:.1f} | {_ratio(c['step_us_median'] / c['floor_us'])} | {c['floor_packed_us']:.1f} "
            f"| {c['sim_100s_s']:.2f}{scaled} |")
    backends = sorted({b for c in cases for b in c.get("autodiff_step_us_median", {})})
    head2 = ("| case | floor (µs) | step, wall | step, thread CPU | CPU/floor | "
             + "".join(f"autodiff ({b}) step | " for b in backends)
             + "diagnostics per step, on their thread: one window alone | in the runs | 100 s sim (s) |\n"
             + "|---" * (8 + len(backends)) + "|\n")
    rows2 = []
    for c in cases:
        scaled = "" if c["sim_scaled_from_s"] == 100.0 else f" (×{100 / c['sim_scaled_from_s']:g})"
        ad = c.get("autodiff_step_us_median", {})
        rows2.append(
            f"| {c['name']} | {c['floor_us']:.1f} | {c['step_us_median']:.1f} | {c['step_cpu_us_median']:.1f} "
            f"| {_ratio(c['step_cpu_us_median'] / c['floor_us'])} | "
            + "".join(f"{_fmt(ad.get(b))} | " for b in backends)
            + f"{_fmt(c.get('diagnostics_per_step_us'))} | {_fmt(c.get('diagnostics_run_per_step_us'))} "
            f"| {c['sim_100s_s']:.2f}{scaled} |")
    return (head + "\n".join(rows) + "\n\nThe step against the floor, µs (medians):\n\n"
            + head2 + "\n".join(rows2) + "\n")


def time_run_two_link() -> float:
    """Wall time (s) of a whole ``lbdnn run two-link`` (five methods, figures) in a fresh process."""
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", "import sys; from lbdnn.cli import main; sys.exit(main(sys.argv[1:]))",
                               "run", "two-link", "--out", out, "--no-progress"],
                              capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        from .errors import LbdnnError

        raise LbdnnError(f"lbdnn run two-link failed during the benchmark: {proc.stderr.strip()[-500:]}")
    return wall


def run_bench(json_path: str | None = None, quick: bool = False, cases: str | None = None) -> int:
    """``lbdnn bench``: time the ``cases`` (comma-separated names, default all), print the table, write
    ``json_path`` if given; ``quick`` runs a few iterations only (checks the command, not the timings)."""
    selected = CASES
    if cases:
        from .errors import SettingsError

        want = {w.strip().replace("-", " ") for w in cases.split(",") if w.strip()}
        names = {c.name.replace("-", " ") for c in CASES}
        unknown = sorted(want - names)
        if unknown or not want:       # a typo among good names ran the rest silently
            what = (f"{', '.join(unknown)} {'is not a case' if len(unknown) == 1 else 'are not cases'}" if unknown
                    else f"{cases!r} names no case")
            raise SettingsError("--cases", f"{what}; the cases: "
                                f"{', '.join(sorted(c.name.replace(' ', '-') for c in CASES))}")
        selected = tuple(c for c in CASES if c.name.replace("-", " ") in want)
    quick = bool(quick)
    if json_path is not None:   # before the benchmark, not after it: a bad path wastes no minute of timing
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
    results = [bench_case(c, machine, quick) for c in selected]
    print(format_table(results))
    run_s = None
    if not quick and not cases:
        run_s = time_run_two_link()
        print(f"`lbdnn run two-link` (five methods, figures), one fresh process: {run_s:.1f} s wall.")
    print(f"copy bandwidth (GB/s, at each Γ size): "
          + ", ".join(f"p={p}: {v:.1f}" for p, v in machine["copy_bandwidth_GBps"].items())
          + f"; dgemm {machine['matmul_size']}³: {machine['matmul_GFLOPs']:.1f} GFLOP/s; one BLAS thread."
          + (" --quick: timings are not meaningful." if quick else ""))
    if json_path is not None:
        from .io import atomic_write_bytes

        payload = {"cases": results, "machine": machine, "quick": quick, "run_two_link_s": run_s}
        atomic_write_bytes(json_path, (json.dumps(payload, indent=2) + "\n").encode())
        print(f"written {json_path}")
    return 0
