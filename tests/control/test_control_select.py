"""Model selection by cross-validation on the training sentences (lipsync.control.select)."""

from __future__ import annotations

import pytest
from lipsync.control.select import cross_validate, folds, pooled
from lipsync.control.synthetic import make_corpus


def test_folds_partition_the_ids_whatever_their_order() -> None:
    ids = [f"u{i:03d}" for i in range(23)]
    parts = folds(ids, 5)
    flat = [i for p in parts for i in p]
    assert sorted(flat) == ids and len(set(flat)) == len(ids)  # disjoint and complete
    assert {len(p) for p in parts} <= {4, 5}
    assert folds(list(reversed(ids)), 5) == parts  # by hash, not by position
    with pytest.raises(ValueError):
        folds(ids, 1)


def test_pooled_weights_folds_by_their_utterances() -> None:
    a = {"systems": {"phmm": {"mean_correlation": 0.9, "mean_rmse": 0.2}}}
    b = {"systems": {"phmm": {"mean_correlation": 0.6, "mean_rmse": 0.5},
                     "hmm": {"mean_correlation": None, "mean_rmse": None}}}
    got = pooled([(3, a), (1, b)])
    assert got["phmm"]["mean_correlation"] == pytest.approx((3 * 0.9 + 0.6) / 4)
    assert got["phmm"]["mean_rmse"] == pytest.approx((3 * 0.2 + 0.5) / 4)
    assert "hmm" not in got  # a fold without a score adds nothing


def test_cross_validation_never_scores_an_utterance_it_trained_on(monkeypatch: pytest.MonkeyPatch) -> None:
    corpus = make_corpus(12, seed=3)
    seen: list[tuple[set[str], set[str]]] = []
    import lipsync.control.model as model_mod

    real = model_mod.train

    def spy(fit, config, progress=True):  # type: ignore[no-untyped-def]
        seen.append((set(fit.ids()), set()))
        return real(fit, config, progress=False)

    monkeypatch.setattr(model_mod, "train", spy)
    out = cross_validate(corpus, [1, 50], k=3, n_iterations=2)
    assert len(seen) == 6  # 2 thresholds x 3 folds
    for (fit, _), held in zip(seen, folds(corpus.ids(), 3) * 2, strict=True):
        assert fit.isdisjoint(held) and fit | set(held) == set(corpus.ids())
    assert set(out["thresholds"]) == {"1", "50"}
    for systems in out["thresholds"].values():
        assert {"hmm", "phmm", "phmm_iter1", "conc"} <= set(systems)
        assert all(-1.0 <= s["mean_correlation"] <= 1.0 and s["mean_rmse"] > 0 for s in systems.values())
    assert out["best"]["system"].startswith("phmm") and out["best"]["min_context_count"] in (1, 50)


def test_select_training_picks_the_best_cross_validated_settings_and_default(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from lipsync.control.model import TrainConfig
    from lipsync.control.select import apply_selection, select_training

    corpus = make_corpus(18, -0.06, seed=3)
    seen: list[set[str]] = []
    import lipsync.control.model as model_mod

    real = model_mod.train

    def spy(fit, config, progress=True):  # type: ignore[no-untyped-def]
        seen.append(set(fit.ids()))
        return real(fit, config, progress=False)

    monkeypatch.setattr(model_mod, "train", spy)
    grid = ({"align_with": "context", "left_context": False, "align_passes": 1},
            {"align_with": "phone", "left_context": True, "align_passes": 1})
    base = TrainConfig(systems=("hmm", "phmm", "conc"), n_iterations=2, min_context_count=3)
    sel = select_training(corpus, base, k=3, grid=grid)
    assert len(seen) == 6
    for fit, held in zip(seen, folds(corpus.ids(), 3) * 2, strict=True):
        assert fit.isdisjoint(held)
    scores = [(c["settings"], int(n[9:]), s) for c in sel["candidates"] for n, s in c["scores"].items()
              if n.startswith("phmm_iter")]
    assert len(scores) == 4  # 2 settings x 2 iterations
    top = max(s["mean_correlation"] for _, _, s in scores)
    ch = sel["chosen"]
    assert ch["scores"]["mean_correlation"] == pytest.approx(top, abs=1e-4)
    assert ch["settings"] in [dict(g) for g in grid] and ch["n_iterations"] in (1, 2)
    d = sel["default_scores"]
    assert set(d) == {"phmm", "hmm", "conc"} and d["phmm"] == ch["scores"]
    assert d[sel["default_system"]]["mean_correlation"] == pytest.approx(
        max(v["mean_correlation"] for v in d.values()), abs=1e-4)
    cfg = apply_selection(base, sel)
    assert cfg.n_iterations == ch["n_iterations"] and cfg.align_with == ch["settings"]["align_with"]
    assert cfg.tolerance_frames == 0.0 and cfg.min_context_count == 3
