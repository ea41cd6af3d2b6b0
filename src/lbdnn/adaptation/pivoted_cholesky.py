"""Pivoted Cholesky: the low-rank part of a positive semidefinite matrix, with a bound on the rest.

An excitation window's ``W = ZᵀZ`` has p = 157 or 221 eigenvalues, of which only some twenty to fifty
exceed ``1e-14 · trace W`` (measured on two-link, UUV and Duffing–van der Pol runs): a smooth
trajectory excites few directions of θ.  A Cholesky factorization that always pivots on the largest
remaining diagonal entry finds them in ``k`` steps of O(m k) each — not O(m³):

    P W Pᵀ = L₁ L₁ᵀ + S,      S ⪰ 0 the Schur complement of the ``k`` pivots,

and stops as soon as ``trace S`` is below a tolerance.  Since ``S ⪰ 0`` and ``rank L₁L₁ᵀ = k``, Weyl's
inequalities give ``λ_i(L₁L₁ᵀ) ≤ λ_i(W) ≤ λ_i(L₁L₁ᵀ) + trace S`` for ``i ≤ k`` and ``0 ≤ λ_i(W) ≤ trace S``
for the others: the eigenvalues of the small ``k × k`` matrix ``L₁ᵀL₁`` are ``W``'s nonzero ones to
within ``trace S``.  Pivoting on the diagonal makes the factorization of a semidefinite matrix
backward stable (Higham, *Accuracy and Stability of Numerical Algorithms*, §10.3).
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import borrowed, kernel
from .least_squares import cross_dots


#: candidate pivots whose rows of ``A`` one pass over ``X`` forms (each pass reads all of ``X``; the dot
#: products of eight rows at once cost little more than one's)
BLOCK = 4
#: a candidate is taken as the next pivot while its remaining diagonal is at least this fraction of the
#: largest one (the factor's entries stay below ``1/√RHO``, as with pivoting on the largest)
RHO = 0.1


@kernel
def gram_pivoted_cholesky(X, Lt, d, rel_tol):
    """Factor the Gram matrix ``A = XXᵀ`` of ``X``'s rows (m × length, row-major) as ``P A Pᵀ = L₁L₁ᵀ + S``
    until ``trace S ≤ rel_tol · max_i A_ii`` (a lower bound of ``λ_max(A)``); returns ``(k, trace S)``.

    ``A`` is never formed: its diagonal takes one pass over ``X``, and each further pass forms the rows
    of ``A`` of the :data:`BLOCK` largest remaining diagonal entries, which are then taken as pivots in
    turn for as long as each is within :data:`RHO` of the largest (any pivot order gives the bound; this
    one takes ``k`` pivots in about ``k/4`` passes, against ``k`` when each pivot is the largest).  ``Lt``
    (kmax × m) receives ``L₁ᵀ`` in ``A``'s own row order (row ``c``: the factor's ``c``-th column, 0 at
    the rows pivoted before it), so that ``Lt[:k] Lt[:k]ᵀ = L₁ᵀL₁`` and each step is vector work over whole
    rows; ``d`` (m) is work (``S``'s diagonal).  ``k`` is −1 when ``kmax`` pivots leave ``trace S`` above
    the tolerance (``A`` is not of low rank: decompose it otherwise), −2 when ``X`` is not finite (its
    trace is not).  Diagonal entries of ``S`` that rounding makes ≤ 0 (``A`` is semidefinite in
    exact arithmetic) count as 0."""
    X, Lt, d = borrowed((X, Lt, d))    # the caller's arrays: row views count no references
    m, length = X.shape
    kmax = Lt.shape[0]
    trace = 0.0
    big = 0.0
    for r in range(m):
        x = X[r]
        s = 0.0
        for q in range(length):
            s += x[q] * x[q]
        d[r] = s
        trace += s
        big = max(big, s)
    if not math.isfinite(trace):
        return -2, math.nan
    tol = rel_tol * big
    Y = np.empty((BLOCK, length))
    R = np.empty((BLOCK, m))
    cand = np.empty(BLOCK, dtype=np.int64)
    history = np.empty(kmax + 1)                 # trace S after each pivot
    k = 0
    rest, top = _remaining(d)
    history[0] = rest
    while True:                                  # (rest, top) are those of d as it stands
        if rest <= tol or top <= 0.0:
            return k, rest
        if k == kmax or _hopeless(history, k, tol, kmax):
            return -1, rest
        nc = _largest(d, cand)
        for c in range(nc):
            Y[c] = X[cand[c]]
        cross_dots(Y[:nc], X, R[:nc])          # R[c] = row cand[c] of A
        while True:
            best = -1
            for c in range(nc):
                if cand[c] >= 0 and (best < 0 or d[cand[c]] > d[cand[best]]):
                    best = c
            if best < 0 or not d[cand[best]] >= RHO * top:
                break                            # the next pivot is not among these: another pass
            _step(Lt, k, R[best], cand[best], d)
            cand[best] = -1
            k += 1
            rest, top = _remaining(d)
            history[k] = rest
            if rest <= tol or top <= 0.0 or k == kmax:
                break                            # the checks above decide


#: pivots before :func:`_hopeless` judges the decay of ``trace S``
HOPELESS_AFTER = 16


@kernel
def _hopeless(history, k, tol, kmax):
    """Whether ``trace S`` (``history[:k + 1]``), falling over the last ``k/2`` pivots at the rate it did,
    would still be above ``tol`` after 1.25 ``kmax`` of them: the matrix is not of low rank, and the
    pivots still allowed would be spent for nothing (a guess, never a wrong result: the caller then
    decomposes the whole matrix)."""
    if k < HOPELESS_AFTER:
        return False
    k0 = k // 2
    if not (history[k] > 0.0 and history[k0] > history[k]):
        return True                               # no decay at all
    rate = math.log(history[k0] / history[k]) / (k - k0)
    return k + math.log(history[k] / tol) / rate > 1.25 * kmax


@kernel
def _remaining(d):
    """``(Σ max(dᵢ, 0), max dᵢ)``."""
    rest = 0.0
    top = 0.0
    for r in range(d.shape[0]):
        v = d[r]
        if v > 0.0:
            rest += v
            top = max(top, v)
    return rest, top


@kernel
def _largest(d, cand):
    """The indices of the (up to) ``len(cand)`` largest positive entries of ``d`` into ``cand``, largest
    first; returns how many."""
    b = cand.shape[0]
    n = 0
    for r in range(d.shape[0]):
        v = d[r]
        if not v > 0.0 or (n == b and v <= d[cand[n - 1]]):
            continue
        j = n if n < b else b - 1
        while j > 0 and d[cand[j - 1]] < v:
            if j < b:
                cand[j] = cand[j - 1]
            j -= 1
        cand[j] = r
        n = min(n + 1, b)
    return n


@kernel
def _step(Lt, i, row, piv, d):
    """Pivot ``i`` at ``piv``, whose row of ``A`` is ``row``: ``Lt[i]`` ← the factor's column, ``d`` updated."""
    Lt, row, d = borrowed((Lt, row, d))
    m = d.shape[0]
    col = Lt[i]
    for r in range(m):
        col[r] = row[r]
    for c in range(i):                 # col −= L[piv, c] · (column c of L)
        f = Lt[c, piv]
        lc = Lt[c]
        for r in range(m):
            col[r] -= f * lc[r]
    lii = math.sqrt(d[piv])
    inv = 1.0 / lii
    for r in range(m):
        v = col[r] * inv if d[r] > 0.0 else 0.0   # rows pivoted before (d = 0) have a 0 here
        col[r] = v
        d[r] -= v * v
    col[piv] = lii
    d[piv] = 0.0
