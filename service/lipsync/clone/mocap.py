"""Real motion capture -> a ``lipsync-corpus/1`` corpus with a guided-PCA shape model.

Input, per utterance: a marker file (C3D, read with the ``c3d`` package, or CSV) and a phone-label
file (HTK ``.lab`` or Praat ``.TextGrid``), optionally a ``.wav`` with the same stem. Steps
(``lipsync clone import-mocap``, documented in models/README.md):

1. read the markers (frames, markers, 3), mm; samples flagged invalid by the C3D residual (< 0) or
   empty/NaN CSV cells are filled by linear interpolation in time;
2. optionally remove head movement: a rigid (Kabsch) fit of the ``head`` marker group of every frame
   onto its mean position in the first utterance (the paper extracts its components "once the head
   movements have been removed", section 3.2);
3. resample to the corpus frame rate (50 Hz, frames at k / rate);
4. fit the guided PCA (:func:`lipsync.shape.model.fit_guided_pca`) on the training utterances with a
   ``regions`` map (group name -> marker names) that the spec's marker subsets refer to;
5. write the corpus: labels, parameter trajectories from inverting the markers, markers, audio.

CSV layout: a header row, then one row per frame. Columns are ``time`` (seconds; optional when a
rate is given) followed by ``<marker>_x, <marker>_y, <marker>_z`` (``.x`` / ``:x`` also accepted).
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CorpusError, FieldError, LabelParseError
from ..segments import Segment


@dataclass
class MarkerData:
    """Marker trajectories: ``points`` (N, M, 3) mm (NaN where missing), ``names`` (M,), ``rate`` Hz."""

    points: np.ndarray
    names: list[str]
    rate: float


def read_c3d(path: str | os.PathLike[str]) -> MarkerData:
    """Markers of a C3D file via the ``c3d`` package; points with a negative residual (the C3D
    convention for invalid samples) become NaN. Units are converted to mm from ``POINT:UNITS``."""
    import c3d

    p = Path(path)
    with open(p, "rb") as f:
        reader = c3d.Reader(f)
        names = [str(n).strip() for n in reader.point_labels]
        rate = float(reader.point_rate)
        units = "mm"
        try:
            units = reader.get("POINT:UNITS").string_value.strip().lower() or "mm"
        except (AttributeError, KeyError):
            pass
        frames = []
        for _, points, _ in reader.read_frames():
            xyz = np.array(points[:, :3], dtype=np.float64)
            xyz[points[:, 3] < 0] = np.nan
            frames.append(xyz)
    if not frames:
        raise CorpusError(f"{p}: no frames", [FieldError(p.name, "the C3D file holds no frames")])
    scale = {"mm": 1.0, "cm": 10.0, "m": 1000.0}.get(units, 1.0)
    return MarkerData(np.stack(frames) * scale, names, rate)


_COORD = re.compile(r"^(.*?)[_.:]([xyzXYZ])$")


def read_marker_csv(path: str | os.PathLike[str], rate: float | None = None) -> MarkerData:
    """Markers of a CSV file (see the module docstring); the rate comes from the ``time`` column
    (median step) unless ``rate`` is given."""
    p = Path(path)
    errors: list[FieldError] = []
    with open(p, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        raise CorpusError(
            f"{p}: no frames", [FieldError(p.name, "a header and at least one row are needed", 1)]
        )
    header = [h.strip() for h in rows[0]]
    time_col = next((i for i, h in enumerate(header) if h.lower() in ("time", "t", "time_s")), None)
    names: list[str] = []
    cols: dict[str, dict[str, int]] = {}
    for i, h in enumerate(header):
        if i == time_col:
            continue
        m = _COORD.match(h)
        if not m:
            errors.append(FieldError(f"{p.name}/{h}", "column is neither time nor <marker>_x|y|z", 1))
            continue
        name, ax = m.group(1), m.group(2).lower()
        if name not in cols:
            cols[name] = {}
            names.append(name)
        cols[name][ax] = i
    for name in names:
        if set(cols[name]) != {"x", "y", "z"}:
            errors.append(
                FieldError(f"{p.name}/{name}", f"has coordinates {sorted(cols[name])}, needs x y z", 1)
            )
    data = np.full((len(rows) - 1, len(header)), np.nan)
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            errors.append(FieldError(p.name, f"{len(row)} values, the header has {len(header)}", r))
            continue
        for c, cell in enumerate(row):
            cell = cell.strip()
            if cell == "" or cell.lower() == "nan":
                continue
            try:
                data[r - 2, c] = float(cell)
            except ValueError:
                errors.append(FieldError(p.name, f"column {header[c]!r}: {cell!r} is not a number", r))
    if errors:
        raise CorpusError(f"{p}: {len(errors)} fault(s) in the marker CSV", errors)
    if rate is None:
        if time_col is None:
            raise CorpusError(f"{p}: no time column", [FieldError(p.name, "give a time column or --rate", 1)])
        steps = np.diff(data[:, time_col])
        if len(steps) == 0 or not np.all(steps > 0):
            raise CorpusError(
                f"{p}: bad time column", [FieldError(f"{p.name}/time", "times must increase", 2)]
            )
        rate = 1.0 / float(np.median(steps))
    pts = np.stack([data[:, [cols[n]["x"], cols[n]["y"], cols[n]["z"]]] for n in names], axis=1)
    return MarkerData(pts, names, float(rate))


def read_markers(path: str | os.PathLike[str], rate: float | None = None) -> MarkerData:
    """C3D or CSV by file extension."""
    p = Path(path)
    if p.suffix.lower() == ".c3d":
        return read_c3d(p)
    if p.suffix.lower() in (".csv", ".txt"):
        return read_marker_csv(p, rate)
    raise CorpusError(f"{p}: unknown marker format", [FieldError(p.name, "expected .c3d or .csv")])


def read_phone_labels(path: str | os.PathLike[str], phone_set: str) -> list[Segment]:
    """Internal-phone segments from an HTK ``.lab`` or a Praat ``.TextGrid`` file."""
    from ..labels import parse_labels
    from ..phones import normalize_segments

    p = Path(path)
    fmt = "textgrid" if p.suffix.lower() == ".textgrid" else "htk"
    try:
        raw = parse_labels(p.read_text(encoding="utf-8"), fmt)
    except LabelParseError as exc:
        raise CorpusError(
            f"{p}: {exc.detail}", [FieldError(p.name, e.reason, e.line) for e in exc.errors]
        ) from exc
    return normalize_segments(raw, phone_set, field=p.name)


def fill_gaps(points: np.ndarray) -> np.ndarray:
    """Linear interpolation in time over NaN samples of ``points`` (N, M, 3); a marker missing in
    every frame raises ``ValueError``. Ends are held constant."""
    out = points.copy()
    n = len(points)
    t = np.arange(n)
    flat = out.reshape(n, -1)
    for j in range(flat.shape[1]):
        ok = np.isfinite(flat[:, j])
        if not ok.any():
            raise ValueError(f"marker coordinate {j // 3}:{'xyz'[j % 3]} is missing in every frame")
        if not ok.all():
            flat[:, j] = np.interp(t, t[ok], flat[ok, j])
    return out


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R (3, 3) and translation t (3,) minimising ||R source_i + t - target_i|| over points
    (P, 3) (Kabsch 1976, with the reflection fix)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    h = (source - cs).T @ (target - ct)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, ct - r @ cs


def remove_head_motion(points: np.ndarray, head: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Points (N, M, 3) with each frame rigidly moved so that its ``head`` markers (indices, H >= 3)
    best match ``reference`` (H, 3)."""
    out = np.empty_like(points)
    for k, frame in enumerate(points):
        r, t = kabsch(frame[head], reference)
        out[k] = frame @ r.T + t
    return out


