"""Write a clone's REPORT.md from the recording summary and the held-out evaluation.

    python -m lipsync.clone.report --corpus corpora/jd3 --eval models/jd3/eval.json --clone models/jd3

Every figure is read from files the documented commands write (``recording.json`` from
``lipsync clone record``, ``eval.json`` from ``lipsync evaluate --json``), so rerunning those commands
and this one regenerates the report.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any


def _shape_table(sm: dict[str, Any]) -> list[str]:
    rows = [
        "| component | variance explained (sequential) | cumulative | range (1st / 99th percentile, sd) |",
        "|---|---|---|---|",
    ]
    for i, name in enumerate(sm["components"]):
        lo, hi = sm["ranges"][name]
        rows.append(
            f"| {name} | {100 * sm['variance_explained_sequential'][i]:.2f} % | "
            f"{100 * sm['variance_explained_cumulative'][i]:.2f} % | {lo:+.2f} / {hi:+.2f} |"
        )
    return rows


def _eval_table(ev: dict[str, Any]) -> list[str]:
    systems = ev["systems"]
    params = list(next(iter(systems.values()))["parameters"])
    rows = [
        "| system | mean r | mean RMSE (sd units) | " + " | ".join(params) + " |",
        "|---" * (3 + len(params)) + "|",
    ]
    for name, s in systems.items():
        cells = " | ".join(f"{s['parameters'][p]['correlation_mean']:.3f}" for p in params)
        rows.append(f"| {name} | {s['mean_correlation']:.3f} | {s['mean_rmse']:.3f} | {cells} |")
    return rows


def _boundary_table(ev: dict[str, Any], key: str = "boundaries") -> list[str]:
    b = ev.get(key) or {}
    if not b:
        return [f"(no {key})"]
    against = {
        "boundaries": "VTL's gesture onsets (`<id>.gestures.lab`)",
        "landmarks": "movement landmarks of the natural trajectories (docs/control.md)",
    }[key]
    rows = [
        f"{b['boundaries']} boundaries in {b['utterances']} held-out utterances; mean absolute error "
        f"against {against}:",
        "",
        "| boundaries used | MAE (ms) |",
        "|---|---|",
    ]
    for k, v in b.items():
        if k.endswith("_mae_ms"):
            rows.append(f"| {k[:-7]} | {v:.1f} |")
    return rows


#: Rows of the visible-articulation table: (class, measured columns, human range, source).
_HUMAN = {
    "open vowels": ("aperture 10-20 mm (peak), jaw 8-15 mm, teeth apart",
                    "Fromkin 1964; Westbury 1994; Lindblom & Sundberg 1971"),
    "front unrounded": ("aperture 5-8 mm, width +3-8 mm (spread)",
                        "Fromkin 1964; Linker 1982; Abry & Boe 1986"),
    "rounded": ("aperture 3-6 mm, width -8-15 mm, protrusion +3-7 mm over /iy/",
                "Fromkin 1964; Linker 1982; Westbury & Hashi 1997"),
    "bilabials": ("contact (0 mm), compression; closure leads the acoustic onset",
                  "Loefqvist & Gracco 1997; Westbury & Hashi 1997"),
    "labiodentals": ("lower lip on the upper incisors", "Ladefoged & Maddieson 1996"),
    "rest": ("lips together or nearly (0-3 mm), jaw 1-3 mm", "Westbury 1994"),
}


def _chosen(sel: dict[str, Any]) -> str:
    """The phasing settings ``--select auto`` chose, in words."""
    c = sel.get("chosen") or {}
    st = c.get("settings") or {}
    sc = c.get("scores") or {}
    words = [f"alignment with the {st.get('align_with')} models",
             "left context" if st.get("left_context") else "no left context",
             f"{st.get('align_passes')} alignment pass(es)", f"{c.get('n_iterations')} iteration(s)"]
    if "mean_correlation" in sc:
        words.append(f"cross-validated PHMM mean r {sc['mean_correlation']:.3f}")
    return ", ".join(words)


def _num(v: Any, fmt: str = "{:.1f}") -> str:
    return "-" if v is None else fmt.format(v)


def _recipe_section(recording: dict[str, Any]) -> list[str]:
    var = (recording.get("variability") or {}).get("magnitudes")
    recipe = recording.get("recipe") or {}
    if not var:
        return []
    v = recording["variability"]
    return [
        "## Recording recipe v2",
        "",
        f"Recipe version {recipe.get('version')}, seed {recipe.get('seed')}. VocalTractLab gives the",
        "timing (gestures lead the acoustic segments, anticipatory rounding, the lip gestures of",
        "bilabials and labiodentals); the visible channels (jaw, inner-lip aperture, spreading,",
        "labiodental contact) are phone-class targets in millimetres reached by VTL's target-approximation",
        "dynamics (`lipsync.clone.articulation`); protrusion is VTL's LP; a bilabial aims beyond contact",
        "(compression) and the shape model's closure component keeps the lips from crossing. Between-token",
        "variability (`lipsync.clone.variability`, seeded):",
        "",
        "| what | magnitude | drawn over the corpus |",
        "|---|---|---|",
        f"| speaking rate per utterance (Festival Duration_Stretch) | log-sd {var['rate_sd']:.2f} | "
        f"{v['rate_range'][0]:.2f}-{v['rate_range'][1]:.2f} |",
        "| gesture timing (lip, tongue, vowel tiers) | utterance sd "
        f"{1000 * var['timing_utterance_sd_s']:.0f} ms"
        f" + boundary sd {1000 * var['timing_sd_s']:.0f} ms | |",
        f"| articulation speed (time constants) | utterance log-sd {var['speed_sd']:.2f}, gesture "
        f"{var['speed_gesture_sd']:.2f} | {v['speed_range'][0]:.2f}-{v['speed_range'][1]:.2f} |",
        f"| target undershoot (per-token gain about a neutral posture) | log-sd {var['undershoot_sd']:.2f}"
        " | + the dynamics' duration-dependent undershoot |",
        "",
        "The magnitudes are chosen within what these report for speakers' token-to-token variation:",
        "Miller, Grosjean & Lomanto (1984) Articulation rate and its variability in spontaneous speech,",
        "*Phonetica* 41 (rate); Loefqvist & Gracco (1997, below; movement onsets relative to acoustic",
        "landmarks); Tasko & McClean (2004) Variations in articulatory movement with changes in speech",
        "task, *JSLHR* 47 (movement speed); Lindblom (1963) Spectrographic study of vowel reduction,",
        "*JASA* 35 (duration-dependent undershoot). Reproducible: `--seed` (default 2009).",
        "",
    ]


def _rig_rows(r: dict[str, Any]) -> list[str]:
    if not r:
        return []

    def pct(v: Any) -> str:
        return "-" if v is None else f"{100 * v:.0f} %"

    def met(v: Any, at_least: float) -> str:
        return "-" if v is None else ("yes" if v >= at_least else "no")

    dominant, closed = r.get("oculus_dominant_correct"), r.get("arkit_mouthclose_le_jawopen")
    return [
        f"| Oculus: dominant viseme at the phone's midpoint is its own (>= 90 %) | {pct(dominant)} "
        f"(rounded vowels {pct(r.get('oculus_dominant_correct_rounded'))}) | {met(dominant, 0.9)} |",
        f"| ARKit: mouthClose <= jawOpen in every frame | {pct(closed)} of frames | {met(closed, 1.0)} |",
    ]


def _articulation_section(a: dict[str, Any], nat: dict[str, Any] | None = None) -> list[str]:
    rows = [
        "## Visible articulation (running speech, sentences not in training)",
        "",
        f"{a['utterances']} English sentences timed by Festival (`benchmarks/articulation.py`), trajectories",
        f"synthesized by the clone's `{a.get('system')}` system, measured on the mesh its shape model",
        "reconstructs (`lipsync.clone.visible`): aperture = inner-lip midline gap, width = corner to",
        "corner, protrusion = outer lip midlines relative to the chin, jaw = lower-incisor drop below",
        "closed teeth, teeth gap = between the appearance model's incisal edges; width and protrusion",
        "relative to rest (pauses). Peak over the phone for aperture and jaw, value at the midpoint for",
        "width and protrusion; bilabial closure = first time the aperture is at most 0.5 mm, relative",
        "to the acoustic onset.",
        "",
        "| class | tokens | aperture peak / mid (mm) | width (mm) | protrusion (mm) | jaw (mm) "
        "| teeth gap (mm) "
        "| other | human (running speech) | sources |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c, r in a["classes"].items():
        other = ""
        if "closure_ms" in r:
            other = (f"min {_num(r.get('aperture_min'), '{:.2f}')} mm; "
                     f"closes {_num(r['closure_ms'], '{:+.0f}')} ms")
        if "lip_teeth_min" in r:
            other = f"lip-teeth {_num(r['lip_teeth_min'], '{:.2f}')} mm"
        human, src = _HUMAN.get(c, ("", ""))
        rows.append(
            f"| {c} | {r.get('tokens')} | {_num(r.get('aperture_peak'))} / {_num(r.get('aperture_mid'))} | "
            f"{_num(r.get('width'), '{:+.1f}')} | {_num(r.get('protrusion'), '{:+.1f}')} | "
            f"{_num(r.get('jaw'))} | "
            f"{_num(r.get('teeth_gap'))} | {other} | {human} | {src} |"
        )
    checks = [
        ("open vowels: mean peak aperture >= 10 mm", "open_vowel_peak_aperture_mm", 10.0, "ge"),
        ("open vowels: teeth apart (gap > 0 mm)", "open_vowel_teeth_gap_mm", 0.0, "gt"),
        ("every bilabial closes (largest minimum <= 0.5 mm)", "bilabial_max_min_aperture_mm", 0.5, "le"),
        ("lips never cross (smallest aperture >= -0.2 mm)", "min_aperture_mm", -0.2, "ge"),
        ("/iy/ width - rest >= 2 mm", "iy_width_minus_rest_mm", 2.0, "ge"),
        ("/uw/ - /iy/ protrusion >= 3 mm", "uw_minus_iy_protrusion_mm", 3.0, "ge"),
        ("labiodentals: lower lip to upper incisors <= 1 mm (mean)", "labiodental_lip_teeth_mm", 1.0, "le"),
    ]
    ops = {"ge": lambda x, t: x >= t, "gt": lambda x, t: x > t, "le": lambda x, t: x <= t}
    nat = nat or {}
    rows += ["", "| issue 14 target | synthesized | met | recorded, held-out sentences |",
             "|---|---|---|---|"]
    for name, key, t, op in checks:
        v = a[key]
        met = "-" if v is None else ("yes" if ops[op](v, t) else "**no**")
        rec = _num(nat.get(key), "{:.2f}") if nat else ""
        rows.append(f"| {name} | {_num(v, '{:.2f}')} | {met} | {rec} |")
    rows += [
        f"| bilabials closed | {a['bilabials_closed']}/{a['bilabial_tokens']} | | "
        + (f"{nat['bilabials_closed']}/{nat['bilabial_tokens']} |" if nat else "|"),
        *_rig_rows(a.get("rigs") or {}),
        f"| labiodentals within 1 mm | {a['labiodentals_within_1mm']}/{a['labiodental_tokens']} | | "
        + (f"{nat['labiodentals_within_1mm']}/{nat['labiodental_tokens']} |" if nat else "|"),
        "| bilabial closure, median (ms, re acoustic onset) | "
        f"{_num(a['closure_timing_median_ms'], '{:+.0f}')} | (v1: -30) | "
        + (f"{_num(nat.get('closure_timing_median_ms'), '{:+.0f}')} |" if nat else "|"),
        "",
        "Sources: Fromkin, V. (1964) Lip positions in American English vowels, *Language and Speech* 7;",
        "Linker, W. (1982) Articulatory and acoustic correlates of labial activity in vowels, UCLA WPP 56;",
        "Abry, C. & Boe, L.-J. (1986) \"Laws\" for lips, *Speech Communication* 5; Westbury, J. (1994)",
        "*X-ray Microbeam Speech Production Database User's Handbook*; Westbury, J. & Hashi, M. (1997)",
        "Lip-pellet positions during vowels and labial consonants, *J. Phonetics* 25; Loefqvist, A. &",
        "Gracco, V. (1997) Lip and jaw kinematics in bilabial stop consonant production, *JSLHR* 40;",
        "Lindblom, B. & Sundberg, J. (1971) Acoustical consequences of lip, tongue, jaw and larynx",
        "movement, *JASA* 50; Ladefoged, P. & Maddieson, I. (1996) *The Sounds of the World's Languages*.",
        "The ranges are the recipe's calibration targets, read from these studies as approximate typical",
        "values for adult English speakers; the virtual speaker is calibrated to them, not measured. The",
        "recipe's targets were tuned while watching the synthesized figures above (docs/clone.md, \"How the",
        "numbers were set\"): they are the calibration's result; the recorded column is the recipe's.",
        "",
        "Commands: `python benchmarks/articulation.py models/jd3 --json models/jd3/articulation.json`",
        "(synthesized) and `... --natural corpora/jd3-test --json models/jd3/articulation_recorded.json`",
        "(the recorded trajectories of the held-out sentences through the same shape model).",
        "",
    ]
    return rows


def render(
    recording: dict[str, Any],
    ev: dict[str, Any],
    clone_meta: dict[str, Any],
    *,
    size_mb: float,
    plot: str | None,
    ev_paper: dict[str, Any] | None = None,
    articulation: dict[str, Any] | None = None,
    articulation_recorded: dict[str, Any] | None = None,
) -> str:
    sm = recording["shape_model"]
    cov = recording["coverage"]
    sc = recording.get("script", {})
    ctrl = clone_meta.get("control_report", {})
    mcc = int(clone_meta.get("min_context_count", 10))
    lines = [
        "# `jd3` — the default clone",
        "",
        "**A virtual speaker.** The timing comes from VocalTractLab's JD3 speaker (a German adult male",
        "articulatory model) driven by English phones timed by Festival (`kal_diphone`); the visible",
        "articulation (jaw, lips) is built in millimetres from phone-class targets calibrated to published",
        "human ranges (recipe v2, below), with seeded between-token variability; the face is a procedural",
        "mesh whose fleshpoints follow by a kinematic rig and thin-plate interpolation. It is not measured",
        "human movement: the figures below describe that virtual speaker, not a person. How it is made:",
        "`models/README.md`, `docs/clone.md`.",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; clone size {size_mb:.1f} MB.",
        "",
        "## Corpus",
        "",
        "| | |",
        "|---|---|",
        f"| sentences | {recording['sentences']} "
        f"(train {recording['train']}, held out {recording['test']}) |",
        f"| speech | {recording['duration_s'] / 60:.1f} min ({recording['duration_s']:.0f} s) at 50 Hz |",
        f"| phones | {cov['phones']} tokens, {cov['distinct_phones']} of 40 internal phones |",
        f"| diphones | {cov['diphones']} distinct"
        + (f" (the 6,000-sentence pool has {sc['diphones_pool']})" if sc else "")
        + " |",
        f"| triphones | {cov['triphones']} distinct"
        + (f" (pool: {sc['triphones_pool']})" if sc else "")
        + " |",
        "",
        f"Command: `nice -n 10 lipsync clone record --out corpora/jd3 --sentences {recording['sentences']} "
        "--jobs 2` (writes",
        "`corpora/jd3/recording.json`, from which these figures are read).",
        "",
        "## Shape model (guided PCA)",
        "",
        *_shape_table(sm),
        "",
        "- Variance explained by the six components: "
        f"**{100 * sm['variance_explained_total']:.2f} %** of the {sm['train_frames']} training frames",
        "  (every other 50 Hz frame of the training sentences); the paper reports over 95 % on 30",
        "  visemes of real speakers.",
        f"- RMSE over all {clone_meta.get('n_vertices', 840)} fleshpoints on the held-out sentences' "
        f"{sm['held_out']['frames']} frames: **{sm['held_out']['rmse_mm']:.3f} mm** (max "
        f"{sm['held_out']['max_error_mm']:.2f} mm; training {sm['train_rmse_mm']:.3f} mm); "
        "the paper: under 0.5 mm.",
        "- The virtual speaker's fleshpoints are driven by six visible channels through a nearly linear",
        "  rig, so a six-component linear model fits it far better than it would fit a face; the fit is",
        "  on the virtual (crossing) lips, the closure component makes them meet.",
        "",
        "Command: the recording fits it (`lipsync.clone.record.assemble`); stored in",
        "`corpora/jd3/shape_model/` and in the clone.",
        "",
        "## Control model on held-out sentences",
        "",
        f"Trained on the {recording['train']} training sentences, evaluated on the "
        f"{ev['utterances']} held-out ones",
        "(correlation r and RMSE per parameter, in standard deviations of the training data). HMM:",
        "context-dependent HMM on acoustic boundaries; PHMM: phased HMM (`phmm_iterN` after iteration N,",
        "`phmm` the final model); CONC: concatenation of multi-represented diphones; TDA: gestural units",
        "selected with the PHMM prediction as target; baseline(_cd): smoothed per-phone (phone+next) means.",
        f"The shipped clone builds a context-dependent (phone+next) model wherever the training data holds "
        f"at least **{mcc}** sample{'' if mcc == 1 else 's'}.",
        "",
        *_eval_table(ev),
        "",
        "### Gestural boundaries",
        "",
        *_boundary_table(ev),
        "",
        *(_boundary_table(ev, "landmarks") + [""] if ev.get("landmarks") else []),
    ]
    if ctrl:
        lags = ctrl.get("mean_lag_s")
        lines += [
            f"Training: {ctrl.get('utterances')} utterances, {ctrl.get('context_models')} context models, "
            f"{ctrl.get('phmm_iterations')} PHMM iteration(s); mean lag per iteration (ms): "
            f"{[round(1000 * x, 1) for x in lags] if lags else 'n/a'}.",
            "",
        ]
    systems = ev["systems"]
    best = max(systems, key=lambda k: systems[k]["mean_correlation"])
    reading = [f"Best mean correlation: **{best}** ({systems[best]['mean_correlation']:.3f})."]
    if "hmm" in systems and "phmm" in systems:
        d = systems["phmm"]["mean_correlation"] - systems["hmm"]["mean_correlation"]
        reading.append(f"PHMM vs HMM: {d:+.3f} in mean r.")
    b = ev.get("boundaries") or {}
    if "acoustic_mae_ms" in b and "phmm_mae_ms" in b:
        gain = b["acoustic_mae_ms"] - b["phmm_mae_ms"]
        if gain > 0:
            reading.append(
                f"PHMM moves the boundaries toward VTL's gesture onsets by {gain:.1f} ms of the "
                f"{b['acoustic_mae_ms']:.1f} ms mean gap."
            )
        else:
            reading.append(
                f"PHMM's boundaries are {-gain:.1f} ms *further* from VTL's gesture onsets than the "
                "acoustic ones. The learnt lags are positive (gestural boundaries after the acoustic "
                "ones, as in the paper's figure 6), while VTL's consonant gestures start before their "
                "acoustic onsets: a phone+next model already holds the anticipation of the next phone "
                "in its last state, so what the phasing model learns is the carry-over that no "
                "right-context model can represent. PHMM boundaries delimit the HMM's pieces of the "
                "trajectory, not VTL's gesture onsets."
            )
        iters = [v for k, v in sorted(b.items()) if k.startswith("phmm_iter")]
        if len(iters) > 1:
            reading.append(
                f"Iterations after the first change the boundary error by at most "
                f"{max(abs(v - iters[0]) for v in iters[1:]):.1f} ms (the paper: asymptote within one "
                "or two iterations)."
            )
    var = (recording.get("variability") or {}).get("magnitudes")
    if best == "conc":
        reading.append(
            "Concatenation wins on this speaker"
            + (" even with recipe v2's between-token variability (two recordings of a sentence differ)."
               if var else
               ": VTL is deterministic (the same phone sequence always gives the same movement), which "
               "favours reusing recorded diphones; real speakers' variability is absent here.")
        )
    sel = (clone_meta.get("selection") or {})
    if clone_meta.get("default_system"):
        reading.append(
            f"The clone's default system (what the service synthesizes when a request names none): "
            f"**{clone_meta['default_system']}**"
            + (", chosen by cross-validation on the training sentences (`--select auto`, "
               f"{sel.get('folds')} folds; {_chosen(sel)})." if sel else ".")
        )
    lines += ["Reading:", "", *[f"- {r}" for r in reading], ""]
    if ev_paper is not None:
        lines += [
            "### At the paper's threshold (10 samples per context-dependent model)",
            "",
            "The same training and test sentences and the same build, with `--min-context-count 10`",
            f"(section 4.4 of the paper). With {recording['train']} sentences many phone+next contexts have",
            "fewer than 10 samples and fall back to the context-independent model. The threshold is a",
            "parameter; docs/control.md has its cross-validation on the training sentences.",
            "",
            *_eval_table(ev_paper),
            "",
            "Command: `lipsync clone build --corpus corpora/jd3 --out /tmp/jd3-t10 --min-context-count 10 "
            "--no-appearance --no-rigs && lipsync evaluate --model /tmp/jd3-t10 --corpus corpora/jd3-test "
            "--json models/jd3/eval_threshold10.json -q`",
            "",
        ]
    lines += _recipe_section(recording)
    if articulation is not None:
        lines += _articulation_section(articulation, articulation_recorded)
    app = clone_meta.get("appearance_report") or {}
    if app:
        lines += [
            "## Appearance model",
            "",
            f"{app.get('images')} training images ({app.get('source')}), "
            f"{app.get('held_out')} held out: texture PSNR {app.get('psnr_held_out_db')} dB on the held-out "
            f"images ({app.get('psnr_held_out_mean_only_db')} dB for the mean texture alone); from the "
            "clone's manifest (`appearance.report`).",
            "",
        ]
    if plot:
        lines += [
            "### Figure 7",
            "",
            f"![natural vs synthetic trajectories, held-out Figure-7 sentence]({plot})",
            "",
        ]
    lines += [
        "## Regenerate",
        "",
        "```sh",
        "# corpus + shape model (resumable)",
        f"nice -n 10 lipsync clone record --out corpora/jd3 --sentences {recording['sentences']} --jobs 2",
        "# the clone (replaces the directory, so run the lines below after it)",
        f"nice -n 10 lipsync clone build --corpus corpora/jd3 --out models/jd3 --min-context-count {mcc}"
        + (f" --select auto --folds {clone_meta['selection'].get('folds', 5)}"
           if isinstance(clone_meta.get("selection"), dict) else ""),
        "# evaluation table, boundary errors, figure 7",
        "lipsync evaluate --model models/jd3 --corpus corpora/jd3-test --json models/jd3/eval.json \\",
        "    --plot models/jd3/figure7.png --utterance jd3_0000",
        "python -m lipsync.clone.report --corpus corpora/jd3 --eval models/jd3/eval.json \\",
        "    --clone models/jd3 --articulation models/jd3/articulation.json",
        "lipsync clone check models/jd3",
        "python benchmarks/clone_load.py models/jd3   # load time and size",
        "# visible articulation (writes the table's figures)",
        "python benchmarks/articulation.py models/jd3 --json models/jd3/articulation.json",
        "```",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--corpus", default="corpora/jd3")
    ap.add_argument("--eval", default="models/jd3/eval.json")
    ap.add_argument("--clone", default="models/jd3")
    ap.add_argument("--plot", default="figure7.png", help="figure path relative to the clone directory")
    ap.add_argument("--eval-paper", default=None, help="evaluation at the paper's threshold of 10 (optional)")
    ap.add_argument("--articulation-recorded", default=None,
                    help="figures of benchmarks/articulation.py --natural ... --json (recorded trajectories)")
    ap.add_argument("--articulation", default=None,
                    help="figures of benchmarks/articulation.py --json (the visible-articulation table)")
    args = ap.parse_args()
    clone = Path(args.clone)
    recording = json.loads((Path(args.corpus) / "recording.json").read_text())
    ev = json.loads(Path(args.eval).read_text())
    manifest = json.loads((clone / "manifest.json").read_text())
    meta = {
        "default_system": manifest.get("default_system") or manifest.get("control", {}).get("default_system"),
        "selection": manifest.get("report", {}).get("selection")
        or manifest.get("control", {}).get("report", {}).get("selection"),
        "min_context_count": manifest.get("report", {}).get("min_context_count", 10),
        "control_report": manifest.get("control", {}).get("report", {}),
        "appearance_report": manifest.get("appearance", {}).get("report", {}),
        "n_vertices": manifest.get("files", {})
        .get("shape.npz", {})
        .get("arrays", {})
        .get("mean", {})
        .get("shape", [840])[0],
    }
    size = sum(p.stat().st_size for p in clone.iterdir() if p.is_file()) / 1e6
    ev_paper = json.loads(Path(args.eval_paper).read_text()) if args.eval_paper else None
    articulation = json.loads(Path(args.articulation).read_text()) if args.articulation else None
    recorded = None
    if args.articulation_recorded:
        recorded = json.loads(Path(args.articulation_recorded).read_text())
    text = render(
        recording,
        ev,
        meta,
        size_mb=size,
        plot=args.plot if (clone / args.plot).is_file() else None,
        ev_paper=ev_paper,
        articulation=articulation,
        articulation_recorded=recorded,
    )
    (clone / "REPORT.md").write_text(text)
    print(f"wrote {clone / 'REPORT.md'}")


if __name__ == "__main__":
    main()
