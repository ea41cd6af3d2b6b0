"""Least-squares adaptation gain Γ with a bounded-gain forgetting factor (eqs. (13)–(14)).

Continuous law (paper eq. (Gamma update), eq. (beta)):

    d/dt Γ⁻¹ = −β(t) Γ⁻¹ + Φ'ᵀΦ'    while λ_Γ,min < λ_min(Γ) and λ_max(Γ) < λ_Γ,max, else 0
    β(t)     = β0 (1 − ‖Γ(t)‖ / κ0)

Discrete step (control period Δt, ``H = Φ'`` and β held over the period) — the
*exact* solution of the linear ODE for ``P = Γ⁻¹``:

    P⁺ = a P + c HᵀH,    a = e^{−βΔt},  c = (1 − a)/β   (c = Δt when β = 0)

and by Sherman–Morrison–Woodbury, with ``s = c/a``, ``K = ΓHᵀ`` (p×n),
``S = I/s + HK`` (n×n) = ``LLᵀ``, ``W = K L⁻ᵀ``:

    Γ⁺ = (Γ − W Wᵀ) / a                                      — rank-n, O(n p²)

This never forms a p×p inverse or eigendecomposition per step and keeps Γ
symmetric positive definite for any data (it is the inverse of ``aP + cHᵀH``).

Bounds, cheaply and rigorously.  Two certificates ride along with Γ:
``ū ≥ λ_max(Γ)`` (``ū⁺ = ū/a``: the update subtracts a PSD term and scales by 1/a)
and ``ρ̄ ≥ λ_max(Γ⁻¹)`` (Weyl: ``ρ̄⁺ = a ρ̄ + c‖H‖_F²``), so ``λ_min(Γ) ≥ 1/ρ̄``.
While the certificates place Γ⁺ strictly inside ``(λ_Γ,min, λ_Γ,max)`` the update
is applied with no further work.  When they cannot, the candidate's extreme
eigenvalues are computed exactly (O(p³), rare; counted in ``exact_checks``),
which also re-tightens both certificates.  A candidate outside the bounds is not
applied, and from then on Γ is frozen — the "otherwise 0" branch of the law: the
trajectory has reached the boundary of the admissible set.

β uses the certificate: ``β = β0 (1 − ū/κ0)``.  An upper bound of ‖Γ‖ is what the paper's proof
needs (‖Γ‖ ≤ κ0 for all t): with ``ū₀ < κ0`` and ``β0 Δt ≤ 1``, ``ū⁺ = ū e^{β Δt}`` increases towards
κ0 but never reaches it, so ``λ_max(Γ) ≤ ū < κ0`` at every step.  A power-iteration estimate (a
*lower* bound) let ‖Γ‖ pass κ0 (by up to 0.16 % on the paper's two-link runs).  ``ū`` is tight where
Γ's top direction is one the regressor does not excite (most of them, ``p ≫ n``): there ‖Γ‖ grows by
exactly ``1/a`` per step, as ``ū`` does; it is logged at every step (``lambda_max_gamma_ub``).  (A
warm-started power step per update stayed a while as a diagnostic, an estimate of ‖Γ‖ from below; it cost a
sixth of the pass over Γ — 19 % of the pass at p = 152, 16 % at p = 1056 — for a number the excitation
windows' Lanczos estimate gives as well, and was removed.)

One implementation (:func:`gain_step`, a numba kernel; ``fast=False`` runs it eagerly). Γ is stored full and
symmetric, as a scale and a matrix, ``Γ = σ·G``, and G is streamed through once per step: the rank-n update
``Γ⁺ = (Γ − WWᵀ)/a`` accepted at step k is ``σ⁺ = σ/a`` and ``G⁺ = G − W̃W̃ᵀ`` with ``W̃ = W/√σ`` — the
factor 1/a never touches G, which saves one vector operation per element of Γ in the pass
(:func:`gain_step` 6–11 % faster at p = 157–1062, interleaved in one process) — and it is *deferred*: step k
needs only ``Γ⁺y`` and ``Γ⁺Hᵀ``, which follow in O(np) from ``Γy``, ``ΓHᵀ`` and ``W``, and step k+1's single
pass over G (:func:`gamma_pass`) writes it into each row and, while the row is in cache, accumulates that
step's ``GHᵀ`` and ``Gy`` (``y``: the θ̂ step's vector), which σ turns into Γ's products. σ/ū is constant
between exact checks, σ = ū/ū(0) < κ0/λ_max(Γ(0)) until the first one; where exact checks keep
re-tightening ū, σ can grow without bound, and past 2⁶⁴ its binary exponent moves into G
(:func:`renormalize`, exact). What reads Γ itself (:attr:`LeastSquaresGain.Gamma`) writes the deferred
update into a copy (:func:`materialize`) and multiplies by σ; the exact eigenvalue check builds its
candidate ``G − W̃W̃ᵀ`` on a copy and scales its eigenvalues by σ⁺; the diagnostics' products apply the
deferred update and σ to each vector instead (:func:`storage_to_gamma`).
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import SettingsError, check_array, check_number, number_rule
from ..jit import borrowed, compile_features, eager, kernel, scratch
from ..watch import watched
from .tridiagonal import reflect_back, tridiagonal_eigenvector, tridiagonal_extremes, tridiagonalize

#: The gain's scalar state, one typed record (read and written by :func:`gain_step`).
GAIN_STATE = np.dtype([
    ("ub_max", "f8"),        # certificate ū ≥ λ_max(Γ)
    ("ub_inv", "f8"),        # certificate ρ̄ ≥ λ_max(Γ⁻¹)
    ("beta", "f8"),          # β used by the last step
    ("scale", "f8"),         # σ: Γ = σ·G — the factor 1/a of every step kept here, not multiplied into G
    ("frozen", "i8"),        # 1 once a candidate left the bounds: Γ is held ("otherwise 0")
    ("exact_checks", "i8"),  # exact eigenvalue checks made (certificates inconclusive)
    ("updates", "i8"),       # applied steps
    ("has_gain_ht", "i8"),   # 1 when ``Kt`` holds (Γ⁺Hᵀ)ᵀ of the last applied step
    ("deferred", "i8"),      # 1 while Γ = σ·(G − WWᵀ): the last update not yet written into G
])

#: a W for a record with nothing deferred (never read)
_NO_W = np.zeros((0, 1))

#: position of each field of :data:`GAIN_STATE` in ``state.item(0)``
_FIELD = {name: i for i, name in enumerate(GAIN_STATE.names)}


@kernel
def forgetting(beta0, kappa0, norm):
    """β = β0 (1 − ‖Γ‖/κ0), floored at 0 (eq. (14))."""
    return max(0.0, beta0 * (1.0 - norm / kappa0))


@kernel
def cholesky_small(S, L):
    """``S = LLᵀ`` (n×n, lower ``L``); False when ``S`` is not positive definite."""
    n = S.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = S[i, j]
            for q in range(j):
                s -= L[i, q] * L[j, q]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@kernel
def cholesky_solve(L, b, z):
    """``z = (LLᵀ)⁻¹ b`` for the lower Cholesky factor ``L``."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for q in range(i):
            s -= L[i, q] * z[q]
        z[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = z[i]
        for q in range(i + 1, n):
            s -= L[q, i] * z[q]
        z[i] = s / L[i, i]


@kernel
def matvec(A, v, out):
    """``out = A v`` (any shape), four rows at a time: each load of ``v`` serves four dots, and four chains
    of additions run at once (one row's dot alone waits on its own: 20–30 % slower at p = 157–1062)."""
    A, v, out = borrowed((A, v, out))   # the caller's: the row views count no references
    rows, cols = A.shape
    r = 0
    while r + 3 < rows:
        a0, a1, a2, a3 = A[r], A[r + 1], A[r + 2], A[r + 3]
        s0 = s1 = s2 = s3 = 0.0
        for c in range(cols):
            vc = v[c]
            s0 += a0[c] * vc
            s1 += a1[c] * vc
            s2 += a2[c] * vc
            s3 += a3[c] * vc
        out[r] = s0
        out[r + 1] = s1
        out[r + 2] = s2
        out[r + 3] = s3
        r += 4
    while r < rows:
        a0 = A[r]
        s0 = 0.0
        for c in range(cols):
            s0 += a0[c] * v[c]
        out[r] = s0
        r += 1


@kernel
def dots_4x2(y0, y1, y2, y3, u, w):
    """``(y0·u, y0·w, y1·u, y1·w, y2·u, y2·w, y3·u, y3·w)`` in one sweep: each load of ``u``, ``w`` serves four
    dots and each of ``y0 … y3`` two, eight chains of additions at once."""
    s00 = s01 = s10 = s11 = s20 = s21 = s30 = s31 = 0.0   # (the callers' rows: views of borrowed arrays)
    for q in range(u.shape[0]):
        u0, u1 = u[q], w[q]
        v0, v1, v2, v3 = y0[q], y1[q], y2[q], y3[q]
        s00 += v0 * u0
        s01 += v0 * u1
        s10 += v1 * u0
        s11 += v1 * u1
        s20 += v2 * u0
        s21 += v2 * u1
        s30 += v3 * u0
        s31 += v3 * u1
    return s00, s01, s10, s11, s20, s21, s30, s31


@kernel
def cross_dots(Y, X, out):
    """``out[c, r] = Y[c] · X[r]`` (``out = Y Xᵀ``): four rows of ``Y`` against two of ``X`` at a time
    (:func:`dots_4x2`), so that ``Y`` (a few rows) stays in cache while ``X`` streams through once — the
    products of a matrix with a block of vectors for the price of about one pass over it."""
    Y, X, out = borrowed((Y, X, out))
    b = Y.shape[0]
    m = X.shape[0]
    for a in range(0, b, 4):           # rows past the end repeat the last one (the same numbers)
        a1, a2, a3 = min(a + 1, b - 1), min(a + 2, b - 1), min(a + 3, b - 1)
        for r in range(0, m, 2):
            r1 = min(r + 1, m - 1)
            (out[a, r], out[a, r1], out[a1, r], out[a1, r1],
             out[a2, r], out[a2, r1], out[a3, r], out[a3, r1]) = dots_4x2(Y[a], Y[a1], Y[a2], Y[a3], X[r], X[r1])


#: ``Γ v``: Γ is stored full and symmetric, so its product is the plain row-by-row one
symv = matvec


@kernel
def symv_upper(A, v, out):
    """``out = A v`` for a symmetric ``A`` read from its upper triangle only: row r's part right of the
    diagonal gives its dot with ``v`` and, as a column, ``v_r`` times itself to the rows below — half the
    memory of :func:`matvec`, for a Γ too large for a core's 2 MB L2 (:data:`SYMV_UPPER_FROM`).  The loops
    run over slices, whose indices the compiler can tell are nonnegative (indexing ``A[r, q]`` from
    ``q = r + 1`` kept a negative-index check in the loop and ran 2.4× slower than :func:`matvec`)."""
    A, v, out = borrowed((A, v, out))   # the caller's: the slices count no references
    p = A.shape[0]
    for r in range(p):
        out[r] = 0.0
    for r in range(p):
        seg, vs, os = A[r, r + 1:], v[r + 1:], out[r + 1:]
        vr = v[r]
        s = A[r, r] * vr
        for q in range(seg.shape[0]):
            a = seg[q]
            s += a * vs[q]
            os[q] += a * vr
        out[r] += s


#: the order from which :func:`gamma_extremes` multiplies by Γ's upper triangle (:func:`symv_upper`): where Γ
#: (8p² bytes) no longer sits in a core's L2 and the product waits on memory.  One process, alternating, µs
#: (Emerald Rapids, 2 MB L2): p = 157 3.2 against 4.6 (full rows against the upper triangle), 221 6.0 / 7.5,
#: 400 22.0 / 27.7, 500 51.4 / 42.2, 800 181 / 132, 1062 342 / 220
SYMV_UPPER_FROM = 450


#: from this n the rank-n update's terms are subtracted in pairs (:func:`update_row`).  One at a time is a
#: vector operation fewer per pair: the n = 2 pass 2–11 % faster at p = 157 and 3–7 % at p = 1062 (Zen 3,
#: docs/performance.md), n = 3 and 6 about the same; but its chain of n dependent multiply-adds per element
#: made the n = 7 pass 10–30 % slower (66–73 against 76–91 µs at p = 237), where the pairs' products run side
#: by side.  (The sweeps write the order out themselves, each for its n: changing this constant alone would
#: part them from update_row — the tests of the pass against materialize would fail.)
PAIRED_FROM = 4


@kernel
def update_row(G, Wt, j):
    """Row j of the deferred rank-n update of the storage, ``G ← G − WWᵀ`` (``W`` as stored: scaled by 1/√σ,
    module docstring), in place; returns the row.

    For n < :data:`PAIRED_FROM` the terms ``W_ij W_iq`` are subtracted one at a time, in the order of ``i``
    (``(G_jq − W_0j W_0q) − W_1j W_1q``: a fused multiply-add each), else two rows of ``W`` at a time,
    ``G_jq − (W_0j W_0q + W_1j W_1q) − …``, an odd n's last alone — the order every sweep of
    :func:`gamma_pass` takes, and symmetric in (j, q), since each product is: G stays exactly symmetric.
    """
    n, p = Wt.shape
    row = G[j]
    i = 0
    while i + 1 < n:
        a, b, wa, wb = Wt[i, j], Wt[i + 1, j], Wt[i], Wt[i + 1]
        if n < PAIRED_FROM:
            for q in range(p):
                row[q] = (row[q] - a * wa[q]) - b * wb[q]
        else:
            for q in range(p):
                row[q] -= a * wa[q] + b * wb[q]
        i += 2
    if i < n:
        a, wa = Wt[i, j], Wt[i]
        for q in range(p):
            row[q] -= a * wa[q]
    return row


@kernel
def materialize(G, Wt, st):
    """Write a deferred rank-n update into G, so that Γ = σ·G (σ: ``st["scale"]``)."""
    s0 = st[0]
    if s0["deferred"] == 0:
        return
    for j in range(G.shape[0]):
        update_row(G, Wt, j)
    s0["deferred"] = 0


@kernel
def gamma_times(G, Wt, st, v, out):
    """``out = Γ v`` for the current Γ, a deferred update included: ``σ (G v − W (Wᵀv))``."""
    symv(G, v, out)
    storage_to_gamma(Wt, st, v, out)


@kernel
def storage_to_gamma(Wt, st, v, out):
    """``out = G v`` (a product with the storage) made ``Γ v``: ``out ← σ (out − W (Wᵀv))`` with a deferred
    update in the record ``st``, else ``out ← σ out`` — O(n p), without writing the update into ``G``."""
    n, p = Wt.shape
    if st[0]["deferred"] == 1:
        for i in range(n):
            c = 0.0
            for q in range(p):
                c += Wt[i, q] * v[q]
            for q in range(p):
                out[q] -= c * Wt[i, q]
    scale = st[0]["scale"]
    for q in range(out.shape[0]):
        out[q] *= scale


#: whether the kernels are compiled for AVX-512's 32 vector registers, which hold 16 reductions: the n = 6
#: pass then sweeps two rows of Γ at a time, and the n = 2 pass four once Γ outgrows a core's L2
#: (p ≥ :data:`FOUR_ROWS_FROM`), each loaded element of W, H, y serving all of them (measured while the
#: pass also formed a power step's product, since removed: one reduction more per row) — 15 % faster at
#: p = 1062 on Emerald Rapids (interleaved A/B), while at p ≤ 300 the two n = 2 sweeps were within the
#: machine's noise of each other.  With AVX2's 16 registers such sweeps spill (four rows of the n = 2 pass:
#: 30–60 % slower on Zen 3): fewer rows there.
WIDE_REGISTERS = "+avx512vl" in compile_features().split(",")
FOUR_ROWS_FROM = 512


@kernel
def gamma_pass6_one_row(G, Wt, H, y, Kt, Gy, j0, j1, qn):
    """The pass for six rows of ``W`` and ``H`` over rows ``j0 ≤ j < j1`` of Γ and their first ``qn`` columns,
    one row per sweep (7 reductions): each row updated and its seven products accumulated while it is in
    cache, so that it is read and written once."""
    W0, W1, W2, W3, W4, W5 = Wt[0], Wt[1], Wt[2], Wt[3], Wt[4], Wt[5]
    H0, H1, H2, H3, H4, H5 = H[0], H[1], H[2], H[3], H[4], H[5]
    for j in range(j0, j1):
        a0, a1, a2, a3, a4, a5 = W0[j], W1[j], W2[j], W3[j], W4[j], W5[j]
        row = G[j]
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = 0.0
        for q in range(qn):
            g = (((row[q] - (a0 * W0[q] + a1 * W1[q])) - (a2 * W2[q] + a3 * W3[q]))
                 - (a4 * W4[q] + a5 * W5[q]))
            row[q] = g
            s0 += g * H0[q]
            s1 += g * H1[q]
            s2 += g * H2[q]
            s3 += g * H3[q]
            s4 += g * H4[q]
            s5 += g * H5[q]
            s6 += g * y[q]
        Kt[0, j], Kt[1, j], Kt[2, j], Kt[3, j], Kt[4, j], Kt[5, j] = s0, s1, s2, s3, s4, s5
        Gy[j] = s6


@kernel
def gamma_pass6_two_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn):
    """:func:`gamma_pass6_one_row`, two rows of Γ per sweep (14 reductions: for 32 vector registers; each
    loaded element of ``W``, ``H``, ``y`` serves both); an odd last row is paired with itself (read
    twice before it is written: the same numbers)."""
    W0, W1, W2, W3, W4, W5 = Wt[0], Wt[1], Wt[2], Wt[3], Wt[4], Wt[5]
    H0, H1, H2, H3, H4, H5 = H[0], H[1], H[2], H[3], H[4], H[5]
    for j in range(j0, j1, 2):
        k = min(j + 1, j1 - 1)
        a0, a1, a2, a3, a4, a5 = W0[j], W1[j], W2[j], W3[j], W4[j], W5[j]
        b0, b1, b2, b3, b4, b5 = W0[k], W1[k], W2[k], W3[k], W4[k], W5[k]
        ra, rb = G[j], G[k]
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = 0.0
        t0 = t1 = t2 = t3 = t4 = t5 = t6 = 0.0
        for q in range(qn):
            x0, x1, x2, x3, x4, x5 = W0[q], W1[q], W2[q], W3[q], W4[q], W5[q]
            g = ((ra[q] - (a0 * x0 + a1 * x1)) - (a2 * x2 + a3 * x3)) - (a4 * x4 + a5 * x5)
            h = ((rb[q] - (b0 * x0 + b1 * x1)) - (b2 * x2 + b3 * x3)) - (b4 * x4 + b5 * x5)
            ra[q] = g
            rb[q] = h
            h0, h1, h2, h3, h4, h5, yy = H0[q], H1[q], H2[q], H3[q], H4[q], H5[q], y[q]
            s0 += g * h0
            s1 += g * h1
            s2 += g * h2
            s3 += g * h3
            s4 += g * h4
            s5 += g * h5
            s6 += g * yy
            t0 += h * h0
            t1 += h * h1
            t2 += h * h2
            t3 += h * h3
            t4 += h * h4
            t5 += h * h5
            t6 += h * yy
        Kt[0, j], Kt[1, j], Kt[2, j], Kt[3, j], Kt[4, j], Kt[5, j] = s0, s1, s2, s3, s4, s5
        Gy[j] = s6
        Kt[0, k], Kt[1, k], Kt[2, k], Kt[3, k], Kt[4, k], Kt[5, k] = t0, t1, t2, t3, t4, t5
        Gy[k] = t6



