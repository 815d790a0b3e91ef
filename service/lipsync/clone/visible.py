"""Visible articulation of a clone, measured on the mesh its shape model reconstructs from
synthesized parameters (issue 14's figures): inner-lip aperture, mouth width, lip protrusion, jaw
opening, the gap between the incisal edges, the lower lip's distance to the upper incisors and the
lips' closure timing, per phone class.

Measures (mm, mesh frame of :mod:`lipsync.shape.facemesh`), per frame:

- ``aperture``, ``width``, ``protrusion``: :data:`lipsync.rigs.MEASURES` (inner-lip midline gap;
  corner to corner; mean forward position of the outer lip midlines relative to the chin);
- ``jaw``: the lower incisors' drop below closed teeth, from the chin's rotation about the condyle
  (the shape model's ``anatomy``: the jaw opening of its mean face, the condyle, the lever);
- ``teeth_gap``: upper incisal edge minus lower incisal edge of the appearance model's inner mouth
  (the rendered teeth; the lower teeth follow the mandible), or ``jaw`` minus the 1.4-mm overbite
  without an appearance model;
- ``lip_teeth``: distance from the upper incisors' edge to the lower lip's surface (triangles of
  region ``lower_lip`` within 10 mm of the midline, sampled densely).

Token figures use the acoustic segments: peak aperture over an open vowel, the value at the
midpoint for width and protrusion (the /uw/-/iy/ figure: the peak protrusion over /uw/ against the
midpoint of /iy/), the minimum over a bilabial (from 30 ms before its acoustic onset
to its end), the minimum lip-teeth distance over a labiodental; a bilabial closes at the first time
its aperture falls to :data:`CLOSED_MM` (linear interpolation), reported relative to its acoustic
onset. Rest = frames inside pauses at least 0.15 s from speech.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..segments import Segment
from .articulation import PHONE_CLASSES

#: A bilabial counts as closed at this aperture (mm) or less; the lips cross below CROSS_MM.
CLOSED_MM = 0.5
CROSS_MM = -0.2
OVERBITE_MM = 1.4


@dataclass
class Trajectory:
    """Per-frame measures (each (T,)) of one synthesized utterance at ``times`` (T,) s."""

    times: np.ndarray
    aperture: np.ndarray
    width: np.ndarray
    protrusion: np.ndarray
    jaw: np.ndarray
    teeth_gap: np.ndarray
    lip_teeth: np.ndarray
    segments: list[Segment]


class Meter:
    """Measures meshes of one clone (shape model + optional appearance model)."""

    def __init__(self, clone: Any) -> None:
        from ..rigs import find_landmarks
        from .rig import lower_incisor_edge, upper_incisor_edge

        sm = clone.shape
        if sm is None:
            raise ValueError("the clone has no shape model")
        self.sm = sm
        self.mean_face = np.asarray(sm.reconstruct(np.zeros(len(sm.parameters))), dtype=np.float64)
        self.lm = find_landmarks(self.mean_face, sm.regions)
        an = dict(getattr(sm, "anatomy", {}) or {})
        self.condyle = np.asarray(an.get("condyle_mm", [0.0, 20.0, -100.0]), dtype=np.float64)
        self.lever = float(an.get("jaw_lever_mm", 100.0))
        self.jaw_mean = float(an.get("jaw_mean_mm", 0.0))
        self.chin = np.asarray(sm.regions["chin"], dtype=np.int64)
        self.mouth: Any = None
        self.lower_edge: np.ndarray | None = None
        app = getattr(clone, "appearance", None)
        if app is not None and getattr(app, "mouth", None) is not None:
            self.mouth = app.mouth
            self.upper_edge = upper_incisor_edge(app.mouth)
            self.lower_edge = lower_incisor_edge(app.mouth)
        elif "upper_incisor_mm" in an:
            self.upper_edge = np.asarray(an["upper_incisor_mm"], dtype=np.float64)
        else:
            raise ValueError("the clone has neither an appearance model nor the shape model's anatomy")
        tris = np.asarray(sm.triangles)
        lower = np.zeros(sm.n_vertices, bool)
        lower[np.asarray(sm.regions["lower_lip"], dtype=np.int64)] = True
        near = np.abs(self.mean_face[:, 0]) < 10.0
        self.lip_tris = tris[np.all(lower[tris] & near[tris], axis=1)]
        # barycentric samples of every triangle (a 7-step grid)
        g = np.array([(a, b) for a in range(8) for b in range(8 - a)], dtype=np.float64) / 7.0
        self.bary = np.column_stack([g, 1.0 - g.sum(axis=1)])

    def jaw_opening(self, verts: np.ndarray) -> np.ndarray:
        """Lower-incisor drop below closed teeth (T,) mm: the chin's rotation about the condyle."""
        d = verts[:, self.chin, 1].mean(axis=1) - self.mean_face[self.chin, 1].mean()
        lever_chin = float(self.mean_face[self.chin, 2].mean() - self.condyle[2])
        return self.jaw_mean - d * self.lever / lever_chin

    def measure(self, params: np.ndarray, times: np.ndarray, segments: Sequence[Segment]) -> Trajectory:
        from ..rigs import MEASURES

        verts = np.asarray(self.sm.reconstruct(np.asarray(params, dtype=np.float64)), dtype=np.float64)
        ap = MEASURES["aperture"](verts, self.lm)
        width = MEASURES["width"](verts, self.lm)
        prot = MEASURES["protrusion"](verts, self.lm)
        jaw = self.jaw_opening(verts)
        if self.mouth is not None and self.lower_edge is not None:
            lower_y = self.lower_edge[1] + self.mouth.jaw_displacement(verts)[:, 1]
            gap = self.upper_edge[1] - lower_y
        else:
            gap = jaw - OVERBITE_MM
        tri = verts[:, self.lip_tris]  # (T, F, 3, 3)
        pts = np.einsum("sk,tfkd->tfsd", self.bary, tri).reshape(len(verts), -1, 3)
        lip_teeth = np.linalg.norm(pts - self.upper_edge[None, None], axis=2).min(axis=1)
        return Trajectory(np.asarray(times, dtype=np.float64), ap, width, prot, jaw, gap, lip_teeth,
                          list(segments))


