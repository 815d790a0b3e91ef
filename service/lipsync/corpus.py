"""The ``lipsync-corpus/1`` on-disk corpus: reader, writer and train/test split.

A corpus is a directory (spec for users: ``docs/formats.md``)::

    corpus.json        {"format": "lipsync-corpus/1", "name", "frame_rate", "parameters", "units",
                        "phone_set", "utterances" (optional), "markers" (optional)}
    <id>.lab           HTK labels, ``start end phone`` in 100 ns units: the acoustic boundaries
    <id>.csv           header = parameter names in corpus.json order, then one row per frame;
                       row k is at time k / frame_rate
    <id>.wav           optional audio
    <id>.gestures.lab  optional reference gesture onsets, one line per phone of <id>.lab in its order:
                       ``onset [end] phone`` in 100 ns units; onsets may overlap or leave gaps, the
                       end is optional and ignored (gesture annotations of real data look like this)
    <id>.markers.npy   optional fleshpoint trajectories, (frames, markers, 3) in mm

:func:`load_corpus` checks everything and raises one :class:`~lipsync.errors.CorpusError` whose
``FieldError``s name each file, line and fault.

One file (over 500 lines) because the reader, the writer and the split share one format and one
error report (every fault of every file at once).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import labels as _labels
from . import phones as _phones
from .bundle import new_file_mode
from .errors import CorpusError, FieldError, UnknownPhone
from .segments import Segment

FORMAT = "lipsync-corpus/1"

#: A frame count may differ from ``round(label_end * frame_rate)`` by at most this many frames.
FRAME_TOLERANCE = 2

#: Highest corpus frame rate (Hz), the service's ``max_frame_rate``: a rate like 1e308 overflowed the
#: frame count.
MAX_FRAME_RATE = 1000.0


@dataclass
class Utterance:
    """One utterance: ``segments`` are internal phones at the acoustic boundaries (seconds);
    ``frames`` is ``(T, D)`` float64, row k at time ``k / frame_rate``; ``gestures`` are the reference
    gestural boundaries (same phones) where the data source knows them: ``start`` is the gesture's
    onset, the only time scored; ``end`` is the next onset (or the utterance end) where the reference
    gave none, and references may overlap or leave gaps."""

    id: str
    segments: list[Segment]
    frames: np.ndarray
    gestures: list[Segment] | None = None
    wav: Path | None = None
    markers: Path | None = None


@dataclass
class Corpus:
    """A corpus in memory. ``phone_set`` is the set its label files are written in; segments in memory
    always hold internal phones. ``marker_names`` describes ``<id>.markers.npy`` when known."""

    name: str
    frame_rate: float
    parameters: list[str]
    units: dict[str, str]
    phone_set: str
    utterances: list[Utterance]
    path: Path | None = None
    marker_names: list[str] | None = field(default=None)

    def __len__(self) -> int:
        return len(self.utterances)

    def ids(self) -> list[str]:
        return [u.id for u in self.utterances]

    def utterance(self, uid: str) -> Utterance:
        for u in self.utterances:
            if u.id == uid:
                return u
        raise KeyError(uid)

    def split(self, test: float | Sequence[str] = 0.1) -> tuple[Corpus, Corpus]:
        """``(train, test)``. ``test`` is either the fraction of utterances to hold out (at least one
        when there are two or more), chosen by the SHA-256 of their ids so that the choice is the same
        on every machine and does not depend on order, or the list of test ids."""
        ids = self.ids()
        if isinstance(test, (int, float)):
            if not 0.0 <= float(test) < 1.0:
                raise ValueError(f"test fraction must be in [0, 1), got {test}")
            n = round(float(test) * len(ids))
            if float(test) > 0 and n == 0 and len(ids) > 1:
                n = 1
            ranked = sorted(ids, key=lambda i: hashlib.sha256(i.encode("utf-8")).hexdigest())
            chosen = set(ranked[:n])
        else:
            chosen = {str(t) for t in test}
            unknown = sorted(chosen - set(ids))
            if unknown:
                raise KeyError(f"test ids not in the corpus: {unknown}")
        train = [u for u in self.utterances if u.id not in chosen]
        held = [u for u in self.utterances if u.id in chosen]
        return replace(self, utterances=train), replace(self, utterances=held)


# ---------------------------------------------------------------------------------------------- loading


def _load_json(path: Path, errors: list[FieldError]) -> dict[str, object] | None:
    if not path.is_file():
        errors.append(FieldError("corpus.json", "missing file"))
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        errors.append(FieldError("corpus.json", f"bad JSON: {e.msg}", e.lineno))
        return None
    except UnicodeDecodeError:
        errors.append(FieldError("corpus.json", "not UTF-8 text"))
        return None
    if not isinstance(data, dict):
        errors.append(FieldError("corpus.json", "must be a JSON object"))
        return None
    return data


@dataclass
class _Meta:
    name: str
    frame_rate: float
    parameters: list[str]
    units: dict[str, str]
    phone_set: str
    ids: list[str] | None
    marker_names: list[str] | None


def _check_meta(data: dict[str, object], errors: list[FieldError]) -> _Meta | None:
    n0 = len(errors)

    def bad(key: str, reason: str) -> None:
        errors.append(FieldError(f"corpus.json/{key}", reason))

    fmt = data.get("format")
    if fmt != FORMAT:
        bad("format", f"must be {FORMAT!r}, got {fmt!r}")
    name = data.get("name")
    if not isinstance(name, str):
        bad("name", "must be a string")
    rate = data.get("frame_rate")
    if (isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0
            or rate > MAX_FRAME_RATE):
        bad("frame_rate", f"must be a positive number up to {MAX_FRAME_RATE:g} Hz, got {rate!r}")
    params = data.get("parameters")
    if not isinstance(params, list) or not params or not all(isinstance(p, str) and p for p in params):
        bad("parameters", "must be a non-empty list of names")
        params = None
    elif len(set(params)) != len(params):
        bad("parameters", "names must be unique")
    units = data.get("units", {})
    if not isinstance(units, dict) or not all(isinstance(v, str) for v in units.values()):
        bad("units", "must map parameter names to unit strings")
        units = {}
    elif params is not None:
        for k in units:
            if k not in params:
                bad(f"units/{k}", "not a parameter name")
    phone_set = data.get("phone_set")
    if phone_set not in _phones.PHONE_SETS:
        bad("phone_set", f"must be one of {', '.join(_phones.PHONE_SETS)}, got {phone_set!r}")
    ids = data.get("utterances")
    if ids is not None:
        if not isinstance(ids, list) or not all(isinstance(i, str) and i for i in ids):
            bad("utterances", "must be a list of utterance ids")
            ids = None
        else:
            seen: set[str] = set()
            for i, uid in enumerate(ids):
                if uid in seen:
                    bad(f"utterances/{i}", f"duplicate id {uid!r}")
                if "/" in uid or "\\" in uid or uid in (".", ".."):
                    bad(f"utterances/{i}", f"id {uid!r} is not a plain file name")
                seen.add(uid)
    marker_names: list[str] | None = None
    markers = data.get("markers")
    if markers is not None:
        names = markers.get("names") if isinstance(markers, dict) else None
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            bad("markers", 'must be {"names": [marker names]}')
        else:
            marker_names = list(names)
    if len(errors) > n0:
        return None
    assert isinstance(name, str) and isinstance(rate, (int, float)) and isinstance(params, list)
    assert isinstance(phone_set, str)
    return _Meta(name, float(rate), list(params), dict(units), phone_set, ids, marker_names)


def _discover(directory: Path) -> list[str]:
    ids = []
    for lab in directory.glob("*.lab"):
        uid = lab.name[: -len(".lab")]
        if uid.endswith(".gestures"):
            continue
        if (directory / f"{uid}.csv").is_file():
            ids.append(uid)
    return sorted(ids)


def _read_labels(
    path: Path, phone_set: str, approximate: bool, errors: list[FieldError], *, contiguous: bool = True
) -> list[Segment] | None:
    """Internal-phone segments of an HTK label file, or None after appending its faults."""
    fname = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        errors.append(FieldError(fname, "not UTF-8 text"))
        return None
    lines, errs = _labels.parse_htk_lines(text, field=fname)
    errs += _labels.check_timing(lines, field=fname, contiguous=contiguous)
    if not lines and not errs:
        errs.append(FieldError(fname, "no segments"))
    out: list[Segment] = []
    for ll in lines:
        try:
            out += _phones.normalize_segments([ll.segment], phone_set, approximate)
        except UnknownPhone:
            errs.append(FieldError(fname, f"unknown {phone_set} phone {ll.segment.phone!r}", ll.line))
    if errs:
        errors.extend(errs)
        return None
    return out


def _read_onsets(path: Path, phone_set: str, approximate: bool, errors: list[FieldError],
                 utt_end: float | None) -> list[Segment] | None:
    """Reference gesture onsets (``<id>.gestures.lab``): one line per phone, ``onset [end] phone
    [ignored columns]`` in 100 ns units, onsets in any order and overlapping or leaving gaps. Faults
    (appended to ``errors``; returns None): not UTF-8, a line without an onset and a phone, an onset
    that is no finite number, negative, or after the utterance's end (``utt_end`` s), an unknown phone,
    no lines. The returned segments start at the onsets; their ends are the given ones where they
    follow the onset, else the next line's onset (or the utterance end)."""
    fname = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        errors.append(FieldError(fname, "not UTF-8 text"))
        return None
    n0 = len(errors)
    rows: list[tuple[int, float, float | None, str]] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        toks = raw.split()
        if not toks or toks == ["."]:
            continue
        start = _finite(toks[0])
        if len(toks) < 2 or start is None:
            errors.append(FieldError(fname, "expected 'onset [end] phone' (100 ns units), got "
                                            f"{raw.strip()!r}", lineno))
            continue
        end = _finite(toks[1])
        if end is not None and len(toks) < 3:
            errors.append(FieldError(fname, f"no phone after the times in {raw.strip()!r}", lineno))
            continue
        phone = toks[2] if end is not None else toks[1]
        t0 = start / _labels.HTK_PER_SECOND
        if t0 < 0:
            errors.append(FieldError(fname, f"negative onset {t0:g} s", lineno))
        elif utt_end is not None and t0 > utt_end + 1e-6:
            errors.append(FieldError(fname, f"onset {t0:g} s after the end of the utterance ({utt_end:g} s)",
                                     lineno))
        rows.append((lineno, t0, None if end is None else end / _labels.HTK_PER_SECOND, phone))
    if not rows and len(errors) == n0:
        errors.append(FieldError(fname, "no onsets"))
    out: list[Segment] = []
    for i, (lineno, t0, t1, phone) in enumerate(rows):
        nxt = rows[i + 1][1] if i + 1 < len(rows) else (utt_end if utt_end is not None else t0)
        e = t1 if t1 is not None and t1 > t0 else max(nxt, t0)
        try:
            out += _phones.normalize_segments([Segment(phone, t0, e)], phone_set, approximate)
        except UnknownPhone:
            errors.append(FieldError(fname, f"unknown {phone_set} phone {phone!r}", lineno))
    return None if len(errors) > n0 else out


