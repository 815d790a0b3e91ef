"""The compiled kernels (lipsync.control.kernels) against the NumPy code they stand in for, and the
service's array fast path (TimedPhones) against the per-segment path."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lipsync.control import kernels
from lipsync.control.durations import fit_state_durations
from lipsync.control.mlpg import mlpg, mlpg_dense
from lipsync.control.model import (
    ControlModel,
    Gestures,
    TrainConfig,
    complete_segments,
    complete_timed,
    train,
)
from lipsync.control.synthetic import make_corpus
from lipsync.segments import Segment, times_valid


@pytest.fixture(scope="module")
def model() -> ControlModel:
    return train(make_corpus(60, seed=3), TrainConfig(n_iterations=2, min_context_count=3), progress=False)


def _utterance(model: ControlModel, rng: np.random.Generator, n: int, gaps: bool) -> list[Segment]:
    phones = [p for p in model.phones if not p.startswith("^")]
    out, t = [], float(rng.uniform(0.0, 0.3)) if gaps else 0.0
    for _ in range(n):
        d = float(rng.uniform(0.02, 0.2))
        out.append(Segment(str(rng.choice(phones)), round(t, 4), round(t + d, 4)))
        t = round(t + d + (float(rng.uniform(0.0, 0.1)) if gaps and rng.random() < 0.3 else 0.0), 4)
    return out


def test_fit_durations_equals_the_numpy_reference() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        M, S, N = 7, 3, int(rng.integers(1, 12))
        mean = rng.uniform(0.5, 8.0, size=(M, S))
        var = rng.uniform(1e-3, 6.0, size=(M, S)) * (rng.random((M, S)) < 0.9)  # some zero variances
        ids = rng.integers(0, M, size=N)
        n = rng.integers(0, 25, size=N)  # segments shorter than S frames too
        frames = np.concatenate([[0], np.cumsum(n)]).astype(np.int64)
        want = fit_state_durations(mean[ids], var[ids], n)
        got = kernels.fit_durations(mean, var, ids.astype(np.int64), frames)
        np.testing.assert_array_equal(got, want)
        assert (got.sum(axis=1) == n).all()


def _dense(band: np.ndarray, d: int) -> np.ndarray:
    """The symmetric matrix of system ``d`` of a band (T, u+1, D)."""
    T, w, _ = band.shape
    A = np.diag(band[:, 0, d])
    for o in range(1, min(w, T)):
        A += np.diag(band[: T - o, o, d], o) + np.diag(band[: T - o, o, d], -o)
    return A


@pytest.mark.parametrize("T,D,seed", [(1, 1, 3), (2, 3, 4), (3, 1, 0), (7, 2, 1), (60, 6, 2)])
def test_solve_band_equals_a_dense_solve(T: int, D: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    band = np.zeros((T, 3, D))
    band[:, 0] = rng.uniform(5.0, 9.0, size=(T, D))
    band[:, 1:] = rng.uniform(-1.0, 1.0, size=(T, 2, D))
    band[T - 1, 1:] = 0.0  # entries outside the matrix
    band[max(T - 2, 0), 2] = 0.0
    rhs = rng.normal(size=(T, D))
    want = np.stack([np.linalg.solve(_dense(band, d), rhs[:, d]) for d in range(D)], axis=1)
    x = rhs.copy()
    assert kernels.solve_band(band.copy(), x) == 0
    np.testing.assert_allclose(x, want, rtol=1e-12, atol=1e-12)


def test_solve_band_reports_the_first_non_positive_minor() -> None:
    band = np.zeros((5, 3, 2))
    band[:, 0] = 1.0
    band[3, 0, 1] = -1.0  # system 1, row 3
    assert kernels.solve_band(band, np.zeros((5, 2))) == 1 * 5 + 3 + 1


WINDOWS3 = np.array([[0.0, 1.0, 0.0], [-0.5, 0.0, 0.5], [1.0, -2.0, 1.0]])


def _random_states(rng: np.random.Generator, R: int, D: int) -> tuple[np.ndarray, np.ndarray]:
    """Means and precisions (R, 3*D) of random states (positive precisions)."""
    return rng.normal(size=(R, 3 * D)), rng.uniform(0.2, 5.0, size=(R, 3 * D))


def _random_terms(rng: np.random.Generator, R: int, D: int, W: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """:func:`kernels.state_terms` of random states (positive precisions)."""
    windows = WINDOWS3 if W == 3 else np.pad(WINDOWS3, ((0, 0), (1, 1)))
    return kernels.state_terms(*_random_states(rng, R, D), windows)


def _random_rows(rng: np.random.Generator, T: int, R: int, S: int, L: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`kernels.frame_rows` of random states over ``T`` frames, and the state (T,) of each frame."""
    n = np.diff(np.concatenate([[0], np.sort(rng.integers(0, T + 1, size=3)), [T]]))  # 4 phones
    ids = rng.integers(0, R // S, size=4).astype(np.int64)
    dur = np.zeros((4, S), dtype=np.int64)
    for i in range(4):  # split each phone's frames among its states
        dur[i] = np.diff(np.concatenate([[0], np.sort(rng.integers(0, n[i] + 1, size=S - 1)), [n[i]]]))
    state = np.repeat((ids[:, None] * S + np.arange(S)).ravel(), dur.ravel())
    return kernels.frame_rows(ids, dur, T, L, R), state


@pytest.mark.parametrize("T,D,seed", [(1, 2, 4), (2, 3, 5), (3, 1, 0), (4, 2, 1), (9, 3, 2), (80, 6, 3)])
def test_solve_penta_equals_assemble_numpy_and_a_dense_solve(T: int, D: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    R, S = 12, 3
    mean, prec = _random_states(rng, R, D)
    band_terms, rhs_terms = kernels.state_terms(mean, prec, WINDOWS3)
    for _ in range(5):
        rows, state = _random_rows(rng, T, R, S, 1)
        band, rhs = kernels.assemble(band_terms, rhs_terms, rows)
        x, info = kernels.solve_penta(band_terms, rhs_terms, rows)
        assert info == 0 and x.shape == (T, D)
        want = np.stack([np.linalg.solve(_dense(band, d), rhs[:, d]) for d in range(D)], axis=1)
        np.testing.assert_allclose(x, want, rtol=1e-10, atol=1e-10)
        y = rhs.copy()
        assert kernels.solve_band(band, y) == 0
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12)
        # the same system as the NumPy reference and the dense W of the frames' statistics, edges too
        np.testing.assert_allclose(x, mlpg(mean[state], prec[state]), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(x, mlpg_dense(mean[state], prec[state]), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("T", [1, 2, 3, 4, 5, 6, 13])
def test_assemble_of_wider_windows_equals_the_numpy_reference(T: int) -> None:
    # Windows padded to 5 taps: L = 2 for the band, but each window's rows fit as its nonzero taps do.
    rng = np.random.default_rng(T)
    R, S, D = 9, 3, 2
    mean, prec = _random_states(rng, R, D)
    windows = np.pad(WINDOWS3, ((0, 0), (1, 1)))
    band_terms, rhs_terms = kernels.state_terms(mean, prec, windows)
    rows, state = _random_rows(rng, T, R, S, 2)
    band, rhs = kernels.assemble(band_terms, rhs_terms, rows)
    assert kernels.solve_band(band, rhs) == 0
    np.testing.assert_allclose(rhs, mlpg(mean[state], prec[state], list(windows)), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(rhs, mlpg(mean[state], prec[state]), rtol=1e-10, atol=1e-10)


def test_edge_frames_keep_their_static_rows() -> None:
    # One and two frames: only static rows fit, the solution is the static means (hand-checkable).
    mean = np.array([[2.0, -1.0, 7.0, 7.0, 9.0, 9.0], [-3.0, 0.5, 7.0, 7.0, 9.0, 9.0]])
    prec = np.full((2, 6), 2.0)
    band_terms, rhs_terms = kernels.state_terms(mean, prec, WINDOWS3)
    dur = np.array([[1, 0], [0, 1]], dtype=np.int64)  # phone 0: state 0; phone 1: state 1 (S = 2)
    ids = np.array([0, 0], dtype=np.int64)
    x, info = kernels.solve_penta(band_terms, rhs_terms, kernels.frame_rows(ids, dur, 2, 1, 2))
    assert info == 0
    np.testing.assert_allclose(x, mean[:, :2], rtol=1e-12)
    x, info = kernels.solve_penta(band_terms, rhs_terms, kernels.frame_rows(ids[:1], dur[:1], 1, 1, 2))
    assert info == 0
    np.testing.assert_allclose(x, mean[:1, :2], rtol=1e-12)
    x, info = kernels.hmm_trajectory(band_terms, rhs_terms, np.ones((1, 2)), np.ones((1, 2)),
                                     np.array([0], dtype=np.int64), np.array([0, 2]))
    assert info == 0
    np.testing.assert_allclose(x, mean[:, :2], rtol=1e-12)


def test_assemble_adds_each_frames_state_terms_at_its_place() -> None:
    rng = np.random.default_rng(5)
    band_terms, rhs_terms = _random_terms(rng, 4, 2, W=5)
    rows = np.array([-1, -1, -1, -1, 3, -1, -1, -1, -1])  # T = 5, L = 2: only frame 2 (state 3) adds
    band, rhs = kernels.assemble(band_terms, rhs_terms, rows)
    np.testing.assert_array_equal(rhs, rhs_terms[3])  # frame 2's window covers frames 0 .. 4
    np.testing.assert_array_equal(band[0], band_terms[3, 0])
    np.testing.assert_array_equal(band[4, 0], band_terms[3, 4, 0])
    assert not band[4, 1:].any()


def test_solve_penta_reports_the_first_non_positive_minor() -> None:
    rng = np.random.default_rng(6)
    band_terms, rhs_terms = _random_terms(rng, 3, 2)
    rows = np.array([-1, -1, 0, 1, 2, 0, -1, -1])  # T = 6
    band, rhs = kernels.assemble(band_terms, rhs_terms, rows)
    band_terms[2, :, :, 1] *= -1.0  # system 1 indefinite from the state of frame 3 on
    band2, _ = kernels.assemble(band_terms, rhs_terms, rows)
    want = kernels.solve_band(band2, rhs.copy())
    assert want > 6  # system 1
    assert kernels.solve_penta(band_terms, rhs_terms, rows)[1] == want
    assert kernels.solve_penta(band_terms, rhs_terms, np.full(3, -1))[1] == 1  # one frame: singular


@pytest.mark.parametrize("system", ["hmm", "phmm", "phmm_iter1"])
def test_compiled_synthesis_equals_frame_statistics_and_mlpg(model: ControlModel, system: str) -> None:
    rng = np.random.default_rng(1)
    for i in range(25):
        segs = _utterance(model, rng, int(rng.integers(2, 30)), gaps=bool(i % 2))
        mean, prec, gestures = model.frame_statistics(segs, system)
        syn = model.synthesize(segs, system)
        np.testing.assert_allclose(syn.frames, mlpg(mean, prec), rtol=0, atol=1e-9)
        assert list(syn.gestures) == gestures
        if i < 3:
            np.testing.assert_allclose(syn.frames, mlpg_dense(mean, prec), atol=1e-8)


@pytest.mark.parametrize("system", ["hmm", "phmm"])
def test_timed_kernel_equals_the_segment_path(model: ControlModel, system: str) -> None:
    rng = np.random.default_rng(2)
    for i in range(40):
        segs = _utterance(model, rng, int(rng.integers(1, 25)), gaps=bool(i % 2))
        phones = [s.phone for s in segs]
        starts = np.array([s.start for s in segs])
        ends = np.array([s.end for s in segs])
        a = model.synthesize(segs, system)
        b = model.synthesize_timed(phones, starts, ends, system)
        np.testing.assert_array_equal(a.frames, b.frames)
        assert list(a.gestures) == list(b.gestures)
        assert complete_timed(phones, starts, ends)[0] == complete_segments(segs)[0]
        np.testing.assert_array_equal(complete_timed(phones, starts, ends)[1], complete_segments(segs)[1])


def test_timed_path_with_a_phone_the_model_lacks_backs_off_like_synthesize(model: ControlModel) -> None:
    segs = [Segment("pau", 0.0, 0.2), Segment("zh", 0.2, 0.3), Segment("aa", 0.3, 0.5)]
    assert "zh" not in model.phone_ids
    b = model.synthesize_timed([s.phone for s in segs], np.array([0.0, 0.2, 0.3]), np.array([0.2, 0.3, 0.5]))
    np.testing.assert_array_equal(model.synthesize(segs).frames, b.frames)


def test_gestures_are_a_lazy_list() -> None:
    g = Gestures(["a", "b"], np.array([0.0, 0.1, 0.3]))
    assert len(g) == 2 and g[1] == Segment("b", 0.1, 0.3) and g == [Segment("a", 0.0, 0.1), g[1]]
    assert [s.phone for s in g] == ["a", "b"] and g[-1:] == [g[1]] and g != [g[0]]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0.0, -0.1, 0.05, 0.2, 1e-7, float("nan"), float("inf"), 130.0]),
                          st.sampled_from([0.0, 0.05, 0.1, -0.01, 1e-7, float("inf")])),
                min_size=1, max_size=6))