def _interval(tr: Trajectory, a: float, b: float) -> np.ndarray:
    sel = (tr.times >= a) & (tr.times <= b)
    if not sel.any():
        sel[np.argmin(np.abs(tr.times - 0.5 * (a + b)))] = True
    return sel


def _at(tr: Trajectory, x: np.ndarray, t: float) -> float:
    return float(np.interp(t, tr.times, x))


def closure_time(tr: Trajectory, seg: Segment, threshold: float = CLOSED_MM) -> float | None:
    """First time (s) in [onset - 0.15 s, end] at which the aperture falls to ``threshold``, by
    linear interpolation between frames (None if it never does)."""
    sel = np.flatnonzero(_interval(tr, seg.start - 0.15, seg.end))
    ap = tr.aperture[sel]
    below = np.flatnonzero(ap <= threshold)
    if not len(below):
        return None
    k = below[0]
    if k == 0:
        return float(tr.times[sel[0]])
    a0, a1 = ap[k - 1], ap[k]
    t0, t1 = tr.times[sel[k - 1]], tr.times[sel[k]]
    return float(t0 + (a0 - threshold) / (a0 - a1) * (t1 - t0))


def figures(trajs: Sequence[Trajectory]) -> dict[str, Any]:
    """The issue's figures and the per-class table over synthesized utterances ``trajs``."""
    rest_w, rest_p, rest_a, rest_j = [], [], [], []
    for tr in trajs:
        for s in tr.segments:
            if s.phone == "pau" and s.end - s.start > 0.3:
                sel = _interval(tr, s.start + 0.15, s.end - 0.15)
                rest_w.append(tr.width[sel])
                rest_p.append(tr.protrusion[sel])
                rest_a.append(tr.aperture[sel])
                rest_j.append(tr.jaw[sel])
    if not rest_w:  # no long pause: all pause frames
        for tr in trajs:
            for s in tr.segments:
                if s.phone == "pau":
                    sel = _interval(tr, s.start, s.end)
                    rest_w.append(tr.width[sel])
                    rest_p.append(tr.protrusion[sel])
                    rest_a.append(tr.aperture[sel])
                    rest_j.append(tr.jaw[sel])
    w0 = float(np.median(np.concatenate(rest_w)))
    p0 = float(np.median(np.concatenate(rest_p)))
    tokens: dict[str, list[dict[str, float]]] = {c: [] for c in PHONE_CLASSES}
    bil_min, bil_timing, ld_dist, open_peak, open_gap, open_jaw = [], [], [], [], [], []
    iy_w, uw_p, iy_p = [], [], []
    for tr in trajs:
        for k, s in enumerate(tr.segments):
            mid = 0.5 * (s.start + s.end)
            sel = _interval(tr, s.start, s.end)
            row = {
                "aperture_peak": float(tr.aperture[sel].max()),
                "aperture_mid": _at(tr, tr.aperture, mid),
                "width": _at(tr, tr.width, mid) - w0,
                "protrusion": _at(tr, tr.protrusion, mid) - p0,
                "jaw": float(tr.jaw[sel].max()),
                "teeth_gap": float(tr.teeth_gap[sel].max()),
            }
            ph = s.phone
            if ph in PHONE_CLASSES["open vowels"]:
                i = int(np.flatnonzero(sel)[np.argmax(tr.aperture[sel])])
                open_peak.append(row["aperture_peak"])
                open_gap.append(float(tr.teeth_gap[i]))
                open_jaw.append(row["jaw"])
            if ph in PHONE_CLASSES["bilabials"]:
                bsel = _interval(tr, s.start - 0.03, s.end)
                row["aperture_min"] = float(tr.aperture[bsel].min())
                bil_min.append(row["aperture_min"])
                prev = tr.segments[k - 1].phone if k else "pau"
                if prev not in PHONE_CLASSES["bilabials"] and prev != "pau":
                    t = closure_time(tr, s)
                    if t is not None:
                        row["closure_ms"] = 1000.0 * (t - s.start)
                        bil_timing.append(row["closure_ms"])
            if ph in PHONE_CLASSES["labiodentals"]:
                row["lip_teeth_min"] = float(tr.lip_teeth[sel].min())
                ld_dist.append(row["lip_teeth_min"])
            if ph == "iy":
                iy_w.append(row["width"])
                iy_p.append(row["protrusion"])
            if ph == "uw":
                uw_p.append(float(tr.protrusion[sel].max()) - p0)
            for c, ps in PHONE_CLASSES.items():
                if ph in ps and c != "rest":
                    tokens[c].append(row)
    all_ap = np.concatenate([tr.aperture for tr in trajs])

    def mean(x: Sequence[float]) -> float | None:
        return float(np.mean(x)) if len(x) else None

    table: dict[str, dict[str, float | int | None]] = {}
    for c, rows in tokens.items():
        if c == "rest":
            table[c] = {"tokens": len(rest_a), "aperture_mid": float(np.median(np.concatenate(rest_a))),
                        "width": 0.0, "protrusion": 0.0, "jaw": float(np.median(np.concatenate(rest_j)))}
            continue
        if not rows:
            continue
        keys = sorted({k for r in rows for k in r})
        table[c] = {"tokens": len(rows), **{k: mean([r[k] for r in rows if k in r]) for k in keys}}
    return {
        "utterances": len(trajs),
        "frames": int(len(all_ap)),
        "rest_width_mm": w0,
        "open_vowel_peak_aperture_mm": mean(open_peak),
        "open_vowel_teeth_gap_mm": mean(open_gap),
        "open_vowel_jaw_mm": mean(open_jaw),
        "open_vowel_tokens": len(open_peak),
        "bilabial_tokens": len(bil_min),
        "bilabials_closed": int(np.sum(np.asarray(bil_min) <= CLOSED_MM)),
        "bilabial_max_min_aperture_mm": float(np.max(bil_min)) if bil_min else None,
        "min_aperture_mm": float(all_ap.min()),
        "frames_crossing": int(np.sum(all_ap < CROSS_MM)),
        "iy_width_minus_rest_mm": mean(iy_w),
        "uw_minus_iy_protrusion_mm": (mean(uw_p) - mean(iy_p)) if uw_p and iy_p else None,  # type: ignore[operator]
        "labiodental_tokens": len(ld_dist),
        "labiodental_lip_teeth_mm": mean(ld_dist),
        "labiodentals_within_1mm": int(np.sum(np.asarray(ld_dist) <= 1.0)),
        "closure_timing_median_ms": float(np.median(bil_timing)) if bil_timing else None,
        "closure_timing_tokens": len(bil_timing),
        "classes": table,
    }


