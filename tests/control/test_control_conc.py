"""CONC and TDA (lipsync.control.conc, lipsync.control.tda): timing of the units and of their warping,
and the candidate pruning of the selection. Frame ``t`` is at time ``t / frame_rate`` throughout."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lipsync.control import ControlModel, TrainConfig, train
from lipsync.control.conc import UnitDictionary, Weights, build_units, render, select
from lipsync.control.model import complete_segments
from lipsync.control.synthetic import make_corpus
from lipsync.control.tda import prediction_cost

FR = 50.0


def _ramp_units() -> tuple[UnitDictionary, np.ndarray]:
    """One utterance of phones 0, 1, 2 with boundaries at frames 0, 10, 20, 30 over a store of 31 frames
    whose value is the frame index (frame 30 is the end time): units (0,1) and (1,2)."""
    store = np.arange(31, dtype=np.float64)[:, None]
    d = build_units(store, np.array([0, 31]), [np.array([0.0, 10.0, 20.0, 30.0])], [np.array([0, 1, 2])],
                    np.array([5]), np.ones(1))
    return d, store


def test_units_sample_the_join_features_at_the_true_mid_points() -> None:
    store = np.arange(31, dtype=np.float64)[:, None]
    d = build_units(store, np.array([0, 31]), [np.array([0.0, 3.2, 7.0, 30.0])], [np.array([0, 1, 2])],
                    np.array([5]), np.full(1, 2.0))
    np.testing.assert_allclose(d.join, [3.2, 7.0])
    np.testing.assert_allclose(d.left[:, 0], [1.6 / 2, 5.1 / 2])  # mid-points 1.6 and 5.1, scale 2
    np.testing.assert_allclose(d.right[:, 0], [5.1 / 2, 18.5 / 2])


def test_render_stretches_a_ramp_without_a_half_frame_offset() -> None:
    d, store = _ramp_units()
    # twice as slow: target frame t (time t/fr) maps to source position t/2 exactly
    y = render(d, store, np.array([0, 1]), np.array([0.0, 20.0, 40.0, 60.0]), 61)
    np.testing.assert_allclose(y[:, 0], np.arange(61) / 2.0, atol=1e-12)
    # identity warp reproduces the store
    y = render(d, store, np.array([0, 1]), np.array([0.0, 10.0, 20.0, 30.0]), 31)
    np.testing.assert_allclose(y, store, atol=1e-12)


def test_prediction_cost_measures_the_unit_where_render_puts_it() -> None:
    d, store = _ramp_units()
    bounds = np.array([0.0, 20.0, 40.0, 60.0])
    exact = (np.arange(61) / 2.0)[:, None]
    for prediction, want in ((exact, 0.0), (exact + 0.5, 0.25)):  # mean of (0.5)^2 / D, D = 1
        cost = prediction_cost(d, store, prediction, bounds, np.ones(1))
        for j in (0, 1):
            np.testing.assert_allclose(cost(j, np.array([j])), [want], atol=1e-12)


def test_tda_prunes_candidates_on_the_prediction_distance() -> None:
    """120 exact candidates of one diphone, equal but for their distance to the prediction: the kept 40
    must be the 40 nearest, so the nearest (the last unit) wins."""
    n = 120
    values = np.linspace(0.0, 1.0, n)
    store = np.repeat(values, 10)[:, None]  # utterance u: 10 frames of values[u]
    lo = np.arange(n + 1) * 10
    d = build_units(store, lo, [np.array([0.0, 5.0, 10.0])] * n, [np.array([0, 1])] * n,
                    np.arange(n), np.ones(1))
    bounds = np.array([0.0, 5.0, 10.0])
    prediction = np.full((10, 1), values[-1])
    extra = prediction_cost(d, store, prediction, bounds, np.ones(1))
    units = select(d, np.array([0, 1]), bounds, extra=extra, use_phonetic=False, weights=Weights(extra=4.0))
    assert units.tolist() == [n - 1]


@pytest.fixture(scope="module")
def trained() -> tuple[ControlModel, object]:
    corpus = make_corpus(40, 0.06, seed=0)
    return train(corpus, TrainConfig(systems=("conc", "tda"), n_iterations=1), progress=False), corpus


def _own_units(d: UnitDictionary, lo: int) -> np.ndarray:
    return np.flatnonzero(d.lo == lo)


def test_conc_resynthesizes_a_training_utterance_from_its_own_units(trained) -> None:  # type: ignore[no-untyped-def]
    model, corpus = trained
    assert model.conc is not None and model._store64 is not None
    lens = [len(u.frames) for u in corpus.utterances]
    for u in (3, 17):
        utt = corpus.utterances[u]
        lo = int(np.sum(lens[:u]))
        _, bounds = complete_segments(utt.segments)
        fb = bounds * model.frame_rate
        units = _own_units(model.conc, lo)
        assert len(units) == len(bounds) - 2
        # units cut at the acoustic times, not at frames rounded from them
        np.testing.assert_allclose(model.conc.start[units] - lo, fb[:-2], atol=1e-9)
        np.testing.assert_allclose(model.conc.end[units] - lo, fb[2:], atol=1e-9)
        T = int(math.floor(bounds[-1] * model.frame_rate + 0.5))
        y = render(model.conc, model._store64, units, fb, T)
        np.testing.assert_allclose(y, model._store64[lo:lo + T], atol=1e-9)
        np.testing.assert_allclose(y, np.asarray(utt.frames)[:T], atol=1e-5)  # the store is float32


def test_tda_units_are_cut_at_the_phasing_boundaries(trained) -> None:  # type: ignore[no-untyped-def]
    """TDA's dictionary is cut where synthesis puts its targets: the acoustic boundaries shifted by the
    lags (PHMM's gestural boundaries), not at a forced alignment's."""
    model, corpus = trained
    assert model.tda is not None and model._store64 is not None
    lens = [len(u.frames) for u in corpus.utterances]
    u = 5
    lo = int(np.sum(lens[:u]))
    phones, bounds = complete_segments(corpus.utterances[u].segments)
    units = _own_units(model.tda, lo)
    gb = np.concatenate([model.tda.start[units[:1]], model.tda.join[units], model.tda.end[units[-1:]]]) - lo
    _, phasing = model.gestural_boundaries(phones, bounds, "phmm")
    assert np.abs(phasing - bounds).max() > 0.01  # the lags moved them
    np.testing.assert_allclose(gb, phasing * model.frame_rate, atol=1e-9)
    assert (np.diff(gb) > 0).all()
    T = int(math.floor(bounds[-1] * model.frame_rate + 0.5))
    np.testing.assert_allclose(render(model.tda, model._store64, units, gb, T), model._store64[lo:lo + T],
                               atol=1e-9)
