"""A synthetic articulatory corpus whose gestures lag the acoustic boundaries by a known amount.

Each phone has a random target vector; the articulatory score holds each phone's target over its
*gestural* segment (the acoustic one shifted by ``lag_s``, each phone at least 30 ms, as in sec. 4.3) and
a Gaussian kernel smooths the step function (coarticulation). An HMM anchored on the acoustic boundaries
therefore sees every transition ``lag_s`` late; PHMM should find the lag. For tests and benchmarks.

By default two recordings of one phone string are identical (deterministic, like VocalTractLab). The
variability options make tokens differ, as a human speaker's do (all drawn from a seeded generator of
their own): ``jitter_s`` the sd of each gestural boundary's own timing offset, ``rate_sd`` the sd of the
log of a per-utterance speaking-rate factor (durations and coarticulation width scale with it),
``target_sd`` the sd of each token's deviation from its phone's target, ``drift`` the amplitude of
smooth (100 ms) noise. :data:`VARIABLE` is the set used in docs/control.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..segments import Segment
from .phmm import shift_boundaries

if TYPE_CHECKING:
    from ..corpus import Corpus

#: The between-token variability of the "variable" synthetic corpus of docs/control.md.
VARIABLE = {"jitter_s": 0.02, "rate_sd": 0.1, "target_sd": 0.15, "drift": 0.05}

PARAMETERS = ["jaw1", "lips1", "lips2", "lips3", "jaw2", "lar1"]
PHONES = ["aa", "iy", "uw", "eh", "ow", "ae", "m", "p", "b", "f", "v", "s", "t", "d", "l", "w", "r", "k",
          "n", "sh"]


def make_corpus(n_utterances: int = 100, lag_s: float = 0.06, seed: int = 0, *, frame_rate: float = 50.0,
                phones_per_utterance: tuple[int, int] = (10, 18), mean_phone_s: float = 0.09,
                smoothing_s: float = 0.03, noise: float = 0.02, n_phones: int = len(PHONES),
                speaker: int = 0, name: str = "synthetic", jitter_s: float = 0.0, rate_sd: float = 0.0,
                target_sd: float = 0.0, drift: float = 0.0) -> Corpus:
    """A :class:`~lipsync.corpus.Corpus` of ``n_utterances`` (pause, phones, pause) with gestures
    lagging the acoustic boundaries by ``lag_s`` (positive: gestures later, as figure 6 of the paper).
    ``frames`` (T, 6) over :data:`PARAMETERS`; ``gestures`` hold the true gestural boundaries. The phone
    targets depend on ``speaker`` only, so corpora of different ``seed`` share one "speaker". The
    variability options (module docstring) come from a generator of their own, so a corpus with them
    has the same phone strings and acoustic durations (up to the rate factor) as one without."""
    from ..corpus import Corpus, Utterance

    inventory = PHONES[:n_phones]
    spk = np.random.default_rng([speaker, 7])
    targets = {p: spk.uniform(-1.0, 1.0, size=len(PARAMETERS)) for p in inventory}
    rng = np.random.default_rng([speaker, seed])
    var = np.random.default_rng([speaker, seed, 11])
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
        rate = float(np.exp(rate_sd * var.standard_normal())) if rate_sd > 0 else 1.0
        bounds = np.round(np.concatenate([[0.0], np.cumsum(dur * rate)]), 3)
        offsets = np.full(len(seq) - 1, lag_s)
        if jitter_s > 0:
            offsets = offsets + jitter_s * var.standard_normal(len(seq) - 1)
        gest = shift_boundaries(bounds, offsets, 0.03)
        n_fine = int(round(bounds[-1] * fine))
        edges = np.clip(np.round(gest * fine).astype(int), 0, n_fine)
        tok = np.stack([targets[p] for p in seq])
        if target_sd > 0:
            tok = tok + target_sd * var.standard_normal(tok.shape)
        step = np.repeat(tok, np.diff(edges), axis=0)
        smooth = gaussian_filter1d(step, smoothing_s * rate * fine, axis=0, mode="nearest")
        if drift > 0:
            w = gaussian_filter1d(var.standard_normal(step.shape), 0.1 * fine, axis=0, mode="nearest")
            smooth = smooth + drift * w / max(float(w.std()), 1e-12)
        T = int(np.floor(bounds[-1] * frame_rate + 0.5))
        idx = np.minimum((np.arange(T) / frame_rate * fine).astype(int), n_fine - 1)
        frames = smooth[idx] + noise * rng.standard_normal((T, len(PARAMETERS)))
        segs = [Segment(p, float(a), float(b)) for p, a, b in zip(seq, bounds[:-1], bounds[1:], strict=True)]
        gsegs = [Segment(p, float(a), float(b)) for p, a, b in zip(seq, gest[:-1], gest[1:], strict=True)]
        utts.append(Utterance(id=f"syn{n:04d}", segments=segs, frames=frames, gestures=gsegs))
    return Corpus(name=name, frame_rate=frame_rate, parameters=list(PARAMETERS),
                  units={p: "a.u." for p in PARAMETERS}, phone_set="internal", utterances=utts)
