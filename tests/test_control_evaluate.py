"""Evaluation metrics and report shape."""

from __future__ import annotations

import numpy as np
from lipsync.control import TrainConfig, train
from lipsync.control.evaluate import correlation_rmse, evaluate, format_table
from lipsync.control.synthetic import make_corpus


def test_correlation_rmse_against_numpy() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3))
    b = np.concatenate([a, a[:2]]) + rng.normal(scale=0.5, size=(52, 3))  # longer: common length used
    corr, rmse = correlation_rmse(a, b)
    for d in range(3):
        assert np.isclose(corr[d], np.corrcoef(a[:, d], b[:50, d])[0, 1])
        assert np.isclose(rmse[d], np.sqrt(np.mean((a[:, d] - b[:50, d]) ** 2)))
    c, _ = correlation_rmse(np.ones((10, 1)), rng.normal(size=(10, 1)))
    assert np.isnan(c[0])


def test_report_shape_and_perfect_prediction() -> None:
    corpus = make_corpus(30, 0.04, seed=0)
    model = train(corpus, TrainConfig(systems=("hmm", "phmm", "baseline"), n_iterations=2), progress=False)
    test = make_corpus(4, 0.04, seed=3)
    rep = evaluate(model, test)
    assert set(rep["systems"]) == set(model.systems)
    for s in rep["systems"].values():
        assert set(s["parameters"]) == set(corpus.parameters)
        per = [p["correlation_mean"] for p in s["parameters"].values()]
        assert np.isclose(s["mean_correlation"], np.mean(per))
    assert rep["boundaries"]["acoustic_mae_ms"] > rep["boundaries"]["phmm_mae_ms"]
    assert "acoustic" in format_table(rep)
    # a test corpus whose frames are the model's own predictions scores correlation 1, RMSE 0
    for u in test.utterances:
        u.frames = model.synthesize(u.segments, "hmm").frames
    hmm = evaluate(model, test, ["hmm"])["systems"]["hmm"]
    assert np.isclose(hmm["mean_correlation"], 1.0) and np.isclose(hmm["mean_rmse"], 0.0, atol=1e-9)