def test_times_ok_agrees_with_times_valid(pairs: list[tuple[float, float]]) -> None:
    start = np.cumsum([a if np.isfinite(a) else a for a, _ in pairs])
    end = start + np.array([b for _, b in pairs])
    assert kernels.times_ok(start, end, 120.0, 1e-6) == times_valid(start, end, 120.0)


# --- the service's array path --------------------------------------------------------------------


def test_timed_phones_give_what_phone_specs_give(service: object) -> None:
    from lipsync.core import LipsyncService, PhoneSpec, TimedPhones, TrajectoryRequest

    assert isinstance(service, LipsyncService)
    rng = np.random.default_rng(4)
    symbols = ["pau", "dh", "ah", "m", "aa", "t", "ER0", "AY1", "s"]  # arpabet with stress marks too
    for i in range(20):
        n = int(rng.integers(1, 15))
        t = np.round(np.cumsum(rng.uniform(0.03, 0.15, size=2 * n)), 4)
        starts, ends = (t[0::2], t[1::2]) if i % 2 else (np.concatenate([[0.0], t[:n - 1]]), t[:n])
        phones = [str(rng.choice(symbols)) for _ in range(n)]
        timed = TimedPhones(phones, starts.tolist(), ends.tolist())
        fast = service.trajectories(TrajectoryRequest(phones=timed))
        slow = service.trajectories(TrajectoryRequest(
            phones=[PhoneSpec(p, float(a), float(b)) for p, a, b in zip(phones, starts, ends, strict=True)]))
        np.testing.assert_array_equal(fast.frames, slow.frames)


