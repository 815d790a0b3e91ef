"""TDA: selection of gestural units guided by the PHMM prediction (Bailly et al. 2009, sec. 6.1;
Govokhina et al. 2006).

The unit dictionary is cut at PHMM's gestural segmentation of the training data; the target is the
PHMM prediction at the predicted gestural boundaries, and a unit's target cost is the mean squared
(scaled) distance between the unit, warped onto its target span, and the PHMM trajectory there. The
concatenation cost and the warping are CONC's (:mod:`lipsync.control.conc`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .conc import ExtraCost, UnitDictionary, sample

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def prediction_cost(d: UnitDictionary, store: FloatArray, prediction: FloatArray, bounds: FloatArray,
                    scale: FloatArray) -> ExtraCost:
    """A target-cost term for :func:`lipsync.control.conc.select`: for diphone ``j`` and candidates
    ``c`` (K,), the mean over the target span of ``‖(unit(t) − prediction(t)) / scale‖² / D`` (K,).
    ``prediction`` (T, D) PHMM frames; ``bounds`` (N+1,) target gestural boundaries in frames (seconds ×
    frame rate). The span holds the frames ``t`` (frame ``t`` at position ``t``) that
    :func:`lipsync.control.conc.render` takes from diphone ``j``, warped the same way."""
    N = len(bounds) - 1
    mids = 0.5 * (bounds[:-1] + bounds[1:])
    T = prediction.shape[0]
    D = prediction.shape[1]

    def cost(j: int, c: IntArray) -> FloatArray:
        lo_t = bounds[0] if j == 0 else mids[j]
        hi_t = bounds[-1] if j == N - 2 else mids[j + 1]
        t = np.arange(max(int(np.ceil(lo_t)), 0), min(int(np.ceil(hi_t)), T))
        if len(t) == 0:
            return np.zeros(len(c))
        join_t = bounds[j + 1]
        sa0 = np.where(j == 0, d.start[c], 0.5 * (d.start[c] + d.join[c]))
        sb1 = np.where(j == N - 2, d.end[c], 0.5 * (d.join[c] + d.end[c]))
        in_a = t < join_t
        frac_a = (t - lo_t) / max(join_t - lo_t, 1e-9)
        frac_b = (t - join_t) / max(hi_t - join_t, 1e-9)
        pos = np.where(in_a[None, :], sa0[:, None] + frac_a[None, :] * (d.join[c] - sa0)[:, None],
                       d.join[c][:, None] + frac_b[None, :] * (sb1 - d.join[c])[:, None])
        x = sample(store, pos, d.lo[c][:, None], d.hi[c][:, None])  # (K, L, D)
        z = (x - prediction[t][None]) / scale
        return np.asarray((z * z).sum(2).mean(1) / D)

    return cost
