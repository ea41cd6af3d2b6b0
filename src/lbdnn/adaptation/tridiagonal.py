"""Symmetric eigenvalue kernels for the diagnostics: Householder tridiagonalization and Sturm sequences.

The diagnostics need a few numbers of a symmetric matrix, not its whole spectrum: the extreme eigenvalues
and how many lie above a threshold (the excitation window ``W``), the extremes and one eigenvector (the
Lanczos matrix of Γ).  LAPACK's ``eigvalsh`` computes every eigenvalue; its tridiagonal QR step alone
(``dsterf``) took 0.65 ms of a 157 × 157 window's 1.2 ms.  Here:

- :func:`tridiagonalize` reduces ``A`` to a tridiagonal ``T = QᵀAQ`` by Householder reflections, as
  LAPACK's ``dsytd2`` does, with each step's rank-2 update of the trailing matrix deferred into the next
  step's one sweep, which forms that step's product while the row is in cache (the trick of the Γ pass);
- :func:`sturm_counts` counts the eigenvalues of ``T`` below given points (the negative pivots of
  ``T − xI``, Sylvester's law of inertia), O(n) per point;
- :func:`tridiagonal_extremes` brackets both extremes by multisection of such counts, to the width
  LAPACK's bisection reaches (``4ε·max|λ|``); :func:`count_above` is one count;
- :func:`tridiagonal_eigenvector` gives an eigenvector for a known eigenvalue by inverse iteration.

A window of 200 rows × 157 parameters (a two-link run's): the reduction 0.65 ms and the counts 0.08 ms,
against ``eigvalsh``'s 1.1–1.25 ms; the 40 × 40 Lanczos matrix's extremes 12 µs and its vector 3 µs,
against ``eigh``'s 180–200 (one thread, best of 50).  Tested against LAPACK (``tests/test_adaptation.py``).
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import borrowed, kernel

_EPS = 2.220446049250313e-16
#: the smallest pivot magnitude of a Sturm sequence: a zero pivot is moved to ``−PIVMIN`` (as LAPACK's dstebz)
PIVMIN = 1e-300
#: points per interval and sweep of :func:`tridiagonal_extremes` (each sweep narrows both brackets 9-fold)
SECTIONS = 8
#: a bound on its sweeps: from Gershgorin's interval to 4ε takes at most ≈ 2100/log2(9) ≈ 670 for the
#: whole double range, some 20 in practice; the bound only guards against a loop that cannot end
MAX_SWEEPS = 700


@kernel
def _squares(e, n):
    """``e[:n-1]²``, the squared off-diagonal the Sturm recurrence takes."""
    e2 = np.empty(max(n - 1, 1))
    for i in range(n - 1):
        e2[i] = e[i] * e[i]
    return e2


@kernel
def sturm_counts(d, e2, n, x, q, c):
    """The number of eigenvalues below each point of ``x`` (into ``c``) of the symmetric tridiagonal matrix
    with diagonal ``d[:n]`` and squared off-diagonal ``e2[:n-1]``; ``q`` is work.  The points' recurrences
    run interleaved, so that their divisions overlap (one chain alone waits on each division's latency)."""
    k = x.shape[0]
    for j in range(k):
        qq = d[0] - x[j]
        qq = qq if abs(qq) >= PIVMIN else -PIVMIN
        q[j] = qq
        c[j] = 1 if qq < 0.0 else 0
    for i in range(1, n):
        di, ei = d[i], e2[i - 1]
        for j in range(k):
            qq = (di - x[j]) - ei / q[j]
            qq = qq if abs(qq) >= PIVMIN else -PIVMIN
            q[j] = qq
            c[j] += 1 if qq < 0.0 else 0


@kernel
def count_above(d, e, n, x):
    """The number of eigenvalues above ``x`` of the tridiagonal ``(d[:n], e[:n-1])``."""
    c = np.empty(1, dtype=np.int64)
    sturm_counts(d, _squares(e, n), n, np.full(1, x), np.empty(1), c)
    return n - c[0]


@kernel
def tridiagonal_extremes(d, e, n, lowest=True):
    """``(λ_min, λ_max)`` of the tridiagonal ``(d[:n], e[:n-1])``: Gershgorin's interval, then multisection
    by Sturm counts (both extremes in each sweep, :data:`SECTIONS` points each) to a width of ``4ε·max|x|``.

    ``lowest=False``: λ_max alone (λ_min is NaN), all ``2·SECTIONS`` points of a sweep on it — for an
    excitation window's matrix, whose λ_min the low-rank route reports as 0 anyway, and which took the most
    sweeps there: to ``4ε`` of itself, some 75 bits below Gershgorin's width, against λ_max's 52."""
    for i in range(n):                    # NaN or ±inf in the matrix (min/max skip NaN): nothing to bracket
        if not (math.isfinite(d[i]) and (i + 1 == n or math.isfinite(e[i]))):
            return math.nan, math.nan
    lo = math.inf
    hi = -math.inf
    for i in range(n):
        r = (abs(e[i - 1]) if i > 0 else 0.0) + (abs(e[i]) if i + 1 < n else 0.0)
        lo = min(lo, d[i] - r)
        hi = max(hi, d[i] + r)
    e2 = _squares(e, n)
    pad = 4.0 * _EPS * max(abs(lo), abs(hi)) + PIVMIN
    # brackets [a, b] with count(a) < target ≤ count(b): target 1 for λ_min, n for λ_max
    a0, b0, a1, b1 = lo - pad, hi + pad, lo - pad, hi + pad
    k0 = SECTIONS if lowest else 0        # the sweep's points on λ_min's bracket, the others on λ_max's
    k1 = 2 * SECTIONS - k0
    x = np.empty(2 * SECTIONS)
    q = np.empty(2 * SECTIONS)
    c = np.empty(2 * SECTIONS, dtype=np.int64)
    for _ in range(MAX_SWEEPS):
        w0, w1 = b0 - a0, b1 - a1
        if ((not lowest or w0 <= 4.0 * _EPS * max(abs(a0), abs(b0)) + PIVMIN)
                and w1 <= 4.0 * _EPS * max(abs(a1), abs(b1)) + PIVMIN):
            break
        for j in range(k0):
            x[j] = a0 + w0 * (j + 1) / (k0 + 1)
        for j in range(k1):
            x[k0 + j] = a1 + w1 * (j + 1) / (k1 + 1)
        sturm_counts(d, e2, n, x, q, c)
        na0, nb0, na1, nb1 = a0, b0, a1, b1
        for j in range(k0):                        # the first point at or above λ_min
            if c[j] >= 1:
                nb0 = x[j]
                break
            na0 = x[j]
        for j in range(k1):                        # the first point at or above λ_max
            if c[k0 + j] >= n:
                nb1 = x[k0 + j]
                break
            na1 = x[k0 + j]
        if (na0, nb0, na1, nb1) == (a0, b0, a1, b1):   # no representable point left inside
            break
        a0, b0, a1, b1 = na0, nb0, na1, nb1
    return (0.5 * (a0 + b0) if lowest else math.nan), 0.5 * (a1 + b1)


@kernel
def tridiagonal_eigenvector(d0, e, n, theta, s):
    """An eigenvector (unit norm, into ``s[:n]``) of the tridiagonal ``(d0[:n], e[:n-1])`` for its eigenvalue
    ``theta``: two steps of inverse iteration ``(T − θI) s⁺ = s``, by Gaussian elimination with partial
    pivoting (a pivot that vanishes — θ is an eigenvalue — becomes ``ε‖T‖``, as in LAPACK's ``dstein``)."""
    d = np.empty(n)          # the pivots (U's diagonal)
    u1 = np.empty(n)         # U's first and second superdiagonals
    u2 = np.zeros(n)
    lm = np.zeros(n)         # the multipliers, and whether rows i and i+1 were exchanged
    sw = np.zeros(n, dtype=np.bool_)
    tn = 0.0
    for i in range(n):
        tn = max(tn, abs(d0[i]) + (abs(e[i]) if i + 1 < n else 0.0) + (abs(e[i - 1]) if i else 0.0))
    tiny = _EPS * max(tn, PIVMIN)
    for i in range(n):
        d[i] = d0[i] - theta
        u1[i] = e[i] if i + 1 < n else 0.0
    for i in range(n - 1):                       # eliminate the subdiagonal e[i] below the pivot d[i]
        sub = e[i]
        if abs(d[i]) >= abs(sub):
            if d[i] == 0.0:
                d[i] = tiny
            lm[i] = sub / d[i]
            d[i + 1] -= lm[i] * u1[i]
        else:                                    # exchange rows i and i + 1
            sw[i] = True
            lm[i] = d[i] / sub
            d[i] = sub
            nxt = d[i + 1]
            d[i + 1] = u1[i] - lm[i] * nxt
            u1[i] = nxt
            if i + 2 < n:
                u2[i] = u1[i + 1]
                u1[i + 1] = -lm[i] * u1[i + 1]
    if d[n - 1] == 0.0:
        d[n - 1] = tiny
    for i in range(n):
        s[i] = 1.0
    for _ in range(2):
        for i in range(n - 1):                   # the row operations, on the right-hand side
            if sw[i]:
                s[i], s[i + 1] = s[i + 1], s[i] - lm[i] * s[i + 1]
            else:
                s[i + 1] -= lm[i] * s[i]
        for i in range(n - 1, -1, -1):           # back substitution through U
            acc = s[i]
            if i + 1 < n:
                acc -= u1[i] * s[i + 1]
            if i + 2 < n:
                acc -= u2[i] * s[i + 2]
            s[i] = acc / d[i]
        nrm = 0.0
        for i in range(n):
            nrm += s[i] * s[i]
        nrm = math.sqrt(nrm)
        for i in range(n):
            s[i] /= nrm


@kernel
def _reflector(x, m):
    """Householder reflector of ``x[:m]``, in place: ``x`` becomes ``v`` (``v[0] = 1``) with
    ``(I − τvvᵀ) x = β e₁``; returns ``(τ, β)`` (``τ = 0``, ``β = x[0]`` when ``x[1:]`` is already 0)."""
    ss = 0.0
    for i in range(1, m):
        ss += x[i] * x[i]
    x0 = x[0]
    if ss == 0.0:
        return 0.0, x0
    nrm = math.sqrt(x0 * x0 + ss)
    beta = -nrm if x0 >= 0.0 else nrm
    tau = (beta - x0) / beta
    scal = 1.0 / (x0 - beta)
    x[0] = 1.0
    for i in range(1, m):
        x[i] *= scal
    return tau, beta


@kernel
def _sweep(A, o, m, vs, ws, x, tau, p, pend):
    """One step's sweep over the trailing ``m × m`` block ``B = A[o:, o:]``: the pending update
    ``B ← B − v wᵀ − w vᵀ`` (when ``pend``), then ``p = τ B x``; two rows at a time, so that each loaded
    element of ``v``, ``w``, ``x`` serves both."""
    i = 0
    while i + 1 < m:
        ra, rb = A[o + i, o:], A[o + i + 1, o:]
        sa = 0.0
        sb = 0.0
        if pend:
            va, wa, vb, wb = vs[i], ws[i], vs[i + 1], ws[i + 1]
            for j in range(m):
                vj, wj = vs[j], ws[j]
                ga = ra[j] - (va * wj + wa * vj)
                gb = rb[j] - (vb * wj + wb * vj)
                ra[j] = ga
                rb[j] = gb
                sa += ga * x[j]
                sb += gb * x[j]
        else:
            for j in range(m):
                sa += ra[j] * x[j]
                sb += rb[j] * x[j]
        p[i] = tau * sa
        p[i + 1] = tau * sb
        i += 2
    if i < m:
        ra = A[o + i, o:]
        sa = 0.0
        if pend:
            va, wa = vs[i], ws[i]
            for j in range(m):
                ga = ra[j] - (va * ws[j] + wa * vs[j])
                ra[j] = ga
                sa += ga * x[j]
        else:
            for j in range(m):
                sa += ra[j] * x[j]
        p[i] = tau * sa


@kernel
def tridiagonalize(A, d, e, v, w, pv):
    """Reduce the symmetric ``A`` (n × n, full storage, overwritten) to the tridiagonal ``(d, e[:n-1])`` with
    the same eigenvalues.  ``v``, ``w``, ``pv`` are work vectors of length n.

    Step k reflects row k's part right of the diagonal (= column k below it) to ``β e₁`` and transforms the
    trailing matrix ``B ← B − v wᵀ − w vᵀ`` (``w = p − (τ/2)(pᵀv) v``, ``p = τ B v``, LAPACK's dsytd2).  That
    rank-2 update is not applied at once: step k + 1's single sweep over its rows writes it and, while each
    row is in cache, forms the next ``B v`` — one pass over the trailing matrix per step instead of two.
    Afterwards row k of ``A`` right of the diagonal holds step k's reflector (:func:`reflect_back`)."""
    # the caller owns the arrays for the call: their row views then count no references (atomic operations
    # per view: a quarter of the reduction's time at n = 157)
    A, d, e, v, w, pv = borrowed((A, d, e, v, w, pv))
    n = A.shape[0]
    pend = False                      # a rank-2 update (v, w, indexed like A) waits for the next sweep
    for k in range(n - 1):
        o = k + 1
        m = n - o
        vs, ws = v[o:], w[o:]
        row = A[k, o:]                # row k right of the diagonal: the vector to reflect
        if pend:
            vk, wk = v[k], w[k]
            d[k] = A[k, k] - 2.0 * vk * wk
            for i in range(m):
                row[i] -= vs[i] * wk + ws[i] * vk
        else:
            d[k] = A[k, k]
        if m == 1:                    # the last 2 × 2: nothing left to reflect
            e[k] = row[0]
            d[n - 1] = A[n - 1, n - 1] - 2.0 * v[n - 1] * w[n - 1] if pend else A[n - 1, n - 1]
            break
        tau, beta = _reflector(row, m)
        e[k] = beta
        p = pv[:m]
        _sweep(A, o, m, vs, ws, row, tau, p, pend)
        if tau == 0.0:                # no reflection: the trailing matrix is up to date
            pend = False
            continue
        K = 0.0
        for i in range(m):
            K += p[i] * row[i]
        K *= 0.5 * tau
        for i in range(m):
            vs[i] = row[i]
            ws[i] = p[i] - K * row[i]
        pend = True
    if n == 1:
        d[0] = A[0, 0]


@kernel
def reflect_back(A, x):
    """``x ← Q x`` for the ``Q`` of :func:`tridiagonalize` (``T = QᵀAQ``), from the reflectors it left in
    ``A``'s rows: an eigenvector of ``T`` becomes one of the original matrix.  ``Q = H₀H₁⋯``, step k's
    ``H_k = I − τvvᵀ`` acting on indices k+1 … with ``v = (1, A[k, k+2:])`` and ``τ = 2/vᵀv``; a step
    that reflected nothing left ``A[k, k+2:] = 0`` (its ``H_k = I``)."""
    n = A.shape[0]
    for k in range(n - 3, -1, -1):
        row = A[k]
        vv = 1.0
        vx = x[k + 1]
        reflected = False
        for i in range(k + 2, n):
            vv += row[i] * row[i]
            vx += row[i] * x[i]
            reflected |= row[i] != 0.0
        if not reflected:             # (a tail of v too small to change vv still reflects: τ = 2)
            continue
        f = 2.0 / vv * vx
        x[k + 1] -= f
        for i in range(k + 2, n):
            x[i] -= f * row[i]
