"""Excitation and identification diagnostics (the paper's Limitations: PE is hard to verify online).

The composite law identifies θ only along the directions its regressor ``Φ'(X, θ̂)`` excites; the
paper's parameter-convergence result (Remark on the PE property) asks for uniform persistence of
excitation, ``∫_t^{t+T} Φ'ᵀΦ' dτ ≥ φ1 I_p`` for all ``t``.  :class:`ExcitationMonitor` measures that
online, cheaply:

- per control step it adds the rank-``n`` term ``Δt Φ'ᵀΦ'`` to the window information matrix
  ``W = ∫_window Φ'ᵀΦ' dt`` (the same ``Φ'ᵀΦ'`` that drives ``d/dt Γ⁻¹``) by storing its factor, the
  ``n`` rows ``√Δt Φ'`` — O(n p) per step, well inside the step's O(n p²) budget;
- once per window (tumbling windows of ``window`` seconds of closed-loop data, default 1 s) it
  splits ``W = ZᵀZ`` (through the smaller Gram matrix ``ZZᵀ`` when the window holds fewer than ``p``
  rows: the same nonzero eigenvalues) into its part of low rank and a rest below a hundredth of the
  rank threshold by a pivoted Cholesky factorization (:func:`window_tridiagonal`: a smooth trajectory
  excites some 20–70 of p = 157 directions above that level, so this takes O(p k²) and a few passes
  over the rows, not the O(p³) of a whole decomposition, which only windows of high rank get), reduces
  that part to tridiagonal form and reads off its extreme eigenvalues and how many exceed the threshold
  by Sturm counts (:mod:`lbdnn.adaptation.tridiagonal`; λ_max to rounding, the count exact, λ_min given
  as 0 when below the resolution) and, when it watches a least-squares gain, Γ's extreme eigenvalues,
  estimated by Rayleigh–Ritz on 15 Lanczos vectors warm-started from the previous window's vectors (its
  λ_min's and λ_max's), that λ_max vector and the window's leading directions
  (:meth:`LeastSquaresGain.extremes_job`; O(p²) per vector, no O(p³) decomposition — ``gamma_exact=True``
  computes them exactly with ``eigvalsh``); it then
  starts a new window (on a diagnostics thread, off the control step: ``background``).
  Between windows the last values are held, so every logged sample has a value
  (NaN before the first window closes).

Logged per sample (keys of :meth:`ExcitationMonitor.values`): ``excitation_min`` /
``excitation_max`` (λ_min and λ_max of the last completed window's ``W``), ``excitation_rank`` (the
number of eigenvalues of ``W`` above ``rel_threshold · λ_max(W)``: how many directions of θ the
window excited appreciably), ``excitation_windows`` (windows completed so far: where it steps, a
window closed) and, with a gain, ``lambda_min_gamma`` / ``lambda_max_gamma`` (λ_min(Γ), λ_max(Γ) at the
last window end: Ritz values, so ``lambda_min_gamma`` ≥ λ_min(Γ) and ``lambda_max_gamma`` ≤ λ_max(Γ), while
the per-step certificates ``lambda_min_gamma_lb`` and the gain's ū bound them from the other side;
measured, unlike the bounds ``gains.gamma_min``/``gamma_max`` imposed on them).  Samples without feedback never reach the monitor (adaptation is frozen then), so a
window is ``window`` seconds of *closed-loop* data.

:func:`excitation_summary` turns the log into the run verdict ``persistently_exciting`` and the
numbers behind it (docs/diagnostics.md explains the criterion and what it can and cannot mean when
``p ≫ n``).
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

from ..errors import SettingsError, check_array, check_integer, check_number
from ..jit import borrowed, kernel
from ..limits import available_memory, format_bytes
from ..watch import slot
from .least_squares import WINDOW_DIRECTIONS, dots_4x2, matvec
from .pivoted_cholesky import gram_pivoted_cholesky
from .tridiagonal import count_above, tridiagonal_extremes, tridiagonalize

#: keys every LbDNN controller with a monitor logs each sample (with a gain: also lambda_min_gamma, lambda_max_gamma).
EXCITATION_KEYS = ("excitation_min", "excitation_max", "excitation_rank", "excitation_windows")
#: the default rank threshold: an eigenvalue of W counts as an excited direction above this fraction of λ_max
DEFAULT_REL_THRESHOLD = 1e-6
#: a window's Gram matrix is split as ``L₁L₁ᵀ + S`` (:func:`window_tridiagonal`) once ``trace S`` is below
#: this fraction of the rank threshold (``rel_threshold · max_i A_ii`` for the smaller Gram matrix ``A``, at
#: most ``rel_threshold · λ_max``):
#: fine enough that the count above the threshold is exact but where an eigenvalue lies within
#: ``trace S`` of it (then the whole ``W`` is reduced), coarse enough that a noisy window, whose
#: eigenvalues reach down to rounding level, is of low rank at it (27–69 of p = 157 pivots, median 44,
#: on the two-link's paper preset).
LOW_RANK_RESOLUTION = 1e-2
#: at most this share of ``m`` pivots before the window counts as not of low rank and its whole Gram
#: matrix is formed and reduced instead
LOW_RANK_SHARE = 0.5
#: power steps on ``L₁ᵀL₁`` for the Ritz vector whose Rayleigh quotient sharpens λ_max(W) (a k × k product
#: each: negligible)
POWER_STEPS = 30


def _window_values(Z: np.ndarray | None, rows: int, p: int, rel_threshold: float, gamma_job) -> dict:
    """The values of one closed window: the extreme eigenvalues of ``ZᵀZ`` (``Z``'s first ``rows`` rows) and
    the number above ``rel_threshold · λ_max``, from the tridiagonal matrix of :func:`window_tridiagonal`
    (kept: :attr:`ExcitationMonitor.last_spectrum` computes a whole spectrum from it when asked) and, with
    ``gamma_job``, Γ's extremes.  Runs on the diagnostics thread (the kernels compiled, without the
    interpreter lock).  Never raises: non-finite data, or a decomposition that cannot complete, give NaN
    (a diagnostic must not stop the loop it watches).  ``"thread_cpu_s"``: the thread CPU time it took."""
    start = time.thread_time()
    try:
        tri = _window_tridiagonal(Z, rows, p, LOW_RANK_RESOLUTION * rel_threshold)
        directions = tri[6]
        values = _spectrum_values(tri, rel_threshold)
        if values is None:  # an eigenvalue within the low-rank part's resolution of the threshold: exactly
            tri = _window_tridiagonal(Z, rows, p, 0.0)
            values = _spectrum_values(tri, rel_threshold)
    except (np.linalg.LinAlgError, ValueError, ArithmeticError):
        tri = (np.zeros(0), np.zeros(0), p, True, 0.0, 0.0, np.zeros((0, p)))
        directions = tri[6]
        values = (math.nan, math.nan, math.nan)
    lo, top, rank = values
    out = {"excitation_min": float(lo), "excitation_max": float(top), "excitation_rank": rank,
           "spectrum": tri[:6]}
    if gamma_job is not None:
        try:
            lo, hi = gamma_job(directions)     # the window's leading directions join Γ's Lanczos subspace
        except (np.linalg.LinAlgError, ValueError, ArithmeticError):
            lo = hi = math.nan
        out["lambda_min_gamma"], out["lambda_max_gamma"] = float(lo), float(hi)
    out["thread_cpu_s"] = time.thread_time() - start
    return out


#: the keys of a window's result that are not logged values (:meth:`ExcitationMonitor.values`)
_NOT_LOGGED = ("spectrum", "thread_cpu_s")


def _spectrum_values(tri, rel_threshold):
    """``(λ_min, λ_max, count above rel_threshold · λ_max)`` of a window from :func:`_window_tridiagonal`'s
    result, or None when the low-rank part cannot decide the count: an eigenvalue within its resolution
    ``trace S`` of the threshold."""
    d, e, p, bad, top_lb, rest = tri[:6]
    q = -1 if bad else d.size
    if q < 0:
        return math.nan, math.nan, math.nan
    if q == 0:
        return 0.0, 0.0, 0.0
    lo, top = tridiagonal_extremes(d, e, q, q == p)     # λ_min only where it is not 0 (below)
    top = max(top, top_lb)
    if not top > 0:
        return 0.0, (top if top == top else math.nan), (0.0 if top == top else math.nan)
    count = count_above(d, e, q, rel_threshold * (top + rest))      # sure to be above the threshold
    if rest > 0.0 and count_above(d, e, q, rel_threshold * top - rest) != count:
        return None
    if q < p:            # the other p − q eigenvalues of ZᵀZ: exactly 0 (the Gram route), or in [0, trace S]
        lo = 0.0
    return lo, top, float(count)


def _window_tridiagonal(Z: np.ndarray | None, rows: int, p: int, resolution: float) -> tuple:
    """``(d, e, p, bad, top_lb, rest, directions)``: the tridiagonal matrix of the window's ``ZᵀZ`` from
    :func:`window_tridiagonal` (``d`` of the size taken, 0 for an empty window), ``bad`` for non-finite
    data, a lower bound of λ_max, the resolution ``trace S`` of the low-rank part (0: exact) and the
    window's leading directions in θ (rows; none on the exact route)."""
    d, e = np.zeros(max(p, 1)), np.zeros(max(p, 1))
    directions = np.empty((WINDOW_DIRECTIONS, max(p, 1)))
    if Z is None or rows == 0:
        return d[:0], e[:0], p, False, 0.0, 0.0, directions[:0]
    q, top_lb, rest, nd = window_tridiagonal(Z, rows, d, e, resolution, directions)
    return d[: max(q, 0)], e[: max(q - 1, 0)], p, q < 0, top_lb, rest, directions[:nd, :p]