def synthesize_and_measure(
    clone: Any, utterances: Sequence[Sequence[Segment]], system: str | None = None,
    rig_stats: dict[str, Any] | None = None,
) -> list[Trajectory]:
    """Synthesize each phone sequence with the clone's control model (``system``, default the
    clone's default system or PHMM) and measure the reconstructed meshes. ``rig_stats``, when
    given, receives :func:`rig_figures` of the same syntheses."""
    meter = Meter(clone)
    sys_name = system or default_system(clone)
    out = []
    syns = []
    for segs in utterances:
        syn = clone.control.synthesize(list(segs), sys_name)
        syns.append(syn)
        frames = np.asarray(syn.frames, dtype=np.float64)
        times = np.arange(len(frames)) / float(syn.frame_rate)
        out.append(meter.measure(frames, times, segs))
    if rig_stats is not None:
        rig_stats.update(rig_figures(clone, utterances, syns))
    return out


def rig_figures(clone: Any, utterances: Sequence[Sequence[Segment]], syns: Sequence[Any]) -> dict[str, Any]:
    """The rigs' figures of syntheses ``syns`` of ``utterances``: the share of phone tokens (pauses
    excluded) whose dominant Oculus viseme at the acoustic midpoint is the phone's own
    (:func:`lipsync.phones.info`), overall and for rounded vowels, and the share of 60-fps frames
    where ARKit ``mouthClose`` <= ``jawOpen``."""
    from ..phones import info
    from ..rigs import OCULUS_NAMES, convert_trajectory

    hits = total = r_hits = r_total = 0
    ok_frames = n_frames = 0
    for segs, syn in zip(utterances, syns, strict=True):
        end = float(segs[-1].end)
        ocu = convert_trajectory(clone, "oculus", syn.frames, syn.frame_rate, 60.0, end, syn.gestures)
        ark = convert_trajectory(clone, "arkit", syn.frames, syn.frame_rate, 60.0, end, syn.gestures)
        close, jaw = ark.frames[:, ark.names.index("mouthClose")], ark.frames[:, ark.names.index("jawOpen")]
        ok_frames += int(np.sum(close <= jaw + 1e-9))
        n_frames += len(close)
        for s in segs:
            if s.phone == "pau":
                continue
            i = int(np.argmin(np.abs(ocu.times - 0.5 * (s.start + s.end))))
            good = OCULUS_NAMES[int(np.argmax(ocu.frames[i]))] == info(s.phone).oculus
            hits += good
            total += 1
            if s.phone in ("uw", "uh", "ow", "ao", "w"):
                r_hits += good
                r_total += 1
    return {
        "oculus_dominant_correct": hits / total if total else None,
        "oculus_dominant_correct_rounded": r_hits / r_total if r_total else None,
        "oculus_tokens": total,
        "arkit_mouthclose_le_jawopen": ok_frames / n_frames if n_frames else None,
    }


def default_system(clone: Any) -> str:
    """The clone's default trajectory system (the manifest's choice where it records one)."""
    for src in (clone.meta, getattr(clone.control, "meta", {}) or {}):
        name = src.get("default_system") if isinstance(src, dict) else None
        if isinstance(name, str):
            return name
    name = getattr(clone.control, "default_system", None)
    return name if isinstance(name, str) else "phmm"
