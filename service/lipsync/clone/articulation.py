"""Visible articulation of the virtual speaker, recipe v2: phone-class targets in millimetres,
calibrated to published human ranges, reached by VocalTractLab's timing.

VocalTractLab's JD3 model (:mod:`.record`) gives human-like *timing* (gestures lead the acoustic
segments, the lip gestures of bilabials and labiodentals, anticipatory rounding) but not
human *magnitudes*: its jaw moves a few degrees, its lip distance ``LD`` is the same for /a/ and /t/
and it has no spreading. So the visible channels are built here:

===============  ==============================================  ===================================
channel          what (mm unless stated)                         from
===============  ==============================================  ===================================
``jaw``          lower-incisor drop below closed teeth           targets per phone (:data:`VOWELS`,
                                                                 :data:`CONSONANTS`)
``aperture``     inner-lip midline gap; negative = compression   targets; over VTL's lip-closure
                 (the "virtual target" beyond contact)           gestures :data:`BILABIAL_COMPRESSION_MM`
                                                                 (:func:`lip_intervals`); softly
                                                                 limited by VTL's ``LD``
``spread``       active spreading, 0 (rest) .. 1 (/iy/)          targets
``labiodental``  0..1: lower lip drawn to the upper incisors     VTL's labiodental lip gestures
``protrusion``   both lips forward of rest                       VTL's ``LP`` (anticipatory rounding)
                                                                 minus spreading retraction
===============  ==============================================  ===================================

Targets switch at the reference gestural onsets (``gestural_boundaries`` of :mod:`.record`: a
consonant at its constriction gesture's onset, a vowel at the preceding consonant's release, a
pause at its acoustic onset) and are approached by VTL's own dynamics, the target approximation
model (Birkholz 2007; Prom-on, Xu & Birkholz 2009): a critically damped third-order system, here
three cascaded first-order lags of time constant ``tau`` (:func:`target_approximation`). Short
segments therefore undershoot their targets (Lindblom 1963). A consonant sets only the part of a
channel it constrains: its target is ``alpha * own + (1 - alpha) * context`` (the mean of the
neighbouring vowel targets), so /h/ (alpha 0) takes its vowels' jaw and /s/ (alpha 0.9) holds the
jaw high whatever the vowel.

Sources of the ranges (inner-lip aperture, width, protrusion, jaw opening in running speech):
:data:`HUMAN_RANGES` (also printed in the clone's REPORT.md). All pure numpy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..segments import Segment

#: Simulation step of the target approximation (s): VTL's own tract-state step.
STEP = 110 / 44100.0

# (jaw mm, aperture mm, spread 0..1) per vowel: a diphthong has two (first half, second half).
_V = tuple[float, float, float]
VOWELS: dict[str, tuple[_V, ...]] = {
    "aa": ((16.0, 25.0, 0.15),),
    "ae": ((15.0, 22.5, 0.5),),
    "ah": ((13.5, 21.0, 0.15),),
    "ao": ((15.0, 22.0, 0.0),),
    "eh": ((8.0, 10.5, 0.6),),
    "ih": ((5.0, 7.5, 0.75),),
    "iy": ((4.0, 6.5, 1.0),),
    "ey": ((7.5, 9.5, 0.7), (4.5, 7.0, 1.0)),
    "uh": ((6.0, 6.5, 0.0),),
    "uw": ((4.5, 4.5, 0.0),),
    "ow": ((8.5, 9.5, 0.0), (5.5, 5.5, 0.0)),
    "er": ((6.0, 7.0, 0.1),),
    "aw": ((15.0, 20.0, 0.15), (6.0, 6.5, 0.0)),
    "ay": ((15.0, 20.0, 0.2), (5.0, 7.5, 0.8)),
    "oy": ((10.0, 12.0, 0.0), (5.0, 7.5, 0.8)),
}
#: Rest posture (pauses): lips together or nearly, teeth slightly apart (the "freeway space").
REST: _V = (1.5, 0.5, 0.0)

#: Virtual aperture target of a bilabial closure (mm): the lips aim beyond contact (compression).
BILABIAL_COMPRESSION_MM = -7.0
#: Time-constant multiplier of the closing movement (relative to the aperture's): with it the lips
#: meet about 30 ms before the acoustic onset, as VTL's own lip distance did in recipe v1.
CLOSURE_TAU_SCALE = 1.75

#: Consonants: (jaw mm, alpha_jaw, aperture mm, alpha_aperture, spread, alpha_spread). Bilabials
#: leave the aperture mostly to VTL's closure (its LD, see :func:`visible_channels`).
CONSONANTS: dict[str, tuple[float, float, float, float, float, float]] = {
    **{c: (3.0, 0.6, BILABIAL_COMPRESSION_MM, 1.0, 0.0, 0.0) for c in ("p", "b", "m")},
    **{c: (2.5, 0.95, 3.0, 0.7, 0.0, 0.0) for c in ("f", "v")},
    **{c: (4.0, 0.7, 4.0, 0.6, 0.0, 0.0) for c in ("th", "dh")},
    **{c: (3.0, 0.7, 4.0, 0.6, 0.0, 0.0) for c in ("t", "d", "n")},
    "l": (4.0, 0.5, 5.0, 0.5, 0.0, 0.0),
    **{c: (2.0, 0.9, 3.0, 0.8, 0.4, 0.4) for c in ("s", "z")},
    **{c: (2.5, 0.85, 4.0, 0.7, 0.0, 0.7) for c in ("sh", "zh", "ch", "jh")},
    **{c: (4.0, 0.4, 6.0, 0.3, 0.0, 0.0) for c in ("k", "g", "ng")},
    "hh": (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    "r": (5.0, 0.4, 5.0, 0.5, 0.0, 0.6),
    "w": (4.0, 0.5, 3.0, 0.9, 0.0, 1.0),
    "y": (4.0, 0.5, 6.0, 0.4, 0.8, 0.6),
}
LABIODENTALS = frozenset({"f", "v"})
#: Target of the labiodental activation: beyond 1 (clipped), so that contact is reached early and held.
LABIODENTAL_TARGET = 1.5
#: Jaw opening held during a labiodental contact (mm).
LABIODENTAL_JAW_MM = 2.5
#: Lip constrictions that are always reached, and the shortest target interval they get (s).
CRITICAL = frozenset({"p", "b", "m", "f", "v"})
MIN_CRITICAL_S = 0.09
#: Neutral (schwa-like) posture towards which a token's undershoot draws its target.
NEUTRAL: _V = (6.0, 7.0, 0.2)

#: Time-constant multipliers of the channels relative to VTL's gesture time constant (12 ms): the
#: jaw is the heaviest articulator (opening movements of 100-150 ms, Tasko & McClean 2004).
TAU_SCALE = {"jaw": 1.15, "aperture": 0.9, "spread": 1.4, "labiodental": 1.0}
BASE_TAU = 0.012

#: Protrusion (mm) per cm of VTL's LP above its rest value, and the retraction of full spreading.
PROTRUSION_PER_LP_CM = 7.0
SPREAD_RETRACTION_MM = 1.5
#: Aperture limit from VTL's lip distance: mm per cm of LD (its closure, compression and timing).
LD_GAIN = 20.0
#: Width of the soft minimum of the target aperture and VTL's limit (mm).
SOFTMIN_MM = 1.0

#: Published ranges the recipe is calibrated to (the REPORT's "visible articulation" table).
HUMAN_RANGES: dict[str, dict[str, str]] = {
    "open vowels (aa ae ah ao)": {
        "aperture": "10-20 mm peak",
        "jaw": "8-15 mm",
        "source": "Fromkin 1964; Westbury 1994 (XRMB); Lindblom & Sundberg 1971",
    },
    "front unrounded (iy ih ey)": {
        "aperture": "5-8 mm",
        "width": "+3-8 mm vs rest (spread)",
        "source": "Fromkin 1964; Linker 1982; Abry & Boe 1986",
    },
    "rounded (uw uh ow w)": {
        "aperture": "3-6 mm",
        "width": "-8-15 mm vs rest",
        "protrusion": "+3-7 mm vs /iy/",
        "source": "Fromkin 1964; Linker 1982; Westbury & Hashi 1997",
    },
    "bilabials (p b m)": {
        "aperture": "0 mm (contact, lips compressed)",
        "timing": "lips close before the acoustic closure, peak velocity near contact",
        "source": "Loefqvist & Gracco 1997; Westbury & Hashi 1997",
    },
    "labiodentals (f v)": {
        "lip-teeth": "lower lip on the upper incisors",
        "source": "Ladefoged & Maddieson 1996",
    },
    "rest": {"aperture": "0-3 mm, lips together or nearly", "jaw": "1-3 mm (freeway space)",
             "source": "Westbury 1994"},
}


def target_approximation(
    times: np.ndarray, switch: np.ndarray, targets: np.ndarray, taus: np.ndarray, x0: float
) -> np.ndarray:
    """Trajectory (len(times),) of a critically damped third-order system (three cascaded
    first-order lags) whose target is ``targets[j]`` (J,) with time constant ``taus[j]`` from
    ``switch[j]`` (J,) increasing, s) to ``switch[j+1]``; state continuity across switches (the
    target approximation model of VTL). Starts at rest at ``x0``; ``times`` (N,) is an even grid."""
    n = len(times)
    out = np.empty(n)
    s1 = s2 = s3 = float(x0)
    j = 0
    dt = float(times[1] - times[0]) if n > 1 else STEP
    for i in range(n):
        while j + 1 < len(switch) and times[i] >= switch[j + 1]:
            j += 1
        a = float(np.exp(-dt / max(float(taus[j]), 1e-4)))
        tgt = float(targets[j])
        s1 = tgt + (s1 - tgt) * a
        s2 = s1 + (s2 - s1) * a
        s3 = s2 + (s3 - s2) * a
        out[i] = s3
    return out


@dataclass(frozen=True)
class TargetScore:
    """Piecewise-constant targets of the visible channels: ``switch`` (J,) s, and per channel a
    (J,) array of targets; ``tau`` (J,) the base time constant of each interval (s)."""

    switch: np.ndarray
    jaw: np.ndarray
    aperture: np.ndarray
    spread: np.ndarray
    labiodental: np.ndarray
    tau: np.ndarray


def _vowel_targets(phone: str) -> tuple[_V, ...] | None:
    if phone == "pau":
        return (REST,)
    return VOWELS.get(phone)


def target_score(
    segments: Sequence[Segment],
    onsets: Sequence[float] | np.ndarray,
    gains: Sequence[float] | np.ndarray | None = None,
    taus: Sequence[float] | np.ndarray | None = None,
) -> TargetScore:
    """The channels' target score for phones ``segments`` (P) starting at gestural ``onsets`` (P,)
    (the reference gestural boundaries). ``gains`` (P,): per-token target gain about
    :data:`NEUTRAL` (1 = the table's target; the recipe's undershoot variability); ``taus`` (P,):
    per-token time constants (default :data:`BASE_TAU`). A diphthong switches to its second target
    halfway through its interval; a consonant's target mixes its own with its context (the mean of
    the nearest vowel or pause targets on either side) by the alphas of :data:`CONSONANTS`."""
    p = len(segments)
    g = np.ones(p) if gains is None else np.asarray(gains, dtype=np.float64)
    tk = np.full(p, BASE_TAU) if taus is None else np.asarray(taus, dtype=np.float64)
    starts = [float(t) for t in onsets]
    # Critical lip constrictions are reached even in fast speech: a bilabial's or labiodental's
    # target interval lasts at least MIN_CRITICAL_S, starting earlier where Festival made it short.
    for k, s in enumerate(segments):
        if k and s.phone in CRITICAL:
            end = starts[k + 1] if k + 1 < p else float(segments[-1].end)
            starts[k] = min(starts[k], max(end - MIN_CRITICAL_S, starts[k - 1] + 0.03))
    ends = starts[1:] + [float(segments[-1].end)]
    vt: list[tuple[_V, ...] | None] = []
    for k, s in enumerate(segments):
        v = _vowel_targets(s.phone)
        if v is not None and s.phone != "pau":
            v = tuple(
                tuple(n + g[k] * (x - n) for x, n in zip(part, NEUTRAL, strict=True))  # type: ignore[misc]
                for part in v
            )
        vt.append(v)

    def context(k: int) -> np.ndarray:
        left = next((x[-1] for x in reversed(vt[:k]) if x is not None), None)
        right = next((x[0] for x in vt[k + 1 :] if x is not None), None)
        sides = [np.asarray(x) for x in (left, right) if x is not None]
        return np.mean(sides, axis=0) if sides else np.asarray(REST)

    sw: list[float] = []
    rows: list[tuple[float, float, float, float]] = []
    tau: list[float] = []
    for k, s in enumerate(segments):
        v = vt[k]
        if v is not None:
            n = len(v)
            for i, part in enumerate(v):
                sw.append(starts[k] + (ends[k] - starts[k]) * i / n)
                rows.append((part[0], part[1], part[2], 0.0))
                tau.append(tk[k])
            continue
        jaw, aj, ap, aa, sp, asp = CONSONANTS.get(s.phone, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        c = context(k)
        # a consonant's own target carries the token's gain too (stronger or weaker constriction)
        own = np.array([jaw, ap, sp])
        own = np.where(np.array([aj, aa, asp]) > 0, c + g[k] * (own - c), own)
        mix = np.array([aj, aa, asp])
        t = mix * own + (1 - mix) * c
        sw.append(starts[k])
        ld = LABIODENTAL_TARGET if s.phone in LABIODENTALS else 0.0
        rows.append((float(t[0]), float(t[1]), float(t[2]), ld))
        tau.append(tk[k])
    arr = np.asarray(rows, dtype=np.float64)
    return TargetScore(
        switch=np.asarray(sw), jaw=arr[:, 0], aperture=arr[:, 1], spread=arr[:, 2],
        labiodental=arr[:, 3], tau=np.asarray(tau),
    )


def softmin(a: np.ndarray, b: np.ndarray, width: float = SOFTMIN_MM) -> np.ndarray:
    """Smooth minimum of ``a`` and ``b`` (same shape): ``-w log(exp(-a/w) + exp(-b/w))``."""
    m = np.minimum(a, b)
    return m - width * np.log(np.exp(-(a - m) / width) + np.exp(-(b - m) / width))


def overlay(
    switch: np.ndarray, targets: np.ndarray, taus: np.ndarray,
    intervals: Sequence[tuple[float, float]], value: float, tau_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A target sequence (switch (J,), targets (J,), taus (J,)) with ``value`` imposed over each
    ``(start, end)`` interval (a gesture of another tier overlapping the phone sequence): the new
    sequence switches at every old switch and interval edge; time constants are kept, times
    ``tau_scale`` inside the intervals."""
    if not len(intervals):
        return switch, targets, taus
    edges = np.unique(np.concatenate([switch, np.asarray(intervals, dtype=np.float64).ravel()]))
    edges = edges[edges >= switch[0]]
    k = np.searchsorted(switch, edges, side="right") - 1
    tgt = targets[k].copy()
    tau = taus[k].copy()
    for a, b in intervals:
        inside = (edges >= a) & (edges < b)
        tgt[inside] = value
        tau[inside] *= tau_scale
    return edges, tgt, tau


