"""Objective evaluation (Bailly et al. 2009, sec. 4.4, figure 9): per system and parameter, the mean and
standard deviation over test utterances of the Pearson correlation and of the RMSE between original and
predicted trajectories, the RMSE both in the parameter's unit and in standard deviations of the
training frames (the unit in which parameters of different units can be averaged); the gestural
boundaries of PHMM and the acoustic ones scored against movement landmarks of the natural
trajectories (:func:`movement_landmarks`), and, where the corpus has them, against reference gesture
onsets.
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
IntArray = NDArray[np.int64]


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


def _onsets(segs: Sequence[Any]) -> FloatArray:
    """Onsets (N-1,) of the segments after the first: the interior boundaries of a contiguous
    segmentation, the gesture onsets of a reference that may overlap or leave gaps."""
    return np.array([s.start for s in segs[1:]], dtype=np.float64)


def phone_targets(model: ControlModel) -> FloatArray:
    """Each phone's target (P, D): the static part of the middle state's mean of its context-independent
    HMM (iteration 0, trained on the acoustic boundaries)."""
    ms = model.iterations[0]
    D = len(model.parameters)
    return np.asarray(ms.means[: len(model.phones), ms.n_states // 2, :D])


#: Smallest target difference (training sd) of a transition that has a landmark: a smaller movement is
#: lost in the variability of the trajectories.
MIN_MOVEMENT_SD = 0.5
#: Landmarks are searched within this distance (s) of the acoustic boundary.
LANDMARK_WINDOW_S = 0.2


def movement_landmarks(phones: Sequence[str], bounds: FloatArray, frames: FloatArray, frame_rate: float,
                       targets: FloatArray, phone_ids: dict[str, int], scale: FloatArray
                       ) -> tuple[IntArray, FloatArray]:
    """Movement landmarks of the natural trajectories ``frames`` (T, D), one per visible transition.

    For the boundary ``i`` between phones ``i-1`` and ``i`` (``phones`` (N,), acoustic ``bounds`` (N+1,)
    s): the parameter the transition drives most is ``d* = argmax_d |μ_i[d] − μ_(i−1)[d]| / σ_d`` (the
    phones' ``targets`` (P, D), training ``scale`` σ (D,)); the landmark is the time at which ``x_d*``
    crosses the midpoint ``(μ_(i−1) + μ_i) / 2`` moving towards ``μ_i`` (50 % of the movement between
    the two targets), linearly interpolated between frames, the crossing nearest to the acoustic boundary
    within :data:`LANDMARK_WINDOW_S` and within phones ``i-1`` and ``i``. Transitions that move no
    parameter by :data:`MIN_MOVEMENT_SD` sd, involve a phone without a target, or have no such crossing
    get none. Returns the boundary indices ``i`` (L,) and the landmark times (L,) in seconds.
    """
    idx: list[int] = []
    times: list[float] = []
    T = len(frames)
    for i in range(1, len(phones)):
        a, b = phone_ids.get(phones[i - 1]), phone_ids.get(phones[i])
        if a is None or b is None:
            continue
        z = np.abs(targets[b] - targets[a]) / scale
        d = int(np.argmax(z))
        if z[d] < MIN_MOVEMENT_SD:
            continue
        h = 0.5 * (targets[a, d] + targets[b, d])
        up = targets[b, d] > targets[a, d]
        lo = max(bounds[i - 1], bounds[i] - LANDMARK_WINDOW_S)
        hi = min(bounds[i + 1], bounds[i] + LANDMARK_WINDOW_S)
        k0 = max(int(np.floor(lo * frame_rate)), 0)
        k1 = min(int(np.ceil(hi * frame_rate)), T - 1)
        if k1 <= k0:
            continue
        x = frames[k0:k1 + 1, d] - h
        sgn = x[:-1] < 0 if up else x[:-1] > 0
        cross = np.flatnonzero(sgn & ((x[1:] >= 0) if up else (x[1:] <= 0)))
        if len(cross) == 0:
            continue
        t = (k0 + cross + x[cross] / (x[cross] - x[cross + 1])) / frame_rate
        t = t[(t >= lo) & (t <= hi)]
        if len(t) == 0:
            continue
        idx.append(i)
        times.append(float(t[np.argmin(np.abs(t - bounds[i]))]))
    return np.array(idx, dtype=np.int64), np.array(times)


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
    """The evaluation report (JSON-ready)::

        {"utterances", "frame_rate", "units": {key: what it is measured in},
         "training_sd": {p: σ_p},
         "systems": {name: {"mean_correlation", "mean_rmse",
                            "parameters": {p: {"correlation_mean", "correlation_sd", "unit",
                                               "rmse_mean", "rmse_sd", "rmse_sd_units_mean",
                                               "rmse_sd_units_sd"}}}},
         "landmarks": {"utterances", "boundaries", "acoustic_mae_ms", "<system>_mae_ms"},
         "boundaries": {"utterances", "boundaries", "acoustic_mae_ms", "<system>_mae_ms"}}

    ``rmse_mean`` / ``rmse_sd`` (mean and sd over utterances) are in the parameter's ``unit``;
    ``rmse_sd_units_*`` in standard deviations σ_p of the training frames (the model's ``scale``; the
    test corpus's where the model has none, said in ``units``); ``mean_rmse`` is the mean over
    parameters of ``rmse_sd_units_mean``, ``mean_correlation`` of ``correlation_mean``. ``landmarks``
    scores every PHMM system's gestural boundaries and the acoustic ones against
    :func:`movement_landmarks` of the natural trajectories; ``boundaries`` (empty unless the corpus
    has reference gestures) against the reference onsets, over utterances whose reference has the same
    phones. A corpus at another frame rate or with other parameters raises
    :class:`~lipsync.errors.InvalidInput` (:func:`check_match`)."""
    from tqdm import tqdm

    check_match(model, corpus)
    names = list(systems) if systems is not None else model.systems
    D = len(model.parameters)
    corr = {s: np.full((len(corpus.utterances), D), np.nan) for s in names}
    rmse = {s: np.full((len(corpus.utterances), D), np.nan) for s in names}
    gest_err: dict[str, list[FloatArray]] = {s: [] for s in names if s.startswith("phmm")}
    acoustic_err: list[FloatArray] = []
    mark_err: dict[str, list[FloatArray]] = {s: [] for s in ["acoustic", *gest_err]}
    n_marked = 0
    if model.scale is not None:
        scale, scale_from = np.asarray(model.scale, dtype=np.float64), "training"
    else:
        allf = np.concatenate([np.asarray(u.frames, dtype=np.float64) for u in corpus.utterances])
        scale, scale_from = np.maximum(allf.std(0), 1e-9), "test corpus"
    targets = phone_targets(model)
    from .model import complete_segments, model_phones

    for i, u in enumerate(tqdm(corpus.utterances, disable=not progress, desc="evaluate", unit="utt")):
        ref = np.asarray(u.frames, dtype=np.float64)
        truth = None
        if u.gestures is not None and [g.phone for g in u.gestures] == [s.phone for s in u.segments]:
            truth = _onsets(u.gestures)
            acoustic_err.append(np.abs(_onsets(u.segments) - truth))
        phones, bounds = complete_segments(u.segments)
        mk, mt = movement_landmarks(model_phones(phones), bounds, ref, model.frame_rate, targets,
                                    model.phone_ids, scale)
        if len(mk):
            n_marked += 1
            mark_err["acoustic"].append(np.abs(bounds[mk] - mt))
        for s in names:
            syn = model.synthesize(u.segments, s)
            corr[s][i], rmse[s][i] = correlation_rmse(syn.frames, ref)
            if s in gest_err:
                g = np.array([syn.gestures[0].start] + [x.end for x in syn.gestures])
                if len(mk) and len(g) == len(bounds):
                    mark_err[s].append(np.abs(g[mk] - mt))
                if truth is not None and len(syn.gestures) == len(u.gestures or []):
                    gest_err[s].append(np.abs(_onsets(syn.gestures) - truth))
    out_systems: dict[str, Any] = {}
    for s in names:
        params: dict[str, dict[str, Any]] = {}
        for d, p in enumerate(model.parameters):
            c, r = corr[s][:, d], rmse[s][:, d]
            params[p] = {"correlation_mean": _f(np.nanmean(c)), "correlation_sd": _f(np.nanstd(c)),
                         "unit": str(corpus.units.get(p, "")),
                         "rmse_mean": _f(np.nanmean(r)), "rmse_sd": _f(np.nanstd(r)),
                         "rmse_sd_units_mean": _f(np.nanmean(r) / scale[d]),
                         "rmse_sd_units_sd": _f(np.nanstd(r) / scale[d])}
        cm = [v["correlation_mean"] for v in params.values() if v["correlation_mean"] is not None]
        rm = [v["rmse_sd_units_mean"] for v in params.values() if v["rmse_sd_units_mean"] is not None]
        out_systems[s] = {"mean_correlation": _f(np.mean(cm) if cm else np.nan),
                          "mean_rmse": _f(np.mean(rm) if rm else np.nan), "parameters": params}
    landmarks: dict[str, Any] = {}
    if mark_err["acoustic"]:
        landmarks["utterances"] = n_marked
        landmarks["boundaries"] = int(sum(len(e) for e in mark_err["acoustic"]))
        for s, errs in mark_err.items():
            if errs:
                landmarks[f"{s}_mae_ms"] = _f(1000 * np.mean(np.concatenate(errs)))
    boundaries: dict[str, Any] = {}
    if acoustic_err:
        boundaries["utterances"] = len(acoustic_err)
        boundaries["boundaries"] = int(sum(len(e) for e in acoustic_err))
        boundaries["acoustic_mae_ms"] = _f(1000 * np.mean(np.concatenate(acoustic_err)))
        for s, errs in gest_err.items():
            if errs:
                boundaries[f"{s}_mae_ms"] = _f(1000 * np.mean(np.concatenate(errs)))
    sd_what = f"standard deviations of the {scale_from} frames (training_sd)"
    units = {"mean_correlation": "Pearson r, mean over parameters of correlation_mean",
             "mean_rmse": f"{sd_what}, mean over parameters of rmse_sd_units_mean",
             "rmse_sd_units_mean": sd_what, "rmse_sd_units_sd": sd_what,
             "rmse_mean": "the parameter's unit", "rmse_sd": "the parameter's unit",
             "training_sd": "the parameter's unit", "landmarks": "ms, mean absolute error against "
             "movement landmarks (docs/control.md)", "boundaries": "ms, mean absolute error against "
             "the reference gesture onsets"}
    return {"utterances": len(corpus.utterances), "frame_rate": model.frame_rate, "units": units,
            "training_sd": {p: _f(scale[d]) for d, p in enumerate(model.parameters)},
            "systems": out_systems, "landmarks": landmarks, "boundaries": boundaries}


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
    head = f"{'system':<12} {'corr':>7} {'rmse(sd)':>9} " + " ".join(f"{p[:8]:>8}" for p in params)
    lines = [head, "-" * len(head)]

    def num(v: float | None, fmt: str) -> str:
        return format(v, fmt) if v is not None else "n/a"

    for name, s in systems.items():
        cells = " ".join(f"{num(s['parameters'][p]['correlation_mean'], '8.3f'):>8}" for p in params)
        lines.append(f"{name:<12} {num(s['mean_correlation'], '7.3f'):>7} {num(s['mean_rmse'], '9.4f'):>9} "
                     f"{cells}")
    lines.append("(corr: mean r over parameters; rmse(sd): mean RMSE in training standard deviations; "
                 "per-parameter r follows)")
    for key, what in (("landmarks", "movement landmarks"), ("boundaries", "reference gesture onsets")):
        b = report.get(key) or {}
        if b:
            lines.append("")
            lines.append(f"gestural boundaries against {what} ({b['boundaries']} in {b['utterances']} "
                         "utterances), mean absolute error:")
            for k, v in b.items():
                if k.endswith("_mae_ms"):
                    lines.append(f"  {k[:-7]:<12} {num(v, '7.1f')} ms")
    return "\n".join(lines)
