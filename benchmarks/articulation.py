"""Visible articulation of a clone on running English speech (issue 14's figures): Festival times
sentences that are not in the clone's training script, the clone's control model synthesizes their
parameters, its shape model reconstructs the mesh, and :mod:`lipsync.clone.visible` measures it.

    python benchmarks/articulation.py models/jd3 [--system phmm] [--json out.json]
    python benchmarks/articulation.py models/jd3 --seeds 1 2   # + two recordings, two seeds (VTL)
    python benchmarks/articulation.py models/jd3 --natural corpora/jd3-test   # recorded trajectories

Prints every figure with the issue's target beside it, then the per-class table.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

#: Sentences of this benchmark (hand-written, rich in open, spread and rounded vowels, bilabials
#: and labiodentals; not produced by the recording's sentence grammar).
SENTENCES = [
    "Father bought a hot cup of coffee.",
    "She keeps the sheep in the green field.",
    "Move the blue boots to the pool.",
    "Bob may buy a map of Bombay.",
    "Five vivid violets fell off the vine.",
    "The cat sat on a flat mat.",
    "Please leave the heavy box by the wall.",
    "We knew who would move the food.",
    "My mother baked apple pie for everybody.",
    "Pass me the paper, please.",
    "A big brown bear ate all the berries.",
    "Every evening we even eat peas.",
    "Few voters wave from the ferry.",
    "Tom often walks across the lawn.",
]

TARGETS = [
    ("open_vowel_peak_aperture_mm", ">= 10", lambda v: v >= 10.0),
    ("open_vowel_teeth_gap_mm", "> 0 (teeth apart)", lambda v: v > 0.0),
    ("open_vowel_jaw_mm", "8-15 (human)", None),
    ("bilabial_max_min_aperture_mm", "<= 0.5 (every bilabial closes)", lambda v: v <= 0.5),
    ("min_aperture_mm", ">= -0.2 (lips never cross)", lambda v: v >= -0.2),
    ("iy_width_minus_rest_mm", ">= 2", lambda v: v >= 2.0),
    ("uw_minus_iy_protrusion_mm", ">= 3", lambda v: v >= 3.0),
    ("labiodental_lip_teeth_mm", "<= 1 (mean)", lambda v: v <= 1.0),
    ("closure_timing_median_ms", "about -30 (human-like)", None),
]


def segments_for(sentences: list[str]) -> list[list]:  # type: ignore[type-arg]
    from lipsync.tts import festival_batch

    with tempfile.TemporaryDirectory() as tmp:
        return [s.segments for s in festival_batch(sentences, tmp)]


def seed_difference(seeds: list[int]) -> str:
    """RMS difference (mm) of the visible channels of one sentence recorded with two seeds."""
    import numpy as np
    from lipsync.clone.record import (
        FRAME_RATE,
        VTL_STATE_STEP,
        ArticulatoryFrames,
        Recipe,
        Vtl,
        channels_for,
        gestural_boundaries,
        parse_gestural_score,
        resample,
        to_vtl,
    )
    from lipsync.clone.variability import perturb_score

    segs = segments_for([SENTENCES[3]])[0]
    vtl = Vtl()
    chans = []
    for seed in seeds:
        rc = Recipe(seed=seed)
        draw = rc.draw("bench")
        with tempfile.TemporaryDirectory() as tmp:
            vseg = to_vtl(segs)
            def vary(x: str, d=draw, r=rc) -> str:  # type: ignore[no-untyped-def]
                return perturb_score(x, d, r.variability)

            xml, tract, _, _ = vtl.articulate(vseg, Path(tmp), vary, ema=False)
        n = int(round(segs[-1].end * FRAME_RATE))
        t50 = resample(np.arange(len(tract)) * VTL_STATE_STEP, tract, n)
        art = ArticulatoryFrames(t50, np.zeros((n, 18)))
        g = parse_gestural_score(xml)
        on = [x.start for x in gestural_boundaries(segs, [s for s, _ in vseg], g)]
        chans.append(channels_for(art, segs, on, 0.1, draw, rc.variability, g))
    parts = []
    for k in ("aperture", "jaw", "protrusion"):
        d = chans[0][k] - chans[1][k]
        parts.append(f"{k} {float(np.sqrt(np.mean(d ** 2))):.2f} mm")
    head = f"seeds {seeds[0]} vs {seeds[1]} (same phones, same Festival timing): RMS difference "
    return head + ", ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("clone", nargs="?", default="models/jd3")
    ap.add_argument("--system", default=None, help="trajectory system (default: the clone's default)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here too")
    ap.add_argument("--natural", type=Path, default=None,
                    help="measure a corpus' recorded trajectories (e.g. corpora/jd3-test), not syntheses")
    ap.add_argument("--seeds", type=int, nargs=2, default=None,
                    help="also record one sentence with two seeds")
    args = ap.parse_args()
    from lipsync.clone import load_clone
    from lipsync.clone.visible import default_system, figures, synthesize_and_measure

    clone = load_clone(args.clone)
    script = Path("corpora/jd3/script.tsv")
    if script.is_file():
        lines = script.read_text().splitlines()
        trained = {ln.split("\t", 1)[1].strip().lower() for ln in lines if "\t" in ln}
        overlap = [s for s in SENTENCES if s.lower() in trained]
        if overlap:
            print(f"warning: {len(overlap)} benchmark sentence(s) are in the training script",
                  file=sys.stderr)
    system = args.system or default_system(clone)
    rig: dict = {}  # type: ignore[type-arg]
    if args.natural is not None:
        import numpy as np
        from lipsync.clone.visible import Meter
        from lipsync.corpus import load_corpus

        corpus = load_corpus(args.natural)
        meter = Meter(clone)
        trajs = [meter.measure(u.frames, np.arange(len(u.frames)) / corpus.frame_rate, u.segments)
                 for u in corpus.utterances]
        fig = figures(trajs)
        print(f"{args.natural}: the recorded trajectories through {args.clone}'s shape model, "
              f"{fig['utterances']} utterances, {fig['frames']} frames")
    else:
        trajs = synthesize_and_measure(clone, segments_for(SENTENCES), system, rig_stats=rig)
        fig = {**figures(trajs), "rigs": rig}
        print(f"{args.clone}: system {system}, {fig['utterances']} sentences timed by Festival, "
              f"{fig['frames']} frames")
    for key, target, ok in TARGETS:
        v = fig[key]
        mark = "" if ok is None or v is None else ("  ok" if ok(v) else "  MISSED")
        print(f"  {key:32s} {v if v is None else round(v, 2)!s:>8}   target {target}{mark}")
    print(f"  bilabials closed                 {fig['bilabials_closed']}/{fig['bilabial_tokens']}")
    print(f"  frames with lips crossing        {fig['frames_crossing']}/{fig['frames']}")
    print(f"  labiodentals within 1 mm         {fig['labiodentals_within_1mm']}/{fig['labiodental_tokens']}")
    if rig:
        print(f"  rigs: Oculus dominant viseme right {rig['oculus_dominant_correct']:.0%} "
              f"(rounded vowels {rig['oculus_dominant_correct_rounded']:.0%}; target >= 90 %), ARKit "
              f"mouthClose <= jawOpen in {rig['arkit_mouthclose_le_jawopen']:.0%} of frames (target 100 %)")
    print("  per class (mm; width and protrusion relative to rest; closure relative to acoustic onset):")
    for c, row in fig["classes"].items():
        cells = ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items())
        print(f"    {c}: {cells}")
    if args.seeds:
        print("  " + seed_difference(list(args.seeds)))
    if args.json:
        src = {"natural": str(args.natural)} if args.natural is not None else {"system": system}
        args.json.write_text(json.dumps({"clone": str(args.clone), **src, **fig}, indent=2) + "\n")


if __name__ == "__main__":
    main()