@kernel
def gamma_pass7_one_row(G, Wt, H, y, Kt, Gy, j0, j1, qn):
    """The pass for seven rows of ``W`` and ``H`` (a 7-joint arm's; n = 5 arrives padded with a zero pair
    before its last row), one row of Γ per sweep (8 reductions; two rows at a time spilled AVX-512's
    registers: 62–66 against 60–62 µs at p = 237, whole rows).  The update subtracts three pairs, then the
    last row alone — :func:`update_row`'s order for an odd n, so Γ is bit for bit the same."""
    W0, W1, W2, W3, W4, W5, W6 = Wt[0], Wt[1], Wt[2], Wt[3], Wt[4], Wt[5], Wt[6]
    H0, H1, H2, H3, H4, H5, H6 = H[0], H[1], H[2], H[3], H[4], H[5], H[6]
    for j in range(j0, j1):
        a0, a1, a2, a3, a4, a5, a6 = W0[j], W1[j], W2[j], W3[j], W4[j], W5[j], W6[j]
        row = G[j]
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
        for q in range(qn):
            g = ((((row[q] - (a0 * W0[q] + a1 * W1[q])) - (a2 * W2[q] + a3 * W3[q]))
                  - (a4 * W4[q] + a5 * W5[q])) - a6 * W6[q])
            row[q] = g
            s0 += g * H0[q]
            s1 += g * H1[q]
            s2 += g * H2[q]
            s3 += g * H3[q]
            s4 += g * H4[q]
            s5 += g * H5[q]
            s6 += g * H6[q]
            s7 += g * y[q]
        Kt[0, j], Kt[1, j], Kt[2, j], Kt[3, j], Kt[4, j], Kt[5, j], Kt[6, j] = s0, s1, s2, s3, s4, s5, s6
        Gy[j] = s7