def _finite(tok: str) -> float | None:
    try:
        v = float(tok)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _read_frames(path: Path, parameters: list[str], errors: list[FieldError]) -> np.ndarray | None:
    fname = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        errors.append(FieldError(fname, "not UTF-8 text"))
        return None
    lines = text.splitlines()
    if not lines:
        errors.append(FieldError(fname, "empty file: expected a header line", 1))
        return None
    header = [h.strip() for h in lines[0].split(",")]
    n0 = len(errors)
    if header != parameters:
        errors.append(
            FieldError(fname, f"header {header} disagrees with corpus.json parameters {parameters}", 1)
        )
    d = len(parameters)
    body = lines[1:]
    try:
        frames = np.loadtxt(io.StringIO("\n".join(body)), delimiter=",", dtype=np.float64, ndmin=2)
        ok = frames.shape[1] == d or frames.size == 0
    except ValueError:
        ok = False
    if not ok or not np.all(np.isfinite(frames)):
        # Slow path, only on bad files: find every bad line for the report.
        rows: list[list[float]] = []
        for lineno, raw in enumerate(body, 2):
            if not raw.strip():
                errors.append(FieldError(fname, "blank line", lineno))
                continue
            cells = raw.split(",")
            if len(cells) != d:
                errors.append(FieldError(fname, f"{len(cells)} values, expected {d}", lineno))
                continue
            try:
                vals = [float(c) for c in cells]
            except ValueError:
                errors.append(FieldError(fname, f"not a number in {raw.strip()!r}", lineno))
                continue
            bad = [parameters[j] for j, v in enumerate(vals) if not math.isfinite(v)]
            if bad:
                errors.append(FieldError(fname, f"NaN or infinite value in {', '.join(bad)}", lineno))
                continue
            rows.append(vals)
        frames = np.asarray(rows, dtype=np.float64).reshape(-1, d)
    if len(frames) == 0:
        errors.append(FieldError(fname, "no frames"))
    return None if len(errors) > n0 else frames


