"""HMM inference in the log domain: forward–backward, Viterbi, and batched left-to-right forced alignment.

Notation follows Rabiner (1989), "A tutorial on hidden Markov models...", Proc. IEEE 77(2): ``π`` the
initial distribution, ``A`` the transition matrix, ``b_j(o_t)`` the emission densities; here all are
given as logarithms. The house style is hmmlearn's ``base.py``: small functions on arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.special import logsumexp

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

NEG_INF = -np.inf


def forward(log_start: FloatArray, log_trans: FloatArray, log_emit: FloatArray) -> FloatArray:
    """Log forward variables ``log α_t(j)`` (T, S) (Rabiner 1989, eq. (19)–(20)).

    ``log_start`` (S,), ``log_trans`` (S, S) with ``[i, j] = log a_ij``, ``log_emit`` (T, S).
    """
    T, S = log_emit.shape
    alpha = np.empty((T, S))
    alpha[0] = log_start + log_emit[0]
    for t in range(1, T):
        alpha[t] = logsumexp(alpha[t - 1][:, None] + log_trans, axis=0) + log_emit[t]
    return alpha


def backward(log_trans: FloatArray, log_emit: FloatArray) -> FloatArray:
    """Log backward variables ``log β_t(i)`` (T, S) (Rabiner 1989, eq. (24)–(25))."""
    T, S = log_emit.shape
    beta = np.zeros((T, S))
    for t in range(T - 2, -1, -1):
        beta[t] = logsumexp(log_trans + (log_emit[t + 1] + beta[t + 1])[None, :], axis=1)
    return beta


def forward_backward(log_start: FloatArray, log_trans: FloatArray, log_emit: FloatArray
                     ) -> tuple[float, FloatArray, FloatArray, FloatArray]:
    """``(log P(O|λ), log α (T, S), log β (T, S), γ (T, S))`` with state posteriors
    ``γ_t(i) = α_t(i) β_t(i) / P(O|λ)`` (Rabiner 1989, eq. (21), (27))."""
    alpha = forward(log_start, log_trans, log_emit)
    beta = backward(log_trans, log_emit)
    loglik = float(logsumexp(alpha[-1]))
    gamma = np.exp(alpha + beta - loglik)
    return loglik, alpha, beta, gamma


def viterbi(log_start: FloatArray, log_trans: FloatArray, log_emit: FloatArray) -> tuple[float, IntArray]:
    """Best state path ``(log P*, q* (T,))`` (Rabiner 1989, eq. (32)–(35))."""
    T, S = log_emit.shape
    delta = log_start + log_emit[0]
    psi = np.zeros((T, S), dtype=np.int64)
    for t in range(1, T):
        scores = delta[:, None] + log_trans
        psi[t] = np.argmax(scores, axis=0)
        delta = scores[psi[t], np.arange(S)] + log_emit[t]
    path = np.empty(T, dtype=np.int64)
    path[-1] = int(np.argmax(delta))
    for t in range(T - 1, 0, -1):
        path[t - 1] = psi[t, path[t]]
    return float(delta[path[-1]]), path


def gaussian_loglik(x: FloatArray, mean: FloatArray, var: FloatArray) -> FloatArray:
    """Diagonal-Gaussian log densities ``log N(x_t; μ_j, diag σ_j²)`` (T, N) for frames ``x`` (T, F) and
    ``N`` densities ``mean``, ``var`` (N, F); two matrix products, no (T, N, F) temporary."""
    prec = 1.0 / var
    const = -0.5 * (np.log(2.0 * np.pi * var).sum(1) + (mean * mean * prec).sum(1))
    return np.asarray(-0.5 * (x * x) @ prec.T + x @ (mean * prec).T + const[None, :])


def left_to_right_viterbi(log_emit: FloatArray, lengths: IntArray, n_states: IntArray,
                          log_stay: FloatArray, log_next: FloatArray, log_skip: FloatArray | None = None
                          ) -> tuple[FloatArray, IntArray]:
    """Forced alignment of ``B`` sequences to left-to-right state chains, all at once.

    ``log_emit`` (B, T, N): emission log densities of each chain's states (padding: ``-inf``);
    ``lengths`` (B,) frames and ``n_states`` (B,) states used per sequence; ``log_stay``, ``log_next``,
    ``log_skip`` (B, N): log probabilities of state ``j`` staying, moving to ``j+1``, or skipping to
    ``j+2`` (``None``: no skips, so each state holds at least one frame). Each path starts in state 0 and
    ends in state ``n_states-1`` at frame ``lengths-1``. This is Rabiner's eq. (32)–(35) for the banded
    transition matrix, vectorised over sequences and states (a loop over frames only).

    Returns ``(log P* (B,), path (B, T))``; ``path`` is ``-1`` past each length, and a sequence with
    no admissible path gets ``-inf`` and a path of ``-1``.
    """
    B, T, N = log_emit.shape
    lengths = np.asarray(lengths)
    n_states = np.asarray(n_states)
    choice = np.zeros((B, T, N), dtype=np.int8)  # 0 stay, 1 from j-1, 2 from j-2
    delta = np.full((B, N), NEG_INF)
    delta[:, 0] = log_emit[:, 0, 0]
    rows = np.arange(B)
    for t in range(1, T):
        stay = delta + log_stay
        nxt = np.full((B, N), NEG_INF)
        nxt[:, 1:] = delta[:, :-1] + log_next[:, :-1]
        best = np.maximum(stay, nxt)
        ch = (nxt > stay).astype(np.int8)
        if log_skip is not None and N > 2:
            skp = np.full((B, N), NEG_INF)
            skp[:, 2:] = delta[:, :-2] + log_skip[:, :-2]
            better = skp > best
            best = np.where(better, skp, best)
            ch = np.where(better, np.int8(2), ch)
        choice[:, t] = ch
        live = (t < lengths)[:, None]
        delta = np.where(live, best + log_emit[:, t], delta)
    last = n_states - 1
    logp = delta[rows, last]
    path = np.full((B, T), -1, dtype=np.int64)
    ok = np.isfinite(logp)
    state = last.astype(np.int64).copy()
    for t in range(T - 1, -1, -1):
        here = ok & (t < lengths)
        path[here, t] = state[here]
        step = choice[rows, t, np.clip(state, 0, N - 1)].astype(np.int64)
        state = np.where(here & (t > 0), state - step, state)
    return logp, path