@kernel
def gamma_pass3_two_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn):
    """The pass for n = 3 (its terms one at a time: :func:`update_row`'s order), two rows of Γ per sweep (8
    reductions), an odd last row paired with itself."""
    W0, W1, W2, H0, H1, H2 = Wt[0], Wt[1], Wt[2], H[0], H[1], H[2]
    for j in range(j0, j1, 2):
        k = min(j + 1, j1 - 1)
        a0, a1, a2, b0, b1, b2 = W0[j], W1[j], W2[j], W0[k], W1[k], W2[k]
        ra, rb = G[j], G[k]
        sa0 = sa1 = sa2 = sa3 = 0.0
        sb0 = sb1 = sb2 = sb3 = 0.0
        for q in range(qn):
            x0, x1, x2 = W0[q], W1[q], W2[q]
            ga = ((ra[q] - a0 * x0) - a1 * x1) - a2 * x2
            gb = ((rb[q] - b0 * x0) - b1 * x1) - b2 * x2
            ra[q] = ga
            rb[q] = gb
            h0, h1, h2, yy = H0[q], H1[q], H2[q], y[q]
            sa0 += ga * h0
            sa1 += ga * h1
            sa2 += ga * h2
            sa3 += ga * yy
            sb0 += gb * h0
            sb1 += gb * h1
            sb2 += gb * h2
            sb3 += gb * yy
        Kt[0, j], Kt[1, j], Kt[2, j], Gy[j] = sa0, sa1, sa2, sa3
        Kt[0, k], Kt[1, k], Kt[2, k], Gy[k] = sb0, sb1, sb2, sb3


@kernel
def gamma_pass1_two_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn):
    """The pass for n = 1 (one joint), two rows of Γ per sweep (4 reductions), an odd last row paired with
    itself."""
    W0, H0 = Wt[0], H[0]
    for j in range(j0, j1, 2):
        k = min(j + 1, j1 - 1)
        a0, b0 = W0[j], W0[k]
        ra, rb = G[j], G[k]
        sa0 = sa1 = sb0 = sb1 = 0.0
        for q in range(qn):
            x0 = W0[q]
            ga = ra[q] - a0 * x0
            gb = rb[q] - b0 * x0
            ra[q] = ga
            rb[q] = gb
            h0, yy = H0[q], y[q]
            sa0 += ga * h0
            sa1 += ga * yy
            sb0 += gb * h0
            sb1 += gb * yy
        Kt[0, j], Gy[j] = sa0, sa1
        Kt[0, k], Gy[k] = sb0, sb1


@kernel
def gamma_pass2_two_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn):
    """The pass for n = 2 over rows ``j0 ≤ j < j1`` of Γ and their first ``qn`` columns, two rows per sweep
    (6 reductions), an odd last row paired with itself (read twice before it is written: the same numbers)."""
    W0, W1, H0, H1 = Wt[0], Wt[1], H[0], H[1]
    for j in range(j0, j1, 2):
        k = min(j + 1, j1 - 1)
        a0, a1, b0, b1 = W0[j], W1[j], W0[k], W1[k]
        ra, rb = G[j], G[k]
        sa0 = sa1 = sa2 = 0.0
        sb0 = sb1 = sb2 = 0.0
        for q in range(qn):
            x0, x1 = W0[q], W1[q]
            ga = (ra[q] - a0 * x0) - a1 * x1      # symmetric in (j, q): see update_row
            gb = (rb[q] - b0 * x0) - b1 * x1
            ra[q] = ga
            rb[q] = gb
            h0, h1, yy = H0[q], H1[q], y[q]
            sa0 += ga * h0
            sa1 += ga * h1
            sa2 += ga * yy
            sb0 += gb * h0
            sb1 += gb * h1
            sb2 += gb * yy
        Kt[0, j], Kt[1, j], Gy[j] = sa0, sa1, sa2
        Kt[0, k], Kt[1, k], Gy[k] = sb0, sb1, sb2


@kernel
def gamma_pass2_four_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn):
    """:func:`gamma_pass2_two_rows`, four rows of Γ per sweep (12 reductions: for 32 vector registers); the
    last rows of a range not divisible by 4 repeat its last one (read before written: the same numbers)."""
    W0, W1, H0, H1 = Wt[0], Wt[1], H[0], H[1]
    last = j1 - 1
    for j in range(j0, j1, 4):
        k1, k2, k3 = min(j + 1, last), min(j + 2, last), min(j + 3, last)
        a0, a1, b0, b1 = W0[j], W1[j], W0[k1], W1[k1]
        c0, c1, d0, d1 = W0[k2], W1[k2], W0[k3], W1[k3]
        ra, rb, rc, rd = G[j], G[k1], G[k2], G[k3]
        sa0 = sa1 = sa2 = sb0 = sb1 = sb2 = 0.0
        sc0 = sc1 = sc2 = sd0 = sd1 = sd2 = 0.0
        for q in range(qn):
            x0, x1 = W0[q], W1[q]
            ga = (ra[q] - a0 * x0) - a1 * x1
            gb = (rb[q] - b0 * x0) - b1 * x1
            gc = (rc[q] - c0 * x0) - c1 * x1
            gd = (rd[q] - d0 * x0) - d1 * x1
            ra[q] = ga
            rb[q] = gb
            rc[q] = gc
            rd[q] = gd
            h0, h1, yy = H0[q], H1[q], y[q]
            sa0 += ga * h0
            sa1 += ga * h1
            sa2 += ga * yy
            sb0 += gb * h0
            sb1 += gb * h1
            sb2 += gb * yy
            sc0 += gc * h0
            sc1 += gc * h1
            sc2 += gc * yy
            sd0 += gd * h0
            sd1 += gd * h1
            sd2 += gd * yy
        Kt[0, j], Kt[1, j], Gy[j] = sa0, sa1, sa2
        Kt[0, k1], Kt[1, k1], Gy[k1] = sb0, sb1, sb2
        Kt[0, k2], Kt[1, k2], Gy[k2] = sc0, sc1, sc2
        Kt[0, k3], Kt[1, k3], Gy[k3] = sd0, sd1, sd2


