"""Resource limits, checked before any work: counts capped at documented maxima, memory estimated.

A run that would not fit is refused at the boundary with a :class:`SettingsError` naming the field, the
estimate and the limit, instead of a ``MemoryError`` traceback after minutes, or a machine that swaps
until it dies.  Two kinds of limit (docs/settings.md, "Resource limits"):

* **Counts** (:data:`MAXIMA`): seeds of one command, runs of one sweep, control periods of one run, RK4
  substeps, the NMPC horizon, test points, worker processes, the size of an input file.  Each default is
  far above any experiment in the docs; raise one deliberately with its environment variable, e.g.
  ``LBDNN_MAX_STEPS=50000000 lbdnn run …``.
* **Memory**: :func:`estimate_memory` adds up what a run holds at once — Γ (p² doubles, with the
  matrices built beside it), the per-step logs (steps × their width), the noise, the test set and its
  activations — and compares it with :func:`available_memory` (the least of the free memory, the
  cgroup limit and ``ulimit -v``).  ``LBDNN_MEMORY_LIMIT=64G`` replaces the detected amount.
"""
from __future__ import annotations

import math
import os
import resource
from dataclasses import dataclass
from pathlib import Path

from .errors import SettingsError


@dataclass(frozen=True)
class Maximum:
    default: int
    """The cap when its environment variable is not set."""
    what: str
    """What it counts (for the docs and the messages)."""

    def env(self, name: str) -> str:
        return f"LBDNN_MAX_{name.upper()}"


MAXIMA = {
    "seeds": Maximum(1000, "seeds of one `--seeds N` (or the ablation's, the outage study's)"),
    "runs": Maximum(100_000, "runs of one sweep (override tables × grid points × methods)"),
    "steps": Maximum(10_000_000, "control periods of one run, duration / dt"),
    "substeps": Maximum(1000, "RK4 steps per control period (sim.substeps), or MuJoCo steps (sim.dt / "
                              "robot.mujoco.timestep)"),
    "horizon": Maximum(200, "NMPC prediction horizon (mpc.horizon)"),
    "test_count": Maximum(1_000_000, "test points (metrics.test_count, or rows of metrics.test_points_file)"),
    "workers": Maximum(256, "worker processes of one sweep (--workers)"),
    "file_mb": Maximum(256, "size in MiB of one input file (settings, sweep, θ̂(0), test points, saved run)"),
}

MEMORY_ENV = "LBDNN_MEMORY_LIMIT"
_BASELINE = 300 * 2 ** 20   # the interpreter with numpy, scipy, matplotlib and CasADi loaded


def maximum(name: str) -> int:
    """The cap ``name`` of :data:`MAXIMA`: its ``LBDNN_MAX_<NAME>`` environment variable, else the default."""
    m = MAXIMA[name]
    raw = os.environ.get(m.env(name))
    if raw is None or raw.strip() == "":
        return m.default
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        raise SettingsError(m.env(name), f"must be a positive integer, got {raw!r}")
    return value


def check_count(field: str, value: int, name: str, what: str | None = None) -> None:
    """Refuse ``value`` above the cap ``name``, naming ``field`` and how to raise the cap."""
    cap = maximum(name)
    if value > cap:
        m = MAXIMA[name]
        raise SettingsError(field, f"{value:,} {what or m.what} exceed the maximum {cap:,}; if you mean it, "
                            f"raise the cap with {m.env(name)}=N (docs/settings.md, resource limits)")


def check_file_size(path, what: str) -> None:
    """Refuse an input file larger than the ``file_mb`` cap before reading it (missing files pass: the
    reader names them)."""
    try:
        size = os.stat(path).st_size
    except OSError:
        return
    cap = maximum("file_mb")
    if size > cap * 2 ** 20:
        raise SettingsError(str(path), f"the {what} is {format_bytes(size)}, more than the {cap} MiB an input file may have; "
                            f"raise the cap with {MAXIMA['file_mb'].env('file_mb')}=N if you mean it")


# ----------------------------------------------------------------------------- memory

