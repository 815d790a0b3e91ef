"""CONC: concatenation of multi-represented diphones (Bailly et al. 2009, sec. 4.4; Bailly et al. 2002).

Every pair of successive phones of every training utterance is a diphone unit running from the middle of
its first phone to the middle of its second. For a target phone string, one unit per diphone is chosen by
a Viterbi search over a target cost (phonetic context and duration mismatch, plus a penalty where a unit
stands in for a missing diphone) and a concatenation cost (distance between the parameters at the join,
zero for units that were consecutive in their utterance), as in unit-selection synthesis (Hunt & Black
1996, eq. (1)–(3)). Each half-unit is then warped linearly onto its target half-phone. The same machinery
with gestural units and a different target cost is TDA (:mod:`lipsync.control.tda`).

All units live in arrays (one row per unit) over one shared ``(F, D)`` frame store; boundaries are
fractional positions in frames of that store, frame ``k`` of an utterance being at time ``k / fr`` (the
convention of :func:`lipsync.control.training.segment_frames`), so a boundary at ``b`` seconds is at
``b * fr``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: A target-cost term: (position j, candidate unit ids (K,)) -> costs (K,).
ExtraCost = Callable[[int, IntArray], FloatArray]


@dataclass
class UnitDictionary:
    """Diphone units, one row each (U,): ``a``/``b`` phone ids, ``prev``/``next`` the phones around them
    (-1 at an utterance edge), ``start``/``join``/``end`` frame positions in the store of the start of
    ``a``, the a–b boundary and the end of ``b``; ``lo``/``hi`` the store range of the source utterance;
    ``utt_key`` (U,) the phone-string key of the source utterance. ``left``/``right`` (U, D): scaled
    parameters at the middle of ``a`` and of ``b`` (the join points)."""

    a: IntArray
    b: IntArray
    prev: IntArray
    next: IntArray
    start: FloatArray
    join: FloatArray
    end: FloatArray
    lo: IntArray
    hi: IntArray
    utt_key: IntArray
    left: FloatArray
    right: FloatArray
    _by_pair: dict[tuple[int, int], IntArray] = field(default_factory=dict, repr=False, init=False)
    _by_a: dict[int, IntArray] = field(default_factory=dict, repr=False, init=False)
    _by_b: dict[int, IntArray] = field(default_factory=dict, repr=False, init=False)

    ARRAYS = ("a", "b", "prev", "next", "start", "join", "end", "lo", "hi", "utt_key", "left", "right")

    def __post_init__(self) -> None:
        order = np.lexsort((self.b, self.a))
        pairs = self.a[order] * 100003 + self.b[order]
        cut = np.flatnonzero(np.diff(pairs)) + 1
        for grp in np.split(order, cut):
            if len(grp):
                self._by_pair[(int(self.a[grp[0]]), int(self.b[grp[0]]))] = grp
        for key, store in ((self.a, self._by_a), (self.b, self._by_b)):
            o = np.argsort(key, kind="stable")
            c = np.flatnonzero(np.diff(key[o])) + 1
            for grp in np.split(o, c):
                if len(grp):
                    store[int(key[grp[0]])] = grp

    def __len__(self) -> int:
        return len(self.a)

    def arrays(self, prefix: str) -> dict[str, np.ndarray]:
        return {f"{prefix}{k}": getattr(self, k) for k in self.ARRAYS}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str) -> UnitDictionary:
        return cls(**{k: np.asarray(arrays[f"{prefix}{k}"]) for k in cls.ARRAYS})


def sample(store: FloatArray, pos: FloatArray, lo: IntArray, hi: IntArray) -> FloatArray:
    """Linear interpolation of the frame store (F, D) at fractional positions ``pos`` (...,), clipped to
    each position's utterance range ``[lo, hi)`` (broadcast with ``pos``). Returns (..., D)."""
    p = np.clip(pos, lo, hi - 1)
    i0 = np.floor(p).astype(np.int64)
    i1 = np.minimum(i0 + 1, hi - 1)
    w = (p - i0)[..., None]
    return np.asarray((1.0 - w) * store[i0] + w * store[i1])


