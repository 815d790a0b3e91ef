"""State durations fitted to a segment length by maximum likelihood (Bailly et al. 2009, sec. 4.1).

With Gaussian state-duration densities ``N(μ_i, σ_i²)`` and a segment of ``n`` frames, the ML durations
are ``d_i = μ_i + ρ σ_i²`` with ``ρ = (n − Σμ_i) / Σσ_i²`` (Yoshimura et al. 1998, "Duration modeling
for HMM-based speech synthesis", ICSLP, eq. (8)–(9)) — the "z-scoring" of the paper. Here each state
also keeps at least ``min_frames`` frames (1, or 0 where the segment has fewer frames than states): the
constrained ML solution is the same formula over the states not at their minimum, found exactly by a
water-filling search over the breakpoints of ``ρ``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def fit_real(mean: FloatArray, var: FloatArray, n_frames: NDArray[np.integer] | FloatArray) -> FloatArray:
    """Real-valued ML state durations (P, S) for ``P`` segments of ``S`` states.

    ``mean``, ``var``: (P, S) duration means/variances in frames; ``n_frames``: (P,). Each state gets at
    least 1 frame when ``n ≥ S``, else at least 0. Maximises ``Σ log N(d_i; μ_i, σ_i²)`` subject to
    ``Σ d_i = n`` (Yoshimura et al. 1998, eq. (8)–(9)) and the bounds.
    """
    mean = np.asarray(mean, dtype=np.float64)
    var = np.maximum(np.asarray(var, dtype=np.float64), 1e-6)
    n = np.asarray(n_frames, dtype=np.float64)
    P, S = mean.shape
    floor = np.where(n >= S, 1.0, 0.0)
    mu = mean - floor[:, None]  # durations above the floor: e_i = max(mu_i + ρ σ_i², 0)
    budget = n - S * floor
    bp = np.sort(-mu / var, axis=1)  # breakpoints of ρ, ascending (P, S)
    # f(ρ) = Σ max(mu + ρ var, 0) evaluated at each breakpoint: (P, S)
    f = np.maximum(mu[:, None, :] + bp[:, :, None] * var[:, None, :], 0.0).sum(axis=2)
    k = (f <= budget[:, None] + 1e-12).sum(axis=1)  # active states: the k smallest breakpoints (k ≥ 1)
    order = np.argsort(-mu / var, axis=1, kind="stable")
    rank = order.argsort(axis=1)  # the inverse permutation (unique); cheaper than put_along_axis
    active = rank < k[:, None]
    rho = (budget - np.where(active, mu, 0.0).sum(1)) / np.where(active, var, 0.0).sum(1)
    e = np.maximum(mu + rho[:, None] * var, 0.0)
    return np.asarray(floor[:, None] + e)


def round_preserving_sum(d: FloatArray) -> IntArray:
    """Integer durations (P, S) from real ones whose row sums are integers, keeping every row sum.

    Rounds the running total (``floor(x + 1/2)`` is monotone), so a state of at least one real frame
    keeps at least one frame and the total of each row is unchanged.
    """
    flat = np.asarray(d, dtype=np.float64).ravel()
    cum = np.floor(np.cumsum(flat) + 0.5 + 1e-9)
    ints = np.diff(np.concatenate([[0.0], cum])).astype(np.int64)
    return np.maximum(ints, 0).reshape(np.shape(d))


def fit_state_durations(mean: FloatArray, var: FloatArray, n_frames: NDArray[np.integer]) -> IntArray:
    """Integer ML state durations (P, S) that sum to ``n_frames`` (P,) per segment (see :func:`fit_real`)."""
    return round_preserving_sum(fit_real(mean, var, n_frames))
