"""Phone-driven visemes: the Oculus viseme names and the cross-faded phone activation that the
``oculus`` target (and :meth:`lipsync.rigs.maps.RigMaps.oculus`) scale by the articulation.

Each frame's phone activation is a one-hot of the viseme of the phone whose *gestural* segment holds
it, cross-faded with a raised cosine over ``crossfade_s`` around each boundary."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..segments import Segment

FloatArray = NDArray[np.float64]

#: The 15 Oculus (Meta) Lipsync visemes, in the SDK's order.
OCULUS_NAMES: tuple[str, ...] = ("sil", "PP", "FF", "TH", "DD", "kk", "CH", "SS", "nn", "RR",
                                 "aa", "E", "ih", "oh", "ou")
OCULUS_VOWELS: frozenset[str] = frozenset({"aa", "E", "ih", "oh", "ou"})


def viseme_activation(times: FloatArray, segments: Sequence[Segment],
                      crossfade_s: float = 0.06) -> FloatArray:
    """Phone activation (T, 15) of the Oculus visemes at ``times`` (T,) s: a one-hot of the viseme
    of the segment holding each time (``lipsync.phones.info(phone).oculus``; before the first and
    after the last segment: ``sil``), cross-faded over ``crossfade_s`` around each boundary with a
    raised cosine (clamped to half the shorter neighbour). Rows sum to 1."""
    from ..phones import info  # the phone table is read on first use

    t = np.asarray(times, dtype=np.float64)
    n_v = len(OCULUS_NAMES)
    if not segments:
        out = np.zeros((len(t), n_v))
        out[:, 0] = 1.0
        return out
    # Pieces: leading silence, each segment, trailing silence (gaps between segments are silence).
    starts, ends, vis = [], [], []
    prev_end = -math.inf
    for s in segments:
        if s.start > prev_end + 1e-9:
            starts.append(prev_end)
            ends.append(s.start)
            vis.append(0)
        starts.append(s.start)
        ends.append(s.end)
        vis.append(OCULUS_NAMES.index(info(s.phone).oculus))
        prev_end = s.end
    starts.append(prev_end)
    ends.append(math.inf)
    vis.append(0)
    st, en = np.asarray(starts), np.asarray(ends)
    vis_a = np.asarray(vis, dtype=np.intp)
    dur = en - st
    n_p = len(st)
    # half[j]: the half-width of the cross-fade at boundary j (between pieces j and j + 1)
    half = np.minimum(crossfade_s / 2.0, 0.5 * np.minimum(dur[:-1], dur[1:]))
    out = np.zeros((len(t), n_v))
    if len(t) == 0:
        return out
    # Each piece's membership is a product of two soft steps (rising at its start, falling at its
    # end); the steps at a shared boundary are complementary, so memberships sum to 1. A fade is
    # at most half of either neighbour, so at a time inside piece k only pieces k - 1, k and k + 1
    # can be nonzero: three passes over the frames, O(frames + phones) rather than a soft step of
    # every piece at every frame (issue 19: 5,000 phones at 1,000 Hz took 46 s).
    k = np.searchsorted(st, t, side="right") - 1  # st[0] = -inf, so k >= 0
    rows = np.arange(len(t))
    for shift in (-1, 0, 1):  # the order of the sum of the old all-pieces loop
        j = k + shift
        ok = (j >= 0) & (j < n_p)
        jj = np.clip(j, 0, n_p - 1)
        rise = np.where(jj > 0, _soft_steps(t, st[jj], half[np.maximum(jj - 1, 0)]), 1.0)
        fall = np.where(jj < n_p - 1, 1.0 - _soft_steps(t, en[jj], half[np.minimum(jj, n_p - 2)]), 1.0)
        m = np.where(ok, rise * fall, 0.0)
        np.add.at(out, (rows[ok], vis_a[jj[ok]]), m[ok])
    return out


def _soft_steps(t: FloatArray, at: FloatArray, half: FloatArray) -> FloatArray:
    """0 before ``at - half``, 1 after ``at + half``, a raised cosine between; a boundary ``at``
    (T,) and half-width ``half`` (T,) per time ``t`` (T,) (a step where ``half`` is 0)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.clip((t - (at - half)) / (2.0 * half), 0.0, 1.0)
        smooth = 0.5 - 0.5 * np.cos(np.pi * u)
    return np.where(half > 0, smooth, (t >= at).astype(np.float64))


#: How far (fraction of the neighbouring phone's acoustic duration) a viseme boundary may follow the
#: face's gestural boundary away from the acoustic one.
REACH = 0.25


def visible_segments(segments: Sequence[Segment], gestures: Sequence[Segment],
                     reach: float = REACH) -> list[Segment]:
    """The segments the visemes are shown over: each phone's gestural boundaries (the face's
    anticipation or carry-over, PHMM's lags) clamped to within ``reach`` x the adjacent phone's
    acoustic duration of its acoustic boundary, so that every phone's viseme holds the middle half
    of its acoustic segment and, cross-faded, outweighs its neighbours at the acoustic midpoint
    (activation >= 0.69 for phones of 30 ms or more, tests/rigs/test_rigs.py). ``segments``: the
    acoustic phones; ``gestures``: the control model's gestural
    segments, one per phone plus the pauses it fills gaps with. Where the two do not pair up, the
    gestures are returned unchanged."""
    acoustic: list[Segment] = []
    end = 0.0
    for s in segments:
        if s.start > end + 1e-6:
            acoustic.append(Segment("pau", end, s.start))  # the control models' gap pause
        acoustic.append(s)
        end = max(end, s.end)
    if len(acoustic) != len(gestures) or not acoustic:
        return list(gestures)
    dur = [max(a.end - a.start, 0.0) for a in acoustic]
    bounds = []
    for k, (a, g) in enumerate(zip(acoustic, gestures, strict=True)):
        lo = a.start - reach * (dur[k - 1] if k else dur[k])
        bounds.append(min(max(g.start, lo), a.start + reach * dur[k]))
    bounds.append(acoustic[-1].end)
    return [Segment(a.phone, bounds[k], max(bounds[k + 1], bounds[k])) for k, a in enumerate(acoustic)]
