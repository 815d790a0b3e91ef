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


def _scaled(corpus, factor: float):  # type: ignore[no-untyped-def]
    """``corpus`` with its first parameter multiplied by ``factor`` (another unit)."""
    for u in corpus.utterances:
        u.frames = np.asarray(u.frames, dtype=np.float64).copy()
        u.frames[:, 0] *= factor
    corpus.units = {**corpus.units, corpus.parameters[0]: "um"}
    return corpus


def test_rmse_is_averaged_in_training_sd_units_and_kept_raw_per_parameter() -> None:
    """A parameter given in a unit 1000 times smaller must not dominate the mean RMSE."""
    config = TrainConfig(systems=("hmm", "phmm"), n_iterations=1)
    plain = evaluate(train(make_corpus(30, 0.04, seed=0), config, progress=False),
                     make_corpus(4, 0.04, seed=3))
    big = evaluate(train(_scaled(make_corpus(30, 0.04, seed=0), 1000.0), config, progress=False),
                   _scaled(make_corpus(4, 0.04, seed=3), 1000.0))
    for name in ("hmm", "phmm"):
        a, b = plain["systems"][name], big["systems"][name]
        assert np.isclose(a["mean_rmse"], b["mean_rmse"], rtol=1e-3)
        p0 = b["parameters"]["jaw1"]
        assert np.isclose(p0["rmse_mean"], 1000 * a["parameters"]["jaw1"]["rmse_mean"], rtol=1e-3)
        assert p0["unit"] == "um" and b["parameters"]["lips1"]["unit"] == "a.u."
        per = [v["rmse_sd_units_mean"] for v in b["parameters"].values()]
        assert np.isclose(b["mean_rmse"], np.mean(per))
        assert np.isclose(p0["rmse_sd_units_mean"], p0["rmse_mean"] / big["training_sd"]["jaw1"], rtol=1e-5)
    assert "standard deviations" in big["units"]["mean_rmse"] and "unit" in big["units"]["rmse_mean"]


def test_movement_landmarks_find_the_gestural_boundaries() -> None:
    """On a synthetic corpus the 50 % crossings sit at the true (lagged) gestural boundaries."""
    from lipsync.control.evaluate import movement_landmarks, phone_targets
    from lipsync.control.model import complete_segments, model_phones

    lag = 0.06
    model = train(make_corpus(60, lag, seed=0), TrainConfig(systems=("hmm", "phmm"), n_iterations=2),
                  progress=False)
    err, acoustic = [], []
    for u in make_corpus(6, lag, seed=4).utterances:
        phones, bounds = complete_segments(u.segments)
        k, t = movement_landmarks(model_phones(phones), bounds, u.frames, model.frame_rate,
                                  phone_targets(model), model.phone_ids, model.scale)
        assert len(k) > 0.5 * (len(phones) - 1)
        truth = np.array([g.start for g in u.gestures])
        err.extend(np.abs(t - truth[k]))
        acoustic.extend(np.abs(bounds[k] - truth[k]))
    assert np.median(err) < 0.01 and np.mean(acoustic) > 0.05
    rep = evaluate(model, make_corpus(6, lag, seed=4))
    lm = rep["landmarks"]
    assert lm["phmm_mae_ms"] < 0.5 * lm["acoustic_mae_ms"]
