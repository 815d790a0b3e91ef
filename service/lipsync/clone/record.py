"""Recording a virtual speaker: the recipe behind ``lipsync clone record`` (models/README.md).

One file (over 500 lines) because it is one pipeline whose steps share a cache layout and the VTL
binding; each step is a function named after it below.

No facial motion-capture corpus can be downloaded here, so VocalTractLab's JD3 speaker (Birkholz;
GPL-3.0, imported lazily and only by this module) stands in for the speaker: its articulation follows
VTL's own rules (target approximation of gestures), not measured human movement. Steps, each cached
under the output directory so that a rerun resumes:

1. **Script.** A pool of several thousand generated sentences (:mod:`.sentences`) is transcribed by
   Festival's front end; a greedy set cover picks ``n`` sentences maximizing diphone and triphone
   coverage (Bailly et al. 2009, section 3.2). ``script.tsv``.
2. **Audio and acoustic segments.** Festival (``kal_diphone``) synthesizes each sentence: 16 kHz WAV
   and phone durations (``audio/``).
3. **Articulation.** The internal phones are mapped to VTL's German SAMPA through the reviewed table
   (``lipsync/data/phones.tsv``, column ``vtl``), with Festival's durations; VTL builds the gestural
   score, the tract-parameter sequence (19 parameters every 110 samples at 44.1 kHz) and the virtual
   EMA points (``vtlGesturalScoreToEma``, through ctypes on ``libVocalTractLabApi.so``; 200 Hz).
   VTL's audio synthesis is skipped: the corpus uses Festival's audio. ``vtl/<id>.npz`` + ``.ges.xml``.
4. **Fleshpoints.** :class:`FleshpointRig` turns EMA points and tract parameters into 3D trajectories
   of every vertex of the default face mesh at 50 Hz, in mm; see its docstring.
5. **Corpus.** The guided-PCA shape model (:mod:`lipsync.shape.model`) is fitted on the training
   sentences' markers; inverting it gives the parameter trajectories (``jaw1 lips1 lips2 lips3 jaw2
   lar1``) written with :func:`lipsync.corpus.write_corpus`, plus ``<id>.markers.npy``, Festival's WAV
   and ``<id>.gestures.lab`` (onsets of VTL's gestures, the reference gestural boundaries). The held-out
   sentences (10 %, with the paper's Figure-7 sentence) go to a second corpus, ``<out>-test``.
"""

from __future__ import annotations

import ctypes
import json
import os
import tempfile
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..segments import Segment
from .variability import UtteranceDraw, Variability, draw_utterance

FRAME_RATE = 50.0
#: VTL's 19 vocal-tract parameters, in the order of its tract-sequence files.
TRACT_PARAMS = [
    "HX",
    "HY",
    "JX",
    "JA",
    "LP",
    "LD",
    "VS",
    "VO",
    "TCX",
    "TCY",
    "TTX",
    "TTY",
    "TBX",
    "TBY",
    "TRX",
    "TRY",
    "TS1",
    "TS2",
    "TS3",
]
#: The EMA points ``vtlGesturalScoreToEma`` writes (x forward, y up, z lateral; cm).
EMA_POINTS = ["TB", "TM", "TT", "UL", "LL", "JAW"]
VTL_STATE_STEP = 110 / 44100.0

#: Which gesture tier carries each VTL consonant's constriction (measured with VTL 2.4.2: a single
#: consonant between two /a:/ gets its gesture on this tier only; affricates get two gestures).
CONSONANT_TIER = {
    **{c: "lip-gestures" for c in ("p", "b", "m", "f", "v", "pf")},
    **{
        c: "tongue-tip-gestures" for c in ("t", "d", "n", "l", "s", "z", "S", "Z", "T", "D", "ts", "tS", "dZ")
    },
    **{c: "tongue-body-gestures" for c in ("k", "g", "N", "C", "j", "x", "r", "R")},
    **{c: "glottal-shape-gestures" for c in ("h", "?")},
}
AFFRICATES = {"pf", "ts", "tS", "dZ"}


# --- VocalTractLab through ctypes ---------------------------------------------------------------------


