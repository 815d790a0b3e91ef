"""Compiled kernels of the service's hot path (numba): HMM synthesis from timed phones and the
array check of timed phones (the fixed-point JSON of the frames is :func:`lipsync.api.wire.fixed_json`).

:func:`timed_trajectory` does in one call what ``ControlModel.synthesize`` does for an HMM system
with NumPy code: pauses in the gaps, the context model of each phone, the phasing-model shift
(:func:`lipsync.control.phmm.shift_boundaries`), frame boundaries, ML state durations
(:func:`lipsync.control.durations.fit_state_durations`), the MLPG band and its solve
(:func:`lipsync.control.mlpg.mlpg`). Why: on a sentence those steps cost about a hundred NumPy calls,
and LAPACK's banded Cholesky (``dpbsv``) makes a few BLAS calls per unknown: 0.3–0.4 ms of which
the arithmetic is a few tens of microseconds (docs/service.md). The NumPy functions stay the
reference: ``tests/control/test_kernels.py`` checks these kernels against them and against a dense solve.

This module imports numba, so ``lipsync.control.model`` imports it only when it first synthesizes;
each function compiles on its first call (``cache=True`` keeps the machine code in ``__pycache__``
beside this file, or in ``NUMBA_CACHE_DIR``, for the next process: 3–5 s the first time, under a
second after). ``NUMBA_DISABLE_JIT=1`` runs the same code as plain Python.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..jit import jit

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@jit
def fit_durations(dur_mean: FloatArray, dur_var: FloatArray, ids: IntArray, seg_frames: IntArray
                   ) -> IntArray:
    """Integer ML state durations (N, S) of phones ``ids`` (N,) whose segments start at frames
    ``seg_frames`` (N+1,): ``d_i = μ_i + ρ σ_i²`` with ``ρ`` such that ``Σ d_i = n`` (Yoshimura et al.
    1998, eq. (8)–(9)), each state at least one frame where ``n ≥ S``, found by water-filling over the
    breakpoints ``-μ_i/σ_i²``; then the running total is rounded so every phone keeps its frame count.
    The same operations, in the same order, as :func:`lipsync.control.durations.fit_real` and
    ``round_preserving_sum``."""
    N = ids.shape[0]
    S = dur_mean.shape[1]
    real = np.empty((N, S))
    mu = np.empty(S)
    var = np.empty(S)
    r = np.empty(S)
    order = np.empty(S, dtype=np.int64)
    for i in range(N):
        n = float(seg_frames[i + 1] - seg_frames[i])
        floor = 1.0 if n >= S else 0.0
        budget = n - S * floor
        for s in range(S):
            var[s] = max(dur_var[ids[i], s], 1e-6)
            mu[s] = dur_mean[ids[i], s] - floor
            r[s] = -mu[s] / var[s]
        for s in range(S):  # stable insertion sort of the breakpoints
            order[s] = s
            j = s
            while j > 0 and r[order[j - 1]] > r[order[j]]:
                order[j - 1], order[j] = order[j], order[j - 1]
                j -= 1
        k = 0  # states active at the solution: those of the k smallest breakpoints
        for j in range(S):
            f = 0.0
            for s in range(S):
                f += max(mu[s] + r[order[j]] * var[s], 0.0)
            if f <= budget + 1e-12:
                k += 1
        sm = 0.0
        sv = 0.0
        for s in range(S):
            rank = 0
            while order[rank] != s:
                rank += 1
            if rank < k:
                sm += mu[s]
                sv += var[s]
        rho = (budget - sm) / sv
        for s in range(S):
            real[i, s] = floor + max(mu[s] + rho * var[s], 0.0)
    out = np.empty((N, S), dtype=np.int64)
    cum = 0.0
    prev = 0.0
    for i in range(N):
        for s in range(S):
            cum += real[i, s]
            c = math.floor(cum + 0.5 + 1e-9)
            out[i, s] = max(int(c - prev), 0)
            prev = c
    return out


@jit
def solve_band(band: FloatArray, rhs: FloatArray) -> int:
    """In place: Cholesky ``A_d = U_dᵀ U_d`` of ``D`` symmetric banded systems given as ``band``
    (T, u+1, D) with ``band[t, o, d] = A_d[t, t+o]``, then ``rhs`` (T, D) overwritten by the solutions
    ``A_d⁻¹ rhs[:, d]``. The ``D`` systems are independent and interleaved (``d`` innermost) so that
    their sequential chains of divisions and square roots overlap. Returns 0, or ``d*T + j + 1`` for
    the first ``j`` where a leading minor of order ``j+1`` is not positive (LAPACK ``dpbtrf``'s
    ``info``, per system)."""
    T, w, D = band.shape
    u = w - 1
    inv = np.empty((T, D))  # 1 / U[j, j]
    for j in range(T):
        for d in range(D):
            s = band[j, 0, d]
            for k in range(max(0, j - u), j):
                s -= band[k, j - k, d] * band[k, j - k, d]
            if not s > 0.0:
                return d * T + j + 1
            inv[j, d] = 1.0 / math.sqrt(s)
        for o in range(1, min(u, T - 1 - j) + 1):
            i = j + o
            for d in range(D):
                s = band[j, o, d]
                for k in range(max(0, i - u), j):
                    s -= band[k, j - k, d] * band[k, i - k, d]
                band[j, o, d] = s * inv[j, d]
    for j in range(T):  # U^T y = rhs
        for k in range(max(0, j - u), j):
            for d in range(D):
                rhs[j, d] -= band[k, j - k, d] * rhs[k, d]
        for d in range(D):
            rhs[j, d] *= inv[j, d]
    for j in range(T - 1, -1, -1):  # U x = y
        for o in range(1, min(u, T - 1 - j) + 1):
            for d in range(D):
                rhs[j, d] -= band[j, o, d] * rhs[j + o, d]
        for d in range(D):
            rhs[j, d] *= inv[j, d]
    return 0


@jit
def edge_block(t: int, T: int, L: int) -> int:
    """The block of :func:`state_terms` for frame ``t`` of ``T``: ``(L - l) * (L + 1) + (L - r)``
    with ``l = min(t, L)`` and ``r = min(T-1-t, L)`` the frames the utterance has on each side of
    ``t``, up to ``L`` (0 for an interior frame)."""
    return (L - min(t, L)) * (L + 1) + (L - min(T - 1 - t, L))


@jit
def frame_rows(ids: IntArray, dur: IntArray, T: int, L: int, R: int) -> IntArray:
    """The term row of each frame of phones ``ids`` (N,) with state durations ``dur`` (N, S) frames,
    as ``rows`` (T + 2L,) with ``rows[t + L]`` for frame ``t`` and ``-1`` for the ``L`` padding
    frames on each side: ``c*R + model*S + state``, ``R`` the state rows of one block of
    :func:`state_terms` and ``c`` the block of the windows whose rows at ``t`` fit inside ``[0, T)``
    (0, all of them, from frame ``L`` to ``T-1-L``; :func:`edge_block` near the edges: the
    convention of :func:`lipsync.control.mlpg.build_band`)."""
    S = dur.shape[1]
    rows = np.full(T + 2 * L, -1, dtype=np.int64)
    t = 0
    for i in range(ids.shape[0]):
        for s in range(S):
            for _ in range(dur[i, s]):
                row = ids[i] * S + s
                if t < L or t >= T - L:
                    row += edge_block(t, T, L) * R
                rows[t + L] = row
                t += 1
    return rows


@jit
def assemble(band_terms: FloatArray, rhs_terms: FloatArray, rows: IntArray) -> tuple[FloatArray, FloatArray]:
    """``R = Wᵀ U⁻¹ W`` as ``band`` (T, 2L+1, D) (``band[t, o, d] = R_d[t, t+o]``) and ``r = Wᵀ U⁻¹ M``
    (T, D) (Tokuda et al. 2000, eq. (16)), summed frame by frame from the :func:`state_terms` of
    each frame's term row ``rows`` (T + 2L,) (:func:`frame_rows`). Taps outside ``[0, T)`` are
    skipped: the edge blocks' terms are zero there."""
    width = band_terms.shape[1]
    L = width // 2
    D = band_terms.shape[3]
    T = rows.shape[0] - 2 * L
    band = np.zeros((T, width, D))
    rhs = np.zeros((T, D))
    for t in range(T):
        row = rows[t + L]
        if row < 0:
            continue
        for a in range(width):
            ia = t + a - L
            if ia < 0 or ia >= T:
                continue
            for d in range(D):
                rhs[ia, d] += rhs_terms[row, a, d]
            for o in range(width - a):
                for d in range(D):
                    band[ia, o, d] += band_terms[row, a, o, d]
    return band, rhs


