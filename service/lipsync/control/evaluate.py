"""Objective evaluation (Bailly et al. 2009, sec. 4.4, figure 9): per system and parameter, the mean and
standard deviation over test utterances of the Pearson correlation and of the RMSE between original and
predicted trajectories; and, where reference gestural boundaries exist, the mean absolute error of
PHMM's predicted gestural boundaries and of the acoustic ones against them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from ..corpus import Corpus
    from .model import ControlModel

FloatArray = NDArray[np.float64]


def correlation_rmse(pred: FloatArray, ref: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per-parameter Pearson correlation and RMSE (D,), (D,) of ``pred`` vs ``ref`` (T, D) (the shorter
    length is used); a constant column has correlation NaN."""
    n = min(len(pred), len(ref))
    p = pred[:n] - pred[:n].mean(0)
    r = ref[:n] - ref[:n].mean(0)
    den = np.sqrt((p * p).sum(0) * (r * r).sum(0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.where(den > 1e-12, (p * r).sum(0) / np.where(den > 1e-12, den, 1.0), np.nan)
    rmse = np.sqrt(((pred[:n] - ref[:n]) ** 2).mean(0))
    return corr, rmse


def _interior(segs: Sequence[Any]) -> FloatArray:
    return np.array([s.end for s in segs[:-1]], dtype=np.float64)


def check_match(model: ControlModel, corpus: Corpus) -> None:
    """Refuse a test corpus the model cannot be compared with: another frame rate (a 100 Hz copy of
    the test set scored r 0.04 against a 50 Hz model) or other parameters, or another order of them
    (columns are compared by position). Raises :class:`~lipsync.errors.InvalidInput` naming
    ``corpus.json``'s fields."""
    from ..errors import FieldError, InvalidInput

    errors = []
    if not np.isclose(float(corpus.frame_rate), float(model.frame_rate), rtol=1e-9, atol=0.0):
        errors.append(FieldError("corpus.json/frame_rate", f"{corpus.frame_rate:g} Hz, but the model's "
                                                           f"frames are at {model.frame_rate:g} Hz"))
    if list(corpus.parameters) != list(model.parameters):
        errors.append(FieldError("corpus.json/parameters", f"{list(corpus.parameters)}, but the model "
                                                           f"predicts {list(model.parameters)}"))
    if errors:
        where = f" at {corpus.path}" if corpus.path is not None else ""
        raise InvalidInput(f"the test corpus{where} does not match the model", errors)


def evaluate(model: ControlModel, corpus: Corpus, systems: Sequence[str] | None = None,
             progress: bool = False) -> dict[str, Any]:
    """The evaluation report (JSON-ready): ``{"utterances", "systems": {name: {"mean_correlation",
    "mean_rmse", "parameters": {p: {"correlation_mean", "correlation_sd", "rmse_mean", "rmse_sd"}}}},
    "boundaries": {...}}``. ``boundaries`` is empty unless the corpus has reference gestures; then it
    gives ``acoustic_mae_ms`` and ``<system>_mae_ms`` for every PHMM system, over the interior
    boundaries of utterances whose reference has the same phones. A corpus at another frame rate or
    with other parameters raises :class:`~lipsync.errors.InvalidInput` (:func:`check_match`)."""
    from tqdm import tqdm

    check_match(model, corpus)
    names = list(systems) if systems is not None else model.systems
    D = len(model.parameters)
    corr = {s: np.full((len(corpus.utterances), D), np.nan) for s in names}
    rmse = {s: np.full((len(corpus.utterances), D), np.nan) for s in names}
    gest_err: dict[str, list[FloatArray]] = {s: [] for s in names if s.startswith("phmm")}
    acoustic_err: list[FloatArray] = []
    for i, u in enumerate(tqdm(corpus.utterances, disable=not progress, desc="evaluate", unit="utt")):
        ref = np.asarray(u.frames, dtype=np.float64)
        truth = None
        if u.gestures is not None and [g.phone for g in u.gestures] == [s.phone for s in u.segments]:
            truth = _interior(u.gestures)
            acoustic_err.append(np.abs(_interior(u.segments) - truth))
        for s in names:
            syn = model.synthesize(u.segments, s)
            corr[s][i], rmse[s][i] = correlation_rmse(syn.frames, ref)
            if truth is not None and s in gest_err:
                if len(syn.gestures) == len(u.gestures or []):
                    gest_err[s].append(np.abs(_interior(syn.gestures) - truth))
    out_systems: dict[str, Any] = {}
    for s in names:
        params = {}
        for d, p in enumerate(model.parameters):
            c, r = corr[s][:, d], rmse[s][:, d]
            params[p] = {"correlation_mean": _f(np.nanmean(c)), "correlation_sd": _f(np.nanstd(c)),
                         "rmse_mean": _f(np.nanmean(r)), "rmse_sd": _f(np.nanstd(r))}
        cm = [v["correlation_mean"] for v in params.values() if v["correlation_mean"] is not None]
        rm = [v["rmse_mean"] for v in params.values() if v["rmse_mean"] is not None]
        out_systems[s] = {"mean_correlation": _f(np.mean(cm) if cm else np.nan),
                          "mean_rmse": _f(np.mean(rm) if rm else np.nan), "parameters": params}
    boundaries: dict[str, Any] = {}
    if acoustic_err:
        boundaries["utterances"] = len(acoustic_err)
        boundaries["boundaries"] = int(sum(len(e) for e in acoustic_err))
        boundaries["acoustic_mae_ms"] = _f(1000 * np.mean(np.concatenate(acoustic_err)))
        for s, errs in gest_err.items():
            if errs:
                boundaries[f"{s}_mae_ms"] = _f(1000 * np.mean(np.concatenate(errs)))
    return {"utterances": len(corpus.utterances), "frame_rate": model.frame_rate,
            "systems": out_systems, "boundaries": boundaries}


def _f(x: Any) -> float | None:
    v = float(x)
    return None if not np.isfinite(v) else round(v, 6)


def format_table(report: dict[str, Any]) -> str:
    """A plain-text table: one row per system (mean correlation, mean RMSE, then per-parameter
    correlation), followed by the boundary errors."""
    systems = report["systems"]
    if not systems:
        return "(no systems)"
    params = list(next(iter(systems.values()))["parameters"])
    head = f"{'system':<12} {'corr':>7} {'rmse':>9} " + " ".join(f"{p[:8]:>8}" for p in params)
    lines = [head, "-" * len(head)]

    def num(v: float | None, fmt: str) -> str:
        return format(v, fmt) if v is not None else "n/a"

    for name, s in systems.items():
        cells = " ".join(f"{num(s['parameters'][p]['correlation_mean'], '8.3f'):>8}" for p in params)
        lines.append(f"{name:<12} {num(s['mean_correlation'], '7.3f'):>7} {num(s['mean_rmse'], '9.4f'):>9} "
                     f"{cells}")
    b = report.get("boundaries") or {}
    if b:
        lines.append("")
        lines.append(f"gestural boundaries ({b['boundaries']} in {b['utterances']} utterances), "
                     "mean absolute error:")
        for k, v in b.items():
            if k.endswith("_mae_ms"):
                lines.append(f"  {k[:-7]:<12} {num(v, '7.1f')} ms")
    return "\n".join(lines)