def build_units(store: FloatArray, utt_lo: IntArray, bounds: list[FloatArray], phone_ids: list[IntArray],
                utt_keys: IntArray, scale: FloatArray) -> UnitDictionary:
    """Cut the diphones of every utterance. ``store`` (F, D) static frames of all utterances end to end;
    ``utt_lo`` (U+1,) where each utterance starts in it; ``bounds[u]`` (N_u+1,) utterance-relative
    boundary positions in frames, fractional (time in seconds × frame rate, frame ``k`` being at time
    ``k / fr``; not rounded to frames, which would shift each unit by up to a frame); ``phone_ids[u]``
    (N_u,) its phones; ``utt_keys`` (U,); ``scale`` (D,) per-parameter spread used to make join
    distances unit-free. The join features are the store interpolated at the phone mid-points."""
    cols: dict[str, list[np.ndarray]] = {k: [] for k in UnitDictionary.ARRAYS if k not in ("left", "right")}
    for u, (bd, ph) in enumerate(zip(bounds, phone_ids, strict=True)):
        n = len(ph)
        if n < 2:
            continue
        off = float(utt_lo[u])
        i = np.arange(n - 1)
        cols["a"].append(ph[:-1])
        cols["b"].append(ph[1:])
        cols["prev"].append(np.concatenate([[-1], ph[:-2]]))
        cols["next"].append(np.concatenate([ph[2:], [-1]]))
        cols["start"].append(bd[i] + off)
        cols["join"].append(bd[i + 1] + off)
        cols["end"].append(bd[i + 2] + off)
        cols["lo"].append(np.full(n - 1, utt_lo[u]))
        cols["hi"].append(np.full(n - 1, utt_lo[u + 1]))
        cols["utt_key"].append(np.full(n - 1, utt_keys[u]))
    arr: dict[str, np.ndarray] = {}
    for k, v in cols.items():
        arr[k] = np.concatenate(v) if v else np.zeros(0)
    for k in ("a", "b", "prev", "next", "lo", "hi", "utt_key"):
        arr[k] = arr[k].astype(np.int64)
    for k in ("start", "join", "end"):
        arr[k] = arr[k].astype(np.float64)
    mid_a = 0.5 * (arr["start"] + arr["join"])
    mid_b = 0.5 * (arr["join"] + arr["end"])
    arr["left"] = sample(store, mid_a, arr["lo"], arr["hi"]) / scale
    arr["right"] = sample(store, mid_b, arr["lo"], arr["hi"]) / scale
    return UnitDictionary(**arr)


@dataclass(frozen=True)
class Weights:
    """Cost weights: phonetic context mismatch (per side), log-duration mismatch, a unit standing in for
    another diphone (per phone), join distance, and the extra target term (TDA)."""

    context: float = 1.0
    duration: float = 1.0
    identity: float = 20.0
    join: float = 1.0
    extra: float = 1.0
    candidates: int = 40


def _candidates(d: UnitDictionary, a: int, b: int, allowed: NDArray[np.bool_]) -> IntArray:
    pool = d._by_pair.get((a, b))
    if pool is not None:
        c = pool[allowed[pool]]
        if len(c):
            return c
    parts = [x for x in (d._by_a.get(a), d._by_b.get(b)) if x is not None]
    if parts:
        c = np.unique(np.concatenate(parts))
        c = c[allowed[c]]
        if len(c):
            return c
    return np.flatnonzero(allowed)