@jit
def solve_penta(band_terms: FloatArray, rhs_terms: FloatArray, rows: IntArray) -> tuple[FloatArray, int]:
    """:func:`assemble` then :func:`solve_band` for windows of width 3 (static/Δ/ΔΔ, ``u = 2``) in one
    sweep, without the band: row ``j`` of ``R`` and ``r`` is summed from the state terms of frames
    ``j-1``, ``j``, ``j+1`` (the order in which :func:`assemble` adds them, so the sums are the same
    to the bit) and factored at once, the forward substitution ``Uᵀ y = r`` riding along and the two
    previous rows of ``U`` and ``y`` kept in small per-system arrays; then ``U x = y``. The edge frames
    0 and T-1 need no case of their own: their rows point at :func:`state_terms`' edge blocks (their
    static terms only), whose taps outside ``[0, T)`` are zero. Returns
    ``(x (T, D), 0)``, or an empty array and :func:`solve_band`'s ``info`` where a system is not
    positive definite. On the service benchmark's 5-s sentences the whole synthesis call takes 16 µs
    with it, 22 µs with the band assembled first (docs/service.md, "Benchmarks")."""
    D = band_terms.shape[3]
    T = rows.shape[0] - 2
    u = np.empty((T, 3, D))  # U[j, j], U[j, j+1], U[j, j+2]
    y = np.empty((T, D))
    a1 = np.zeros(D)  # U[j-1, j]
    b2 = np.zeros(D)  # U[j-2, j]
    c1 = np.zeros(D)  # U[j-1, j+1]
    y1 = np.zeros(D)  # y[j-1]
    y2 = np.zeros(D)  # y[j-2]
    for j in range(T):
        prev, cur, nxt = rows[j], rows[j + 1], rows[j + 2]  # the states of frames j-1, j, j+1
        has1 = j + 1 < T
        has2 = j + 2 < T
        for d in range(D):
            r0 = 0.0  # R[j, j], R[j, j+1], R[j, j+2], r[j]
            r1 = 0.0
            r2 = 0.0
            q = 0.0
            if prev >= 0:
                r0 += band_terms[prev, 2, 0, d]
                q += rhs_terms[prev, 2, d]
            if cur >= 0:
                r0 += band_terms[cur, 1, 0, d]
                r1 += band_terms[cur, 1, 1, d]
                q += rhs_terms[cur, 1, d]
            if nxt >= 0:
                r0 += band_terms[nxt, 0, 0, d]
                r1 += band_terms[nxt, 0, 1, d]
                r2 += band_terms[nxt, 0, 2, d]
                q += rhs_terms[nxt, 0, d]
            s = r0 - a1[d] * a1[d] - b2[d] * b2[d]
            if not s > 0.0:
                return np.empty((0, D)), d * T + j + 1
            r = math.sqrt(s)
            inv = 1.0 / r
            n1 = (r1 - a1[d] * c1[d]) * inv if has1 else 0.0
            n2 = r2 * inv if has2 else 0.0
            yj = (q - a1[d] * y1[d] - b2[d] * y2[d]) * inv
            u[j, 0, d] = r
            u[j, 1, d] = n1
            u[j, 2, d] = n2
            y[j, d] = yj
            b2[d] = c1[d]
            a1[d] = n1
            c1[d] = n2
            y2[d] = y1[d]
            y1[d] = yj
    for d in range(D):  # now x[j+1], x[j+2]
        y1[d] = 0.0
        y2[d] = 0.0
    for j in range(T - 1, -1, -1):  # U x = y
        for d in range(D):
            x = (y[j, d] - u[j, 1, d] * y1[d] - u[j, 2, d] * y2[d]) / u[j, 0, d]
            y[j, d] = x
            y2[d] = y1[d]
            y1[d] = x
    return y, 0