def _full_spectrum(tridiagonal) -> np.ndarray:
    """All ``p`` eigenvalues (ascending) of a window's ``ZᵀZ`` from its tridiagonal form (``_window_values``'s
    ``"spectrum"``): those of the tridiagonal matrix, with the Gram route's ``p − q`` exact zeros."""
    import scipy.linalg

    d, e, p, bad = tridiagonal[:4]
    if bad:
        return np.full(p, np.nan)
    q = d.size
    ev = scipy.linalg.eigvalsh_tridiagonal(d, e) if q > 1 else d.copy()
    if q < p:
        ev = np.concatenate((np.zeros(p - q), np.maximum(ev, 0.0)))
    return ev


@kernel
def window_add(Z, rows, elapsed, H, dt, window):
    """One sample into the open window: the rows ``√Δt · H`` stacked in ``Z`` from row ``rows``, ``Δt`` added
    to the window's ``elapsed`` time.  Returns ``(rows, elapsed, full)``; ``Z`` must have room for them."""
    n, p = H.shape
    if rows + n > Z.shape[0]:
        raise IndexError("the excitation window's row buffer is full")
    sq = math.sqrt(dt)
    for i in range(n):
        for q in range(p):
            Z[rows + i, q] = H[i, q] * sq
    elapsed += dt
    return rows + n, elapsed, elapsed >= window * (1.0 - 1e-9)


