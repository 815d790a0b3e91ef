"""PHMM on a synthetic corpus with a known lag, and the ControlModel contract."""

from __future__ import annotations

import numpy as np
import pytest
from lipsync.clone import Clone, load_clone, save_clone
from lipsync.control import ControlModel, TrainConfig, train
from lipsync.control.baseline import mean_correlation
from lipsync.control.mlpg import mlpg
from lipsync.control.phmm import shift_boundaries
from lipsync.control.synthetic import make_corpus
from lipsync.errors import InvalidInput
from lipsync.segments import Segment

LAG = 0.06  # three frames at 50 Hz


@pytest.fixture(scope="module")
def corpora():  # type: ignore[no-untyped-def]
    return make_corpus(100, LAG, seed=0), make_corpus(15, LAG, seed=1)


@pytest.fixture(scope="module")
def model(corpora) -> ControlModel:  # type: ignore[no-untyped-def]
    return train(corpora[0], TrainConfig(), progress=False)


def _scores(model: ControlModel, corpus, system: str) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    corr, rmse = [], []
    for u in corpus.utterances:
        y = model.synthesize(u.segments, system).frames
        n = min(len(y), len(u.frames))
        corr.append(mean_correlation(y[:n], u.frames[:n]))
        rmse.append(float(np.sqrt(((y[:n] - u.frames[:n]) ** 2).mean())))
    return float(np.mean(corr)), float(np.mean(rmse))


def test_phmm_recovers_the_lag_within_a_frame(model: ControlModel, corpora) -> None:  # type: ignore[no-untyped-def]
    train_c = corpora[0]
    lags = []
    for u in train_c.utterances:
        phones = [s.phone for s in u.segments]
        ids = model.model_ids(phones)
        lags.extend(model.lags[-1][ids[:-1]])
    assert abs(np.mean(lags) - LAG) < 1.0 / train_c.frame_rate
    assert model.n_phmm_iterations >= 1


def test_phmm_gestures_match_the_true_ones(model: ControlModel, corpora) -> None:  # type: ignore[no-untyped-def]
    err_phmm, err_acoustic = [], []
    for u in corpora[1].utterances:
        g = model.synthesize(u.segments, "phmm").gestures
        assert [s.phone for s in g] == [s.phone for s in u.segments]
        truth = np.array([s.end for s in u.gestures[:-1]])
        err_phmm.extend(np.abs(np.array([s.end for s in g[:-1]]) - truth))
        err_acoustic.extend(np.abs(np.array([s.end for s in u.segments[:-1]]) - truth))
    assert np.mean(err_phmm) < 1.0 / corpora[1].frame_rate
    assert np.mean(err_phmm) < 0.5 * np.mean(err_acoustic)


def test_phmm_beats_hmm_and_the_others(model: ControlModel, corpora) -> None:  # type: ignore[no-untyped-def]
    test_c = corpora[1]
    c_phmm, r_phmm = _scores(model, test_c, "phmm")
    for other in ("hmm", "conc", "baseline"):
        c, r = _scores(model, test_c, other)
        assert c_phmm > c and r_phmm < r, other


def test_synthesis_contract(model: ControlModel) -> None:
    segs = [Segment("pau", 0.0, 0.3), Segment("m", 0.3, 0.38), Segment("aa", 0.38, 0.55),
            Segment("pau", 0.55, 0.901)]
    for system in model.systems:
        s = model.synthesize(segs, system)
        assert s.frames.shape == (round(0.901 * 50), 6), system
        assert np.isfinite(s.frames).all()
        assert s.gestures[0].start == 0.0 and s.gestures[-1].end == pytest.approx(0.901)
        if system in ("hmm", "conc", "baseline"):
            assert s.gestures == segs
    g = model.synthesize(segs, "phmm").gestures
    assert all(b.start == a.end for a, b in zip(g, g[1:], strict=False))
    assert min(x.duration for x in g) >= 0.03 - 1e-9
    with pytest.raises(InvalidInput):
        model.synthesize(segs, "nope")
    with pytest.raises(InvalidInput):
        model.synthesize([Segment("m", 0.2, 0.1)])


def test_unseen_phone_and_leading_gap_do_not_crash(model: ControlModel) -> None:
    segs = [Segment("zh", 0.1, 0.2), Segment("oy", 0.2, 0.35), Segment("xyz", 0.35, 0.5)]
    for system in model.systems:
        s = model.synthesize(segs, system)
        assert s.frames.shape == (25, 6) and np.isfinite(s.frames).all()
        assert s.gestures[0].phone == "pau"  # the leading gap became a pause


def test_frame_statistics_feed_mlpg(model: ControlModel, corpora) -> None:  # type: ignore[no-untyped-def]
    segs = corpora[1].utterances[0].segments
    mean, prec, _ = model.frame_statistics(segs, "phmm")
    assert mean.shape == prec.shape == (round(segs[-1].end * 50), 18)
    np.testing.assert_allclose(mlpg(mean, prec), model.synthesize(segs, "phmm").frames)


def test_conc_leaves_out_the_utterance_itself(model: ControlModel, corpora) -> None:  # type: ignore[no-untyped-def]
    u = corpora[0].utterances[3]
    y = model.synthesize(u.segments, "conc").frames
    # its own units would copy the recording almost exactly
    assert np.sqrt(((y - u.frames[: len(y)]) ** 2).mean()) > 0.05


