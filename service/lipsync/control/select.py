"""Model selection on the training sentences only: k-fold cross-validation of the context threshold
(``min_context_count``, section 4.4 of Bailly et al. 2009), of the number of phasing iterations and the
phasing settings (section 4.3; :func:`select_training`, ``--select auto`` of ``lipsync train`` and
``lipsync clone build``) and of the default system, so that the held-out test set is used once, for
the reported figures.

    python -m lipsync.control.select --corpus corpora/jd3 [--folds 5] [--thresholds 3 5 7 10]
                                     [--iterations 4] [--json OUT.json]

Every fold trains on the other folds' utterances (the same :func:`lipsync.control.model.train` as
``lipsync clone build``: every phasing iteration kept) and is scored by
:func:`lipsync.control.evaluate.evaluate`; a system's cross-validated score is the mean over folds,
weighted by their utterance counts.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..corpus import Corpus

#: the systems the threshold and the iterations affect, and CONC (which neither affects) for scale
SYSTEMS = ("hmm", "phmm", "conc")


def folds(ids: Sequence[str], k: int) -> list[list[str]]:
    """``ids`` dealt into ``k`` folds (k >= 2, at most one per id) in the order of their SHA-256, so the
    folds are the same on every machine whatever the corpus order: a partition of ``ids``."""
    if not 2 <= k <= len(ids):
        raise ValueError(f"need 2 <= folds <= {len(ids)} utterances, got {k}")
    ranked = sorted(ids, key=lambda i: hashlib.sha256(i.encode("utf-8")).hexdigest())
    return [ranked[f::k] for f in range(k)]


def pooled(scores: Sequence[tuple[int, dict[str, Any]]]) -> dict[str, dict[str, float]]:
    """Per system, the fold reports' ``mean_correlation`` and ``mean_rmse`` averaged with the folds'
    utterance counts as weights; ``scores`` are ``(n_utterances, evaluate() report)`` pairs."""
    total: dict[str, dict[str, float]] = {}
    weight: dict[str, float] = {}
    for n, report in scores:
        for name, s in report["systems"].items():
            r, e = s.get("mean_correlation"), s.get("mean_rmse")
            if r is None or e is None or not (math.isfinite(r) and math.isfinite(e)):
                continue
            acc = total.setdefault(name, {"mean_correlation": 0.0, "mean_rmse": 0.0})
            acc["mean_correlation"] += n * r
            acc["mean_rmse"] += n * e
            weight[name] = weight.get(name, 0.0) + n
    return {name: {k: v / weight[name] for k, v in acc.items()} for name, acc in total.items()}


def cross_validate(corpus: Corpus, thresholds: Sequence[int], k: int = 5, n_iterations: int = 4,
                   progress: bool = False) -> dict[str, Any]:
    """``{"folds", "utterances", "thresholds": {m: {system: {"mean_correlation", "mean_rmse"}}},
    "best": {"system", "min_context_count", "mean_correlation"}}`` for ``corpus`` (the training
    sentences), over :data:`SYSTEMS` and every PHMM iteration (``phmm_iterK``)."""
    from .evaluate import evaluate
    from .model import TrainConfig, train

    parts = folds(corpus.ids(), k)
    out: dict[str, Any] = {"folds": k, "utterances": len(corpus), "thresholds": {}}
    for m in thresholds:
        scores = []
        for f, held in enumerate(parts):
            fit, test = corpus.split(held)
            config = TrainConfig(systems=SYSTEMS, n_iterations=n_iterations, min_context_count=m,
                                 tolerance_frames=0.0)
            if progress:
                print(f"threshold {m}, fold {f + 1}/{k}", file=sys.stderr)
            model = train(fit, config, progress=False)
            scores.append((len(test), evaluate(model, test)))
        out["thresholds"][str(m)] = pooled(scores)
    best = max(((name, m, s["mean_correlation"]) for m, systems in out["thresholds"].items()
                for name, s in systems.items() if name.startswith("phmm")), key=lambda x: x[2])
    out["best"] = {"system": best[0], "min_context_count": int(best[1]), "mean_correlation": best[2]}
    return out


#: The phasing settings ``--select auto`` compares (docs/control.md): the paper's (alignment with the
#: right-context models, three passes), and alignment with the context-independent models, with and
#: without left context, with one and three passes.
GRID: tuple[dict[str, Any], ...] = (
    {"align_with": "context", "left_context": False, "align_passes": 3},
    {"align_with": "phone", "left_context": False, "align_passes": 3},
    {"align_with": "phone", "left_context": True, "align_passes": 1},
    {"align_with": "phone", "left_context": True, "align_passes": 3},
)

#: The systems the service offers, among which the clone's default is chosen.
DEFAULT_CANDIDATES = ("phmm", "hmm", "conc", "tda")


def _better(a: dict[str, float], b: dict[str, float] | None) -> bool:
    """Is score ``a`` better than ``b``: higher mean correlation, ties (to 1e-4) to the lower RMSE."""
    if b is None:
        return True
    if abs(a["mean_correlation"] - b["mean_correlation"]) > 1e-4:
        return a["mean_correlation"] > b["mean_correlation"]
    return a["mean_rmse"] < b["mean_rmse"]


def select_training(corpus: Corpus, base: Any = None, k: int = 5, grid: Sequence[dict[str, Any]] = GRID,
                    progress: bool = False) -> dict[str, Any]:
    """``--select auto``: k-fold cross-validation on ``corpus`` (the training sentences only) of the
    phasing settings of :data:`GRID` and of the number of phasing iterations (every iteration of a fold
    is scored, ``phmm_iterK``), then of the default system among :data:`DEFAULT_CANDIDATES`.

    ``base`` is the :class:`~lipsync.control.model.TrainConfig` the settings are laid over (its
    ``n_iterations`` is the most tried). Returns ``{"folds", "utterances", "criterion", "candidates":
    [{"settings", "scores": {system: {"mean_correlation", "mean_rmse"}}}], "chosen": {"settings",
    "n_iterations", "scores"}, "default_system", "default_scores"}``. The criterion is the pooled mean
    correlation, ties to the lower mean RMSE (training sd units). TDA's fold scores are those of the
    fold's last iteration.
    """
    from dataclasses import replace

    from .evaluate import evaluate
    from .model import TrainConfig, train

    base = base if base is not None else TrainConfig()
    parts = folds(corpus.ids(), k)
    want = tuple(s for s in ("hmm", "phmm", "conc", "tda") if s in base.systems or s in ("hmm", "phmm"))
    out: dict[str, Any] = {"folds": k, "utterances": len(corpus), "criterion":
                           "pooled mean correlation over held-out folds, ties to the lower mean RMSE",
                           "candidates": []}
    best: tuple[dict[str, Any], int, dict[str, float], dict[str, dict[str, float]]] | None = None
    for g in grid:
        config = replace(base, systems=want, tolerance_frames=0.0, **g)
        scores = []
        for f, held in enumerate(parts):
            fit, test = corpus.split(held)
            if progress:
                print(f"settings {g}, fold {f + 1}/{k}", file=sys.stderr)
            model = train(fit, config, progress=False)
            scores.append((len(test), evaluate(model, test)))
        pool = pooled(scores)
        out["candidates"].append({"settings": dict(g), "scores": pool})
        for name, sc in pool.items():
            if name.startswith("phmm_iter") and (best is None or _better(sc, best[2])):
                best = (dict(g), int(name[len("phmm_iter"):]), sc, pool)
    if best is None:
        raise ValueError("no PHMM iteration could be scored")
    settings, n_iter, sc, pool = best
    out["chosen"] = {"settings": settings, "n_iterations": n_iter, "scores": sc}
    cand = {"phmm": sc, **{s: pool[s] for s in DEFAULT_CANDIDATES if s != "phmm" and s in pool}}
    winner = None
    for name, s_ in cand.items():
        if winner is None or _better(s_, cand[winner]):
            winner = name
    assert winner is not None
    out["default_system"] = winner
    out["default_scores"] = cand
    return out


def apply_selection(base: Any, selection: dict[str, Any]) -> Any:
    """``base`` (a :class:`~lipsync.control.model.TrainConfig`) with the settings and the number of
    iterations that :func:`select_training` chose; every chosen iteration runs (tolerance 0)."""
    from dataclasses import replace

    chosen = selection["chosen"]
    return replace(base, n_iterations=int(chosen["n_iterations"]), tolerance_frames=0.0,
                   **chosen["settings"])


def main(argv: Sequence[str] | None = None) -> None:
    from ..corpus import load_corpus

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--corpus", type=Path, required=True, help="the training corpus (never the test set)")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--thresholds", type=int, nargs="+", default=[3, 5, 7, 10])
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--settings", action="store_true",
                    help="cross-validate the phasing settings (GRID) and the default system at the first "
                         "threshold instead, as --select auto does")
    args = ap.parse_args(argv)
    corpus = load_corpus(args.corpus)
    if args.settings:
        from .model import TrainConfig

        base = TrainConfig(n_iterations=args.iterations, min_context_count=args.thresholds[0])
        sel = select_training(corpus, base, args.folds, progress=True)
        print(f"{args.folds}-fold cross-validation on {sel['utterances']} utterances of {args.corpus}, "
              f"min count {args.thresholds[0]}: mean r / RMSE (sd units)")
        for c in sel["candidates"]:
            cells = [f"{n} {v['mean_correlation']:.3f} / {v['mean_rmse']:.3f}"
                     for n, v in c["scores"].items()]
            print(f"{c['settings']}: " + ", ".join(cells))
        ch = sel["chosen"]
        print(f"chosen: {ch['settings']}, {ch['n_iterations']} iteration(s); default system "
              f"{sel['default_system']}")
        if args.json is not None:
            args.json.write_text(json.dumps(sel, indent=1) + "\n")
        return
    result = cross_validate(corpus, args.thresholds, args.folds, args.iterations, progress=True)
    names = sorted({n for s in result["thresholds"].values() for n in s})
    print(f"{args.folds}-fold cross-validation on {result['utterances']} utterances of {args.corpus}: "
          "mean r / RMSE")
    print("min count | " + " | ".join(names))
    for m, systems in result["thresholds"].items():
        cells = [f"{systems[n]['mean_correlation']:.3f} / {systems[n]['mean_rmse']:.3f}" if n in systems
                 else "-" for n in names]
        print(f"{m:>9} | " + " | ".join(cells))
    b = result["best"]
    print(f"best PHMM: {b['system']} at min count {b['min_context_count']} (r {b['mean_correlation']:.3f})")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
