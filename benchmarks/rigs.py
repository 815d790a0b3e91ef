"""Rig figures of a clone on running speech timed by Festival: the dominant Oculus viseme at each
phone's midpoint (acoustic, and the middle of PHMM's gestural segment) per phone class, Azure's
active viseme likewise, the frames where ARKit's mouthClose exceeds jawOpen or mouthPress is on
with the lips apart, and the ``mouth`` target's millimetres per class.

    nice -n 10 python3 benchmarks/rigs.py [--clone models/jd3] [--sentences 20] [--seed 77] [--fps 60]

Sentences: ``lipsync.clone.sentences.candidate_pool(400, seed)`` (the first N), synthesized by the
clone's PHMM through ``lipsync.rigs.convert_trajectory`` (the service's path).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))

from lipsync.clone import load_clone  # noqa: E402
from lipsync.clone.sentences import candidate_pool  # noqa: E402
from lipsync.phones import info  # noqa: E402
from lipsync.rigs import ARKIT_NAMES, OCULUS_NAMES, convert_trajectory  # noqa: E402
from lipsync.tts import festival_batch  # noqa: E402

CLASSES: dict[str, tuple[str, ...]] = {
    "bilabials": ("p", "b", "m"),
    "labiodentals": ("f", "v"),
    "dentals, alveolars": ("th", "dh", "t", "d", "n", "s", "z", "l"),
    "postalveolars": ("sh", "zh", "ch", "jh"),
    "velars, glottal": ("k", "g", "ng", "hh"),
    "r, y": ("r", "y", "er"),
    "open vowels": ("aa", "ae", "ah", "ao", "aw", "ay"),
    "front vowels": ("iy", "ih", "eh", "ey"),
    "rounded (uw uh ow oy w)": ("uw", "uh", "ow", "oy", "w"),
    "pause": ("pau",),
}


def class_of(phone: str) -> str:
    return next((c for c, ps in CLASSES.items() if phone in ps), "other")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clone", default=str(Path(__file__).resolve().parents[1] / "models" / "jd3"))
    ap.add_argument("--sentences", type=int, default=20)
    ap.add_argument("--seed", type=int, default=77)
    ap.add_argument("--fps", type=float, default=60.0)
    args = ap.parse_args()
    clone = load_clone(args.clone)
    texts = candidate_pool(400, seed=args.seed)[: args.sentences]
    with tempfile.TemporaryDirectory() as tmp:
        speech = festival_batch(texts, tmp)
    fps = args.fps
    rows: dict[str, dict[str, list[float]]] = {}
    frames = close_viol = press_open = 0
    for sp in speech:
        segs = sp.segments
        syn = clone.control.synthesize(segs, "phmm")
        end = segs[-1].end

        def conv(target: str, syn: Any = syn, end: float = end, segs: Any = segs) -> Any:
            return convert_trajectory(clone, target, syn.frames, syn.frame_rate, fps, end, syn.gestures, segs)

        ocu, ark, mouth = conv("oculus"), conv("arkit"), conv("mouth")
        events = conv("azure").events
        a = ark.frames
        m = mouth.frames
        jaw, close = a[:, ARKIT_NAMES.index("jawOpen")], a[:, ARKIT_NAMES.index("mouthClose")]
        press = np.maximum(a[:, ARKIT_NAMES.index("mouthPressLeft")],
                           a[:, ARKIT_NAMES.index("mouthPressRight")])
        frames += len(a)
        close_viol += int(np.sum(close > jaw))
        press_open += int(np.sum((press > 0) & (m[:, 0] > 0.5)))
        o = ocu.frames
        for j, s in enumerate(segs):
            g = syn.gestures[j]
            keys = ("ac", "ge", "az", "ap", "w", "pr", "jaw")
            r = rows.setdefault(class_of(s.phone), {k2: [] for k2 in keys})
            for key, t in (("ac", 0.5 * (s.start + s.end)), ("ge", 0.5 * (g.start + g.end))):
                i = min(int(round(t * fps)), len(o) - 1)
                r[key].append(float(OCULUS_NAMES[int(np.argmax(o[i]))] == info(s.phone).oculus))
            t = 0.5 * (s.start + s.end)
            active = [e.viseme_id for e in events if e.offset <= t]
            r["az"].append(float((active[-1] if active else 0) == info(s.phone).azure))
            i = min(int(round(t * fps)), len(m) - 1)
            for key, col in (("ap", 0), ("w", 1), ("pr", 2), ("jaw", 3)):
                r[key].append(float(m[i, col]))
    print(f"clone {args.clone}, {len(speech)} Festival sentences (candidate_pool seed {args.seed}), "
          f"PHMM, {fps:g} fps\n")
    print("| phone class | tokens | Oculus dominant at acoustic mid | at gestural mid | Azure active at "
          "acoustic mid | aperture mm | width mm | protrusion mm | jaw opening mm |")
    print("|---|---|---|---|---|---|---|---|---|")
    tot = {k: [] for k in ("ac", "ge", "az")}  # type: dict[str, list[float]]
    for c in list(CLASSES) + ["other"]:
        if c not in rows:
            continue
        r = rows[c]
        for k in tot:
            tot[k] += r[k]
        print(f"| {c} | {len(r['ac'])} | {100 * np.mean(r['ac']):.1f} % | {100 * np.mean(r['ge']):.1f} % | "
              f"{100 * np.mean(r['az']):.1f} % | {np.mean(r['ap']):.2f} | {np.mean(r['w']):.2f} | "
              f"{np.mean(r['pr']):.2f} | {np.mean(r['jaw']):.2f} |")
    print(f"| all | {len(tot['ac'])} | {100 * np.mean(tot['ac']):.1f} % | {100 * np.mean(tot['ge']):.1f} % | "
          f"{100 * np.mean(tot['az']):.1f} % | | | | |")
    print(f"\nARKit frames: {frames}; mouthClose > jawOpen: {close_viol}; "
          f"mouthPress > 0 with the lips more than 0.5 mm apart: {press_open}")


if __name__ == "__main__":
    main()