def test_bundle_round_trip(model: ControlModel, corpora, tmp_path) -> None:  # type: ignore[no-untyped-def]
    c = corpora[0]
    meta = {"name": "syn", "frame_rate": c.frame_rate, "parameters": c.parameters, "units": c.units,
            "phone_set": c.phone_set}
    save_clone(tmp_path / "clone", Clone(meta=meta, control=model))
    loaded = load_clone(tmp_path / "clone").control
    assert loaded.systems == model.systems
    segs = corpora[1].utterances[1].segments
    for system in model.systems:
        np.testing.assert_allclose(loaded.synthesize(segs, system).frames,
                                   model.synthesize(segs, system).frames)


def test_shift_boundaries_keeps_30_ms() -> None:
    b = np.array([0.0, 0.1, 0.14, 0.18, 0.5])
    g = shift_boundaries(b, np.array([0.0, -0.05, 0.0]), 0.03)
    np.testing.assert_allclose(g, [0.0, 0.1, 0.13, 0.18, 0.5])
    g = shift_boundaries(b, np.array([0.2, 0.2, 0.2]), 0.03)
    assert g[0] == 0.0 and g[-1] == 0.5 and (np.diff(g) >= 0.03 - 1e-12).all()


def _mean_lag(model: ControlModel, corpus, k: int = -1) -> float:  # type: ignore[no-untyped-def]
    """Mean lag (s) over the interior boundaries of ``corpus`` under the lags of iteration ``k``."""
    lags = [model.lags[k][model.model_ids([s.phone for s in u.segments])[:-1]] for u in corpus.utterances]
    return float(np.mean(np.concatenate(lags)))


@pytest.fixture(scope="module")
def early() -> object:
    """A corpus whose gestures lead the acoustic boundaries by 60 ms (three frames)."""
    return make_corpus(100, -LAG, seed=0)


def test_training_recovers_a_negative_lag_within_a_frame(early) -> None:  # type: ignore[no-untyped-def]
    model = train(early, TrainConfig(systems=("hmm", "phmm")), progress=False)
    assert abs(_mean_lag(model, early) + LAG) < 1.0 / early.frame_rate
    assert model.n_phmm_iterations >= 2


def test_stopping_rule_measures_the_change_of_the_lags(early) -> None:  # type: ignore[no-untyped-def]
    """Iteration 1's change is the lag itself (under a frame here): the loop must not stop there."""
    config = TrainConfig(systems=("hmm", "phmm"), n_iterations=4, tolerance_frames=1.0)
    model = train(early, config, progress=False)
    change = model.report["lag_change_s"]
    assert model.n_phmm_iterations >= 2
    assert change[-1] < 1.0 / early.frame_rate or model.n_phmm_iterations == 4
    assert all(c >= 0 for c in change) and len(change) == model.n_phmm_iterations
    # it stops once the lags settle: a loose tolerance stops early, a tight one runs on
    tight = train(early, TrainConfig(systems=("hmm", "phmm"), n_iterations=4, tolerance_frames=0.0),
                  progress=False)
    assert tight.n_phmm_iterations == 4


def test_no_late_drift_where_the_truth_is_zero() -> None:
    corpus = make_corpus(100, 0.0, seed=0)
    model = train(corpus, TrainConfig(systems=("hmm", "phmm"), tolerance_frames=0.0), progress=False)
    drift = [_mean_lag(model, corpus, k) for k in range(1, model.n_phmm_iterations + 1)]
    assert max(abs(d) for d in drift) < 0.005, drift  # the paper's alignment: +8.5 ... +22.8 ms


def test_left_context_models_and_their_back_off(corpora) -> None:  # type: ignore[no-untyped-def]
    model = train(corpora[0], TrainConfig(systems=("hmm", "phmm"), n_iterations=1, left_context=True),
                  progress=False)
    left = [c for c in model.contexts if "-" in c]
    assert any("+" in c for c in left) and any("+" not in c for c in left)  # l-p+q and l-p models
    # every phone triple's table entry is the Python back-off's choice
    table = model._context_table()
    P = len(model.phones)
    rng = np.random.default_rng(0)
    for _ in range(300):
        a, b, c = (int(x) for x in rng.integers(0, P, 3))
        pa, pb, pc = model.phones[a], model.phones[b], model.phones[c]
        assert table[a, b, c] == model._model_id(pa, pb, pc)
    # a triphone model is preferred where it exists
    tri = next(c for c in model.contexts if "-" in c and "+" in c)
    a, rest = tri.split("-", 1)
    b, c = rest.split("+", 1)
    assert model._model_id(a, b, c) == model.context_ids[tri]
    # the compiled path (3D table) gives the Python path's trajectories and gestures
    for u in corpora[1].utterances[:5]:
        ph = [s.phone for s in u.segments]
        fast = model.synthesize_timed(ph, np.array([s.start for s in u.segments]),
                                      np.array([s.end for s in u.segments]), "phmm")
        slow = model.synthesize(u.segments, "phmm")
        np.testing.assert_allclose(fast.frames, slow.frames, atol=1e-9)
        assert list(fast.gestures) == list(slow.gestures)