@kernel
def window_tridiagonal(Z, rows, d, e, resolution, directions):
    """A tridiagonal matrix ``(d, e)`` whose eigenvalues are the nonzero ones of ``ZᵀZ`` (``Z``'s first
    ``rows`` rows) to within ``rest``, the other ``p − q`` lying in ``[0, rest]``.  Returns ``(q, top_lb,
    rest, nd)``: ``q`` the matrix's size (−1 for non-finite data), ``top_lb`` a lower bound of λ_max(ZᵀZ)
    (0 when not computed), ``rest`` 0 when the eigenvalues are exact to rounding, and ``nd`` rows of
    ``directions`` (up to its row count) written with the window's leading directions in θ: the factor's
    first columns (in θ's coordinates ``Zᵀ`` times them when ``rows < p``), which span what the window
    excited most (none on the exact route).

    The window's Gram matrix ``A`` (``ZᵀZ``, or the smaller ``ZZᵀ`` when ``rows < p``: the same nonzero
    eigenvalues; ``m = min(rows, p)``) is split by :func:`~lbdnn.adaptation.pivoted_cholesky.
    gram_pivoted_cholesky` into ``L₁L₁ᵀ + S``, ``S ⪰ 0``, ``rest = trace S ≤ resolution · max_i A_ii``,
    without forming ``A``, and the ``k × k`` matrix ``L₁ᵀL₁`` is reduced (``q = k``): each of its
    eigenvalues lies within ``rest`` below one of ``A``'s, and ``A``'s others in ``[0, rest]``.  The
    Rayleigh quotient of ``A`` at ``L₁``'s top Ritz vector gives ``top_lb``, λ_max to second order in
    ``rest``.  With ``resolution = 0``, or a window not of low rank (more than ``LOW_RANK_SHARE · m``
    pivots needed), the whole ``A`` is formed and reduced (``q = m``, exact to rounding) — the O(m³)
    Householder step the low-rank route replaces by O(m k²) work and a few passes over ``Z``."""
    p = Z.shape[1]
    Zr = Z[:rows]
    m = min(rows, p)
    X = gram_rows_of(Zr)                      # A = XXᵀ, the smaller Gram matrix
    L1t = np.empty((int(LOW_RANK_SHARE * m) if resolution > 0.0 else 0, m))
    k, rest = gram_pivoted_cholesky(X, L1t, np.empty(m), resolution)
    if k == -2:                               # a NaN or an infinity in the window (or squares past overflow)
        return -1, 0.0, 0.0, 0
    if k < 0 or resolution <= 0.0:            # the whole Gram matrix, reduced
        A = np.empty((m, m))
        gram_matrix(X, A)
        tridiagonalize(A, d, e, np.zeros(m), np.zeros(m), np.empty(m))
        return m, 0.0, 0.0, 0
    if k == 0:
        return 0, 0.0, rest, 0
    L1t = L1t[:k]
    nd = min(k, directions.shape[0])
    for c in range(nd):
        out = directions[c]
        if rows >= p:                         # the factor's rows are θ's coordinates
            for q in range(p):
                out[q] = L1t[c, q]
        else:                                 # … or the window's rows': θ's are Zᵀ times them
            for q in range(p):
                out[q] = 0.0
            for i in range(rows):
                f = L1t[c, i]
                zi = Zr[i]
                for q in range(p):
                    out[q] += f * zi[q]
    C = np.empty((k, k))
    gram_matrix(L1t, C)                       # L₁ᵀL₁
    top_lb = _top_rayleigh_quotient(X, L1t, C)
    tridiagonalize(C, d, e, np.zeros(k), np.zeros(k), np.empty(k))
    return k, top_lb, rest, nd


