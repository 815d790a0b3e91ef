"""A reference system: smoothed per-phone means (no dynamics, no HMM).

Each phone segment holds the mean static vector of its model (context-independent, or context-dependent
``phone+next`` for ``baseline_cd``), and the step function is smoothed by a Gaussian kernel whose width
is chosen on the training data. It measures how much of the prediction accuracy the HMM systems owe to
anything beyond phone identity and timing.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Candidate kernel widths (seconds) tried on the training data.
SIGMAS_S = (0.01, 0.02, 0.03, 0.045, 0.06, 0.08, 0.1)


def step_trajectory(means: FloatArray, model_ids: IntArray, frame_bounds: IntArray) -> FloatArray:
    """Piecewise-constant frames (T, D): segment ``i`` (frames ``[f_i, f_{i+1})``) holds
    ``means[model_ids[i]]``; ``means`` (M, D), ``model_ids`` (N,), ``frame_bounds`` (N+1,)."""
    return np.asarray(means[np.repeat(model_ids, np.diff(frame_bounds))])


def smooth(x: FloatArray, sigma_frames: float) -> FloatArray:
    """Gaussian smoothing along time of ``x`` (T, D), edges held (``mode="nearest"``)."""
    if sigma_frames <= 0 or len(x) == 0:
        return x
    # Imported here: scipy.ndimage takes 0.16 s to import, and `lipsync render` loads this module
    # with the control model but synthesizes without smoothing (the CONC/TDA baselines use it).
    from scipy.ndimage import gaussian_filter1d

    return np.asarray(gaussian_filter1d(x, sigma_frames, axis=0, mode="nearest"))


def mean_correlation(pred: FloatArray, ref: FloatArray) -> float:
    """Mean over parameters of the Pearson correlation of ``pred`` and ``ref`` (T, D); constant columns
    are left out."""
    p = pred - pred.mean(0)
    r = ref - ref.mean(0)
    den = np.sqrt((p * p).sum(0) * (r * r).sum(0))
    ok = den > 1e-12
    if not ok.any():
        return float("nan")
    return float(((p * r).sum(0)[ok] / den[ok]).mean())
