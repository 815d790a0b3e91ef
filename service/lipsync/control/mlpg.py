"""Maximum-likelihood parameter generation (MLPG) with a banded solver.

Given per-frame means ``M`` and diagonal precisions ``U⁻¹`` of the observation vectors ``o = W c``,
the ML static sequence solves ``Wᵀ U⁻¹ W c = Wᵀ U⁻¹ M`` (Tokuda et al. 2000, "Speech parameter
generation algorithms for HMM-based speech synthesis", ICASSP, case 1, eq. (15)–(16)). Covariances are
diagonal, so each parameter dimension is an independent ``T×T`` system whose band is ``2L`` wide; all
``D`` systems are laid end to end into one block-diagonal band and solved by a single LAPACK banded
Cholesky (``scipy.linalg.solveh_banded``): cost linear in ``T``.

Boundary convention: a row of window ``k`` at frame ``t`` is kept exactly when every frame it weighs
(its nonzero taps, :func:`window_support`) lies in ``[0, T)``; one that would reach outside is dropped
(its precision counts as zero) rather than inventing samples beyond the utterance. So only dynamic rows
are dropped: the static window ``[0, 1, 0]`` weighs frame ``t`` alone, and the first and last frames
keep their static targets (Tokuda et al. 2000, eq. (15): ``o_t`` holds ``c_t`` at every ``t``). With
positive static precisions ``R`` is then positive definite for every ``T >= 1``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solveh_banded

from .features import WINDOWS, half_width

FloatArray = NDArray[np.float64]


def window_support(window: FloatArray) -> tuple[int, int] | None:
    """Offsets ``(lo, hi)`` from the centre of the first and last nonzero taps of ``window`` (2L+1,),
    ``-L <= lo <= hi <= L``: a row of it at frame ``t`` weighs frames ``t+lo .. t+hi`` only. ``None``
    for an all-zero window (its rows weigh nothing). ``STATIC`` -> ``(0, 0)``, ``DELTA`` -> ``(-1, 1)``."""
    L = half_width(window)
    nz = np.flatnonzero(np.asarray(window) != 0.0)
    if len(nz) == 0:
        return None
    return int(nz[0]) - L, int(nz[-1]) - L


def kept_rows(T: int, window: FloatArray) -> tuple[int, int]:
    """Frames ``[t0, t1)`` whose row of ``window`` lies inside ``[0, T)`` (the boundary convention of
    this module); ``t0 >= t1`` when none does."""
    sup = window_support(window)
    if sup is None:
        return 0, 0
    lo, hi = sup
    return -lo, T - hi


def build_band(precision: FloatArray, mean: FloatArray, windows: Sequence[FloatArray] = WINDOWS
               ) -> tuple[FloatArray, FloatArray]:
    """``R = Wᵀ U⁻¹ W`` in upper banded form and ``r = Wᵀ U⁻¹ M``, one system per dimension.

    ``precision``, ``mean``: (T, K*D) for ``K`` windows. Returns ``band`` (u+1, T, D) with
    ``band[u + i - j, j, d] = R_d[i, j]`` (``u = 2 max L``, the layout of ``solveh_banded``) and
    ``rhs`` (T, D). Tokuda et al. 2000, eq. (16); the rows of :func:`kept_rows` only.
    """
    precision = np.asarray(precision, dtype=np.float64)
    mean = np.asarray(mean, dtype=np.float64)
    T, KD = precision.shape
    K = len(windows)
    D = KD // K
    if KD != K * D or mean.shape != precision.shape:
        raise ValueError(f"mean {mean.shape} and precision {precision.shape} must be (T, {K}*D)")
    u = 2 * max(half_width(w) for w in windows)
    band = np.zeros((u + 1, T, D))
    rhs = np.zeros((T, D))
    for k, w in enumerate(windows):
        L = half_width(w)
        t0, t1 = kept_rows(T, w)
        if t1 <= t0:
            continue
        p = precision[t0:t1, k * D:(k + 1) * D]  # rows t in [t0, t1)
        pm = p * mean[t0:t1, k * D:(k + 1) * D]
        nz = [a for a in range(-L, L + 1) if w[a + L] != 0.0]
        for a in nz:
            rhs[t0 + a:t1 + a] += w[a + L] * pm
            for b in nz:
                off = b - a
                if off < 0:
                    continue
                # R[t+a, t+b] += p_t w_a w_b, stored at band[u-off, t+b]
                band[u - off, t0 + b:t1 + b] += (w[a + L] * w[b + L]) * p
    return band, rhs


def mlpg(mean: FloatArray, precision: FloatArray, windows: Sequence[FloatArray] = WINDOWS) -> FloatArray:
    """ML static trajectory ``c`` (T, D) from ``mean``/``precision`` (T, K*D).

    Solves ``Wᵀ U⁻¹ W c = Wᵀ U⁻¹ M`` (Tokuda et al. 2000, eq. (16)) by one banded Cholesky over the
    ``D`` block-diagonal systems; cost ``O(T D u²)``. Static precisions must be positive (then any
    ``T >= 1`` is solvable: every frame keeps its static row).
    """
    band, rhs = build_band(precision, mean, windows)
    u1, T, D = band.shape
    if T * D == 0:
        return np.zeros((T, D))
    flat_band = band.transpose(0, 2, 1).reshape(u1, D * T)  # dimension-major: block d = columns dT..dT+T
    flat_rhs = rhs.T.reshape(D * T)
    c = solveh_banded(flat_band, flat_rhs, lower=False, check_finite=False)
    return np.asarray(c.reshape(D, T).T)


def dense_window_matrix(T: int, windows: Sequence[FloatArray] = WINDOWS) -> FloatArray:
    """The explicit ``W`` (K*T, T) of one dimension (Tokuda et al. 2000, eq. (15)), rows ordered
    window-major, with the same boundary convention as :func:`build_band` (a row that would reach
    outside ``[0, T)`` is all zero). For tests: ``O(T²)`` memory."""
    K = len(windows)
    W = np.zeros((K * T, T))
    for k, w in enumerate(windows):
        L = half_width(w)
        t0, t1 = kept_rows(T, w)
        for t in range(t0, t1):
            for a in range(-L, L + 1):
                if w[a + L] != 0.0:
                    W[k * T + t, t + a] = w[a + L]
    return W


def mlpg_dense(mean: FloatArray, precision: FloatArray,
               windows: Sequence[FloatArray] = WINDOWS) -> FloatArray:
    """Reference MLPG by a dense solve of ``Wᵀ U⁻¹ W c = Wᵀ U⁻¹ M`` per dimension (Tokuda et al. 2000,
    eq. (16)); ``mean``/``precision`` (T, K*D) -> (T, D). ``O(T³)``: tests only."""
    T, KD = mean.shape
    K = len(windows)
    D = KD // K
    W = dense_window_matrix(T, windows)
    out = np.zeros((T, D))
    for d in range(D):
        m = np.concatenate([mean[:, k * D + d] for k in range(K)])
        p = np.concatenate([precision[:, k * D + d] for k in range(K)])
        A = W.T @ (p[:, None] * W)
        out[:, d] = np.linalg.solve(A, W.T @ (p * m))
    return out