class Vtl:
    """One initialised VocalTractLab API (one per process: the library keeps global state)."""

    def __init__(self) -> None:
        import vocaltractlab_cython as vtc  # GPL-3.0: the recording recipe only

        root = Path(vtc.__file__).parent
        self.lib = ctypes.CDLL(str(root / "libVocalTractLabApi.so"))
        for name in (
            "vtlInitialize",
            "vtlSegmentSequenceToGesturalScore",
            "vtlGesturalScoreToTractSequence",
            "vtlGesturalScoreToEma",
        ):
            getattr(self.lib, name).restype = ctypes.c_int
        self.lib.vtlSegmentSequenceToGesturalScore.argtypes = [
            ctypes.c_char_p,
            ctypes.c_char_p,
            ctypes.c_bool,
        ]
        self.lib.vtlGesturalScoreToTractSequence.argtypes = [ctypes.c_char_p, ctypes.c_char_p]
        self.lib.vtlGesturalScoreToEma.argtypes = [ctypes.c_char_p, ctypes.c_char_p]
        speaker = root / "resources" / "JD3.speaker"
        rc = self.lib.vtlInitialize(str(speaker).encode())
        if rc != 0:
            raise RuntimeError(f"vtlInitialize({speaker}) failed with {rc}")

    def articulate(
        self,
        vtl_segments: Sequence[tuple[str, float]],
        workdir: Path,
        transform: Callable[[str], str] | None = None,
        ema: bool = True,
    ) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
        """Run VTL on ``(symbol, duration_s)`` pairs: (gestural score XML, tract states (N, 19) every
        110/44100 s, EMA times (M,), EMA points (M, 18) in cm). ``transform`` rewrites the gestural
        score between VTL's score and its articulation (the recipe's variability); ``ema=False``
        skips the virtual EMA (about 40 % of VTL's time; recipe v2 does not use it): times and
        points then come back empty, (0,) and (0, 18)."""
        workdir.mkdir(parents=True, exist_ok=True)
        seg, ges, tract, ema_f = (workdir / n for n in ("seg.txt", "ges.xml", "tract.txt", "ema.txt"))
        seg.write_text(vtl_segment_file(vtl_segments))
        for f in (ges, tract, ema_f):
            if f.exists():
                f.unlink()
        rc = self.lib.vtlSegmentSequenceToGesturalScore(str(seg).encode(), str(ges).encode(), False)
        if rc != 0:
            raise RuntimeError(f"vtlSegmentSequenceToGesturalScore failed with {rc}")
        if transform is not None:
            ges.write_text(transform(ges.read_text()))
        steps = [(self.lib.vtlGesturalScoreToTractSequence, tract)]
        if ema:
            steps.append((self.lib.vtlGesturalScoreToEma, ema_f))
        for fn, target in steps:
            rc = fn(str(ges).encode(), str(target).encode())
            if rc != 0:
                raise RuntimeError(f"{fn.__name__} failed with {rc}")
        t, pts = parse_ema(ema_f.read_text()) if ema else (np.zeros(0), np.zeros((0, 3 * len(EMA_POINTS))))
        return ges.read_text(), parse_tract_sequence(tract.read_text()), t, pts


def vtl_segment_file(segments: Sequence[tuple[str, float]]) -> str:
    """VTL segment-sequence text: one ``name = X; duration_s = D;`` line per segment; an empty name
    is a pause."""
    return "".join(f"name = {s}; duration_s = {d:.6f};\n" for s, d in segments)


def to_vtl(segments: Sequence[Segment]) -> list[tuple[str, float]]:
    """Internal-phone segments -> VTL ``(symbol, duration)``: the ``vtl`` column of the phone table
    (several symbols join into one VTL segment, e.g. ``er`` -> ``96``, an r-diphthong); ``pau`` -> ''."""
    from ..phones import info

    return [("".join(info(s.phone).vtl), s.duration) for s in segments]


def parse_tract_sequence(text: str) -> np.ndarray:
    """Tract states (N, 19) from a VTL tract-sequence file (comment lines, the glottis model's name,
    the state count, then a glottis line and a tract line per state)."""
    rows = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    n = int(rows[1])
    out = np.array([[float(x) for x in rows[3 + 2 * i].split()] for i in range(n)], dtype=np.float64)
    if out.shape[1] != len(TRACT_PARAMS):
        raise ValueError(f"tract sequence has {out.shape[1]} parameters, expected {len(TRACT_PARAMS)}")
    return out


