"""PHMM's phasing on synthetic corpora with a known lag: the lag each alignment setting learns (the
late drift), and how the systems compare on deterministic and on variable tokens.

    python3 benchmarks/control_phasing.py [--utterances 150] [--test 30] [--part drift|systems|all]

Part ``drift``: for true lags of -60, 0 and +60 ms (``make_corpus``), the mean learnt lag after each of
4 phasing iterations (tolerance 0) for each alignment setting; ``error`` is learnt - true after the
last. Part ``systems``: train on ``--utterances`` and test on ``--test`` held-out utterances of a
deterministic corpus (two recordings of a phone string are identical) and a variable one
(``lipsync.control.synthetic.VARIABLE``: 20 ms boundary jitter, speaking rate, token targets, smooth
noise), for the paper's alignment setting, the default one and the default with left context
(``+left``): mean r and mean RMSE (training sd
units) per system, and the mean absolute error of the gestural boundaries against the true ones and
against the movement landmarks. Every corpus is seeded: the figures repeat. Runs on older checkouts
too (settings they lack are dropped, the variable corpus is skipped), to measure a change.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import time
from typing import Any

import numpy as np
from lipsync.control import TrainConfig, train
from lipsync.control.evaluate import evaluate
from lipsync.control.synthetic import make_corpus

SETTINGS: dict[str, dict[str, Any]] = {
    "paper: right context, align with it, 3 passes": {"align_with": "context", "left_context": False,
                                                      "align_passes": 3},
    "right context, align with it, 1 pass": {"align_with": "context", "left_context": False,
                                             "align_passes": 1},
    "left+right context, align with it, 3 passes": {"align_with": "context", "left_context": True,
                                                    "align_passes": 3},
    "default: right context, align with phones, 3 passes": {"align_with": "phone", "left_context": False,
                                                            "align_passes": 3},
    "left+right context, align with phones, 1 pass": {"align_with": "phone", "left_context": True,
                                                      "align_passes": 1},
    "left+right context, align with phones, 3 passes": {"align_with": "phone", "left_context": True,
                                                        "align_passes": 3},
}
SYSTEMS = ("hmm", "phmm", "conc", "tda")


def config(**kw: Any) -> TrainConfig:
    """A TrainConfig with the options this checkout knows (an older one lacks some)."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    return TrainConfig(**{k: v for k, v in kw.items() if k in known})


def mean_lag(model: Any, corpus: Any, k: int) -> float:
    lags = [model.lags[k][model.model_ids([s.phone for s in u.segments])[:-1]] for u in corpus.utterances]
    return float(np.mean(np.concatenate(lags)))


def drift(n: int) -> None:
    print(f"learnt mean lag (ms) after iterations 1..4, {n} utterances, min count 10; error = last - true")
    for true in (-0.06, 0.0, 0.06):
        corpus = make_corpus(n, true, seed=0)
        for name, s in SETTINGS.items():
            t0 = time.perf_counter()
            m = train(corpus, config(systems=("hmm", "phmm"), n_iterations=4, tolerance_frames=0.0, **s),
                      progress=False)
            lags = [1000 * mean_lag(m, corpus, k) for k in range(1, m.n_phmm_iterations + 1)]
            print(f"  true {1000 * true:+4.0f}  {name:<58} {' '.join(f'{x:+6.1f}' for x in lags)}"
                  f"  error {lags[-1] - 1000 * true:+6.1f}  ({time.perf_counter() - t0:.1f} s)")


def systems(n: int, n_test: int) -> None:
    variable: dict[str, Any] | None = None
    try:
        from lipsync.control.synthetic import VARIABLE

        if "jitter_s" in inspect.signature(make_corpus).parameters:
            variable = dict(VARIABLE)
    except ImportError:
        pass
    kinds = [("deterministic", {})] + ([("variable", variable)] if variable is not None else [])
    chosen = [k for k in SETTINGS
              if k.startswith(("paper", "default", "left+right context, align with phones, 3"))]
    for kind, extra in kinds:
        for lag in (-0.06, 0.06):
            tr = make_corpus(n, lag, seed=0, **extra)
            te = make_corpus(n_test, lag, seed=1, **extra)
            for name in chosen:
                t0 = time.perf_counter()
                cfg = config(n_iterations=4, tolerance_frames=0.0, min_context_count=5,
                             systems=("hmm", "phmm", "conc", "tda"), **SETTINGS[name])
                m = train(tr, cfg, progress=False)
                rep = evaluate(m, te, list(SYSTEMS))
                sc = rep["systems"]
                cells = "  ".join(f"{s} {sc[s]['mean_correlation']:.3f}/{sc[s]['mean_rmse']:.3f}"
                                  for s in SYSTEMS)
                b = rep.get("boundaries") or {}
                lm = rep.get("landmarks") or {}
                bd = f"true: acoustic {b.get('acoustic_mae_ms', float('nan')):.1f} phmm " \
                     f"{b.get('phmm_mae_ms', float('nan')):.1f}"
                if lm:
                    bd += f"; landmarks: acoustic {lm['acoustic_mae_ms']:.1f} phmm {lm['phmm_mae_ms']:.1f}"
                short = name.split(":")[0] if ":" in name else "+left"
                print(f"{kind:<13} lag {1000 * lag:+4.0f}  {short:<8} r/RMSE(sd): {cells}")
                print(f"{'':<13} {'':<8}  {'':<8} boundary MAE ms ({bd}); lag "
                      f"{1000 * mean_lag(m, tr, -1):+.1f} ms; {time.perf_counter() - t0:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--utterances", type=int, default=150)
    ap.add_argument("--test", type=int, default=30)
    ap.add_argument("--part", choices=("drift", "systems", "all"), default="all")
    args = ap.parse_args()
    if args.part in ("drift", "all"):
        drift(args.utterances)
    if args.part in ("systems", "all"):
        systems(args.utterances, args.test)


if __name__ == "__main__":
    main()