def state_terms(mean: FloatArray, prec: FloatArray, windows: FloatArray) -> tuple[FloatArray, FloatArray]:
    """What one frame in each state adds to ``R = Wᵀ U⁻¹ W`` and ``r = Wᵀ U⁻¹ M`` (Tokuda et al.
    2000, eq. (16)), for state rows ``mean``/``prec`` (R, K*D) and ``windows`` (K, 2L+1): ``band``
    (B*R, 2L+1, 2L+1, D) with ``band[c*R + s, a, o, d] = Σ_k w_k[a] w_k[a+o] p_s[k, d]`` (zero where
    ``a+o > 2L``) and ``rhs`` (B*R, 2L+1, D) with ``rhs[c*R + s, a, d] = Σ_k w_k[a] p_s[k, d]
    m_s[k, d]``, the sums over the windows kept in block ``c`` of ``B = (L+1)²``. Block
    ``(L - l) * (L + 1) + (L - r)`` (:func:`edge_block`) keeps the windows whose nonzero taps lie
    within ``l`` frames before and ``r`` after the centre (``l, r <= L``), the rows that fit at a frame
    with ``l`` frames before it and ``r`` after it (up to ``L``): block 0 all windows, the others the
    edge frames' (for static/Δ/ΔΔ: the static window alone). A frame ``t`` of block ``c`` in state
    ``s`` adds ``band[c*R + s, a, o]`` to ``R[t+a-L, t+a-L+o]`` and ``rhs[c*R + s, a]`` to
    ``r[t+a-L]``. NumPy; computed once per model set."""
    R, KD = mean.shape
    K, width = windows.shape
    D = KD // K
    L = width // 2
    p = prec.reshape(R, K, D)
    pm = p * mean.reshape(R, K, D)
    pair = np.zeros((K, width, width))
    for a in range(width):
        for o in range(width - a):
            pair[:, a, o] = windows[:, a] * windows[:, a + o]
    nz = windows != 0.0
    first = np.where(nz.any(axis=1), nz.argmax(axis=1) - L, 0)
    last = np.where(nz.any(axis=1), width - 1 - nz[:, ::-1].argmax(axis=1) - L, 0)
    keep = np.stack([(first >= -lb) & (last <= rb) for lb in range(L, -1, -1) for rb in range(L, -1, -1)])
    band = np.einsum("kao,ck,rkd->craod", pair, keep.astype(np.float64), p).reshape(-1, width, width, D)
    rhs = np.einsum("ka,ck,rkd->crad", windows, keep.astype(np.float64), pm).reshape(-1, width, D)
    return np.ascontiguousarray(band), np.ascontiguousarray(rhs)