def parse_ema(text: str) -> tuple[np.ndarray, np.ndarray]:
    """(times (M,) s, points (M, 18) cm) from VTL's EMA file (``#comment``, a header, rows of
    ``time TB-x TB-y TB-z ... JAW-z``)."""
    rows = [ln for ln in text.splitlines()[2:] if ln.strip()]
    arr = np.array([[float(x) for x in ln.split()] for ln in rows], dtype=np.float64)
    return arr[:, 0], arr[:, 1:]


@dataclass
class Gesture:
    tier: str
    value: str
    start: float
    end: float


def parse_gestural_score(xml: str) -> list[Gesture]:
    """Non-neutral gestures of a VTL gestural score (tier, value, start, end in seconds)."""
    root = ET.fromstring(xml)
    out: list[Gesture] = []
    for seq in root.iter("gesture_sequence"):
        t = 0.0
        tier = seq.get("type", "")
        for g in seq.iter("gesture"):
            d = float(g.get("duration_s", "0"))
            if g.get("neutral", "0") == "0":
                out.append(Gesture(tier, g.get("value", ""), t, t + d))
            t += d
    return out


def gestural_boundaries(
    segments: Sequence[Segment],
    vtl_symbols: Sequence[str],
    gestures: Sequence[Gesture],
    min_duration: float = 0.02,
) -> list[Segment]:
    """The reference gestural segmentation: the same phones as ``segments`` (P), each starting at
    the onset of its VTL gesture. A consonant's onset is that of the next unused gesture on its
    constriction tier (:data:`CONSONANT_TIER`); a vowel after a consonant starts when that
    consonant's constriction gesture ends (its release), otherwise at its own vowel-gesture onset;
    a pause starts at its acoustic onset. Onsets are then made increasing (``min_duration`` apart)
    and the last segment ends with the utterance."""
    by_tier: dict[str, list[Gesture]] = {}
    for g in gestures:
        by_tier.setdefault(g.tier, []).append(g)
    ptr: dict[str, int] = {}

    def next_on(tier: str, not_before: float) -> Gesture | None:
        lst = by_tier.get(tier, [])
        i = ptr.get(tier, 0)
        # Skip gestures that ended well before this phone (they belong to earlier phones).
        while i < len(lst) and lst[i].end < not_before:
            i += 1
        if i >= len(lst):
            return None
        ptr[tier] = i + 1
        return lst[i]

    onsets: list[float] = []
    last_release: float | None = None
    for seg, sym in zip(segments, vtl_symbols, strict=True):
        if not sym:
            onsets.append(seg.start)
            last_release = None
            continue
        tier = CONSONANT_TIER.get(sym)
        if tier is not None:
            gc = next_on(tier, seg.start - 0.05)
            if gc is None:
                onsets.append(seg.start)
                last_release = None
                continue
            if sym in AFFRICATES:
                g2 = next_on(tier, seg.start - 0.05)
                end = g2.end if g2 is not None else gc.end
            else:
                end = gc.end
            onsets.append(gc.start)
            last_release = end
        else:
            gv = next_on("vowel-gestures", seg.start - 0.05)
            # diphthongs and r-diphthongs have a second vowel gesture: consume it too.
            while (
                ptr.get("vowel-gestures", 0) < len(by_tier.get("vowel-gestures", []))
                and by_tier["vowel-gestures"][ptr["vowel-gestures"]].start < seg.end - 0.03
            ):
                ptr["vowel-gestures"] += 1
            if last_release is not None:
                onsets.append(min(last_release, seg.start))
            elif gv is not None:
                onsets.append(gv.start)
            else:
                onsets.append(seg.start)
            last_release = None
    end = segments[-1].end
    fixed: list[float] = []
    for i, t in enumerate(onsets):
        lo = fixed[-1] + min_duration if fixed else 0.0
        hi = end - min_duration * (len(onsets) - i)
        fixed.append(min(max(t, lo), hi))
    fixed[0] = 0.0
    return [
        Segment(s.phone, fixed[i], fixed[i + 1] if i + 1 < len(fixed) else end)
        for i, s in enumerate(segments)
    ]


def resample(
    times: np.ndarray, values: np.ndarray, n_frames: int, frame_rate: float = FRAME_RATE
) -> np.ndarray:
    """Linear interpolation of ``values`` (M, D) sampled at ``times`` (M,) onto frames k / frame_rate,
    k = 0..n_frames-1 (the corpus convention); held constant beyond the ends. Returns (n_frames, D)."""
    t = np.arange(n_frames) / frame_rate
    return np.stack([np.interp(t, times, values[:, j]) for j in range(values.shape[1])], axis=1)


