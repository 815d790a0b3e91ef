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
    np.testing.assert_allclose(got, _mlpg_reference(mean, prec), rtol=0, atol=1e-10)
    if T <= 40:
        np.testing.assert_allclose(got, mlpg_dense(mean, prec), atol=1e-8)


def test_mlpg_singular_system_raises_linalg_error() -> None:
    mean = np.zeros((4, 3))
    prec = np.zeros((4, 3))  # no static precision: not positive definite
    with pytest.raises(np.linalg.LinAlgError):
        mlpg(mean, prec)


def _faults(segs: list, **kw: object) -> list | None:
    from lipsync.errors import InvalidInput
    from lipsync.segments import validate_segments

    try:
        validate_segments(segs, **kw)  # type: ignore[arg-type]
    except InvalidInput as exc:
        return [(e.field, e.reason) for e in exc.errors]
    return None


def test_validate_segments_fast_path_agrees_with_the_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    import lipsync.segments as seg_mod
    from lipsync.segments import Segment

    rng = np.random.default_rng(5)
    specials = [0.0, -0.1, float("nan"), float("inf"), 1e-7]
    n_valid = n_faulty = 0
    for trial in range(400):
        n = int(rng.integers(1, 8))
        edges = np.cumsum(rng.uniform(0.0, 0.2, size=2 * n))
        starts, ends = edges[0::2].copy(), edges[1::2].copy()
        if trial % 2:  # a fault or an edge case somewhere
            i = int(rng.integers(n))
            which = int(rng.integers(4))
            if which == 0:
                starts[i] = specials[int(rng.integers(len(specials)))]
            elif which == 1:
                ends[i] = starts[i] - float(rng.uniform(-1e-6, 0.1))
            elif which == 2 and i > 0:
                starts[i] = ends[i - 1] - float(rng.choice([5e-7, 2e-6, 0.05]))
            else:
                ends[i] = specials[int(rng.integers(len(specials)))]
        segs = [Segment("a", float(a), float(b)) for a, b in zip(starts, ends, strict=True)]
        kw = dict(max_duration=float(rng.choice([0.5, 100.0])), max_phones=int(rng.choice([3, 100])),
                  contiguous=bool(trial % 3 == 0))
        fast = _faults(segs, **kw)
        with monkeypatch.context() as m:
            m.setattr(seg_mod, "_all_valid", lambda *a, **k: False)
            slow = _faults(segs, **kw)
        assert fast == slow, (segs, kw)
        n_valid += slow is None
        n_faulty += slow is not None
    assert n_valid > 50 and n_faulty > 50


@pytest.mark.parametrize("T,D", [(0, 2), (1, 1), (2, 3), (5, 2), (250, 6)])
@pytest.mark.parametrize(
    "windows",
    [WINDOWS, (np.array([1.0]), np.array([-0.5, 0.0, 0.5])),
     (np.array([0.0, 1.0, 0.0]), np.array([0.1, -0.5, 0.0, 0.5, -0.1]), np.array([1.0, -2.0, 1.0]))],
)
def test_banded_system_equals_build_band(T: int, D: int, windows: tuple[np.ndarray, ...]) -> None:
    from lipsync.control.mlpg import _banded_system

    rng = np.random.default_rng(T * 10 + D)
    K = len(windows)
    mean = rng.normal(size=(T, K * D))
    prec = rng.uniform(0.1, 50.0, size=(T, K * D))
    band, rhs = build_band(prec, mean, windows)
    flat_band, flat_rhs = _banded_system(prec, mean, windows)
    u1 = band.shape[0]
    np.testing.assert_allclose(flat_band, band.transpose(0, 2, 1).reshape(u1, D * T), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(flat_rhs, rhs.T.reshape(D * T), rtol=1e-13, atol=1e-13)