@jit
def hmm_trajectory(band_terms: FloatArray, rhs_terms: FloatArray, dur_mean: FloatArray, dur_var: FloatArray,
                   ids: IntArray, seg_frames: IntArray) -> tuple[FloatArray, int]:
    """Static trajectories (T, D) for phones ``ids`` (N,) over frames ``seg_frames`` (N+1,), and 0 or
    (as :func:`solve_band`) the failing unknown where a system is not positive definite.

    ``band_terms``/``rhs_terms``: :func:`state_terms` of the state rows (``model*S + state``, M*S of
    them in each block); ``dur_mean``/``dur_var`` (M, S) state durations in frames. Fits the state durations
    (:func:`fit_durations`), sums the terms of each frame's state into ``R = Wᵀ U⁻¹ W`` and
    ``r = Wᵀ U⁻¹ M`` (:func:`frame_rows`, :func:`assemble`) and solves ``R c = r``
    (:func:`solve_band`; :func:`solve_penta`, which does both, for windows of width 3).
    """
    T = seg_frames[-1]
    L = band_terms.shape[1] // 2
    R = band_terms.shape[0] // ((L + 1) * (L + 1))
    rows = frame_rows(ids, fit_durations(dur_mean, dur_var, ids, seg_frames), T, L, R)
    if L == 1:
        return solve_penta(band_terms, rhs_terms, rows)
    band, rhs = assemble(band_terms, rhs_terms, rows)
    return rhs, solve_band(band, rhs)