# --- the recipe's options ---------------------------------------------------------------------------

#: Version of the recording recipe (2: human-scale visible articulation and between-token variability).
RECIPE_VERSION = 2


@dataclass(frozen=True)
class Recipe:
    """What a recording depends on beyond its script: the variability ``seed`` and magnitudes.
    Stored in ``recipe.json``; a cache recorded with other options is refused (:func:`check_recipe`)."""

    seed: int = 2009
    variability: Variability = field(default_factory=Variability)

    def draw(self, uid: str) -> UtteranceDraw:
        return draw_utterance(self.seed, uid, self.variability)

    def as_dict(self) -> dict[str, Any]:
        return {"version": RECIPE_VERSION, "seed": self.seed, "variability": self.variability.as_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Recipe:
        return cls(seed=int(d["seed"]), variability=Variability(**d["variability"]))


def check_recipe(out: Path, recipe: Recipe) -> None:
    """Write ``out/recipe.json``, or check that the one there (a cache being resumed) matches.
    Raises :class:`~lipsync.errors.InvalidInput` when it does not."""
    from ..errors import FieldError, InvalidInput

    path = out / "recipe.json"
    want = recipe.as_dict()
    if path.is_file():
        have = json.loads(path.read_text())
        if have != want:
            raise InvalidInput(
                f"{out} was recorded with another recipe: {have}",
                [FieldError("out", f"holds a recording made with {have}; use a new directory for {want}")],
            )
        return
    if (out / "vtl").is_dir() and any((out / "vtl").glob("*.npz")):
        raise InvalidInput(
            f"{out} holds a recording of recipe v1 (no recipe.json)",
            [FieldError("out", "holds a v1 recording; use a new directory")],
        )
    path.write_text(json.dumps(want, indent=2) + "\n")


# --- articulation frames and the visible channels ------------------------------------------------


@dataclass
class ArticulatoryFrames:
    """VTL's outputs at 50 Hz for one utterance: tract (T, 19) (cm / degrees) and EMA (T, 18) (cm)."""

    tract: np.ndarray
    ema: np.ndarray

    def param(self, name: str) -> np.ndarray:
        return self.tract[:, TRACT_PARAMS.index(name)]

    def point(self, name: str) -> np.ndarray:
        """(T, 2): forward (x) and up (y) coordinates of an EMA point, mm."""
        j = EMA_POINTS.index(name)
        return 10.0 * self.ema[:, 3 * j : 3 * j + 2]


def pause_lp(arts: Sequence[ArticulatoryFrames], segs: Sequence[Sequence[Segment]]) -> float:
    """VTL's lip protrusion LP (cm) at rest: its median over the frames inside pauses."""
    vals = []
    for art, ss in zip(arts, segs, strict=True):
        lp = art.param("LP")
        for s in ss:
            if s.phone == "pau":
                k0, k1 = int(np.ceil(s.start * FRAME_RATE)), int(s.end * FRAME_RATE)
                vals.append(lp[k0 : min(k1 + 1, len(lp))])
    cat = np.concatenate(vals) if vals else np.concatenate([a.param("LP") for a in arts])
    return float(np.median(cat))


def channels_for(
    art: ArticulatoryFrames,
    segments: Sequence[Segment],
    onsets: Sequence[float] | np.ndarray,
    lp_rest: float,
    draw: UtteranceDraw,
    var: Variability,
    gestures: Sequence[Gesture] | None = None,
) -> dict[str, np.ndarray]:
    """The visible channels (:func:`lipsync.clone.articulation.visible_channels`) of one recorded
    utterance: its target score from the gestural onsets, with the token gains and time constants
    of its variability draw; the lip closures and labiodental contacts from VTL's lip ``gestures``
    (its varied gestural score)."""
    from .articulation import BASE_TAU, target_score, visible_channels
    from .variability import token_gains, token_taus

    n = len(segments)
    score = target_score(segments, onsets, token_gains(n, draw, var), token_taus(n, draw, var, BASE_TAU))
    lips = None
    if gestures is not None:
        lips = [(g.value, g.start, g.end) for g in gestures if g.tier == "lip-gestures"]
    return visible_channels(
        score, len(art.tract), art.param("LD"), art.param("LP"), lp_rest, FRAME_RATE, lips, segments
    )


# --- the recipe --------------------------------------------------------------------------------------


def _log(msg: str) -> None:
    print(time.strftime("%H:%M:%S"), msg, flush=True)


def make_script(out: Path, n: int, pool_size: int = 6000, seed: int = 2009) -> list[tuple[str, str]]:
    """Step 1: ``[(id, text)]`` of the selected sentences, cached in ``script.tsv`` with the
    selection's coverage in ``script.json``."""
    from .sentences import candidate_pool, festival_phones, greedy_select

    path = out / "script.tsv"
    if path.is_file():
        rows = [ln.split("\t", 1) for ln in path.read_text().splitlines() if ln.strip()]
        if len(rows) == n:
            return [(a, b) for a, b in rows]
    pool = candidate_pool(pool_size, seed)
    _log(f"transcribing {len(pool)} candidate sentences with Festival")
    with tempfile.TemporaryDirectory() as tmp:
        phones = festival_phones(pool, tmp)
    sel = greedy_select(phones, n)
    script = [(f"jd3_{k:04d}", pool[i]) for k, i in enumerate(sel.indices)]
    path.write_text("".join(f"{a}\t{b}\n" for a, b in script))
    (out / "script.json").write_text(
        json.dumps(
            {
                "pool_size": len(pool),
                "seed": seed,
                "selected": len(script),
                "diphones_selected": sel.diphones,
                "diphones_pool": sel.pool_diphones,
                "triphones_selected": sel.triphones,
                "triphones_pool": sel.pool_triphones,
            },
            indent=2,
        )
        + "\n"
    )
    _log(
        f"selected {len(script)} sentences: {sel.diphones}/{sel.pool_diphones} diphones, "
        f"{sel.triphones}/{sel.pool_triphones} triphones of the pool"
    )
    return script


def synthesize_audio(out: Path, script: Sequence[tuple[str, str]], recipe: Recipe | None = None) -> None:
    """Step 2: Festival WAV + segments per sentence under ``audio/`` (skips those present), each at
    its drawn speaking rate (Festival's ``Duration_Stretch``)."""
    from ..tts import festival_batch

    rc = recipe if recipe is not None else Recipe()
    audio = out / "audio"
    todo = [
        (i, t) for i, t in script if not ((audio / f"{i}.wav").is_file() and (audio / f"{i}.segs").is_file())
    ]
    for c in range(0, len(todo), 100):
        part = todo[c : c + 100]
        festival_batch([t for _, t in part], audio, [i for i, _ in part],
                       stretch=[rc.draw(i).rate for i, _ in part])
        _log(f"festival: {c + len(part)}/{len(todo)}")


def festival_segments(out: Path, uid: str) -> list[Segment]:
    """Internal-phone segments of one recorded sentence (pauses merged)."""
    from ..phones import normalize_segments
    from ..tts import merge_pauses, parse_festival_segs

    f = out / "audio" / f"{uid}.segs"
    return merge_pauses(normalize_segments(parse_festival_segs(f.read_text(), str(f)), "festival"))


_WORKER: dict[str, Vtl] = {}


def _articulate_one(out: str, uid: str, recipe: dict[str, Any] | None = None) -> tuple[str, float]:
    """Step 3 for one sentence, in a worker process: VTL gestural score (varied by the recipe's
    draw, :func:`lipsync.clone.variability.perturb_score`), tract sequence and EMA, saved as
    ``vtl/<id>.npz`` (+ ``<id>.ges.xml``, the varied score). Returns (id, seconds)."""
    from .variability import perturb_score

    t0 = time.time()
    root = Path(out)
    rc = Recipe.from_dict(recipe) if recipe is not None else Recipe()
    if "vtl" not in _WORKER:
        _WORKER["vtl"] = Vtl()
    segs = festival_segments(root, uid)
    vseg = to_vtl(segs)
    draw = rc.draw(uid)
    with tempfile.TemporaryDirectory(prefix=f"vtl-{uid}-") as tmp:
        xml, tract, ema_t, ema = _WORKER["vtl"].articulate(
            vseg, Path(tmp), lambda x: perturb_score(x, draw, rc.variability), ema=False
        )
    dur = segs[-1].end
    n = int(round(dur * FRAME_RATE))
    tract50 = resample(np.arange(len(tract)) * VTL_STATE_STEP, tract, n)
    ema50 = resample(ema_t, ema, n) if len(ema_t) else np.zeros((n, ema.shape[1]))  # v2: no EMA
    gest = gestural_boundaries(segs, [s for s, _ in vseg], parse_gestural_score(xml))
    d = root / "vtl"
    (d / f"{uid}.ges.xml").write_text(xml)
    tmpf = d / f".{uid}.tmp.npz"
    np.savez(
        tmpf,
        tract=tract50,
        ema=ema50,
        gesture_starts=np.array([g.start for g in gest]),
        gesture_ends=np.array([g.end for g in gest]),
    )
    os.replace(tmpf, d / f"{uid}.npz")
    return uid, time.time() - t0


def articulate_all(out: Path, ids: Sequence[str], jobs: int, recipe: Recipe | None = None) -> None:
    """Step 3 for every sentence not yet cached, in ``jobs`` processes."""
    (out / "vtl").mkdir(parents=True, exist_ok=True)
    todo = [i for i in ids if not (out / "vtl" / f"{i}.npz").is_file()]
    if not todo:
        return
    _log(f"VocalTractLab: {len(todo)} sentences in {jobs} process(es)")
    t0 = time.time()
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as ex:
        rd = (recipe if recipe is not None else Recipe()).as_dict()
        futs = [ex.submit(_articulate_one, str(out), i, rd) for i in todo]
        for k, f in enumerate(as_completed(futs), 1):
            uid, sec = f.result()
            if k % 10 == 0 or k == len(todo):
                _log(f"vtl {k}/{len(todo)} ({uid}: {sec:.1f} s; {time.time() - t0:.0f} s so far)")


def load_articulation(out: Path, uid: str) -> tuple[ArticulatoryFrames, np.ndarray]:
    """(frames, gestural onsets (P,)) of one cached sentence."""
    with np.load(out / "vtl" / f"{uid}.npz", allow_pickle=False) as z:
        return ArticulatoryFrames(z["tract"], z["ema"]), z["gesture_starts"]


def held_out_ids(ids: Sequence[str]) -> list[str]:
    """Every tenth sentence of the script, starting with the first (the Figure-7 sentence)."""
    return [u for k, u in enumerate(ids) if k % 10 == 0]


def incisor_on_mean_face(rig: Any, mean_face: np.ndarray) -> np.ndarray:
    """The upper incisors' edge (3,) where the appearance model puts its teeth for the shape
    model's mean face ``mean_face`` (V, 3) (:func:`lipsync.appearance.mouth.build_mouth`)."""
    from ..appearance.mouth import build_mouth
    from .rig import upper_incisor_edge

    m = rig.mesh
    return upper_incisor_edge(build_mouth(mean_face, m.triangles, m.mouth_opening, m.regions["chin"]))


def assemble(
    out: Path,
    script: Sequence[tuple[str, str]],
    test_dir: Path | None = None,
    spec: list[dict[str, Any]] | None = None,
    recipe: Recipe | None = None,
) -> dict[str, Any]:
    """Steps 4-5: visible channels, markers, shape model (with its closure component), parameter
    trajectories, and the two corpora (``out`` = training sentences, ``test_dir`` = held-out).
    Returns the recording summary (also written to ``recording.json``)."""
    from ..bundle import write_bundle
    from ..corpus import Corpus, Utterance, write_corpus
    from ..shape.model import DEFAULT_SPEC, fit_guided_pca
    from .rig import CONDYLE, JAW_NEUTRAL_MM, FleshpointRig
    from .sentences import coverage
    from .variability import summary as variability_summary

    rc = recipe if recipe is not None else Recipe()
    test_dir = test_dir if test_dir is not None else out.with_name(out.name + "-test")
    ids = [i for i, _ in script]
    test_ids = set(held_out_ids(ids))
    train_ids = [u for u in ids if u not in test_ids]
    arts = {u: load_articulation(out, u) for u in ids}
    segs = {u: festival_segments(out, u) for u in ids}
    lp_rest = pause_lp([arts[u][0] for u in ids], [segs[u] for u in ids])
    chans = {
        u: channels_for(arts[u][0], segs[u], arts[u][1], lp_rest, rc.draw(u), rc.variability,
                        parse_gestural_score((out / "vtl" / f"{u}.ges.xml").read_text()))
        for u in ids
    }
    hy = {u: arts[u][0].param("HY") for u in ids}
    ref: dict[str, Any] = {"HY": float(np.mean(np.concatenate(list(hy.values())))), "LP_rest": lp_rest}
    rig = FleshpointRig({**ref, "incisor": np.zeros(3)})
    # The labiodental target is the upper incisors' edge of the appearance model, which is built on
    # the shape model's mean face: a fixed point, reached in a few steps (the labiodentals move the
    # mean little).
    neutral = rig.mesh.vertices
    mean_face = neutral
    lab = [(chans[u]["labiodental"] > 0.5) for u in train_ids]
    if any(m.any() for m in lab):
        rig.ref["labiodental_from"] = np.concatenate(
            [rig.lower_midline(chans[u])[m] for u, m in zip(train_ids, lab, strict=True)]
        ).mean(axis=0)
    for _ in range(3):
        rig.ref["incisor"] = incisor_on_mean_face(rig, mean_face)
        d_all = [rig.displacements(chans[u], hy[u], physical=False) for u in train_ids]
        d_mean = np.concatenate(d_all).mean(0)
        mean_face = neutral + rig.W @ d_mean
    ref["incisor"] = rig.ref["incisor"].tolist()
    if "labiodental_from" in rig.ref:
        ref["labiodental_from"] = rig.ref["labiodental_from"].tolist()
    test_dir.mkdir(parents=True, exist_ok=True)

    def marker_path(u: str) -> Path:
        # Written where the corpus keeps it, so write_corpus has nothing to copy.
        return (test_dir if u in test_ids else out) / f"{u}.markers.npy"

    for u in ids:  # the physical markers (lips never cross): what a motion capture would see
        np.save(marker_path(u), rig.markers(chans[u], hy[u]).astype(np.float32))
    _log("markers written; fitting the guided PCA on the virtual (crossing) lips")
    # Every other frame is enough for the fit (50 Hz frames are strongly correlated).
    train_virtual = np.concatenate([rig.markers(chans[u], hy[u], physical=False)[::2] for u in train_ids])
    model, fit_report = fit_guided_pca(train_virtual, spec or DEFAULT_SPEC, mesh=rig.mesh)
    del train_virtual
    model.closure = rig.closure_basis()
    model.contact = rig.inner[rig.pairs].astype(np.int64)
    jaw_train = np.concatenate([chans[u]["jaw"] for u in train_ids])
    model.anatomy = {
        "upper_incisor_mm": ref["incisor"],
        "jaw_neutral_mm": JAW_NEUTRAL_MM,
        "jaw_mean_mm": float(jaw_train.mean()),
        "jaw_lever_mm": float(rig.lever),
        "condyle_mm": [float(x) for x in CONDYLE],
    }
    test_markers = np.concatenate([np.load(marker_path(u)) for u in sorted(test_ids)]).astype(np.float64)
    held = model.evaluate(test_markers)
    del test_markers
    _log(
        f"shape model: {fit_report['variance_explained_total']:.4f} of the variance, "
        f"held-out RMSE {held['rmse_mm']:.3f} mm"
    )
    section, arrays = model.to_bundle()
    write_bundle(out / "shape_model", {"name": "jd3-shape", "shape": section}, {"shape": arrays})
    utts: dict[str, list[Utterance]] = {"train": [], "test": []}
    for u in ids:
        art, onsets = arts[u]
        # the parameters carry the lips' compression in a closure (the virtual lips)
        params = model.invert(rig.markers(chans[u], hy[u], physical=False))
        s = segs[u]
        ends = list(onsets[1:]) + [s[-1].end]
        gest = [Segment(x.phone, float(a), float(b)) for x, a, b in zip(s, onsets, ends, strict=True)]
        utts["test" if u in test_ids else "train"].append(
            Utterance(
                id=u,
                segments=s,
                frames=params,
                gestures=gest,
                wav=out / "audio" / f"{u}.wav",
                markers=marker_path(u),
            )
        )
    units = {p: "sd" for p in model.parameters}
    for key, d in (("train", out), ("test", test_dir)):
        corpus = Corpus(
            name="jd3" if key == "train" else "jd3-test",
            frame_rate=FRAME_RATE,
            parameters=list(model.parameters),
            units=units,
            phone_set="internal",
            utterances=utts[key],
            marker_names=[f"v{i:03d}" for i in range(rig.mesh.n_vertices)],
        )
        write_corpus(d, corpus)
    texts = dict(script)
    (test_dir / "script.tsv").write_text("".join(f"{u}\t{texts[u]}\n" for u in ids if u in test_ids))
    all_phones = [[x.phone for x in segs[u]] for u in ids]
    summary = {
        "speaker": "VocalTractLab JD3 (virtual), Festival kal_diphone audio",
        "sentences": len(ids),
        "train": len(utts["train"]),
        "test": len(utts["test"]),
        "duration_s": float(sum(segs[u][-1].end for u in ids)),
        "coverage": coverage(all_phones),
        "script": json.loads((out / "script.json").read_text()) if (out / "script.json").is_file() else {},
        "shape_model": {**fit_report, "held_out": held},
        "reference_posture": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in ref.items()},
        "recipe": rc.as_dict(),
        "variability": variability_summary(rc.variability, [rc.draw(u) for u in ids]),
    }
    (out / "recording.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def check_options(n_sentences: int, jobs: int, pool_size: int, out: Path,
                  test_dir: Path | None = None) -> None:
    """Every fault of :func:`record`'s options, before Festival runs: at least 2 sentences (every
    tenth, the first included, is held out, and the rest must fit the shape model), a pool of at least
    that many candidates, at least one worker, a held-out corpus apart from the training one. Raises
    :class:`~lipsync.errors.InvalidInput`."""
    from ..errors import FieldError, InvalidInput

    def count(v: object) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    errors: list[FieldError] = []
    if not count(n_sentences) or n_sentences < 2:
        errors.append(FieldError("sentences", f"at least 2 (one in ten is held out), got {n_sentences!r}"))
    if not count(pool_size) or pool_size < 1 or (count(n_sentences) and pool_size < n_sentences):
        errors.append(FieldError("pool", f"must be at least the number of sentences, got {pool_size!r}"))
    if not count(jobs) or jobs < 1:
        errors.append(FieldError("jobs", f"at least 1 worker process, got {jobs!r}"))
    held = test_dir if test_dir is not None else out.with_name(out.name + "-test")
    if held.resolve() == out.resolve():
        errors.append(FieldError("test_out", f"{held} is the training corpus too"))
    if errors:
        raise InvalidInput(f"{len(errors)} fault(s) in the recording options", errors)