@kernel
def _top_rayleigh_quotient(X, L1t, C):
    """``yᵀAy / yᵀy`` for ``A = XXᵀ`` and ``y = L₁s``, ``s`` from :data:`POWER_STEPS` power steps on
    ``C = L₁ᵀL₁`` (whose top eigenvector makes ``y`` ``L₁L₁ᵀ``'s): a lower bound of λ_max(A), with an
    error second order in the distance of ``y`` from ``A``'s top eigenvector."""
    k, m = L1t.shape
    length = X.shape[1]
    s = np.empty(k)
    t = np.empty(k)
    for c in range(k):
        s[c] = C[c, 0]
    for _ in range(POWER_STEPS):
        nrm = 0.0
        for c in range(k):
            nrm += s[c] * s[c]
        nrm = math.sqrt(nrm)
        if not nrm > 0.0:
            return 0.0
        for c in range(k):
            s[c] /= nrm
        matvec(C, s, t)
        s, t = t, s
    y = np.zeros(m)
    for c in range(k):
        sc = s[c]
        lc = L1t[c]
        for r in range(m):
            y[r] += sc * lc[r]
    u = np.zeros(length)                      # Xᵀy: one pass over the window's rows
    for r in range(m):
        yr = y[r]
        x = X[r]
        for q in range(length):
            u[q] += yr * x[q]
    yy = 0.0
    for r in range(m):
        yy += y[r] * y[r]
    uu = 0.0
    for q in range(length):
        uu += u[q] * u[q]
    return uu / yy if yy > 0.0 else 0.0


@kernel
def gram_rows_of(Zr):
    """The rows whose dot products make ``Zr``'s smaller Gram matrix: those of ``Zrᵀ`` (copied row-major)
    when ``Zr`` has at least as many rows as columns, else ``Zr``'s own."""
    m, p = Zr.shape
    return np.ascontiguousarray(Zr.T) if m >= p else Zr


@kernel
def gram_matrix(X, A):
    """``A = XXᵀ`` (``X`` row-major; the window's :func:`gram_rows_of`, or ``L₁ᵀ``), four rows against two at a
    time (:func:`~lbdnn.adaptation.least_squares.dots_4x2`), exactly symmetric.

    Our loops, not BLAS: numba calls the BLAS that SciPy bundles, loads it at its first call — after any
    thread limit the caller set — and that BLAS then ran the product on its own threads, which took the
    control loop's core: the step after each window close waited 1 ms (measured, two-link 5×5).  As fast
    as one BLAS thread here (0.17 ms at 200 × 157; 1.5 against 1.3 ms at 200 × 1062; 0.8 ms at the UUV's
    600 × 221, where two rows against two took 1.0)."""
    X, A = borrowed((X, A))    # owned by the caller: the row views below count no references
    k = X.shape[0]
    for a in range(0, k, 4):                 # rows past the end repeat the last one (the same numbers)
        a1, a2, a3 = min(a + 1, k - 1), min(a + 2, k - 1), min(a + 3, k - 1)
        for b in range(a, k, 2):             # from a: the block's own pairs too, both ways
            b1 = min(b + 1, k - 1)
            s00, s01, s10, s11, s20, s21, s30, s31 = dots_4x2(X[a], X[a1], X[a2], X[a3], X[b], X[b1])
            A[a, b] = A[b, a] = s00
            A[a, b1] = A[b1, a] = s01
            A[a1, b] = A[b, a1] = s10
            A[a1, b1] = A[b1, a1] = s11
            A[a2, b] = A[b, a2] = s20
            A[a2, b1] = A[b1, a2] = s21
            A[a3, b] = A[b, a3] = s30
            A[a3, b1] = A[b1, a3] = s31