#: the width, in doubles, of the whole vectors the pass's main block is swept in: a multiple of the width
#: the compiler vectorizes at — 8 doubles where the kernels are compiled for 512-bit vectors
#: (:func:`lbdnn.jit.compile_features` then turns LLVM's ``prefer-256-bit`` off), else 4 (AVX2, and AVX-512
#: CPUs left at LLVM's 256-bit default): fewer columns left to :func:`tail_columns` (p = 157: 1 instead of
#: 5; the pass 10.2–10.3 against 10.5–10.9 µs on Zen 3, 1 % or less at p = 182–1062)
VECTOR_BLOCK = 8 if "-prefer-256-bit" in compile_features().split(",") else 4


@kernel
def sweep_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn):
    """The pass over rows ``j0 ≤ j < j1`` of Γ and their first ``qn`` columns, for n = 1, 2, 3, 6 or 7: the
    sweep the compile target suits — for n = 2 four rows together for a large Γ with AVX-512's registers,
    else two; for n = 6 two rows with AVX-512's registers (their 14 reductions fit; 78–84 against 90–95 µs
    at p = 221, measured with one more per row), else one (14 reductions spill AVX2's 16 registers: 47–52
    against 58–62 µs at p = 221 on Zen 3) — :data:`WIDE_REGISTERS`; n = 1
    and 3 two rows, n = 7 one.  Γ comes out bit for bit the same from each, the products equal to rounding:
    the update subtracts its terms in :func:`update_row`'s order (n = 4 and 5, padded, subtract a zero pair:
    an exact 0; an odd n's last row is subtracted alone, as there — paired with a zero row it would round
    twice where the compiler fuses one)."""
    n, p = H.shape
    if n == 1:
        gamma_pass1_two_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn)
    elif n == 3:
        gamma_pass3_two_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn)
    elif n == 7:
        gamma_pass7_one_row(G, Wt, H, y, Kt, Gy, j0, j1, qn)
    elif n == 6:
        if WIDE_REGISTERS:
            gamma_pass6_two_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn)
        else:
            gamma_pass6_one_row(G, Wt, H, y, Kt, Gy, j0, j1, qn)
    elif WIDE_REGISTERS and p >= FOUR_ROWS_FROM:
        gamma_pass2_four_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn)
    else:
        gamma_pass2_two_rows(G, Wt, H, y, Kt, Gy, j0, j1, qn)


@kernel
def tail_columns(G, H, y, Kt, Gy, m):
    """Columns ``q ≥ m`` of rows ``j < m`` of the storage G, from their mirror: rows ``q ≥ m`` are updated
    already, so ``G_jq = G_qj`` is copied and its terms added to ``GHᵀ`` and ``Gy`` — vectors along the
    row ``G_q·`` instead of a scalar tail in every row's sweep."""
    n, p = H.shape
    for q in range(m, p):
        gq = G[q]
        for j in range(m):
            G[j, q] = gq[j]
        for i in range(n):
            c, ki = H[i, q], Kt[i]
            for j in range(m):
                ki[j] += gq[j] * c
        cy = y[q]
        for j in range(m):
            Gy[j] += gq[j] * cy


@kernel
def blocked_pass(G, Wt, H, y, Kt, Gy):
    """:func:`gamma_pass` for n = 1, 2, 3, 6 or 7 without a scalar tail in each row.

    A row's sweep over p columns is vectorized over the first ``m = p − p mod b`` only (``b`` =
    :data:`VECTOR_BLOCK`); the ``p mod b`` left ran one element at a time and cost as much as the vectors (at
    n = 6 the pass took 47–49 µs at p = 221, 37–39 µs at p = 224).  So the last ``p mod b`` rows are swept
    whole, then rows ``j < m`` over columns
    ``q < m`` (whole vectors), and their columns ``q ≥ m`` come from the symmetric rows just written
    (:func:`tail_columns`).  Each entry of Γ is the same number either way: the update is symmetric in
    (j, q) (:func:`update_row`)."""
    p = G.shape[0]
    m = p - p % VECTOR_BLOCK
    sweep_rows(G, Wt, H, y, Kt, Gy, m, p, p)
    sweep_rows(G, Wt, H, y, Kt, Gy, 0, m, m)
    tail_columns(G, H, y, Kt, Gy, m)


@kernel
def gamma_pass(G, Wt, deferred, H, y, Kt, Gy):
    """The step's one pass over Γ's storage G (Γ = σ·G).

    Each row first receives the deferred update of the previous step, ``G ← G − WWᵀ`` (``W`` in ``Wt``,
    scaled by 1/√σ), and is written back; ``GHᵀ`` (into ``Kt``) and ``Gy`` are then accumulated
    from the row while it is in cache — products with the storage, which the caller multiplies by σ
    (O(np)).  Without a deferred update ``W = 0`` (one code path).  For
    n = 1, 2, 3, 6 and 7 one sweep per row (or two rows) does it all, each loaded element of ``Wt``, ``H``,
    ``y`` serving every row of it (:func:`sweep_rows`), and the block of whole vectors is swept apart
    from the last columns (:func:`blocked_pass`); n = 4 and 5 go through the n = 6 and 7 sweeps, W and H
    padded with a zero pair of rows.  Other n (8 and more) take the general path, which updates the row in
    n/2 + 1 sweeps and then forms its products three at a time (at n = 6, p = 221, one row at a time: 98 µs
    in one sweep against 154 that way; n = 7, p = 237: 60–62 against 85–90; n = 5 padded to seven rows, 29
    against 35 at p = 157; n = 1 and 3 padded to seven, 28 against 18 and 24, slower: they have their own).
    """
    n, p = H.shape
    if not deferred:
        for i in range(n):
            for q in range(p):
                Wt[i, q] = 0.0
    if n <= 3 or n == 6 or n == 7:
        blocked_pass(G, Wt, H, y, Kt, Gy)
        return
    if n == 4 or n == 5:
        # through the n = 6 or 7 sweep: a zero pair of rows z, z + 1 after n = 4's rows, before n = 5's last
        # (which update_row subtracts alone); a zero pair subtracts an exact 0, so Γ is what update_row writes
        m, z = n + 2, n - n % 2
        Wp = scratch(m * p).reshape((m, p))      # this call's work (jit.scratch: no heap arrays a step)
        Hp = scratch(m * p).reshape((m, p))
        Kp = scratch(m * p).reshape((m, p))
        for q in range(p):
            Wp[z, q] = Wp[z + 1, q] = Hp[z, q] = Hp[z + 1, q] = 0.0
        for i in range(n):
            r = i if i < z else i + 2
            for q in range(p):
                Wp[r, q] = Wt[i, q]
                Hp[r, q] = H[i, q]
        blocked_pass(G, Wp, Hp, y, Kp, Gy)
        for i in range(n):
            r = i if i < z else i + 2
            for q in range(p):
                Kt[i, q] = Kp[r, q]
        return
    for j in range(p):
        row = update_row(G, Wt, j)   # in cache for the products that follow
        s0 = 0.0
        for q in range(p):
            s0 += row[q] * y[q]
        Gy[j] = s0
        i = 0
        while i + 2 < n:                    # three rows of H per pass over the row
            ha, hb, hc = H[i], H[i + 1], H[i + 2]
            sa = 0.0
            sb = 0.0
            sc = 0.0
            for q in range(p):
                g = row[q]
                sa += g * ha[q]
                sb += g * hb[q]
                sc += g * hc[q]
            Kt[i, j], Kt[i + 1, j], Kt[i + 2, j] = sa, sb, sc
            i += 3
        while i < n:
            ha = H[i]
            sa = 0.0
            for q in range(p):
                sa += row[q] * ha[q]
            Kt[i, j] = sa
            i += 1


#: the most steps one period is split into where β0Δt > 1 (:func:`gain_step`); a longer period is refused
MAX_FORGETTING_SUBSTEPS = 1000