def _check_markers(path: Path, meta: _Meta, n_frames: int | None, errors: list[FieldError]) -> None:
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as e:  # numpy raises ValueError/OSError/EOFError on corrupt files
        errors.append(FieldError(path.name, f"not a readable .npy array: {e}"))
        return
    if arr.ndim != 3 or arr.shape[2] != 3:
        errors.append(FieldError(path.name, f"shape {arr.shape}, expected (frames, markers, 3)"))
        return
    if meta.marker_names is not None and arr.shape[1] != len(meta.marker_names):
        errors.append(
            FieldError(path.name, f"{arr.shape[1]} markers but corpus.json names {len(meta.marker_names)}")
        )
    if n_frames is not None and abs(arr.shape[0] - n_frames) > FRAME_TOLERANCE:
        errors.append(FieldError(path.name, f"{arr.shape[0]} frames but the .csv has {n_frames}"))


def load_corpus(directory: str | os.PathLike[str], *, approximate: bool = False) -> Corpus:
    """Read and check a ``lipsync-corpus/1`` directory. Phones are normalised from the corpus's
    ``phone_set`` (``approximate`` as in
    :func:`lipsync.phones.map_segments`; off by default: training labels should be exact). Raises
    :class:`CorpusError` listing every fault found, each naming its file and line."""
    root = Path(directory)
    errors: list[FieldError] = []
    if not root.is_dir():
        raise CorpusError(f"{root} is not a directory", [FieldError(str(root), "missing directory")])
    data = _load_json(root / "corpus.json", errors)
    meta = _check_meta(data, errors) if data is not None else None
    if meta is None:
        raise CorpusError(f"{len(errors)} fault(s) in corpus.json of {root}", errors)
    ids = meta.ids if meta.ids is not None else _discover(root)
    if not ids:
        errors.append(FieldError("corpus.json/utterances", "the corpus has no utterances"))
    utterances: list[Utterance] = []
    for uid in ids:
        n0 = len(errors)
        lab, csv = root / f"{uid}.lab", root / f"{uid}.csv"
        segs = frames = None
        if not lab.is_file():
            errors.append(FieldError(lab.name, "missing file"))
        else:
            segs = _read_labels(lab, meta.phone_set, approximate, errors)
        if not csv.is_file():
            errors.append(FieldError(csv.name, "missing file"))
        else:
            frames = _read_frames(csv, meta.parameters, errors)
        if segs is not None and frames is not None:
            expected = round(segs[-1].end * meta.frame_rate)
            if abs(len(frames) - expected) > FRAME_TOLERANCE:
                errors.append(
                    FieldError(
                        csv.name,
                        f"{len(frames)} frames but the labels last {segs[-1].end:g} s = {expected} frames "
                        f"at {meta.frame_rate:g} Hz (tolerance {FRAME_TOLERANCE})",
                    )
                )
        gestures: list[Segment] | None = None
        glab = root / f"{uid}.gestures.lab"
        if glab.is_file():
            gestures = _read_onsets(glab, meta.phone_set, approximate, errors,
                                    None if segs is None else segs[-1].end)
            if gestures is not None and segs is not None:
                if [s.phone for s in gestures] != [s.phone for s in segs]:
                    errors.append(FieldError(glab.name, f"phones differ from {lab.name}: one onset per "
                                                        "phone, in order"))
        markers = root / f"{uid}.markers.npy"
        if markers.is_file():
            _check_markers(markers, meta, None if frames is None else len(frames), errors)
        wav = root / f"{uid}.wav"
        if len(errors) == n0 and segs is not None and frames is not None:
            utterances.append(
                Utterance(
                    uid,
                    segs,
                    frames,
                    gestures,
                    wav if wav.is_file() else None,
                    markers if markers.is_file() else None,
                )
            )
    if errors:
        raise CorpusError(f"{len(errors)} fault(s) in the corpus at {root}", errors)
    return Corpus(
        meta.name,
        meta.frame_rate,
        meta.parameters,
        meta.units,
        meta.phone_set,
        utterances,
        root,
        meta.marker_names,
    )


