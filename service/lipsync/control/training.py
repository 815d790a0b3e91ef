"""Training of context-dependent phone HMMs within fixed segment boundaries (Bailly et al. 2009, sec. 4.1).

One 3-state left-to-right model per context-dependent phone (the phone and its following phone,
written ``"p+q"``; ``"p+#"`` at the end of an utterance) with one diagonal Gaussian per state over
``[c, Δc, ΔΔc]`` and a Gaussian duration density per state. A context-dependent model exists only where
the training data holds at least ``min_context_count`` samples; otherwise the context-independent model
of the phone serves (model ids ``0..P-1`` are the context-independent models, ``P..`` the others).

With left context (carry-over), a phone also has ``"l-p+q"`` (triphone) and ``"l-p"`` (left biphone)
models, and the back-off is HTS's order of decreasing specificity where a context is too rare:
``l-p+q`` → ``p+q`` → (``p+@class``) → ``l-p`` → ``p`` (:func:`context_keys`). Every model is trained
on every occurrence it matches, so a back-off model is a proper pooled model of its contexts.

Estimation is segmental k-means (Viterbi training, Juang & Rabiner 1990) inside each segment: uniform
initial state split, Gaussian re-estimation, Viterbi re-segmentation of all segments at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .hmm import gaussian_loglik, left_to_right_viterbi

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

END = "#"  # the "following phone" of an utterance's last phone


def context_key(phone: str, following: str | None) -> str:
    """The key of a context-dependent model: ``"phone+following"`` (figure 6 of the paper)."""
    return f"{phone}+{following if following is not None else END}"


def left_key(preceding: str | None, phone: str) -> str:
    """The key of a left-context model: ``"preceding-phone"`` (``"#-p"`` at the start)."""
    return f"{preceding if preceding is not None else END}-{phone}"


def triphone_key(preceding: str | None, phone: str, following: str | None) -> str:
    """The key of a triphone model: ``"preceding-phone+following"`` (HTS's ``l-c+r``)."""
    return f"{preceding if preceding is not None else END}-{context_key(phone, following)}"


def context_keys(preceding: str | None, phone: str, following: str | None, *, left: bool,
                 classes: bool) -> list[str]:
    """The context-dependent keys of a phone in context, most specific first (the back-off order):
    ``l-p+q``, ``p+q``, ``p+@class`` (with ``classes``), ``l-p`` (the left ones only with ``left``)."""
    keys = [triphone_key(preceding, phone, following)] if left else []
    keys.append(context_key(phone, following))
    if classes:
        keys.append(class_key(phone, following))
    if left:
        keys.append(left_key(preceding, phone))
    return keys


@dataclass
class ModelSet:
    """The Gaussians of all ``M`` models: ``means``/``variances`` (M, S, F) over observation vectors of
    ``F = 3*D`` features, ``dur_mean``/``dur_var`` (M, S) state durations in frames."""

    means: FloatArray
    variances: FloatArray
    dur_mean: FloatArray
    dur_var: FloatArray

    @property
    def n_models(self) -> int:
        return int(self.means.shape[0])

    @property
    def n_states(self) -> int:
        return int(self.means.shape[1])


def segment_frames(boundaries: FloatArray, frame_rate: float, n_frames: int) -> IntArray:
    """Frame indices (N+1,) of segment boundaries given in seconds (N+1,). Frame ``k`` samples time
    ``k / fr``, so segment ``[b_i, b_{i+1})`` owns frames ``[ceil(b_i fr), ceil(b_{i+1} fr))``; clipped to
    ``[0, n_frames]`` with the last one at ``n_frames``. Inversely, a boundary found before frame ``k`` is
    best estimated at ``(k - 1/2) / fr`` (:func:`frame_to_time`)."""
    f = np.ceil(np.asarray(boundaries, dtype=np.float64) * frame_rate - 1e-6).astype(np.int64)
    f = np.minimum(np.maximum(f, 0), n_frames)  # np.clip, without its wrapper's cost
    f[0] = 0
    f[-1] = n_frames
    return np.maximum.accumulate(f)


def frame_to_time(first_frame: IntArray, frame_rate: float) -> FloatArray:
    """Time (s) of a boundary whose next segment starts at frame ``first_frame``: midway between the
    last frame before it and the first after it, ``(k - 1/2) / fr`` (the inverse of
    :func:`segment_frames`, unbiased for boundaries uniform between frames)."""
    return (np.asarray(first_frame, dtype=np.float64) - 0.5) / frame_rate


def _initial_states(lengths: IntArray, n_states: int) -> tuple[IntArray, IntArray, IntArray]:
    """Uniform split: for segments of ``lengths`` (G,), returns per-frame (segment, offset, state)."""
    seg = np.repeat(np.arange(len(lengths)), lengths)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    k = np.arange(int(lengths.sum())) - np.repeat(starts, lengths)
    n = np.repeat(lengths, lengths)
    state = np.where(n >= n_states, (k * n_states) // np.maximum(n, 1),
                     ((2 * k + 1) * n_states) // np.maximum(2 * n, 1))
    return seg, k, np.minimum(state, n_states - 1)


def _stats(key: IntArray, x: FloatArray, size: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Counts (size,), sums and sums of squares (size, F) of the rows of ``x`` (n, F) grouped by ``key``."""
    cnt = np.bincount(key, minlength=size).astype(np.float64)
    F = x.shape[1]
    s = np.empty((size, F))
    ss = np.empty((size, F))
    for f in range(F):
        s[:, f] = np.bincount(key, weights=x[:, f], minlength=size)
        ss[:, f] = np.bincount(key, weights=x[:, f] * x[:, f], minlength=size)
    return cnt, s, ss


def estimate(obs: FloatArray, frame_idx: IntArray, model_of_frame: IntArray, state_of_frame: IntArray,
             seg_of_frame: IntArray, seg_model: IntArray, n_models: int, n_states: int,
             var_floor: FloatArray, dur_var_floor: float) -> ModelSet:
    """ML Gaussians from a hard state assignment (segmental k-means M-step).

    ``obs`` (F_total, F) observation vectors; ``frame_idx``, ``model_of_frame``, ``state_of_frame``,
    ``seg_of_frame`` (n,) one entry per assigned frame; ``seg_model`` (G,) the model of each segment.
    Variances are floored at ``var_floor`` (F,). A state that saw no frame takes its model's pooled
    Gaussian, a model that saw none the global one.
    """
    x = obs[frame_idx]
    MS = n_models * n_states
    cnt, s, ss = _stats(model_of_frame * n_states + state_of_frame, x, MS)
    F = x.shape[1]
    # a model's pooled statistics are the sums of its states': no second pass over the frames
    mcnt = cnt.reshape(n_models, n_states).sum(1)
    ms = s.reshape(n_models, n_states, F).sum(1)
    mss = ss.reshape(n_models, n_states, F).sum(1)
    n_all = max(float(cnt.sum()), 1.0)
    g_mean = s.sum(0) / n_all
    g_var = np.maximum(ss.sum(0) / n_all - g_mean**2, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        m_mean = np.where(mcnt[:, None] > 0, ms / mcnt[:, None], g_mean)
        m_var = np.where(mcnt[:, None] > 1, mss / np.maximum(mcnt, 1)[:, None] - m_mean**2, g_var)
        s_mean = s / cnt[:, None]
        s_var = ss / cnt[:, None] - s_mean**2
    model_rep = np.repeat(np.arange(n_models), n_states)
    use = cnt >= 2
    means = np.where(use[:, None], s_mean, m_mean[model_rep])
    var = np.where(use[:, None], s_var, m_var[model_rep])
    var = np.maximum(var, var_floor[None, :])
    # state durations: frames of each state in each segment
    G = len(seg_model)
    occ = np.bincount(seg_of_frame * n_states + state_of_frame, minlength=G * n_states).reshape(G, n_states)
    occ = occ.astype(np.float64)
    dcnt = np.bincount(seg_model, minlength=n_models).astype(np.float64)
    dsum = np.stack([np.bincount(seg_model, weights=occ[:, j], minlength=n_models)
                     for j in range(n_states)], 1)
    dss = np.stack([np.bincount(seg_model, weights=occ[:, j] ** 2, minlength=n_models)
                    for j in range(n_states)], 1)
    safe = np.maximum(dcnt, 1)[:, None]
    dmean = np.where(dcnt[:, None] > 0, dsum / safe, 1.0)
    dvar = np.maximum(np.where(dcnt[:, None] > 1, dss / safe - dmean**2, 1.0), dur_var_floor)
    F = obs.shape[1]
    return ModelSet(means.reshape(n_models, n_states, F), var.reshape(n_models, n_states, F), dmean, dvar)


def transition_logprobs(dur_mean: FloatArray, skip: float = 0.0) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Log stay / next / skip probabilities of states whose mean duration is ``dur_mean`` frames (any
    shape): a geometric duration of mean ``μ`` stays with probability ``1 - 1/μ`` (Rabiner 1989, eq.
    (38)); ``skip`` is the share of leaving transitions that jump one state."""
    mu = np.maximum(dur_mean, 1.05)
    stay = 1.0 - 1.0 / mu
    leave = 1.0 - stay
    with np.errstate(divide="ignore"):
        return np.log(stay), np.log(leave * (1.0 - skip)), np.log(leave * skip) if skip > 0 else np.full_like(
            stay, -np.inf)


def _segment_logliks(obs: FloatArray, seg_start: IntArray, seg_len: IntArray, seg_model: IntArray,
                     models: ModelSet) -> FloatArray:
    """Log densities (Σ seg_len, S) of every frame of every segment under each state of the segment's
    model, in segment order. Frames are grouped by model so that each group is two matrix products
    (:func:`lipsync.control.hmm.gaussian_loglik`), with no (frames, S, F) gather."""
    S = models.n_states
    n = int(seg_len.sum())
    out = np.empty((n, S))
    if n == 0:
        return out
    first = np.repeat(seg_start - (np.cumsum(seg_len) - seg_len), seg_len)
    fidx = first + np.arange(n)
    rmodel = np.repeat(seg_model, seg_len)
    order = np.argsort(rmodel, kind="stable")
    cuts = np.flatnonzero(np.diff(rmodel[order])) + 1
    for blk in np.split(order, cuts):
        m = int(rmodel[blk[0]])
        out[blk] = gaussian_loglik(obs[fidx[blk]], models.means[m], models.variances[m])
    return out


def realign_segments(obs: FloatArray, seg_start: IntArray, seg_len: IntArray, seg_model: IntArray,
                     models: ModelSet) -> IntArray:
    """Viterbi state segmentation inside every segment at once (E-step of segmental k-means).

    ``seg_start``, ``seg_len``, ``seg_model`` (G,): global first frame, length and model of each segment.
    Returns the state of every frame (Σ seg_len,), in segment order. Segments shorter than the number of
    states keep the uniform split.
    """
    S = models.n_states
    seg, k, state = _initial_states(seg_len, S)
    offsets = np.concatenate([[0], np.cumsum(seg_len)[:-1]])
    log_stay, log_next, _ = transition_logprobs(models.dur_mean)
    ll = _segment_logliks(obs, seg_start, seg_len, seg_model, models)
    # bucket segments by length so that padding stays small
    edges = [S, 8, 16, 32, 64, 128, 256, 1 << 30]
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = np.nonzero((seg_len >= lo) & (seg_len < hi))[0]
        if len(sel) == 0:
            continue
        Lmax = int(seg_len[sel].max())
        G = len(sel)
        emit = np.full((G, Lmax, S), -np.inf)
        rows = np.repeat(np.arange(G), seg_len[sel])
        cols = np.arange(len(rows)) - np.repeat(np.cumsum(seg_len[sel]) - seg_len[sel], seg_len[sel])
        pos = np.repeat(offsets[sel], seg_len[sel]) + cols
        emit[rows, cols] = ll[pos]
        _, path = left_to_right_viterbi(emit, seg_len[sel], np.full(G, S), log_stay[seg_model[sel]],
                                        log_next[seg_model[sel]])
        good = path[rows, cols] >= 0
        state[pos[good]] = path[rows, cols][good]
    return state


def train_models(obs: FloatArray, seg_start: IntArray, seg_len: IntArray, seg_model: IntArray,
                 n_models: int, n_states: int, var_floor: FloatArray, dur_var_floor: float = 0.5,
                 iterations: int = 3) -> ModelSet:
    """Segmental k-means within fixed segments: ``obs`` (F_total, F); ``seg_start``, ``seg_len``,
    ``seg_model`` (G,) as in :func:`realign_segments`. Returns ``n_models`` models of ``n_states``."""
    keep = seg_len > 0
    seg_start, seg_len, seg_model = seg_start[keep], seg_len[keep], seg_model[keep]
    seg, k, state = _initial_states(seg_len, n_states)
    frame_idx = np.repeat(seg_start, seg_len) + k
    model_of_frame = seg_model[seg]
    models = estimate(obs, frame_idx, model_of_frame, state, seg, seg_model, n_models, n_states, var_floor,
                      dur_var_floor)
    for _ in range(iterations):
        state = realign_segments(obs, seg_start, seg_len, seg_model, models)
        models = estimate(obs, frame_idx, model_of_frame, state, seg, seg_model, n_models, n_states,
                          var_floor, dur_var_floor)
    return models


_CLASS_CACHE: dict[str, str] = {}


def phone_class(phone: str | None) -> str:
    """Broad class of a following phone for the optional class back-off: its viseme (Oculus set, from
    ``lipsync.phones.info``), ``sil`` for pauses, ``#`` at the end, ``?`` for unknown symbols."""
    if phone is None or phone == END:
        return END
    c = _CLASS_CACHE.get(phone)
    if c is None:
        try:
            from .. import phones as _phones

            c = "sil" if phone.endswith("pau") else _phones.info(phone).oculus
        except Exception:  # an unknown symbol has no class
            c = "?"
        _CLASS_CACHE[phone] = c
    return c


def class_key(phone: str, following: str | None) -> str:
    """The key of a class-context model: ``"phone+@class"`` (:func:`phone_class` of the next phone)."""
    return f"{phone}+@{phone_class(following)}"


def neighbours(phones: Sequence[str]) -> tuple[list[str | None], list[str | None]]:
    """The preceding and following phone (``None`` at the edges) of each of ``phones`` (N,)."""
    prev: list[str | None] = [None, *phones[:-1]]
    nxt: list[str | None] = [*phones[1:], None]
    return prev, nxt


def assign_models(phones: Sequence[str], phone_ids: dict[str, int], context_ids: dict[str, int], *,
                  left: bool = False, classes: bool = False) -> tuple[IntArray, list[list[int]]]:
    """The model of each phone in context (N,): its most specific context model that exists
    (:func:`context_keys`), else the context-independent one; and, per phone, the ids of every
    context model it matches (the models it trains and whose lag it informs), most specific first."""
    prev, nxt = neighbours(phones)
    out = np.empty(len(phones), dtype=np.int64)
    members: list[list[int]] = []
    for i, p in enumerate(phones):
        ids = [c for c in (context_ids.get(k) for k in context_keys(prev[i], p, nxt[i], left=left,
                                                                   classes=classes)) if c is not None]
        members.append(ids)
        out[i] = ids[0] if ids else phone_ids[p]
    return out, members