@kernel
def gain_step(G, H, y, dt, beta0, kappa0, lam_min, lam_max, st, Kt, Wt, S, L, Gy):
    """One exact rank-n step of Γ (eq. (13)) with its certificates; returns True when applied.

    Afterwards ``Kt = (Γ⁺Hᵀ)ᵀ`` (n×p), ``Gy = Γ⁺y`` (``y``: any p-vector the caller needs multiplied by
    Γ⁺, e.g. the θ̂ step's); ``Γ⁺`` itself is deferred (module docstring).  ``Wt`` (n×p) holds ``W`` (scaled
    by 1/√σ when the step is deferred); ``S``, ``L`` (n×n) are work buffers; ``st`` the :data:`GAIN_STATE`
    record array.

    ``ū⁺ = ū e^{βΔt}`` stays below κ0 for β0Δt ≤ 1 (module docstring).  A longer period — a sample later than
    the rest, for a controller stepped from Python at a period of its own — is taken as ``k = ⌈β0Δt⌉`` steps
    of ``Δt/k`` with ``H`` held (the same law, β re-evaluated k times; ``updates`` counts each), at most
    :data:`MAX_FORGETTING_SUBSTEPS`: a period past that is refused.
    """
    k = 1
    if beta0 * dt > 1.0:
        if not beta0 * dt <= MAX_FORGETTING_SUBSTEPS:
            raise ValueError("Γ update: the period holds more than 1000 forgetting time constants "
                             "(β0 · Δt > 1000): lower beta0 or step the controller more often")
        k = int(math.ceil(beta0 * dt))
    h = dt / k
    for _ in range(k - 1):
        gain_step_once(G, H, y, h, beta0, kappa0, lam_min, lam_max, st, Kt, Wt, S, L, Gy)
    return gain_step_once(G, H, y, h, beta0, kappa0, lam_min, lam_max, st, Kt, Wt, S, L, Gy)


@kernel
def gain_step_once(G, H, y, dt, beta0, kappa0, lam_min, lam_max, st, Kt, Wt, S, L, Gy):
    """:func:`gain_step` over one period with β0Δt ≤ 1 (the same arguments and results)."""
    s0 = st[0]
    s0["has_gain_ht"] = 0
    n, p = H.shape
    # One pass over Γ's storage: writes the previous step's deferred update, forms GHᵀ and Gy; σ times
    # them is K = ΓHᵀ and Γy.
    gamma_pass(G, Wt, s0["deferred"] == 1, H, y, Kt, Gy)
    s0["deferred"] = 0
    scale = s0["scale"]
    for q in range(p):
        Gy[q] *= scale
    for i in range(n):
        for q in range(p):
            Kt[i, q] *= scale
    if s0["frozen"] != 0:
        return False
    beta = forgetting(beta0, kappa0, s0["ub_max"])     # an upper bound of ‖Γ‖: Γ never passes κ0
    s0["beta"] = beta
    a = math.exp(-beta * dt)
    c = dt if beta * dt < 1e-12 else -math.expm1(-beta * dt) / beta
    inv_s = a / c
    for i in range(n):                                   # S = I/s + HK
        for m in range(n):
            acc = 0.0
            for q in range(p):
                acc += H[i, q] * Kt[m, q]
            S[i, m] = acc
        S[i, i] += inv_s
    if not cholesky_small(S, L):
        raise ValueError("Γ update: S is not positive definite")
    for i in range(n):                                   # W = K L⁻ᵀ (rows of Wt)
        for q in range(p):
            Wt[i, q] = Kt[i, q]
        for m in range(i):
            lm = L[i, m]
            for q in range(p):
                Wt[i, q] -= lm * Wt[m, q]
        inv = 1.0 / L[i, i]
        for q in range(p):
            Wt[i, q] *= inv
    hh = 0.0
    for i in range(n):
        for q in range(p):
            hh += H[i, q] * H[i, q]
    ub_max = s0["ub_max"] / a
    ub_inv = a * s0["ub_inv"] + c * hh
    inv_a = 1.0 / a
    # Γ⁺ = (Γ − WWᵀ)/a = σ⁺ (G − W̃W̃ᵀ) with σ⁺ = σ/a and W̃ = W/√σ: the storage takes the rank-n update
    # alone, the factor 1/a stays in σ (one multiply per element of Γ less in the pass)
    new_scale = scale * inv_a
    w_scale = 1.0 / math.sqrt(scale)
    if not (ub_max < lam_max and 1.0 / ub_inv > lam_min):
        # Certificates inconclusive (rare): exact extreme eigenvalues of the candidate.
        cand = G.copy()
        Ws = Wt * w_scale
        for j in range(p):
            update_row(cand, Ws, j)
        ev = np.linalg.eigvalsh(cand)
        s0["exact_checks"] += 1
        lo, hi = ev[0] * new_scale, ev[p - 1] * new_scale
        if not (lam_min < lo and hi < lam_max):
            s0["frozen"] = 1                             # Γ, K = ΓHᵀ, Γy stay those of the pass
            return False
        ub_max, ub_inv = hi, 1.0 / lo
        for j in range(p):
            for q in range(p):
                G[j, q] = cand[j, q]
        s0["scale"] = new_scale
        gamma_times(G, Wt, st, y, Gy)                    # σ⁺ G y: nothing is deferred now
    else:
        # Γ⁺ is deferred to the next pass; Γ⁺x = (Γx − W(Wᵀx))/a meanwhile (O(np)).
        s0["deferred"] = 1
        for i in range(n):
            cy = 0.0
            for q in range(p):
                cy += Wt[i, q] * y[q]
            for q in range(p):
                Gy[q] -= cy * Wt[i, q]
        for q in range(p):
            Gy[q] *= inv_a
    s0["ub_max"] = ub_max
    s0["ub_inv"] = ub_inv
    for i in range(n):                                   # Γ⁺Hᵀ = (K − W (HW)ᵀ)/a, in place in Kt
        for m in range(n):
            acc = 0.0
            for q in range(p):
                acc += H[i, q] * Wt[m, q]
            S[i, m] = acc                                # S now holds HW
    for i in range(n):                                   # along p (vectorized), the terms in the same order
        ki = Kt[i]
        for m in range(n):
            c, wm = S[i, m], Wt[m]
            for q in range(p):
                ki[q] -= wm[q] * c
        for q in range(p):
            ki[q] *= inv_a
    s0["has_gain_ht"] = 1
    if s0["deferred"] == 1:                              # W stored as W̃ = W/√σ, σ ← σ/a
        for i in range(n):
            for q in range(p):
                Wt[i, q] *= w_scale
        s0["scale"] = new_scale
    if s0["scale"] > RENORMALIZE_ABOVE:
        renormalize(G, Wt, st)
    s0["updates"] += 1
    return True


#: σ (Γ = σ·G) grows by 1/a = e^{βΔt} at every step (bounded by κ0/λ_max(Γ(0)) between exact checks); past
#: this its exponent moves into the storage (:func:`renormalize`), far from G's entries reaching subnormals
RENORMALIZE_ABOVE = 2.0 ** 64


