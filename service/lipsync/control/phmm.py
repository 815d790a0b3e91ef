"""The phasing model of PHMM (Bailly et al. 2009, sec. 4.3, figures 4–5).

Each context-dependent model carries one lag: the mean, over its training occurrences, of (right
boundary found by Viterbi forced alignment of the training trajectories) − (acoustic right boundary).
Gestural boundaries are the acoustic ones shifted by the lags, each phone kept at least ``min_dur``
seconds long. Training iterates: train on boundaries → align → lags → new boundaries → retrain.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .hmm import gaussian_loglik, left_to_right_viterbi
from .training import ModelSet, transition_logprobs

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def shift_boundaries(acoustic: FloatArray, lags: FloatArray, min_dur: float) -> FloatArray:
    """Gestural boundaries (N+1,) from acoustic ones (N+1,) in seconds and the lags (N-1,) of the
    right boundaries of phones ``0..N-2``; the utterance's start and end stay fixed and every phone keeps
    at least ``min_dur`` (less only where the utterance is too short for that). Sec. 4.3, step (4).

    Writing ``c_i = b_i - i*m``, "each phone at least ``m``" is "``c`` non-decreasing": a running maximum
    enforces it without loops, and clipping to ``[c_0, c_N]`` keeps both ends fixed.
    """
    b = np.asarray(acoustic, dtype=np.float64).copy()
    N = len(b) - 1
    if N < 2:
        return b
    b[1:-1] += lags
    m = min(min_dur, (b[-1] - b[0]) / N)
    i = np.arange(N + 1) * m
    c = np.maximum.accumulate(b - i)
    c = np.minimum(np.maximum(c, b[0]), b[-1] - N * m)  # np.clip, without its wrapper's cost
    return np.asarray(c + i)


def align_utterances(obs: FloatArray, utt_offset: IntArray, occ_offset: IntArray, occ_model: IntArray,
                     acoustic_frames: IntArray, models: ModelSet, max_shift: int, skip: float = 0.02,
                     batch: int = 48) -> IntArray:
    """Viterbi forced alignment of every training utterance to its chain of phone models.

    ``obs`` (F_total, F); ``utt_offset`` (U+1,) first frame of each utterance in ``obs``; ``occ_offset``
    (U+1,) first phone occurrence of each utterance; ``occ_model`` (O,) model of each occurrence;
    ``acoustic_frames`` (O,) first frame of each occurrence (utterance-relative). A phone's states may
    only occupy frames within ``max_shift`` frames of its acoustic segment. Returns the aligned first
    frame (O,) of each occurrence; an utterance with no admissible path keeps its acoustic frames.
    """
    S = models.n_states
    F = models.means.shape[2]
    U = len(utt_offset) - 1
    n_frames = np.diff(utt_offset)
    n_phones = np.diff(occ_offset)
    log_stay, log_next, log_skip = transition_logprobs(models.dur_mean, skip)
    out = acoustic_frames.copy()
    order = np.argsort(n_frames, kind="stable")
    for c0 in range(0, U, batch):
        utts = order[c0:c0 + batch]
        Tmax = int(n_frames[utts].max())
        Nmax = int(n_phones[utts].max()) * S
        B = len(utts)
        emit = np.full((B, Tmax, Nmax), -np.inf)
        stay = np.full((B, Nmax), -np.inf)
        nxt = np.full((B, Nmax), -np.inf)
        skp = np.full((B, Nmax), -np.inf)
        for r, u in enumerate(utts):
            T = int(n_frames[u])
            o0, o1 = occ_offset[u], occ_offset[u + 1]
            m = occ_model[o0:o1]
            ll = gaussian_loglik(obs[utt_offset[u]:utt_offset[u + 1]], models.means[m].reshape(-1, F),
                                 models.variances[m].reshape(-1, F))
            starts = acoustic_frames[o0:o1]
            ends = np.concatenate([starts[1:], [T]])
            lo = np.repeat(starts - max_shift, S)
            hi = np.repeat(ends + max_shift, S)
            t = np.arange(T)[:, None]
            ll[(t < lo[None, :]) | (t >= hi[None, :])] = -np.inf
            n = ll.shape[1]
            emit[r, :T, :n] = ll
            stay[r, :n] = log_stay[m].ravel()
            nxt[r, :n] = log_next[m].ravel()
            skp[r, :n] = log_skip[m].ravel()
        logp, path = left_to_right_viterbi(emit, n_frames[utts], n_phones[utts] * S, stay, nxt, skp)
        for r, u in enumerate(utts):
            if not np.isfinite(logp[r]):
                continue
            T = int(n_frames[u])
            phone_of_frame = path[r, :T] // S
            k = np.arange(int(n_phones[u]))
            out[occ_offset[u]:occ_offset[u + 1]] = np.searchsorted(phone_of_frame, k, side="left")
    return out


def estimate_lags(aligned_end_s: FloatArray, acoustic_end_s: FloatArray, occ_phone: IntArray,
                  is_last: NDArray[np.bool_], member_occ: IntArray, member_model: IntArray, n_models: int,
                  n_phones: int, prior: float = 0.0) -> FloatArray:
    """The phasing model: lag (M,) in seconds of each model's right boundary (sec. 4.3, step (3)).

    ``aligned_end_s``, ``acoustic_end_s`` (O,): aligned and acoustic right boundaries of each phone
    occurrence; ``occ_phone`` (O,); ``is_last`` (O,) marks utterance-final phones (their right boundary
    is the utterance end, never moved). ``member_occ``, ``member_model`` (R,): the pairs (occurrence,
    context-dependent model it matches), every back-off level included. A context-dependent model's lag
    is the mean over the occurrences it matches; a context-independent one's (ids ``< n_phones``) the
    mean over all occurrences of the phone, as it is the back-off of every context of that phone.
    ``prior`` > 0 shrinks a context-dependent lag towards its phone's: ``(Σ dev + prior · lag_phone) /
    (n + prior)``, the posterior mean under a prior worth ``prior`` samples.
    """
    dev_all = aligned_end_s - acoustic_end_s
    keep = ~is_last
    dev, ph = dev_all[keep], occ_phone[keep]
    pc = np.bincount(ph, minlength=n_phones)
    ps = np.bincount(ph, weights=dev, minlength=n_phones)
    ci = np.zeros(n_phones)
    ci[pc > 0] = ps[pc > 0] / pc[pc > 0]
    mk = keep[member_occ]
    mo, mm = member_occ[mk], member_model[mk]
    cnt = np.bincount(mm, minlength=n_models).astype(np.float64)
    s = np.bincount(mm, weights=dev_all[mo], minlength=n_models)
    model_phone = np.zeros(n_models, dtype=np.int64)
    model_phone[mm] = occ_phone[mo]
    lags = np.zeros(n_models)
    cd = cnt > 0
    lags[cd] = (s[cd] + prior * ci[model_phone[cd]]) / (cnt[cd] + prior)
    lags[:n_phones] = ci
    return lags