def select(d: UnitDictionary, phones: IntArray, bounds: FloatArray, exclude_key: int | None = None,
           weights: Weights = Weights(), extra: ExtraCost | None = None, use_phonetic: bool = True
           ) -> IntArray:
    """Unit ids (N-1,) for the diphones of target ``phones`` (N,) with frame ``bounds`` (N+1,),
    minimising Σ target cost + Σ concatenation cost by Viterbi (Hunt & Black 1996, eq. (3)). Units of
    utterances whose key is ``exclude_key`` are not used. ``extra`` adds a target-cost term;
    ``use_phonetic=False`` keeps only the identity penalty and ``extra`` (TDA)."""
    N = len(phones)
    allowed = np.ones(len(d), dtype=bool) if exclude_key is None else d.utt_key != exclude_key
    if not allowed.any():
        allowed[:] = True
    dur = np.maximum(np.diff(bounds), 0.5)
    cands: list[IntArray] = []
    costs: list[FloatArray] = []
    for j in range(N - 1):
        qa, qb = int(phones[j]), int(phones[j + 1])
        c = _candidates(d, qa, qb, allowed)
        tc = weights.identity * ((d.a[c] != qa).astype(float) + (d.b[c] != qb))
        if use_phonetic:
            qp = int(phones[j - 1]) if j > 0 else -1
            qn = int(phones[j + 2]) if j + 2 < N else -1
            tc = tc + weights.context * ((d.prev[c] != qp).astype(float) + (d.next[c] != qn))
            ua = np.maximum(d.join[c] - d.start[c], 0.5)
            ub = np.maximum(d.end[c] - d.join[c], 0.5)
            tc = tc + weights.duration * (np.abs(np.log(ua / dur[j])) + np.abs(np.log(ub / dur[j + 1])))
        if extra is not None:  # before pruning: with use_phonetic=False it is what tells candidates apart
            tc = tc + weights.extra * extra(j, c)
        if len(c) > weights.candidates:
            keep = np.argpartition(tc, weights.candidates)[: weights.candidates]
            c, tc = c[keep], tc[keep]
        cands.append(c)
        costs.append(tc)
    if not cands:
        return np.zeros(0, dtype=np.int64)
    acc = costs[0]
    back: list[IntArray] = []
    for j in range(1, len(cands)):
        u, v = cands[j - 1], cands[j]
        jc = np.sqrt(((d.right[u][:, None, :] - d.left[v][None, :, :]) ** 2).sum(2))
        jc[(v[None, :] == u[:, None] + 1) & (d.lo[v][None, :] == d.lo[u][:, None])] = 0.0
        tot = acc[:, None] + weights.join * jc
        arg = np.argmin(tot, axis=0)
        back.append(arg)
        acc = tot[arg, np.arange(len(v))] + costs[j]
    k = int(np.argmin(acc))
    path = [k]
    for arg in reversed(back):
        k = int(arg[k])
        path.append(k)
    path.reverse()
    return np.array([cands[j][k] for j, k in enumerate(path)], dtype=np.int64)


def pieces(d: UnitDictionary, units: IntArray, bounds: FloatArray
           ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, IntArray]:
    """The warping map of chosen ``units`` (N-1,) onto target ``bounds`` (N+1,): half-unit pieces
    ``(t0, t1, s0, s1, unit)`` each (2(N-1),): target interval ``[t0, t1)`` maps linearly onto source
    ``[s0, s1)``. The first and last units also cover the outer halves of the edge phones."""
    n = len(units)
    mids = 0.5 * (bounds[:-1] + bounds[1:])
    j = np.arange(n)
    ta0 = np.where(j == 0, bounds[0], mids[j])
    ta1 = bounds[j + 1]
    tb1 = np.where(j == n - 1, bounds[-1], mids[j + 1])
    sa0 = np.where(j == 0, d.start[units], 0.5 * (d.start[units] + d.join[units]))
    sj = d.join[units]
    sb1 = np.where(j == n - 1, d.end[units], 0.5 * (d.join[units] + d.end[units]))
    t0 = np.stack([ta0, ta1], 1).ravel()
    t1 = np.stack([ta1, tb1], 1).ravel()
    s0 = np.stack([sa0, sj], 1).ravel()
    s1 = np.stack([sj, sb1], 1).ravel()
    return t0, t1, s0, s1, np.repeat(units, 2)


def render(d: UnitDictionary, store: FloatArray, units: IntArray, bounds: FloatArray, n_frames: int
           ) -> FloatArray:
    """Trajectories (T, D) of the chosen ``units`` (N-1,) warped onto target ``bounds`` (N+1,), given in
    frames (seconds × frame rate): output frame ``t`` is at ``t`` and reads the store at the position
    its piece of :func:`pieces` maps ``t`` to (frame ``k`` of the store sits at position ``k``)."""
    t0, t1, s0, s1, unit = pieces(d, units, bounds)
    t = np.arange(n_frames, dtype=np.float64)
    k = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(t0) - 1)
    span = np.maximum(t1[k] - t0[k], 1e-9)
    pos = s0[k] + (t - t0[k]) / span * (s1[k] - s0[k])
    return sample(store, pos, d.lo[unit[k]], d.hi[unit[k]])