_WORKER = None


def _forget_worker() -> None:
    """In a forked child: the parent's thread does not exist here, and its executor would queue jobs that
    never run (a hang at the first window).  The child starts its own on first use."""
    global _WORKER
    _WORKER = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_worker)


def _worker():
    """The one diagnostics thread of the process (LAPACK releases the GIL: the control loop goes on)."""
    global _WORKER
    if _WORKER is None:
        from concurrent.futures import ThreadPoolExecutor

        _WORKER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="lbdnn-diagnostics")
    return _WORKER


class _Done:
    """A result already computed (the ``background=False`` path), with the interface of a future."""

    def __init__(self, value):
        self.value = value

    def done(self) -> bool:
        return True

    def result(self):
        return self.value


class ExcitationMonitor:
    """Windowed excitation ``∫_window Φ'ᵀΦ' dt`` and Γ's extremes, computed once per window.

    Parameters
    ----------
    p : int
        Number of network parameters.
    window : float
        Window length (s of closed-loop data); the windows tumble (do not overlap).
    rel_threshold : float
        An eigenvalue of the window matrix counts as an excited direction when it exceeds
        ``rel_threshold · λ_max`` (default 1e-6: its sensitivity ``√λ`` — how much a unit parameter
        error along it moves ``Φ`` over the window — is at least 0.1 % of the best-excited direction's).
    gain : LeastSquaresGain, optional
        Also report λ_min(Γ), λ_max(Γ) of this gain at each window end.
    gamma_exact : bool
        Compute them exactly (``eigvalsh``, O(p³): ≈ 150 ms at p = 1062) instead of the default Lanczos
        estimates (:func:`~lbdnn.adaptation.least_squares.gamma_extremes`, 15 products with Γ and the
        window's directions, ≈ 10 ms there).
    background : bool
        Compute each closed window's decompositions on a diagnostics thread, not in the control step
        that closes the window.  The step then only hands over the window's rows and a copy of Γ;
        :meth:`values` shows a window's numbers once they are computed (a step or more later — they
        describe the window as it closed, never a later Γ), and a simulation's log is rebuilt after the
        run (:meth:`settle`) so that it is the same as with ``background=False``, bit for bit.  At most
        one window is in flight: a step that closes a window while the previous one is still being
        decomposed waits for it.  The decompositions are compiled, run without Python's interpreter
        lock and on no thread but this one (no BLAS: :func:`gram_matrix`), so the control loop is not held
        up by them.  Measured on a 2-vCPU machine (two-link 5×5, a 3,000-sample run replayed through
        ``step()``): the 99.9th-percentile step 83–91 µs instead of 1.1 ms, the mean 27 instead of 35 µs,
        the median unchanged; on an earlier day at p = 1062, a 10 s run 0.9–1.0 s instead of 1.57 s, its
        worst step 31–39 ms instead of 89–93 ms (Γ's copy and, when the thread falls behind, the wait).
        ``False`` computes them in the closing step.
    """

    def __init__(self, p: int, window: float = 1.0, rel_threshold: float = DEFAULT_REL_THRESHOLD, gain=None,
                 background: bool = True, gamma_exact: bool = False):
        self.p = check_integer("p", p, 1)
        self.window = check_number("window", window)          # seconds
        self.rel_threshold = check_number("rel_threshold", rel_threshold)
        if not self.rel_threshold < 1:
            raise SettingsError("rel_threshold", f"must be in (0, 1), got {rel_threshold!r}")
        if gain is not None and getattr(gain, "p", self.p) != self.p:
            raise SettingsError("gain", f"is a gain of p = {gain.p} parameters; the monitor is for p = {self.p}")
        self.gain = gain
        self.background = bool(background)
        self.gamma_exact = bool(gamma_exact)
        self._Z: np.ndarray | None = None     # rows √Δt·Φ' of the open window (allocated on first use)
        self._spare: np.ndarray | None = None  # the other buffer: the window being decomposed
        self._history: list = []              # one future (or _Done) per closed window
        self._counts = np.zeros(2, dtype=np.int64)   # the open window's rows, the windows closed (bind)
        self._clock = np.zeros(1)                    # the open window's seconds
        self.reset()

    # The counters live in two small arrays, which a controller's compiled step writes in place (bind).
    _rows = slot("_counts", 0, int)
    windows = slot("_counts", 1, int, "Windows closed so far.")
    _elapsed = slot("_clock", 0, float)

    def bind(self, counts: np.ndarray, clock: np.ndarray) -> None:
        """Keep the counters in ``counts`` (two int64: the open window's rows, the windows closed) and ``clock``
        (one float64: its seconds) — views of a controller's state arrays, which its compiled step writes in
        place — from their values now."""
        counts[:] = self._counts
        clock[:] = self._clock
        self._counts, self._clock = counts, clock

    def __getstate__(self):   # futures do not pickle: finish them
        state = self.__dict__.copy()
        state["_history"] = [_Done(f.result()) for f in self._history]
        return state

    def reset(self) -> None:
        for f in self._history:                # nothing of the previous run may land in this one
            f.result()
        self._history = []
        self._published = 0
        self._rows = 0
        self._elapsed = 0.0
        self.windows = 0
        nan = float("nan")
        self._values = {"excitation_min": nan, "excitation_max": nan, "excitation_rank": nan,
                        "excitation_windows": 0.0}
        # the Lanczos start of the first window and its vector for Γ's top: fixed, so that a run repeats bit
        # for bit
        self._ritz = np.random.default_rng(0).standard_normal(self.p)
        self._ritz_top = np.full(self.p, 1.0 / math.sqrt(self.p))
        if self.gain is not None:
            lo, hi = self._gamma_job()()
            self._values.update(lambda_min_gamma=float(lo), lambda_max_gamma=float(hi))
        self._initial = dict(self._values)

    def _gamma_job(self):
        """A function ``job(directions=None)`` giving Γ's extremes as Γ is now (a snapshot: Γ may move on before
        it runs; ``directions``: the window's, for the Lanczos estimate's subspace); the Lanczos estimate
        leaves its vectors in ``_ritz`` and ``_ritz_top`` for the next window's (one window in flight)."""
        scalar = getattr(self.gain, "_scalar0", None)
        if self.gain.updates == 0 and scalar is not None:      # Γ(0) = γ0 I: known spectrum
            return lambda directions=None: (float(scalar), float(scalar))
        if not self.gamma_exact:
            return self.gain.extremes_job(self._ritz, self._ritz_top)
        spectrum = self.gain.spectrum_job()
        return lambda directions=None: (lambda ev: (ev[0], ev[-1]))(spectrum())

    @property
    def work_seconds(self) -> np.ndarray:
        """The thread CPU seconds each closed window's work took where it ran (the diagnostics thread, beside
        the loop, by default): what the monitor costs a run, window by window (waits for one in flight).  In a
        process that has to compile the kernels first, the first window's includes that compile."""
        return np.array([f.result()["thread_cpu_s"] for f in self._history], dtype=float)

    @property
    def last_spectrum(self) -> np.ndarray | None:
        """The last closed window's full spectrum of W (ascending), or None (waits for it if in flight): to
        within the window's resolution (its low-rank part's ``trace S``, at most a hundredth of the rank
        threshold), eigenvalues below it as 0; :meth:`window_spectrum` is exact."""
        return _full_spectrum(self._history[-1].result()["spectrum"]) if self._history else None

    def add(self, H: np.ndarray, dt: float) -> bool:
        """Add ``dt · HᵀH`` (``H = Φ'``, n×p) to the window; close it when it is full. True if it closed.

        ``W = Σ dt HᵀH = ZᵀZ`` with ``Z`` the stacked rows ``√dt · H``: the step only stores those
        ``n`` rows (O(n p)); the products are formed once per window (:func:`window_tridiagonal`).
        """
        H = check_array("H", H, (None, self.p), finite=False)   # non-finite rows give NaN values, never raise
        dt = check_number("dt", dt)
        self._rows, self._elapsed, full = window_add(self.room(H.shape[0], dt), self._rows, self._elapsed, H, dt,
                                                     self.window)
        if full:
            self._close()
            return True
        return False

    def room(self, n: int, dt: float, left: int | None = None) -> np.ndarray:
        """The row buffer of the open window, with room for one more sample of ``n`` rows at ``dt`` — or, given
        ``left`` (the samples its run has still to take: the compiled loop fills a window without returning),
        for the rest of a window at ``dt`` or of the run, whichever is shorter."""
        Z, rows = self._Z, self._counts.item(0)    # called at every compiled step: the count read directly
        if left is None and Z is not None and rows + n <= Z.shape[0]:
            return Z
        # the samples a window takes at this period (a count that is no integer, Δt = 1e-310, is refused below)
        window = min(1.25 * self.window / dt + 2.0, 2.0 ** 62 / (n * self.p))
        more = 1 if left is None else int(min(window, max(left, 1)))
        if Z is None or rows + n * more > Z.shape[0]:
            # a whole window (a buffer that grows inside a window costs a copy of it within one step; the
            # loop's, no more than its run has left), doubled if the periods shorten
            first = int(window) if left is None else more
            cap = n * max(16, first) if Z is None else max(2 * Z.shape[0], rows + n * more)
            self._check_room(cap, n, dt)
            self._Z = np.empty((cap, self.p))
            if Z is not None:
                self._Z[:rows] = Z[:rows]
        return self._Z

    def _check_room(self, cap: int, n: int, dt: float) -> None:
        """Refuse a row buffer of ``cap`` rows that would not fit in memory (with its spare, the window being
        decomposed), naming the window, the period and the sizes — not a ``MemoryError`` deep in numpy."""
        need = 2 * cap * self.p * 8
        if need > 2 ** 28:                              # checked only where it could matter (> 256 MiB)
            avail, source = available_memory()
            if need > avail:
                raise MemoryError(
                    f"excitation diagnostics: a {self.window:g} s window at periods of {dt:g} s holds "
                    f"{cap // n:,}+ samples of {n} × {self.p} rows, {format_bytes(need)} with its spare buffer, more "
                    f"than the {format_bytes(avail)} {source}; lengthen the period, shorten excitation_window, or "
                    f"turn the diagnostics off (excitation_window = None)")

    def window_matrix(self) -> np.ndarray:
        """The open window's ``∫ Φ'ᵀΦ' dt = ZᵀZ`` as a full ``(p, p)`` matrix (a new array)."""
        if self._Z is None or self._rows == 0:
            return np.zeros((self.p, self.p))
        Z = self._Z[: self._rows]
        return Z.T @ Z

    def window_spectrum(self) -> np.ndarray:
        """All ``p`` eigenvalues (ascending) of the open window's matrix, exactly.

        With fewer stacked rows ``m`` than parameters, the nonzero eigenvalues of ``ZᵀZ`` are those of
        the ``m × m`` Gram matrix ``ZZᵀ`` and the other ``p − m`` are exactly 0: the O(min(m, p)³)
        route is taken.
        """
        return _full_spectrum(_window_tridiagonal(self._Z, self._rows, self.p, 0.0))

    def _close(self) -> None:
        if self._history:
            self._history[-1].result()          # the spare buffer is free again (at most one in flight)
        Z, rows = self._Z, self._rows
        job = self._gamma_job() if self.gain is not None else None
        if self.background:
            self._Z, self._spare = self._spare, Z          # the next window fills the other buffer
            self._history.append(_worker().submit(_window_values, Z, rows, self.p, self.rel_threshold, job))
        else:
            self._history.append(_Done(_window_values(Z, rows, self.p, self.rel_threshold, job)))
        self.windows += 1
        self._values["excitation_windows"] = float(self.windows)
        self._rows = 0
        self._elapsed = 0.0

    def _publish(self, wait: bool = False) -> None:
        """Move the newest computed window's values into the held values."""
        last = None
        for w in range(self._published, len(self._history)):
            f = self._history[w]
            if not (wait or f.done()):
                break
            last = f.result()
            self._published = w + 1
        if last is not None:
            self._values.update({k: v for k, v in last.items() if k not in _NOT_LOGGED})

    def values(self) -> dict:
        """The held diagnostics (the same keys at every sample): ``excitation_windows`` counts the windows
        closed so far; the other values are those of the newest window computed."""
        self._publish()
        return dict(self._values)

    def settle(self, diag: dict) -> None:
        """Rewrite a simulation's per-sample log ``diag`` (lists or arrays by key, as logged from
        :meth:`values`) so that each window's values hold from the sample at which it closed — what a
        monitor with ``background=False`` logs.  Waits for the windows still in flight."""
        self._publish(wait=True)
        if "excitation_windows" not in diag:
            return
        count = np.asarray(diag["excitation_windows"], dtype=float).astype(int)
        results = [f.result() for f in self._history]
        for key in self._initial:
            if key == "excitation_windows":
                continue
            diag[key] = np.array([self._initial[key]] + [r[key] for r in results], dtype=float)[count]