def resample_markers(points: np.ndarray, rate: float, n_frames: int, frame_rate: float = 50.0) -> np.ndarray:
    """Linear resampling of (N, M, 3) at ``rate`` Hz onto frames k / frame_rate, k < n_frames."""
    src = np.arange(len(points)) / rate
    dst = np.arange(n_frames) / frame_rate
    flat = points.reshape(len(points), -1)
    return np.stack([np.interp(dst, src, flat[:, j]) for j in range(flat.shape[1])], axis=1).reshape(
        n_frames, points.shape[1], 3
    )


def _front_uv(mean: np.ndarray) -> np.ndarray:
    lo = mean[:, :2].min(axis=0)
    span = float(max((mean[:, :2].max(axis=0) - lo).max(), 1e-9))
    return np.clip((mean[:, :2] - lo) / span, 0.0, 1.0)


@dataclass
class _Mesh:
    """The minimal mesh interface fit_guided_pca needs, for marker sets without triangles."""

    vertices: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    regions: dict[str, np.ndarray]
    mouth_opening: np.ndarray


def _positive(value: object) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and value > 0)


def check_options(
    pairs: Sequence[tuple[str | os.PathLike[str], str | os.PathLike[str]]],
    regions: object,
    *,
    phone_set: str = "arpabet",
    frame_rate: float = 50.0,
    rate: float | None = None,
    spec: object = None,
    test_ids: Sequence[str] = (),
) -> None:
    """Every fault of :func:`import_mocap`'s options at once, before it reads or writes anything:
    no inputs, an unknown phone set, a marker or frame rate that is not a positive number, ``regions``
    not a map of group names to marker names, a ``spec`` (see :data:`lipsync.shape.model.DEFAULT_SPEC`)
    whose components lack a name or name unknown regions, held-out ids that are not among the inputs
    (or all of them). Raises :class:`InvalidInput`."""
    from ..errors import InvalidInput
    from ..phones import PHONE_SETS

    errors: list[FieldError] = []
    ids = [Path(m).stem for m, _ in pairs]
    if not ids:
        errors.append(FieldError("inputs", "no marker/label pairs were given"))
    if phone_set not in PHONE_SETS:
        errors.append(FieldError("phone_set", f"{phone_set!r} is not one of {', '.join(PHONE_SETS)}"))
    if rate is not None and not _positive(rate):
        errors.append(FieldError("rate", f"the marker rate must be a positive number of Hz, got {rate!r}"))
    if not _positive(frame_rate):
        errors.append(FieldError("frame_rate", f"must be a positive number of Hz, got {frame_rate!r}"))
    groups: set[str] = set()
    if not isinstance(regions, dict) or not regions:
        errors.append(FieldError("regions", "must be a JSON object: group name -> list of marker names"))
    else:
        for g, members in regions.items():
            if not isinstance(members, list) or not members or not all(isinstance(m, str) for m in members):
                errors.append(FieldError(f"regions/{g}", "must be a non-empty list of marker names"))
            groups.add(str(g))
    if spec is not None:
        if not isinstance(spec, list) or not spec:
            errors.append(FieldError("spec", "must be a non-empty JSON list of components"))
        else:
            names: set[str] = set()
            for i, comp in enumerate(spec):
                where = f"spec/{i}"
                if not isinstance(comp, dict):
                    errors.append(FieldError(where, "must be an object with name and regions"))
                    continue
                name = comp.get("name")
                if not isinstance(name, str) or not name or name in names:
                    errors.append(FieldError(f"{where}/name", f"must be a new, non-empty name, got {name!r}"))
                else:
                    names.add(name)
                regs = comp.get("regions")
                if not isinstance(regs, list) or not regs or not all(isinstance(r, str) for r in regs):
                    errors.append(FieldError(f"{where}/regions", "must be a non-empty list of region names"))
                elif groups and not set(regs) <= groups:
                    errors.append(FieldError(f"{where}/regions",
                                             f"{sorted(set(regs) - groups)} are not groups of the regions"))
                axes = comp.get("axes", "xyz")
                if not isinstance(axes, str) or not axes or not set(axes) <= set("xyz"):
                    errors.append(FieldError(f"{where}/axes", f"must be letters of 'xyz', got {axes!r}"))
                sign = comp.get("sign")
                if sign is not None and not (isinstance(sign, dict) and sign.get("axis") in ("x", "y", "z")
                                             and sign.get("direction") in (-1, 1)):
                    errors.append(FieldError(f"{where}/sign",
                                             'must be {"axis": "x"|"y"|"z", "direction": 1|-1}'))
    unknown = sorted(set(test_ids) - set(ids))
    if unknown:
        errors.append(FieldError("test", f"{unknown} are not ids of the inputs"))
    elif ids and set(ids) <= set(test_ids):
        errors.append(FieldError("test", "every utterance is held out: none is left to fit the shape model"))
    if errors:
        raise InvalidInput(f"{len(errors)} fault(s) in the import options", errors)