# ---------------------------------------------------------------------------------------------- writing


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, new_file_mode())  # mkstemp's 0600 would survive the rename
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _atomic_copy(src: Path, dst: Path) -> None:
    if src.resolve() == dst.resolve():
        return
    fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".tmp")
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        os.chmod(tmp, new_file_mode())
        os.replace(tmp, dst)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _labels_text(segments: Sequence[Segment], phone_set: str) -> str:
    symbols = _phones.to_set([s.phone for s in segments], phone_set)
    return _labels.write_htk([Segment(p, s.start, s.end) for p, s in zip(symbols, segments, strict=True)])


def _csv_text(parameters: Sequence[str], frames: np.ndarray) -> str:
    buf = io.StringIO()
    buf.write(",".join(parameters) + "\n")
    # %.17g: float64 values survive the round trip exactly.
    np.savetxt(buf, np.asarray(frames, dtype=np.float64).reshape(len(frames), -1), delimiter=",", fmt="%.17g")
    return buf.getvalue()


def write_corpus(directory: str | os.PathLike[str], corpus: Corpus, *, phone_set: str | None = None) -> Path:
    """Write ``corpus`` as a ``lipsync-corpus/1`` directory (created if needed): ``<id>.lab``,
    ``<id>.csv``, ``<id>.gestures.lab`` where known, copies of ``<id>.wav`` / ``<id>.markers.npy``
    where the utterance points elsewhere, and ``corpus.json`` listing the utterances (written last).
    Labels are written in ``phone_set`` (default: the corpus's own). Each file is replaced atomically."""
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    target = phone_set or corpus.phone_set
    if target not in _phones.PHONE_SETS:
        raise ValueError(f"unknown phone set {target!r}")
    d = len(corpus.parameters)
    for u in corpus.utterances:
        if u.frames.ndim != 2 or u.frames.shape[1] != d:
            raise ValueError(f"utterance {u.id}: frames {u.frames.shape}, expected (T, {d})")
        _atomic_write(root / f"{u.id}.lab", _labels_text(u.segments, target).encode("utf-8"))
        _atomic_write(root / f"{u.id}.csv", _csv_text(corpus.parameters, u.frames).encode("utf-8"))
        if u.gestures is not None:
            _atomic_write(root / f"{u.id}.gestures.lab", _labels_text(u.gestures, target).encode("utf-8"))
        if u.wav is not None:
            _atomic_copy(Path(u.wav), root / f"{u.id}.wav")
        if u.markers is not None:
            _atomic_copy(Path(u.markers), root / f"{u.id}.markers.npy")
    meta: dict[str, object] = {
        "format": FORMAT,
        "name": corpus.name,
        # 50, not 50.0: the spec and other tools write integral rates as integers.
        "frame_rate": int(corpus.frame_rate) if float(corpus.frame_rate).is_integer() else corpus.frame_rate,
        "parameters": list(corpus.parameters),
        "units": dict(corpus.units),
        "phone_set": target,
        "utterances": corpus.ids(),
    }
    if corpus.marker_names is not None:
        meta["markers"] = {"names": list(corpus.marker_names)}
    _atomic_write(
        root / "corpus.json", (json.dumps(meta, indent=2, ensure_ascii=False) + "\n").encode("utf-8")
    )
    return root