def lip_intervals(
    gestures: Sequence[tuple[str, float, float]], segments: Sequence[Segment], kind: str
) -> list[tuple[float, float]]:
    """``(start, end)`` (s) over which the lips hold a constriction of ``kind`` (``"closure"``:
    /p b m/ and VTL's ``ll-labial-closure``; ``"dental"``: /f v/ and ``ll-dental-fricative``). For
    each such phone: from the onset of the lip gesture that overlaps it most (VTL's timing; 75 ms
    before the acoustic onset when there is none) to the later of the gesture's end and 10 ms
    before the phone's acoustic end (VTL's gestures end early; the constriction holds through the
    acoustic closure or frication), at least :data:`MIN_CRITICAL_S` long."""
    name, phones = {"closure": ("ll-labial-closure", ("p", "b", "m")),
                    "dental": ("ll-dental-fricative", ("f", "v"))}[kind]
    cands = [(a, b) for v, a, b in gestures if v == name]
    out = []
    for s in segments:
        if s.phone not in phones:
            continue
        lo, hi = s.start - 0.15, s.end
        best = max(cands, key=lambda g: min(g[1], hi) - max(g[0], lo), default=None)
        if best is None or min(best[1], hi) - max(best[0], lo) <= 0:
            a, b = s.start - 0.075, s.end - 0.01
        else:
            a, b = best[0], max(best[1], s.end - 0.01)
        out.append((min(a, b - MIN_CRITICAL_S), b))
    return out