def import_mocap(
    pairs: Sequence[tuple[str | os.PathLike[str], str | os.PathLike[str]]],
    out: str | os.PathLike[str],
    regions: dict[str, list[str]],
    *,
    phone_set: str = "arpabet",
    name: str = "mocap",
    frame_rate: float = 50.0,
    rate: float | None = None,
    spec: list[dict[str, Any]] | None = None,
    test_ids: Sequence[str] = (),
) -> dict[str, Any]:
    """Build a corpus at ``out`` from ``(markers_file, labels_file)`` pairs (utterance id = the
    marker file's stem). ``regions`` maps the spec's group names (and optionally ``head``) to marker
    names. The shape model, fitted on the utterances not in ``test_ids``, is written to
    ``out/shape_model`` (a bundle); returns the fit report."""
    from ..bundle import write_bundle
    from ..corpus import Corpus, Utterance, write_corpus
    from ..shape.model import DEFAULT_SPEC, fit_guided_pca

    check_options(pairs, regions, phone_set=phone_set, frame_rate=frame_rate, rate=rate, spec=spec,
                  test_ids=test_ids)
    # ``out`` is made only once the shape model is fitted: a fault in the inputs leaves no empty corpus.
    root = Path(out)
    loaded: list[tuple[str, np.ndarray, list[Segment], Path | None]] = []
    names: list[str] | None = None
    errors: list[FieldError] = []
    for mfile, lfile in pairs:
        md = read_markers(mfile, rate)
        if names is None:
            names = md.names
        elif md.names != names:
            errors.append(FieldError(Path(mfile).name, "marker names differ from the first file's"))
            continue
        segs = read_phone_labels(lfile, phone_set)
        n = int(round(segs[-1].end * frame_rate))
        try:
            pts = fill_gaps(md.points)
        except ValueError as exc:
            errors.append(FieldError(Path(mfile).name, str(exc)))
            continue
        wav = Path(mfile).with_suffix(".wav")
        loaded.append(
            (
                Path(mfile).stem,
                resample_markers(pts, md.rate, n, frame_rate),
                segs,
                wav if wav.is_file() else None,
            )
        )
    if errors:
        raise CorpusError(f"{len(errors)} fault(s) in the motion capture", errors)
    if not loaded or names is None:
        raise CorpusError("no utterances", [FieldError("inputs", "no marker/label pairs were given")])
    index = {n: i for i, n in enumerate(names)}
    groups: dict[str, np.ndarray] = {}
    for g, members in regions.items():
        missing = [m for m in members if m not in index]
        if missing:
            errors.append(FieldError(f"regions/{g}", f"unknown markers {missing}"))
        groups[g] = np.array(sorted(index[m] for m in members if m in index), dtype=np.int64)
    if errors:
        raise CorpusError("the regions name markers that the files lack", errors)
    if "head" in groups and len(groups["head"]) >= 3:
        ref = loaded[0][1][:, groups["head"]].mean(axis=0)
        loaded = [(u, remove_head_motion(m, groups["head"], ref), s, w) for u, m, s, w in loaded]
    test = set(test_ids)
    train = np.concatenate([m for u, m, _, _ in loaded if u not in test])
    mean = train.mean(axis=0)
    mesh = _Mesh(mean, np.zeros((0, 3), np.int32), _front_uv(mean), groups, np.zeros(0, np.int64))
    model, report = fit_guided_pca(train, spec or DEFAULT_SPEC, mesh=mesh)
    held = [m for u, m, _, _ in loaded if u in test]
    if held:
        report["held_out"] = model.evaluate(np.concatenate(held))
    section, arrays = model.to_bundle()
    root.mkdir(parents=True, exist_ok=True)
    write_bundle(root / "shape_model", {"name": f"{name}-shape", "shape": section}, {"shape": arrays})
    utts = []
    for u, m, segs, audio in loaded:
        mpath = root / f"{u}.markers.npy"
        np.save(mpath, m.astype(np.float32))
        utts.append(Utterance(id=u, segments=segs, frames=model.invert(m), wav=audio, markers=mpath))
    corpus = Corpus(
        name=name,
        frame_rate=frame_rate,
        parameters=list(model.parameters),
        units={p: "sd" for p in model.parameters},
        phone_set="internal",
        utterances=utts,
        marker_names=list(names),
    )
    write_corpus(root, corpus)
    (root / "shape_report.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def pair_inputs(directory: str | os.PathLike[str]) -> list[tuple[Path, Path]]:
    """``(markers, labels)`` pairs of a directory: each ``<id>.c3d`` / ``<id>.csv`` with a matching
    ``<id>.lab`` or ``<id>.TextGrid``, sorted by id."""
    d = Path(directory)
    out = []
    for m in sorted([*d.glob("*.c3d"), *d.glob("*.csv")]):
        for ext in (".lab", ".TextGrid", ".textgrid"):
            lab = m.with_suffix(ext)
            if lab.is_file():
                out.append((m, lab))
                break
    return out