@jit
def timed_trajectory(pid: IntArray, starts: FloatArray, ends: FloatArray, contexts: IntArray, pause: int,
                     lags: FloatArray, shift: bool, min_dur: float, frame_rate: float, band_terms: FloatArray,
                     rhs_terms: FloatArray, dur_mean: FloatArray, dur_var: FloatArray
                     ) -> tuple[FloatArray, FloatArray, IntArray, int]:
    """From validated timed phones to trajectories, all of ``ControlModel.synthesize`` for an HMM
    system in one call: returns ``(frames (T, D), gestural boundaries (N'+1,) s, phone ids (N',),
    info)`` where the N' phones are the N input phones ``pid`` (N,) with a pause (``pause``) in each
    gap, and ``info`` is :func:`hmm_trajectory`'s.

    The steps, each the same arithmetic as its NumPy reference: gaps become pauses
    (``lipsync.control.model.complete_segments``); the model of each phone in context is
    ``contexts[prev, row, next]`` (``contexts`` (P+2, P+1, P+1): ``row`` the phone or, ``P``, the
    utterance-initial pause; ``prev`` the same or, ``P+1``, the start; ``next`` the phone or, ``P``, the
    end; ``ControlModel.model_ids``); the acoustic boundaries
    shifted by the models' ``lags`` (M,) s when ``shift``, each phone kept ``min_dur`` s
    (``lipsync.control.phmm.shift_boundaries``, sec. 4.3); their frames
    (``lipsync.control.training.segment_frames``); then :func:`hmm_trajectory`.
    """
    N = pid.shape[0]
    n = N
    e = 0.0
    for i in range(N):
        if starts[i] > e + 1e-6:
            n += 1
        e = max(e, ends[i])
    seq = np.empty(n, dtype=np.int64)
    b = np.empty(n + 1)
    b[0] = 0.0
    j = 0
    e = 0.0
    for i in range(N):
        if starts[i] > e + 1e-6:
            seq[j] = pause
            b[j + 1] = starts[i]
            j += 1
        e = max(e, ends[i])
        seq[j] = pid[i]
        b[j + 1] = max(ends[i], b[j])
        j += 1
    P = contexts.shape[2] - 1
    ids = np.empty(n, dtype=np.int64)
    left = P + 1
    for i in range(n):
        row = P if (i == 0 and seq[0] == pause) else seq[i]
        ids[i] = contexts[left, row, seq[i + 1] if i + 1 < n else P]
        left = row
    g = b.copy()
    if shift and n >= 2:
        for i in range(1, n):
            g[i] += lags[ids[i - 1]]
        m = min(min_dur, (g[n] - g[0]) / n)
        lo, hi = g[0], g[n] - n * m
        c = -np.inf
        for i in range(n + 1):
            c = max(c, g[i] - i * m)
            g[i] = min(max(c, lo), hi) + i * m
    T = int(math.floor(b[n] * frame_rate + 0.5))
    f = np.empty(n + 1, dtype=np.int64)
    prev = 0
    for i in range(n + 1):
        k = int(math.ceil(g[i] * frame_rate - 1e-6))
        k = min(max(k, 0), T)
        if i == 0:
            k = 0
        elif i == n:
            k = T
        prev = max(prev, k)
        f[i] = prev
    if T == 0:
        return np.zeros((0, band_terms.shape[3])), g, seq, 0
    frames, info = hmm_trajectory(band_terms, rhs_terms, dur_mean, dur_var, ids, f)
    return frames, g, seq, info


@jit
def times_ok(start: FloatArray, end: FloatArray, max_duration: float, tolerance: float) -> bool:
    """:func:`lipsync.segments.times_valid` (not contiguous) in one pass: every time finite, starts
    non-negative, every segment longer than zero, none starting more than ``tolerance`` before the
    previous one ends, the last ending by ``max_duration``; ``start`` / ``end`` (N,), N >= 1."""
    n = start.shape[0]
    if n == 0:
        return False
    for i in range(n):
        a = start[i]
        b = end[i]
        if not (math.isfinite(a) and math.isfinite(b) and a >= 0.0 and b > a):
            return False
        if i and not a >= end[i - 1] - tolerance:
            return False
    return end[n - 1] <= max_duration


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel with the argument types the service passes,
    so that the first request does not pay for it (about 3 s uncached)."""
    D, S = 2, 3
    windows = np.array([[0.0, 1.0, 0.0], [-0.5, 0.0, 0.5], [1.0, -2.0, 1.0]])
    band_terms, rhs_terms = state_terms(np.zeros((4 * S, 3 * D)), np.ones((4 * S, 3 * D)), windows)
    dur = np.ones((4, S))
    contexts = np.zeros((4, 3, 3), dtype=np.int64)
    times = np.array([0.1, 0.3])
    timed_trajectory(np.zeros(2, dtype=np.int64), times, times + 0.1, contexts, 0, np.zeros(4), True, 0.03,
                     50.0, band_terms, rhs_terms, dur, dur)
    # the segment path (label requests) calls it from Python: an entry point of its own
    hmm_trajectory(band_terms, rhs_terms, dur, dur, np.zeros(2, dtype=np.int64), np.array([0, 5, 10]))
    times_ok(times, times + 0.1, 1.0, 1e-6)
