"""A synthetic articulatory corpus whose gestures lag the acoustic boundaries by a known amount.

Each phone has a random target vector; the articulatory score holds each phone's target over its
*gestural* segment (the acoustic one shifted by ``lag_s``, each phone at least 30 ms, as in sec. 4.3) and
a Gaussian kernel smooths the step function (coarticulation). An HMM anchored on the acoustic boundaries
therefore sees every transition ``lag_s`` late; PHMM should find the lag. For tests and benchmarks.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..segments import Segment
from .phmm import shift_boundaries

if TYPE_CHECKING:
    from ..corpus import Corpus

PARAMETERS = ["jaw1", "lips1", "lips2", "lips3", "jaw2", "lar1"]
PHONES = ["aa", "iy", "uw", "eh", "ow", "ae", "m", "p", "b", "f", "v", "s", "t", "d", "l", "w", "r", "k",
          "n", "sh"]


def make_corpus(n_utterances: int = 100, lag_s: float = 0.06, seed: int = 0, *, frame_rate: float = 50.0,
                phones_per_utterance: tuple[int, int] = (10, 18), mean_phone_s: float = 0.09,
                smoothing_s: float = 0.03, noise: float = 0.02, n_phones: int = len(PHONES),
                speaker: int = 0, name: str = "synthetic") -> Corpus:
    """A :class:`~lipsync.corpus.Corpus` of ``n_utterances`` (pause, phones, pause) with gestures
    lagging the acoustic boundaries by ``lag_s`` (positive: gestures later, as figure 6 of the paper).
    ``frames`` (T, 6) over :data:`PARAMETERS`; ``gestures`` hold the true gestural boundaries. The phone
    targets depend on ``speaker`` only, so corpora of different ``seed`` share one "speaker"."""
    from ..corpus import Corpus, Utterance

    inventory = PHONES[:n_phones]
    spk = np.random.default_rng([speaker, 7])
    targets = {p: spk.uniform(-1.0, 1.0, size=len(PARAMETERS)) for p in inventory}
    rng = np.random.default_rng([speaker, seed])
    targets["pau"] = np.zeros(len(PARAMETERS))
    # a few frequent phones so that contexts reach the 10-sample threshold
    weights = 1.0 / (1.0 + np.arange(len(inventory)))
    weights /= weights.sum()
    fine = 1000.0  # Hz: the score is built at 1 ms and then sampled at frame_rate
    utts = []
    for n in range(n_utterances):
        k = int(rng.integers(phones_per_utterance[0], phones_per_utterance[1] + 1))
        body = rng.choice(inventory, size=k, p=weights).tolist()
        for i in range(1, k):  # no phone twice in a row: such a boundary has no articulatory trace
            while body[i] == body[i - 1]:
                body[i] = str(rng.choice(inventory, p=weights))
        seq = ["pau", *body, "pau"]
        dur = np.maximum(rng.gamma(6.0, mean_phone_s / 6.0, size=len(seq)), 0.04)
        dur[0] = rng.uniform(0.2, 0.35)
        dur[-1] = rng.uniform(0.2, 0.35)
        bounds = np.round(np.concatenate([[0.0], np.cumsum(dur)]), 3)
        gest = shift_boundaries(bounds, np.full(len(seq) - 1, lag_s), 0.03)
        n_fine = int(round(bounds[-1] * fine))
        edges = np.clip(np.round(gest * fine).astype(int), 0, n_fine)
        step = np.repeat(np.stack([targets[p] for p in seq]), np.diff(edges), axis=0)
        smooth = gaussian_filter1d(step, smoothing_s * fine, axis=0, mode="nearest")
        T = int(np.floor(bounds[-1] * frame_rate + 0.5))
        idx = np.minimum((np.arange(T) / frame_rate * fine).astype(int), n_fine - 1)
        frames = smooth[idx] + noise * rng.standard_normal((T, len(PARAMETERS)))
        segs = [Segment(p, float(a), float(b)) for p, a, b in zip(seq, bounds[:-1], bounds[1:], strict=True)]
        gsegs = [Segment(p, float(a), float(b)) for p, a, b in zip(seq, gest[:-1], gest[1:], strict=True)]
        utts.append(Utterance(id=f"syn{n:04d}", segments=segs, frames=frames, gestures=gsegs))
    return Corpus(name=name, frame_rate=frame_rate, parameters=list(PARAMETERS),
                  units={p: "a.u." for p in PARAMETERS}, phone_set="internal", utterances=utts)