def record(
    out: str | os.PathLike[str],
    n_sentences: int = 350,
    jobs: int = 2,
    *,
    test_dir: str | None = None,
    pool_size: int = 6000,
    recipe: Recipe | None = None,
    log: Callable[[str], None] = _log,
) -> dict[str, Any]:
    """The whole recipe (resumable): script, Festival audio, VTL articulation, corpora. Options are
    checked first (:func:`check_options`), then the cache's ``recipe.json`` (:func:`check_recipe`)."""
    root = Path(out)
    rc = recipe if recipe is not None else Recipe()
    check_options(n_sentences, jobs, pool_size, root, Path(test_dir) if test_dir else None)
    root.mkdir(parents=True, exist_ok=True)
    check_recipe(root, rc)
    t0 = time.time()
    script = make_script(root, n_sentences, pool_size)
    synthesize_audio(root, script, rc)
    articulate_all(root, [i for i, _ in script], jobs, rc)
    summary = assemble(root, script, Path(test_dir) if test_dir else None, recipe=rc)
    log(
        f"recording done in {time.time() - t0:.0f} s: {summary['sentences']} sentences, "
        f"{summary['duration_s']:.0f} s of speech"
    )
    return summary


def check_vtl_inventory() -> dict[str, list[str]]:
    """Which VTL symbols of the phone table VTL turns into a gesture and which fall through to a
    pause: ``{"ok": [...], "pause": [...]}`` (each phone between two /a:/)."""
    from ..phones import info, inventory

    vtl = Vtl()
    res: dict[str, list[str]] = {"ok": [], "pause": []}
    with tempfile.TemporaryDirectory() as tmp:
        for p in inventory():
            sym = "".join(info(p).vtl)
            if not sym:
                continue
            xml, *_ = vtl.articulate(
                [("", 0.1), ("a:", 0.15), (sym, 0.1), ("a:", 0.15), ("", 0.1)], Path(tmp)
            )
            g = parse_gestural_score(xml)
            n_vowel = len([x for x in g if x.tier == "vowel-gestures"])
            consonant = [
                x
                for x in g
                if x.tier in set(CONSONANT_TIER.values()) - {"glottal-shape-gestures"}
                or (x.tier == "glottal-shape-gestures" and x.value not in ("modal",))
            ]
            (res["ok"] if consonant or n_vowel > 3 else res["pause"]).append(f"{p}:{sym}")
    return res
