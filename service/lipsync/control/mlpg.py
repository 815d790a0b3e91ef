"""Maximum-likelihood parameter generation (MLPG) with a banded solver.

Given per-frame means ``M`` and diagonal precisions ``U⁻¹`` of the observation vectors ``o = W c``,
the ML static sequence solves ``Wᵀ U⁻¹ W c = Wᵀ U⁻¹ M`` (Tokuda et al. 2000, "Speech parameter
generation algorithms for HMM-based speech synthesis", ICASSP, case 1, eq. (15)–(16)). Covariances are
diagonal, so each parameter dimension is an independent ``T×T`` system whose band is ``2L`` wide; all
``D`` systems are laid end to end into one block-diagonal band and solved by a single LAPACK banded
Cholesky (``scipy.linalg.solveh_banded``): cost linear in ``T``.

Boundary convention: a dynamic row whose window would reach outside ``[0, T)`` is dropped (its precision
counts as zero) rather than inventing samples beyond the utterance.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import LinAlgError
from scipy.linalg.lapack import dpbsv

from .features import WINDOWS, half_width

FloatArray = NDArray[np.float64]


def build_band(precision: FloatArray, mean: FloatArray, windows: Sequence[FloatArray] = WINDOWS
               ) -> tuple[FloatArray, FloatArray]:
    """``R = Wᵀ U⁻¹ W`` in upper banded form and ``r = Wᵀ U⁻¹ M``, one system per dimension.

    ``precision``, ``mean``: (T, K*D) for ``K`` windows. Returns ``band`` (u+1, T, D) with
    ``band[u + i - j, j, d] = R_d[i, j]`` (``u = 2 max L``, the layout of ``solveh_banded``) and
    ``rhs`` (T, D). Tokuda et al. 2000, eq. (16).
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
        if T - 2 * L <= 0:
            continue
        p = precision[L:T - L, k * D:(k + 1) * D]  # rows t in [L, T-L)
        pm = p * mean[L:T - L, k * D:(k + 1) * D]
        nz = [a for a in range(-L, L + 1) if w[a + L] != 0.0]
        for a in nz:
            rhs[L + a:T - L + a] += w[a + L] * pm
            for b in nz:
                off = b - a
                if off < 0:
                    continue
                # R[t+a, t+b] += p_t w_a w_b, stored at band[u-off, t+b]
                band[u - off, L + b:T - L + b] += (w[a + L] * w[b + L]) * p
    return band, rhs


@functools.lru_cache(maxsize=16)
def _coefficients(windows: tuple[tuple[float, ...], ...]) -> FloatArray:
    """The map (u+2, 2*K*(u+1)) from shifted precisions and precision-weighted means to the band of
    :func:`build_band` (rows ``0..u``) and its right-hand side (row ``u+1``): column ``k*(u+1) + i``
    takes window ``k``'s precision shifted by ``b = i - u/2`` frames, the same columns offset by
    ``K*(u+1)`` its precision times mean. Tokuda et al. 2000, eq. (16): ``R[t+a, t+b] += p_t w_a w_b``,
    ``r[t+a] += w_a p_t m_t``."""
    K = len(windows)
    Lm = max(len(w) // 2 for w in windows)
    u, ns = 2 * Lm, 2 * Lm + 1
    G = np.zeros((u + 2, 2 * K * ns))
    for k, w in enumerate(windows):
        L = len(w) // 2
        for a in range(-L, L + 1):
            G[u + 1, K * ns + k * ns + a + Lm] = w[a + L]
            for b in range(a, L + 1):  # off = b - a >= 0: the upper band
                G[u - (b - a), k * ns + b + Lm] += w[a + L] * w[b + L]
    return G


def _banded_system(precision: FloatArray, mean: FloatArray, windows: Sequence[FloatArray]
                   ) -> tuple[FloatArray, FloatArray]:
    """:func:`build_band`'s ``band`` and ``rhs`` laid out for one banded solve over the ``D`` systems
    end to end, dimension-major: ``band`` (u+1, D*T), ``rhs`` (D*T,), column ``d*T + t``. One matrix
    product of the shifted precisions by :func:`_coefficients` instead of a slice update per pair of
    window taps (several times fewer array operations; sums in another order, equal to rounding)."""
    precision = np.asarray(precision, dtype=np.float64)
    mean = np.asarray(mean, dtype=np.float64)
    T, KD = precision.shape
    K = len(windows)
    D = KD // K
    if KD != K * D or mean.shape != precision.shape:
        raise ValueError(f"mean {mean.shape} and precision {precision.shape} must be (T, {K}*D)")
    halves = [half_width(w) for w in windows]
    Lm = max(halves)
    ns = 2 * Lm + 1
    X = np.zeros((2, K, D, T + 2 * Lm))
    p = X[0, :, :, Lm:Lm + T]
    p[...] = precision.reshape(T, K, D).transpose(1, 2, 0)
    for k, L in enumerate(halves):  # rows whose window leaves [0, T) are dropped (precision 0)
        if L:
            p[k, :, :min(L, T)] = 0.0
            p[k, :, max(T - L, 0):] = 0.0
    np.multiply(p, mean.reshape(T, K, D).transpose(1, 2, 0), out=X[1, :, :, Lm:Lm + T])
    S = np.empty((2, K, ns, D, T))
    for i in range(ns):  # S[..., i, :, j] = X[..., j - b] with b = i - Lm
        S[:, :, i] = X[:, :, :, 2 * Lm - i:2 * Lm - i + T]
    G = _coefficients(tuple(tuple(float(v) for v in w) for w in windows))
    out = G @ S.reshape(2 * K * ns, D * T)
    return out[:-1], out[-1]


def mlpg(mean: FloatArray, precision: FloatArray, windows: Sequence[FloatArray] = WINDOWS) -> FloatArray:
    """ML static trajectory ``c`` (T, D) from ``mean``/``precision`` (T, K*D).

    Solves ``Wᵀ U⁻¹ W c = Wᵀ U⁻¹ M`` (Tokuda et al. 2000, eq. (16)) by one banded Cholesky over the
    ``D`` block-diagonal systems; cost ``O(T D u²)``. Static precisions must be positive.
    """
    flat_band, flat_rhs = _banded_system(precision, mean, windows)
    T, D = len(precision), np.shape(precision)[1] // len(windows)
    if flat_rhs.size == 0:
        return np.zeros((T, D))
    # LAPACK's banded Cholesky directly (the routine solveh_banded calls: u + 1 is odd, never its
    # tridiagonal case), without its validation and batching wrappers, which cost more than the
    # solve on a sentence (docs/service.md).
    _, c, info = dpbsv(flat_band, flat_rhs, lower=0, overwrite_ab=1, overwrite_b=1)
    if info > 0:
        raise LinAlgError(f"{info}th leading minor not positive definite")
    if info < 0:
        raise ValueError(f"illegal value in {-info}th argument of internal pbsv")
    return np.asarray(c.reshape(D, T).T)


def dense_window_matrix(T: int, windows: Sequence[FloatArray] = WINDOWS) -> FloatArray:
    """The explicit ``W`` (K*T, T) of one dimension, rows ordered window-major, with the same boundary
    convention as :func:`build_band` (dropped rows are all zero). For tests: ``O(T²)`` memory."""
    K = len(windows)
    W = np.zeros((K * T, T))
    for k, w in enumerate(windows):
        L = half_width(w)
        for t in range(L, T - L):
            for a in range(-L, L + 1):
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