# ----------------------------------------------------------------------------- run summary

#: default of :func:`excitation_summary`'s ``rank_factor``: a window must excite more than this many
#: times ``n`` directions (n is all that one sample, or a constant regressor, can excite).
RANK_FACTOR = 2


def _window_ends(diag: dict) -> np.ndarray:
    """Sample indices at which a window closed (where ``excitation_windows`` steps up)."""
    w = np.asarray(diag["excitation_windows"], dtype=float)
    return np.flatnonzero(np.diff(np.concatenate(([0.0], w))) > 0)


def excitation_summary(res, ctrl, n: int | None = None, rank_factor: float = RANK_FACTOR) -> dict:
    """Run summary of the excitation diagnostics: ``{"persistently_exciting": bool|None, "excitation": {...}}``.

    Empty (``{}``) when the controller has no excitation monitor (no network, or diagnostics off),
    so methods without a model carry no such keys.

    Criterion (docs/diagnostics.md).  Over the tumbling windows that start in the second half of the
    run (the last window if none does), let ``r_w`` be the number of directions window ``w`` excited
    (eigenvalues of ``∫_w Φ'ᵀΦ'`` above ``rel_threshold · λ_max``).  The run is called persistently
    exciting when ``min_w r_w > rank_factor · n``: every window excited more directions of θ than
    ``rank_factor`` times what a single sample — or a constant regressor, as at a set-point — can
    excite (``rank Φ'ᵀΦ' ≤ n``).  This is PE *on a subspace* of dimension ``min_w r_w``, the directions
    that matter for the trajectory; it is not the paper's full PE ``∫ Φ'ᵀΦ' ≥ φ1 I_p``, which the summary
    reports separately as ``full_rank`` (``min_w λ_min/λ_max > rel_threshold``) and which a p ≫ n network
    essentially never meets.
    """
    mon = getattr(ctrl, "excitation", None)
    diag = getattr(res, "diagnostics", None) or {}
    if mon is None or "excitation_windows" not in diag:
        return {}
    n = int(n if n is not None else getattr(ctrl, "n", 1))
    t = np.asarray(res.t, dtype=float)
    ends = _window_ends(diag)
    info = {"window_s": mon.window, "rel_threshold": mon.rel_threshold, "rank_required": float(rank_factor * n),
            "p": mon.p, "n": n, "windows": int(len(ends)), "windows_used": 0, "rank_min": None, "rank_median": None,
            "rank_max": None, "level_min": None, "rel_level_min": None, "excitation_max_median": None,
            "full_rank": None, "lambda_min_gamma_final": None, "lambda_max_gamma_final": None}
    if "lambda_min_gamma" in diag:
        info["lambda_min_gamma_final"] = float(np.asarray(diag["lambda_min_gamma"])[-1])
        info["lambda_max_gamma_final"] = float(np.asarray(diag["lambda_max_gamma"])[-1])
    if len(ends) == 0:
        return {"persistently_exciting": None, "excitation": info}
    half = 0.5 * (t[-1] + (t[1] - t[0] if len(t) > 1 else 0.0))
    dt = t[1] - t[0] if len(t) > 1 else mon.window
    # window closing at sample k holds the data of the preceding `window` s (closed-loop time)
    starts = t[ends] - mon.window
    use = ends[starts >= half - 0.5 * dt]
    if len(use) == 0:
        use = ends[-1:]
    rank = np.asarray(diag["excitation_rank"], dtype=float)[use]
    lo = np.asarray(diag["excitation_min"], dtype=float)[use]
    hi = np.asarray(diag["excitation_max"], dtype=float)[use]
    rel = np.where(hi > 0, lo / np.where(hi > 0, hi, 1.0), 0.0)
    info.update(windows_used=int(len(use)), rank_min=float(rank.min()), rank_median=float(np.median(rank)),
                rank_max=float(rank.max()), level_min=float(lo.min()), rel_level_min=float(rel.min()),
                excitation_max_median=float(np.median(hi)), full_rank=bool(rel.min() > mon.rel_threshold))
    return {"persistently_exciting": bool(rank.min() > rank_factor * n), "excitation": info}