@pytest.mark.parametrize("phones,start,end,field", [
    (["pau", "xx", "qq"], [0.0, 0.1, 0.2], [0.1, 0.2, 0.3], "phones/1"),  # unknown symbols, all listed
    (["pau", "aa"], [0.0, 0.05], [0.1, 0.2], "phones/1/start"),  # overlap
    (["pau", "aa"], [0.0, 0.1], [0.1, 0.1], "phones/1/end"),  # zero length
    (["pau", "aa"], [0.0, float("nan")], [0.1, 0.2], "phones/1"),  # not finite
    (["pau", "aa"], [0.0, 0.1], [0.1, 500.0], "phones"),  # over max_duration
])
def test_timed_phones_faults_are_named_like_phone_specs(
    service: object, phones: list[str], start: list[float], end: list[float], field: str
) -> None:
    from lipsync.core import LipsyncService, PhoneSpec, TimedPhones, TrajectoryRequest
    from lipsync.errors import InvalidInput

    assert isinstance(service, LipsyncService)
    faults = []
    for ph in (TimedPhones(phones, start, end),
               [PhoneSpec(p, a, b) for p, a, b in zip(phones, start, end, strict=True)]):
        with pytest.raises(InvalidInput) as exc:
            service.prepare(TrajectoryRequest(phones=ph))
        faults.append([(e.field, e.reason) for e in exc.value.errors])
    assert faults[0] == faults[1] and faults[0][0][0] == field


def test_kernels_compile_without_a_writable_cache_location() -> None:
    """A read-only file system and no NUMBA_CACHE_DIR: numba has nowhere to cache, the kernels still
    compile (per process) rather than failing at import."""
    import subprocess
    import sys

    code = ("import numba.core.caching as c\n"  # no locator at all (numba's internals; renamed in 0.6x)
            "(getattr(c, 'CacheImpl', None) or c._CacheImpl)._locator_classes = []\n"
            "from lipsync.control import kernels; kernels.warm_up()\n"
            "print(kernels.times_ok.__class__.__name__, kernels.times_ok._cache.__class__.__name__)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["CPUDispatcher", "NullCache"]


def test_unknown_phone_sets_leave_no_symbol_table_behind(service: object) -> None:
    from lipsync.core import LipsyncService, TimedPhones, TrajectoryRequest
    from lipsync.errors import InvalidInput

    assert isinstance(service, LipsyncService)
    for k in range(3):
        with pytest.raises(InvalidInput):
            service.prepare(TrajectoryRequest(phones=TimedPhones(["pau"], [0.0], [0.2]),
                                              phone_set=f"nope{k}"))
    assert not [s for s in service.normaliser.symbols if s.startswith("nope")]