def format_bytes(nbytes: float) -> str:
    """``nbytes`` in KiB, MiB, GiB or TiB, three significant digits (for the messages)."""
    for unit, scale in (("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes / 2 ** 10:.3g} KiB"


def parse_bytes(text: str) -> int:
    """``"64G"``, ``"512M"``, ``"2.5GiB"`` or a plain number of bytes."""
    t = text.strip().upper().removesuffix("IB").removesuffix("B")
    scale = {"K": 2 ** 10, "M": 2 ** 20, "G": 2 ** 30, "T": 2 ** 40}.get(t[-1:], 1)
    num = t[:-1] if scale != 1 else t
    try:
        value = float(num) * scale
    except ValueError:
        value = -1.0
    if not (math.isfinite(value) and value > 0):
        raise SettingsError(MEMORY_ENV, f"must be an amount of memory such as 64G or 512M, got {text!r}")
    return int(value)


def _read_int(path: str) -> int | None:
    try:
        text = Path(path).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _status_kib(key: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def available_memory() -> tuple[int, str]:
    """``(bytes, where the number comes from)``: what a new allocation may use in this process."""
    raw = os.environ.get(MEMORY_ENV)
    if raw:
        return parse_bytes(raw), f"set by {MEMORY_ENV}"
    found = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append((int(line.split()[1]) * 1024, "available on this machine (MemAvailable)"))
    except (OSError, ValueError, IndexError):
        pass
    limit, used = _read_int("/sys/fs/cgroup/memory.max"), _read_int("/sys/fs/cgroup/memory.current")
    if limit is not None and used is not None:
        found.append((max(0, limit - used), "left under this container's memory limit (cgroup memory.max)"))
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        vm = (_status_kib("VmSize") or 0) * 1024
        found.append((max(0, soft - vm), "left under this process's address-space limit (ulimit -v)"))
    if not found:
        try:
            found.append((os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "free on this machine"))
        except (ValueError, OSError):
            return 2 ** 62, "unknown (no limit applied)"
    return min(found)


def param_count(network: dict, n: int) -> int:
    """p of the network described by a ``network`` settings table, without building it."""
    from .network import MLP
    from .network_resnet import ResNet

    cls = ResNet if network.get("architecture") == "resnet" else MLP
    return cls.count_params(2 * n, n, int(network["hidden_layers"]), int(network["neurons"]))


def log_width(n: int) -> int:
    """Doubles a run logs per step for a plant of ``n`` coordinates (an upper estimate): x, ẋ, the references,
    u, u_cmd, y, f, f̂, lost and the diagnostics."""
    return 10 * n + 16


def estimate_memory(settings: dict) -> list[tuple[str, int, str]]:
    """What one run of ``settings`` (``cfg.to_dict()``) holds at its peak: ``[(field, bytes, what), …]``.

    Deliberately an upper estimate of the large arrays only (8-byte doubles): Γ and the matrices made
    beside it (Γ(0), the identity it starts from, the copy of Γ an excitation window is decomposed from
    and LAPACK's own copy of it) for the composite law, and the monitor's two buffers of window rows;
    every method's per-step log (kept until the figures are drawn); the noise; the test set with the
    network's activations over it.
    """
    n = len(settings["x0"])
    sim, net, met = settings["sim"], settings["network"], settings["metrics"]
    methods = list(settings["methods"])
    p = param_count(net, n)
    steps = math.ceil(float(sim["duration"]) / float(sim["dt"]))
    dbl = 8
    parts = []
    width = net["neurons"]
    if any(m in ("composite", "tracking") for m in methods):
        mats = 5 if "composite" in methods else 1
        field = "network.neurons" if net["neurons"] >= net["hidden_layers"] else "network.hidden_layers"
        parts.append((field, mats * p * p * dbl + 8 * n * p * dbl,
                      f"Γ and the matrices beside it: {mats} × p² doubles with p = {p:,} network parameters"))
        # the monitor's two buffers of √Δt·Φ' rows: a 1 s window's samples, or the run's if fewer (its room)
        samples = max(16, min(math.ceil(1.25 / float(sim["dt"])) + 2, steps))
        parts.append(("sim.dt", 2 * n * samples * p * dbl,
                      f"the excitation window's two row buffers: {samples:,} samples × {n} × {p:,} doubles"))
    lw = log_width(n)
    field = "sim.duration" if float(sim["dt"]) >= 0.01 else "sim.dt"
    parts.append((field, len(methods) * steps * lw * dbl + steps * 2 * n * dbl,
                  f"logs: {len(methods)} method(s) × {steps:,} steps × {lw} values, and the noise"))
    count = int(met["test_count"])
    if met.get("test_points_file"):
        try:   # a file's rows: bounded by its size (≥ 2 bytes a number in text, 8 in .npy)
            count = max(1, os.stat(met["test_points_file"]).st_size // (2 * 2 * n))
        except OSError:
            pass
    field = "metrics.test_points_file" if met.get("test_points_file") else "metrics.test_count"
    layers = int(net["hidden_layers"]) + 1
    parts.append((field, count * (3 * n + 3 * width * layers) * dbl,
                  f"test set: {count:,} points and the network's activations over them"))
    return parts


#: a nonlinear-MPC step against one of the work units of :func:`estimate_work` (a solve ≈ 0.5 ms, a composite
#: step at p = 157 ≈ 55 µs on the machine of docs/performance.md)
_MPC_STEP_WORK = 250_000


def estimate_work(settings: dict) -> float:
    """A relative estimate of one run's computing time (arbitrary units), for ordering a sweep's runs
    longest first: per control period, the composite law's O(p²) Γ step, a network's forward pass and
    Jacobian for the other Lb-DNN laws, a solve for the MPC.  Settings it cannot read give 0 (only the
    order depends on it; the sweep's own checks report what is wrong with them)."""
    try:
        n = len(settings["x0"])
        sim, net = settings["sim"], settings["network"]
        steps = float(sim["duration"]) / float(sim["dt"])
        p = param_count(net, n)
        per_step = {"composite": p * p + 4 * n * p, "tracking": 4 * n * p, "observer": 10.0 * n, "pd": 5.0 * n,
                    "mpc": float(_MPC_STEP_WORK)}
        work = steps * sum(per_step.get(m, 4 * n * p) for m in settings["methods"])
    except (KeyError, TypeError, ValueError, ZeroDivisionError, OverflowError):
        return 0.0
    return work if math.isfinite(work) else 0.0


def check_memory(settings: dict, concurrent: int = 1) -> None:
    """Refuse ``settings`` (× ``concurrent`` runs at once) if its estimate exceeds :func:`available_memory`."""
    check_allocation(estimate_memory(settings), concurrent, _BASELINE)


def check_allocation(parts: list[tuple[str, int, str]], concurrent: int = 1, baseline: int = 0) -> None:
    """Refuse allocating ``parts`` (``[(field, bytes, what), …]``, × ``concurrent``, plus ``baseline`` bytes
    each) where it exceeds :func:`available_memory`, naming the field of the largest part."""
    total = baseline + sum(b for _, b, _ in parts)
    need = total * concurrent
    avail, source = available_memory()
    if need <= avail:
        return
    field, _, what = max(parts, key=lambda part: part[1])
    times = f" × {concurrent} runs at once" if concurrent > 1 else ""
    raise SettingsError(field, f"the run needs about {format_bytes(total)}{times} of memory (mostly {what}), more than the "
                        f"{format_bytes(avail)} {source}; make it smaller{', use fewer workers' if concurrent > 1 else ''}, "
                        f"or set {MEMORY_ENV} if you know it fits (docs/settings.md, resource limits)")


def check_run_resources(cfg) -> None:
    """Memory of one :class:`~lbdnn.config.ExperimentConfig`, before any array is made."""
    check_memory(cfg.to_dict())


def check_sweep_resources(settings_list, concurrent: int = 1) -> None:
    """The largest of a sweep's pending runs, ``concurrent`` at once, must fit (checked before any starts)."""
    if not settings_list:
        return
    biggest = max(settings_list, key=lambda s: sum(b for _, b, _ in estimate_memory(s)))
    check_memory(biggest, concurrent=min(concurrent, len(settings_list)))
