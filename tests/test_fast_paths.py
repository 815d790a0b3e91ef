"""The service's fast paths give the same numbers as the straightforward code they replace."""

from __future__ import annotations

import numpy as np
import pytest
from lipsync.control.features import WINDOWS
from lipsync.control.mlpg import build_band, mlpg, mlpg_dense
from scipy.linalg import solveh_banded


def _mlpg_reference(mean: np.ndarray, prec: np.ndarray) -> np.ndarray:
    """The former MLPG: scipy.linalg.solveh_banded over the D block-diagonal systems."""
    band, rhs = build_band(prec, mean, WINDOWS)
    u1, T, D = band.shape
    c = solveh_banded(band.transpose(0, 2, 1).reshape(u1, D * T), rhs.T.reshape(D * T), lower=False)
    return np.asarray(c.reshape(D, T).T)


@pytest.mark.parametrize("T,D,seed", [(3, 1, 0), (40, 2, 1), (250, 6, 2), (1000, 4, 3)])
def test_mlpg_lapack_path_equals_solveh_banded(T: int, D: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    mean = rng.normal(size=(T, 3 * D))
    prec = rng.uniform(0.1, 50.0, size=(T, 3 * D))
    got = mlpg(mean, prec)
    np.testing.assert_allclose(got, _mlpg_reference(mean, prec), rtol=0, atol=1e-12)
    if T <= 40:
        np.testing.assert_allclose(got, mlpg_dense(mean, prec), atol=1e-8)


def test_mlpg_singular_system_raises_linalg_error() -> None:
    mean = np.zeros((4, 3))
    prec = np.zeros((4, 3))  # no static precision: not positive definite
    with pytest.raises(np.linalg.LinAlgError):
        mlpg(mean, prec)

