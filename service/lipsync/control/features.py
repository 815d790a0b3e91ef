"""Dynamic features: static parameters plus Δ and ΔΔ (Tokuda et al. 1995; Bailly et al. 2009, sec. 4.1).

The observation vector of frame ``t`` is ``o_t = [c_t, Δc_t, ΔΔc_t]`` with
``Δc_t = Σ_j w⁽¹⁾_j c_{t+j}`` and ``ΔΔc_t = Σ_j w⁽²⁾_j c_{t+j}`` (Tokuda et al. 2000, eq. (1)–(3)).
Layout of a ``(T, 3*D)`` array: columns ``[0:D]`` static, ``[D:2D]`` Δ, ``[2D:3D]`` ΔΔ.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Windows centred on the frame: coefficients for offsets ``-L..L`` (the HTS / nnmnkwii defaults).
STATIC = np.array([0.0, 1.0, 0.0])
DELTA = np.array([-0.5, 0.0, 0.5])
ACCEL = np.array([1.0, -2.0, 1.0])
WINDOWS: tuple[FloatArray, ...] = (STATIC, DELTA, ACCEL)


def half_width(window: FloatArray) -> int:
    """``L`` of a window of odd length ``2L+1``."""
    if window.ndim != 1 or len(window) % 2 != 1:
        raise ValueError("a window must be a 1-D array of odd length")
    return len(window) // 2


def dynamic_features(x: FloatArray, windows: Sequence[FloatArray] = WINDOWS) -> FloatArray:
    """Apply each window to ``x`` (T, D): returns ``(T, K*D)`` for ``K`` windows.

    The sequence is extended by repeating its first and last frame, so an articulator at rest at the
    edges has zero velocity there (Tokuda et al. 2000, eq. (2)–(3) with replicated edges).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"expected (T, D) frames, got shape {x.shape}")
    T = x.shape[0]
    L = max(half_width(w) for w in windows)
    padded = np.concatenate([np.repeat(x[:1], L, axis=0), x, np.repeat(x[-1:], L, axis=0)], axis=0)
    out = []
    for w in windows:
        lw = half_width(w)
        acc = np.zeros_like(x)
        for j, coef in enumerate(w):
            if coef != 0.0:
                start = L - lw + j
                acc += coef * padded[start:start + T]
        out.append(acc)
    return np.concatenate(out, axis=1)