def visible_channels(
    score: TargetScore,
    n_frames: int,
    ld: np.ndarray,
    lp: np.ndarray,
    lp_rest: float,
    frame_rate: float = 50.0,
    lip_gestures: Sequence[tuple[str, float, float]] | None = None,
    segments: Sequence[Segment] = (),
) -> dict[str, np.ndarray]:
    """The visible channels (each (n_frames,)) at frames k / frame_rate: ``jaw``, ``aperture``
    (virtual: negative = compression), ``spread``, ``labiodental``, ``protrusion`` (mm) from the
    target ``score`` and VTL's lip distance ``ld`` and protrusion ``lp`` (n_frames,) in cm, with
    ``lp_rest`` VTL's LP at rest. ``lip_gestures``: VTL's lip-tier gestures ``(value, start, end)``
    (s) and ``segments`` the acoustic phones (:func:`lip_intervals`); with them the bilabial
    closures (aperture target :data:`BILABIAL_COMPRESSION_MM`) and the
    labiodental contacts follow VTL's lip gestures, which overlap the phone sequence (e.g. /v/ held
    under the following /d/'s tongue-tip gesture); without, the phone sequence's own targets."""
    dur = n_frames / frame_rate
    fine = np.arange(0.0, dur + STEP, STEP)
    frames = np.arange(n_frames) / frame_rate
    out: dict[str, np.ndarray] = {}
    first = {"jaw": REST[0], "aperture": REST[1], "spread": REST[2], "labiodental": 0.0}
    for name in ("jaw", "aperture", "spread", "labiodental"):
        sw, tgt, tau = score.switch, getattr(score, name), score.tau
        if lip_gestures is not None and name == "aperture":
            closures = lip_intervals(lip_gestures, segments, "closure")
            sw, tgt, tau = overlay(sw, tgt, tau, closures, BILABIAL_COMPRESSION_MM, CLOSURE_TAU_SCALE)
        if lip_gestures is not None and name == "jaw":
            # the jaw brings the lower lip up to the teeth: high through the whole contact
            sw, tgt, tau = overlay(sw, tgt, tau, lip_intervals(lip_gestures, segments, "dental"),
                                   LABIODENTAL_JAW_MM)
        if lip_gestures is not None and name == "labiodental":
            dental = lip_intervals(lip_gestures, segments, "dental")
            sw, tgt, tau = overlay(sw, np.zeros_like(tgt), tau, dental, LABIODENTAL_TARGET)
        x = target_approximation(fine, sw, tgt, tau * TAU_SCALE[name], first[name])
        out[name] = np.interp(frames, fine, x)
    limit = LD_GAIN * np.asarray(ld, dtype=np.float64)
    out["aperture"] = softmin(out["aperture"], limit)
    out["spread"] = np.clip(out["spread"], 0.0, 1.0)
    out["labiodental"] = np.clip(out["labiodental"], 0.0, 1.0)
    lp_mm = PROTRUSION_PER_LP_CM * (np.asarray(lp, dtype=np.float64) - lp_rest)
    out["protrusion"] = lp_mm - SPREAD_RETRACTION_MM * out["spread"]
    return out


def class_of(phone: str) -> str | None:
    """The phone class of the visible-articulation table (None: not reported)."""
    classes: Mapping[str, frozenset[str]] = PHONE_CLASSES
    return next((c for c, ps in classes.items() if phone in ps), None)


PHONE_CLASSES: dict[str, frozenset[str]] = {
    "open vowels": frozenset({"aa", "ae", "ah", "ao"}),
    "front unrounded": frozenset({"iy", "ih", "ey"}),
    "rounded": frozenset({"uw", "uh", "ow", "w"}),
    "bilabials": frozenset({"p", "b", "m"}),
    "labiodentals": frozenset({"f", "v"}),
    "rest": frozenset({"pau"}),
}