@kernel
def renormalize(G, Wt, st):
    """Move σ's binary exponent (rounded down to even) into the storage: G and a deferred W̃ scaled by powers
    of two, so Γ = σ·(G − W̃W̃ᵀ) is the same number for number (one O(p²) sweep, rare: see
    :data:`RENORMALIZE_ABOVE`)."""
    s0 = st[0]
    e = 0
    scale = s0["scale"]
    if not math.isfinite(scale):     # only reachable by hand: a finite λ_Γ,max rejects Γ long before
        raise ValueError("Γ update: the scale σ of Γ = σ·G overflowed")
    while scale >= 4.0:
        scale *= 0.25
        e += 2
    f, h = 2.0 ** e, 2.0 ** (e // 2)
    p = G.shape[0]
    for j in range(p):
        for q in range(p):
            G[j, q] *= f
    if s0["deferred"] == 1:
        n = Wt.shape[0]
        for i in range(n):
            for q in range(p):
                Wt[i, q] *= h
    s0["scale"] = scale


@kernel
def materialize_symmetric(G, Wt, st):
    """Γ itself in G, exactly symmetric: the deferred update written, the upper triangle mirrored and σ
    multiplied in (``st["scale"]`` becomes 1), as :attr:`LeastSquaresGain.Gamma` reads it."""
    materialize(G, Wt, st)
    p = G.shape[0]
    scale = st[0]["scale"]
    for j in range(p):
        for q in range(j, p):
            G[j, q] *= scale
        for q in range(j):
            G[j, q] = G[q, j]
    st[0]["scale"] = 1.0


@kernel
def gamma_spectrum(G, Wt, st):
    """All eigenvalues of Γ, ascending, from its storage (overwritten, :func:`materialize_symmetric`), by
    LAPACK's ``eigvalsh``."""
    materialize_symmetric(G, Wt, st)
    return np.linalg.eigvalsh(G)


#: Lanczos steps of :func:`gamma_extremes` (at most p) when no window directions join (a window on the exact
#: route): measured while the start was the previous window's λ_min vector alone, the estimates were within
#: 0.4 % (p = 157), 5e-9 (UUV, p = 221) and 2.8 % (p = 1062) of the exact λ_min(Γ) and 1e-3 of λ_max(Γ) in
#: every window of 100 s composite runs (docs/diagnostics.md), for 40 O(p²) products per window instead of
#: an O(p³) eigvalsh.
LANCZOS_STEPS = 40
#: Lanczos steps when the excitation window's directions join the subspace (``B`` of :func:`gamma_extremes`):
#: Γ's lowest eigenvectors are the directions the regressor excited most, which a window's leading
#: directions come close to — with 15 steps and them, λ_min(Γ) came out 10× closer than with 40 steps alone
#: on a recorded two-link run (docs/diagnostics.md)
LANCZOS_STEPS_WITH_DIRECTIONS = 15
#: at most this many of the window's directions (its leading pivots' columns): the first few carry what they
#: add — with 8 instead of 16, λ_min(Γ)'s median error went 9.7e-5 → 1.2e-4 on the two-link's paper preset,
#: 1.5e-3 → 1.6e-3 at p = 1062, and the estimate cost 14–33 % less (docs/diagnostics.md)
WINDOW_DIRECTIONS = 8


@kernel
def gamma_extremes(G, Wt, st, x, xt, steps, B):
    """Ritz estimates ``(θ_min, θ_max)`` of Γ's extreme eigenvalues from its storage (read only: a deferred
    update is applied to each product, :func:`storage_to_gamma`, not written): the Rayleigh–Ritz values of Γ
    on ``steps`` Lanczos vectors from ``x`` (full reorthogonalization: the three-term recurrence, then one
    pass of classical Gram–Schmidt against every vector; ‖QᵀQ − I‖ ≈ 1e-15 after 150 steps) together with
    ``xt`` and the rows of ``B`` (r × p, r ≥ 0: more directions, e.g. those an excitation window excited;
    their products with Γ in one pass over it).

    A Ritz value lies inside the spectrum, whatever the subspace: ``θ_min ≥ λ_min(Γ)`` and ``θ_max ≤
    λ_max(Γ)`` (with ``steps ≥ p`` they are the exact extremes up to rounding; at an invariant subspace they
    are eigenvalues of Γ, its extremes only if the subspace holds their eigenvectors).  ``x`` receives the
    Ritz vector of ``θ_min``, ``xt`` that of ``θ_max``: passed to the next call (Γ moves little between
    windows), they make its subspace hold close approximations of both ends.  The Lanczos vectors start from
    ``x + xt`` (normalized each; ``x`` alone where they nearly cancel): from ``x`` alone they resolved the
    lowest eigenvector, which a cold start resolves slowly (λ_min(Γ) sits close to 0 against a spread of
    κ0), but barely reached the top one (θ_max 0.84 % low on a two-link run; with ``xt`` only as a further
    direction, 6.3e-3); from the sum each window refines the last one's top vector, as a power iteration
    would."""
    p = G.shape[0]
    r = B.shape[0]
    # Γ's storage is symmetric but for the last bit of some entries (:attr:`LeastSquaresGain.Gamma`), below
    # the products' own rounding: it is read as it stands, neither mirrored nor updated (1 ms at p = 1062)
    upper = p >= SYMV_UPPER_FROM
    k = min(steps, p)
    Q = np.zeros((k, p))
    alpha = np.zeros(k)
    beta = np.zeros(k)
    c = np.zeros(max(k, r + 1))
    w = np.empty(p)
    nrm = math.sqrt(np.dot(x, x))
    if not (nrm > 0.0 and math.isfinite(nrm)):
        x[:] = 1.0
        nrm = math.sqrt(float(p))
    nt = math.sqrt(np.dot(xt, xt))
    if not (nt > 0.0 and math.isfinite(nt)):
        xt[:] = 1.0
        nt = math.sqrt(float(p))
    for q in range(p):                  # the start: both ends' vectors of the last call
        Q[0, q] = x[q] / nrm + xt[q] / nt
    n0 = math.sqrt(np.dot(Q[0], Q[0]))
    if not n0 > 1e-8:                   # (x ≈ −xt: the lowest end's alone)
        for q in range(p):
            Q[0, q] = x[q] / nrm
        n0 = 1.0
    for q in range(p):
        Q[0, q] /= n0
    m = _lanczos(G, Wt, st, Q, alpha, beta, c, w, upper)
    Bt = np.empty((r + 1, p))
    Bt[:r] = B
    Bt[r] = xt
    D = np.empty((r + 1, p))
    nd = _orthonormal_rest(Q[:m], Bt, D, c)
    if nd == 0:
        lo, hi = tridiagonal_extremes(alpha, beta, m)
        s, st_ = np.empty(m), np.empty(m)
        tridiagonal_eigenvector(alpha, beta, m, lo, s)
        tridiagonal_eigenvector(alpha, beta, m, hi, st_)
    else:
        H = _ritz_matrix(G, Wt, st, Q[:m], alpha, beta, D[:nd])
        lo, hi, s, st_ = _dense_extremes(H)
    for q in range(p):
        acc = 0.0
        acc_t = 0.0
        for j in range(m):
            acc += Q[j, q] * s[j]
            acc_t += Q[j, q] * st_[j]
        for j in range(nd):
            acc += D[j, q] * s[m + j]
            acc_t += D[j, q] * st_[m + j]
        x[q] = acc
        xt[q] = acc_t
    return lo, hi


@kernel
def _orthonormal_rest(Q, B, D, c):
    """``B``'s rows made orthonormal to ``Q``'s (orthonormal) rows and to each other, into ``D``'s first rows;
    returns how many.  Against ``Q`` as a block — classical Gram–Schmidt twice, each time the products
    with every row of ``Q`` in one pass (:func:`cross_dots`) — then row by row against the rows kept before
    it (twice); a row with (almost) nothing left, or not finite, is dropped.  ``c`` is work (≥ ``B``'s
    rows)."""
    Q, B, D, c = borrowed((Q, B, D, c))
    r, p = B.shape
    m = Q.shape[0]
    n0 = np.empty(r)
    for i in range(r):
        D[i] = B[i]
        n0[i] = math.sqrt(np.dot(B[i], B[i]))
    if m:
        C = np.empty((r, m))
        for _ in range(2):
            cross_dots(D[:r], Q, C)             # C = D Qᵀ
            for i in range(r):
                subtract_rows(D[i], Q, C[i])
    nd = 0
    for i in range(r):
        if not (n0[i] > 0.0 and math.isfinite(n0[i])):
            continue
        v = D[nd]
        if nd != i:
            v[:] = D[i]
        if nd:
            for _ in range(2):
                matvec(D[:nd], v, c[:nd])
                subtract_rows(v, D[:nd], c[:nd])
        n1 = math.sqrt(np.dot(v, v))
        if not n1 > 1e-6 * n0[i]:
            continue
        for q in range(p):
            v[q] /= n1
        nd += 1
    return nd


@kernel
def subtract_rows(v, B, c):
    """``v ← v − Bᵀc``: ``v`` less the combination of ``B``'s rows weighted by ``c`` (a projection's second
    half, after ``c = B v``), row by row."""
    v, B, c = borrowed((v, B, c))
    p = v.shape[0]
    for j in range(B.shape[0]):
        bj, cj = B[j], c[j]
        for q in range(p):
            v[q] -= cj * bj[q]


@kernel
def _ritz_matrix(G, Wt, st, Q, alpha, beta, D):
    """``[Q; D] Γ [Q; D]ᵀ`` for the Lanczos vectors ``Q`` (their block is the tridiagonal ``(alpha, beta)``)
    and further orthonormal rows ``D``: Γ's products with ``D`` in one pass over its storage ``G``
    (:func:`cross_dots`), a deferred update ``(Wt, st)`` applied to each."""
    m, nd = Q.shape[0], D.shape[0]
    p = G.shape[0]
    GD = np.empty((nd, p))
    cross_dots(D, G, GD)                # GD[c] = G D[c] (G symmetric: the rows' dots are the products)
    for a in range(nd):
        storage_to_gamma(Wt, st, D[a], GD[a])
    H = np.zeros((m + nd, m + nd))
    for j in range(m):
        H[j, j] = alpha[j]
        if j + 1 < m:
            H[j, j + 1] = H[j + 1, j] = beta[j]
    QGD = np.empty((nd, m))
    cross_dots(GD, Q, QGD)
    DGD = np.empty((nd, nd))
    cross_dots(GD, D, DGD)
    for a in range(nd):
        for j in range(m):
            H[j, m + a] = H[m + a, j] = QGD[a, j]
        for b in range(nd):
            H[m + a, m + b] = 0.5 * (DGD[a, b] + DGD[b, a])
    return H


@kernel
def _dense_extremes(H):
    """``(λ_min, λ_max, s, t)`` of the small symmetric ``H``: its tridiagonal form's extremes by Sturm
    bisection, and ``s``, ``t`` unit eigenvectors of λ_min and λ_max — the tridiagonal matrix's (inverse
    iteration), carried back through the reduction's reflections
    (:func:`~lbdnn.adaptation.tridiagonal.reflect_back`)."""
    d = H.shape[0]
    A = H.copy()
    dd = np.empty(d)
    ee = np.zeros(d)
    tridiagonalize(A, dd, ee, np.zeros(d), np.zeros(d), np.empty(d))
    lo, hi = tridiagonal_extremes(dd, ee, d)
    s, t = np.empty(d), np.empty(d)
    tridiagonal_eigenvector(dd, ee, d, lo, s)
    tridiagonal_eigenvector(dd, ee, d, hi, t)
    reflect_back(A, s)
    reflect_back(A, t)
    return lo, hi, s, t


@kernel
def _lanczos(G, Wt, st, Q, alpha, beta, c, w, upper):
    """The steps of :func:`gamma_extremes` from ``Q[0]``: ``Q``'s rows the Lanczos vectors, ``alpha``, ``beta``
    the tridiagonal matrix; returns its size (fewer than ``Q``'s rows at an invariant subspace).  Γ is the
    storage ``G`` with the deferred update ``(Wt, st)``; ``upper``: its products from the upper triangle
    (:func:`symv_upper`)."""
    # the caller's arrays: their views count no references
    G, Wt, Q, alpha, beta, c, w = borrowed((G, Wt, Q, alpha, beta, c, w))
    k, p = Q.shape
    for j in range(k):
        if upper:
            symv_upper(G, Q[j], w)
        else:
            matvec(G, Q[j], w)
        storage_to_gamma(Wt, st, Q[j], w)
        a = np.dot(Q[j], w)
        alpha[j] = a
        qj = Q[j]
        if j > 0:                               # the three-term recurrence …
            bj, qm = beta[j - 1], Q[j - 1]
            for q in range(p):
                w[q] -= a * qj[q] + bj * qm[q]
        else:
            for q in range(p):
                w[q] -= a * qj[q]
        matvec(Q[: j + 1], w, c)                # … then against every vector once: c = Q w, w −= Qᵀc
        subtract_rows(w, Q[: j + 1], c)
        b = math.sqrt(np.dot(w, w))
        if j + 1 == k:
            return k
        if not b > 1e-12 * abs(alpha[j]):      # an invariant subspace: T's eigenvalues are Γ's own
            return j + 1
        beta[j] = b
        for q in range(p):
            Q[j + 1, q] = w[q] / b
    return k


def gamma0_extremes(gamma0, gamma_min=None, kappa0=None, gamma_max=None, prefix: str = "") -> tuple[float, float]:
    """``(λ_min, λ_max)`` of Γ(0) — ``gamma0`` a number (Γ(0) = γ0 I) or a symmetric positive definite
    matrix, read as the gain reads it (its upper triangle) — checked against ``gamma_min < λ_min`` and
    ``λ_max < kappa0 ≤ gamma_max`` (the bounds given); else a :class:`SettingsError` naming the field
    (``prefix`` + ``gamma0``, ``gamma_min``, ``kappa0`` or ``gamma_max``).  The one rule for the settings'
    ``[gains]``, the controllers' factories and :class:`LeastSquaresGain` itself."""
    if np.ndim(gamma0) == 2:
        G0 = np.asarray(gamma0, dtype=float)
        if G0.shape[0] != G0.shape[1] or not np.all(np.isfinite(G0)):
            raise SettingsError(f"{prefix}gamma0", f"a matrix Γ(0) must be square and finite, got shape {G0.shape}")
        asym = float(np.max(np.abs(G0 - G0.T)))
        if asym > 1e-10 * float(np.max(np.abs(G0))):       # rounding, as of Q D Qᵀ, is not asymmetry
            raise SettingsError(f"{prefix}gamma0", f"a matrix Γ(0) must be symmetric, got max |Γ − Γᵀ| = {asym:.3g}")
        ev = np.linalg.eigvalsh(np.triu(G0) + np.triu(G0, 1).T)
        lo, hi = float(ev[0]), float(ev[-1])
        if not lo > 0:
            raise SettingsError(f"{prefix}gamma0", f"Γ(0) must be positive definite, its least eigenvalue is {lo:g}")
        low, high = f"λ_min(Γ(0)) = {lo:g}", f"λ_max(Γ(0)) = {hi:g}"
    else:
        lo = hi = float(np.asarray(gamma0))
        low = high = f"‖Γ(0)‖ = gamma0 = {lo}"
    if gamma_min is not None and not gamma_min < lo:
        raise SettingsError(f"{prefix}gamma_min", f"must be < {low}, got {gamma_min} (λ_Γ,min: Γ's lower bound)")
    if kappa0 is not None:
        if not hi < kappa0:
            raise SettingsError(f"{prefix}kappa0", f"must be > {high}, got {kappa0} (κ0: the bound on ‖Γ‖ in β)")
        if gamma_max is not None and not kappa0 <= gamma_max:
            raise SettingsError(f"{prefix}gamma_max", f"must be ≥ kappa0 = {kappa0}, got {gamma_max} (λ_Γ,max: Γ's "
                                "upper bound)")
    return lo, hi


class LeastSquaresGain:
    """Γ(t) for the composite law.

    Parameters
    ----------
    gamma0 : float or (p, p) array
        Γ(t0) (a float means ``gamma0 · I``).
    beta0, kappa0 : float
        Maximum forgetting rate and the bound on ‖Γ‖.
    lambda_min, lambda_max : float
        Eigenvalue bounds λ_Γ,min < ‖Γ(t0)‖ < κ0 ≤ λ_Γ,max.
    fast : bool
        Run :func:`gain_step` compiled (default); ``False`` runs the same kernel eagerly in Python.
    """

    # what the compiled step caches or reads at every sample (lbdnn.watch)
    # (the gains meet their rules when written: the compiled step reads them unchecked)
    beta0 = watched("beta0", rule=number_rule("adaptation.gain.beta0", allow_zero=True))
    kappa0 = watched("kappa0", rule=number_rule("adaptation.gain.kappa0"))
    lambda_min = watched("lambda_min", rule=number_rule("adaptation.gain.lambda_min", allow_zero=True))
    lambda_max = watched("lambda_max", rule=number_rule("adaptation.gain.lambda_max", allow_inf=True))
    _G, _Kt = watched("_G"), watched("_Kt")

    def __init__(self, p: int, gamma0, beta0: float, kappa0: float, lambda_min: float, lambda_max: float,
                 fast: bool = True):
        self.p = int(p)
        self.beta0, self.kappa0 = float(beta0), float(kappa0)
        self.lambda_min, self.lambda_max = float(lambda_min), float(lambda_max)
        self.fast = bool(fast)
        G0 = np.asarray(gamma0, dtype=float)
        self.Gamma0 = G0 * np.eye(self.p) if G0.ndim == 0 else G0.copy()
        # γ0·I has the known spectrum {γ0}: skip an O(p³) eigendecomposition at every reset.
        self._scalar0 = float(G0) if G0.ndim == 0 else None
        if self.Gamma0.shape != (self.p, self.p):
            raise ValueError(f"Γ(0) must be ({self.p}, {self.p}), got {self.Gamma0.shape}")
        self.state = np.zeros(1, dtype=GAIN_STATE)
        self.reset()

    @property
    def Gamma(self) -> np.ndarray:
        """Γ as a full, exactly symmetric ``(p, p)`` copy (a deferred update applied, the upper triangle
        mirrored: the stored rows may differ from their transposes in the last bit, where the compiler
        contracted a product differently).  Reading Γ never changes the stored state, so observing leaves
        the run unchanged."""
        G = self._G.copy()
        # before the first reset has made its buffers nothing is deferred: W is not read
        materialize_symmetric(G, self.__dict__.get("_Wt", _NO_W), self.state.copy())
        return G

    @Gamma.setter
    def Gamma(self, value) -> None:
        # a copy of (p, p) finite numbers: the kernels index Γ by p unchecked
        self._G = check_array("Gamma", value, (self.p, self.p)).copy()
        self.state[0]["deferred"] = 0
        self.state[0]["scale"] = 1.0

    def _field(name, kind):   # noqa: N805 — a property over one field of the state record
        def set_(self, value):
            self.state[0][name] = kind(value)
        return property(lambda self: kind(self.state[0][name]), set_,
                        doc=f"``{name}`` of the gain's state record (:data:`GAIN_STATE`).")

    ub_max = _field("ub_max", float)
    ub_inv = _field("ub_inv", float)
    beta = _field("beta", float)
    exact_checks = _field("exact_checks", int)
    updates = _field("updates", int)
    frozen = _field("frozen", bool)
    del _field

    def reset(self) -> None:
        ev = gamma0_extremes(self.Gamma0 if self._scalar0 is None else self._scalar0, self.lambda_min, self.kappa0,
                             self.lambda_max)             # Γ(0) checked first, named as the settings name it
        self.Gamma = self.Gamma0
        st = self.state[0]
        st["ub_max"] = float(ev[-1])
        st["ub_inv"] = float(1.0 / ev[0])
        st["beta"] = self.forgetting(float(ev[-1]))
        for key in ("frozen", "exact_checks", "updates", "has_gain_ht", "deferred"):
            st[key] = 0
        self._Gy, self._y0 = np.empty(self.p), np.zeros(self.p)
        self._n = None
        self._buffers(1)

    def _buffers(self, n: int):
        """``Kt, Wt, S, L`` for an n-row regressor (a change of n writes the deferred update first)."""
        if self._n != n:
            if self._n is not None and self.state[0]["deferred"]:
                materialize(self._G, self._Wt, self.state)
            self._Kt, self._Wt = np.empty((n, self.p)), np.zeros((n, self.p))
            self._S, self._L = np.empty((n, n)), np.empty((n, n))
            self._n = n
        return self._Kt, self._Wt, self._S, self._L

    def forgetting(self, norm: float) -> float:
        """β = β0 (1 − ‖Γ‖/κ0), floored at 0 (the step uses ``norm = ub_max``)."""
        return forgetting(self.beta0, self.kappa0, norm)

    def matvec(self, v: np.ndarray) -> np.ndarray:
        """``Γ v`` for a vector, or ``Γ V`` for a ``(p, k)`` array."""
        return self.Gamma @ np.asarray(v, dtype=float)

    @property
    def last_gain_Ht(self) -> np.ndarray | None:
        """``Γ⁺Hᵀ`` (p×n) for the ``H`` of the last applied :meth:`update`, else None."""
        return self._Kt.T if self.state[0]["has_gain_ht"] else None

    @last_gain_Ht.setter
    def last_gain_Ht(self, value) -> None:
        if value is not None:
            raise ValueError("last_gain_Ht can only be cleared (set to None)")
        self.state[0]["has_gain_ht"] = 0

    def kernel_args(self, n: int) -> tuple:
        """What follows ``(G, H, y, dt)`` in :func:`gain_step` for an n-row regressor."""
        return (self.beta0, self.kappa0, self.lambda_min, self.lambda_max, self.state, *self._buffers(n), self._Gy)

    def update(self, H: np.ndarray, dt: float) -> bool:
        """Advance Γ over ``dt`` with regressor ``H = Φ'`` (n×p). Returns True if applied."""
        H, dt = self._step_args(H, dt)
        step = gain_step if self.fast else eager(gain_step)
        return bool(step(self._G, H, self._y0, dt, *self.kernel_args(H.shape[0])))

    def _step_args(self, H, dt) -> tuple[np.ndarray, float]:
        """``H`` and ``dt`` of :meth:`update` checked: the kernels index ``H`` by p unchecked."""
        H = check_array("H", H, (None, self.p))
        return H, check_number("dt", dt)

    def exact_eigenvalues(self) -> np.ndarray:
        """All eigenvalues of Γ, ascending, computed exactly (``eigvalsh``, O(p³)).

        For diagnostics (:class:`lbdnn.adaptation.diagnostics.ExcitationMonitor` calls it once per
        window, not per step); it changes nothing (the certificates and the trajectory are untouched).
        """
        return self.spectrum_job()()

    def spectrum_job(self):
        """A function returning :meth:`exact_eigenvalues` of Γ as it is now: Γ's storage is copied here
        (O(p²)) and decomposed when the function runs (O(p³), compiled, without Python's interpreter
        lock), e.g. on another thread while Γ moves on."""
        G, Wt, st = self._G.copy(), self._Wt.copy(), self.state.copy()
        return lambda: gamma_spectrum(G, Wt, st)

    def extremes_job(self, x: np.ndarray, xt: np.ndarray, steps: int = LANCZOS_STEPS):
        """A function ``job(directions=None)`` returning estimates ``(θ_min, θ_max)`` of Γ's extreme
        eigenvalues as Γ is now (:func:`gamma_extremes`: ``steps`` Lanczos steps from ``x`` and the vector
        ``xt``, which receive the next call's; given ``directions`` (r × p, r ≥ 1),
        :data:`LANCZOS_STEPS_WITH_DIRECTIONS` steps and those rows too): Γ's storage is copied here (O(p²)),
        the O(steps · p²) work runs when the function does."""
        G, Wt, st = self._G.copy(), self._Wt.copy(), self.state.copy()

        def job(directions=None):
            if directions is None or len(directions) == 0:
                return gamma_extremes(G, Wt, st, x, xt, steps, np.zeros((0, G.shape[0])))
            return gamma_extremes(G, Wt, st, x, xt, min(steps, LANCZOS_STEPS_WITH_DIRECTIONS),
                                  np.ascontiguousarray(directions, dtype=float))

        return job

    def diagnostics(self) -> dict:
        st = self.state.item(0)   # one read of the record (logged every step)
        return {"lambda_max_gamma_ub": st[_FIELD["ub_max"]], "lambda_min_gamma_lb": 1.0 / st[_FIELD["ub_inv"]],
                "beta": st[_FIELD["beta"]], "gamma_frozen": float(st[_FIELD["frozen"]] != 0)}


@kernel
def euler_gain_step(G, H, dt, beta0, kappa0, st, Kt, ev):
    """The authors' discretization of eq. (13): one explicit-Euler step of ``Γ̇ = βΓ − ΓHᵀHΓ``.

        β = β0 (1 − ‖Γ‖₂/κ0),      Γ ← Γ + Δt (βΓ − K Kᵀ),      K = ΓHᵀ

    with the exact spectral norm of the Γ before the step (``st["ub_max"]``, exact here).  After the
    step the new Γ's eigenvalues are computed (``ev``, ascending; O(p³), which the exact ‖Γ‖₂ of the next
    step needs anyway), so its definiteness is known for free.  No eigenvalue bounds are applied (the
    authors' code has none); returns λ_min(Γ⁺), which the caller must check: the step is not positive
    definite when ``Δt λ(Γ) ‖H‖² > 1 + Δtβ`` in some direction, and an indefinite Γ diverges.

    ``forgetting`` floors β at 0, as the authors' formula does not; it never acts here while Δt β0 ≤ 1, as
    then ``λ_max(Γ⁺) ≤ (1 + Δtβ) λ_max(Γ) < κ0`` whenever ``λ_max(Γ) < κ0``.  ``Kt`` (n×p) is a work buffer
    (afterwards ``(Γ_old Hᵀ)ᵀ``); ``st`` the :data:`GAIN_STATE` record (no deferred update is ever made).

    A period with ``β0 Δt > 1`` — a sample later than the rest — is refused: the exact step splits such a
    period (:func:`gain_step`), but splitting would not be the authors' discretization, and one Euler step
    over it left Γ's bounds silently (λ_max 140–251 with κ0 = 2 after a 50 s gap).
    """
    s0 = st[0]
    n, p = H.shape
    if beta0 * dt > 1.0:
        raise ValueError("Γ update (explicit Euler): a period with β0 · Δt > 1, which this discretization does not "
                         "split: step the controller at its period, or use adaptation_step = 'exact'")
    beta = forgetting(beta0, kappa0, s0["ub_max"])
    s0["beta"] = beta
    for i in range(n):                                   # K = ΓHᵀ (rows of Kt)
        matvec(G, H[i], Kt[i])
    for j in range(p):
        for q in range(p):
            acc = 0.0
            for i in range(n):
                acc += Kt[i, j] * Kt[i, q]
            G[j, q] += dt * (beta * G[j, q] - acc)
    w = np.linalg.eigvalsh(G)
    for q in range(p):
        ev[q] = w[q]
    s0["ub_max"] = max(abs(w[0]), w[p - 1])              # ‖Γ⁺‖₂, exact, for the next step's β
    s0["ub_inv"] = 1.0 / w[0] if w[0] > 0.0 else math.inf
    s0["updates"] += 1
    return w[0]


class EulerGain(LeastSquaresGain):
    """Γ(t) stepped by explicit Euler with the exact ‖Γ‖₂ (:func:`euler_gain_step`), as the authors' code does.

    For reproducing that code (``gains.adaptation_step = "euler"``).  Parameters as for
    :class:`LeastSquaresGain`; ``lambda_min`` and ``lambda_max`` only check Γ(0): the step applies no bounds,
    and a Γ that is no longer positive definite is the caller's to report (:meth:`update` returns λ_min).
    Every step costs an O(p³) symmetric eigendecomposition (≈ the exact norm's cost); its eigenvalues are
    kept, so the diagnostics' λ(Γ) are exact and free.
    """

    def reset(self) -> None:
        super().reset()
        self._ev = (np.full(self.p, self._scalar0) if self._scalar0 is not None
                    else np.linalg.eigvalsh(self.Gamma))

    def kernel_args(self, n: int) -> tuple:
        """What follows ``(G, H, dt)`` in :func:`euler_gain_step` for an n-row regressor."""
        return (self.beta0, self.kappa0, self.state, self._buffers(n)[0], self._ev)

    def update(self, H: np.ndarray, dt: float) -> float:
        """One Euler step of Γ over ``dt`` with regressor ``H = Φ'`` (n×p); returns λ_min of the new Γ."""
        H, dt = self._step_args(H, dt)
        step = euler_gain_step if self.fast else eager(euler_gain_step)
        return float(step(self._G, H, dt, *self.kernel_args(H.shape[0])))

    def exact_eigenvalues(self) -> np.ndarray:
        """All eigenvalues of Γ, ascending: those the last step computed (no extra work)."""
        return self._ev.copy()

    def spectrum_job(self):
        """A function returning :meth:`exact_eigenvalues` as they are now."""
        ev = self._ev.copy()
        return lambda: ev

    def extremes_job(self, x: np.ndarray, xt: np.ndarray, steps: int = LANCZOS_STEPS):
        """Γ's exact extremes, which this gain's step computed (``x``, ``xt``, ``steps`` and the job's
        ``directions`` are not needed)."""
        ev = self._ev.copy()
        return lambda directions=None: (ev[0], ev[-1])
