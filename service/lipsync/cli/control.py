"""`lipsync` commands of the control group: ``train``, ``synthesize``, ``evaluate``."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from ._common import Language, echo_warnings


def _dir_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def check_trainable(corpus: Any) -> None:
    """Refuse a corpus with nothing to learn: no utterance whose trajectories vary (every frame
    equal, or a single frame because the phones are shorter than one), which left every kernel width
    of the baseline without a correlation (``All-NaN slice``) deep in training."""
    import numpy as np

    from ..errors import CorpusError, FieldError

    if not any(len(u.frames) > 1 and float(np.ptp(u.frames, axis=0).max()) > 0 for u in corpus.utterances):
        where = str(corpus.path) if corpus.path is not None else corpus.name
        raise CorpusError(f"nothing to learn in the corpus at {where}",
                          [FieldError(f"{where}/*.csv", "every utterance's trajectories are constant (or one "
                                                        "frame long: phones shorter than a frame)")])


def check_selection(select: str, folds: int, default_system: str) -> None:
    """Usage faults of ``--select``, ``--folds`` and ``--default-system`` (before any work)."""
    from ..control import ALL_SYSTEMS
    from ._common import usage

    if select not in ("auto", "none"):
        raise usage("--select", f"{select!r}: auto or none")
    if folds < 2:
        raise usage("--folds", f"{folds}: at least 2")
    offered = ("hmm", "phmm", "conc", "tda", "baseline", "baseline_cd")
    if default_system and default_system not in offered and not (
            default_system.startswith("phmm_iter") and default_system[9:].isdigit()):
        raise usage("--default-system", f"{default_system!r}: one of {', '.join(offered)} or phmm_iter<k>")
    assert set(ALL_SYSTEMS) <= set(offered)


def train_cmd(
    corpus: Annotated[Path, typer.Option("--corpus", help="lipsync-corpus/1 directory to train on.")],
    out: Annotated[Path, typer.Option("--out", help="MODEL_DIR: the clone bundle to write (new, empty, or a "
                                      "clone to replace).")],
    system: Annotated[list[str] | None, typer.Option(
        "--system", "-s", help="System(s) to build (repeatable): all, hmm, phmm, conc, tda, baseline.")
    ] = None,
    iterations: Annotated[int, typer.Option("--iterations", "-n", help="Most PHMM phasing iterations.")] = 4,
    min_context_count: Annotated[int, typer.Option(
        "--min-context-count", help="Samples needed for a context-dependent model.")] = 10,
    name: Annotated[str, typer.Option("--name", help="Clone name (default: the corpus name).")] = "",
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    select: Annotated[str, typer.Option(
        "--select", help="auto: phasing settings, iterations (at most -n) and the default system chosen "
        "by cross-validation on the training sentences; none: as given.")] = "none",
    folds: Annotated[int, typer.Option("--folds", help="Cross-validation folds of --select auto.")] = 5,
    default_system: Annotated[str, typer.Option(
        "--default-system", help="The clone's default system (default: the cross-validated winner, "
        "else phmm).")] = "",
) -> None:
    """Train the control model (every system by default) and write it as a clone bundle."""
    from ..clone import Clone, save_clone
    from ..clone.build import choose_training, pick_default_system
    from ..control import TrainConfig, train
    from ..control.systems import trainable_names
    from ..corpus import load_corpus
    from ._common import check_bundle_out, check_control_out, check_name

    check_bundle_out(out, corpus)
    check_control_out(out)
    if name:
        check_name("--name", name)
    check_selection(select, folds, default_system)
    systems = trainable_names() if not system or "all" in system else tuple(system)
    config = TrainConfig(systems=systems, n_iterations=iterations, min_context_count=min_context_count)
    data = load_corpus(corpus)
    check_trainable(data)
    t0 = time.perf_counter()
    selection, config = choose_training(data, config, select, folds, not quiet)
    model = train(data, config, progress=not quiet)
    elapsed = time.perf_counter() - t0
    default = pick_default_system(model.systems, selection, default_system or None)
    meta: dict[str, Any] = {"name": name or data.name, "frame_rate": data.frame_rate,
                            "parameters": list(data.parameters), "units": dict(data.units),
                            "phone_set": data.phone_set, "default_system": default,
                            "report": {"control": {**model.report, "train_seconds": round(elapsed, 2)},
                                       "selection": selection}}
    save_clone(out, Clone(meta=meta, control=model))
    r = model.report
    typer.echo(f"trained {', '.join(model.systems)} on {r['utterances']} utterances in {elapsed:.1f} s: "
               f"{r['phones']} phones, {r['context_models']} context models, "
               f"{r['phmm_iterations']} PHMM iteration(s), mean lag "
               f"{[round(1000 * x, 1) for x in r['mean_lag_s']]} ms; default system {default}")
    typer.echo(f"wrote {out} ({_dir_size(out) / 1e6:.1f} MB)")


def read_htk(path: Path, max_duration: float) -> list[Any]:
    """The segments of an HTK label file, every fault naming the file and its line: text that is no
    UTF-8 (a binary file), bad lines and timing, and an end after ``max_duration`` s."""
    from .. import labels as _labels
    from ..errors import LabelParseError
    from ._common import check_duration, read_text

    lines, errors = _labels.parse_htk_lines(read_text(path), field=path.name)
    errors += _labels.check_timing(lines, field=path.name)
    if errors:
        raise LabelParseError(f"{len(errors)} bad line(s) in {path.name}", errors)
    segs = [ll.segment for ll in lines]
    check_duration(path.name, segs, max_duration, lines[-1].line if lines else None)
    return segs


LabelFile = Annotated[Path, typer.Argument(help="HTK label file of timed phones (acoustic boundaries).",
                                           exists=True, dir_okay=False)]


def synthesize_cmd(
    labels: LabelFile,
    model: Annotated[Path, typer.Option("--model", help="MODEL_DIR written by `lipsync train`.")],
    system: Annotated[str, typer.Option(
        "--system", "-s", help="hmm, phmm, phmm_iter<k>, conc, tda, baseline, baseline_cd.")] = "phmm",
    as_json: Annotated[bool, typer.Option("--json", help="Write JSON instead of CSV.")] = False,
    out: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Trajectory file (default: standard output).")] = None,
    gestures: Annotated[Path | None, typer.Option(
        "--gestures", help="HTK file for the predicted gestural boundaries (default: <out stem>"
        ".gestures.lab, or <labels stem>.<system>.gestures.lab in the current directory).")] = None,
    phone_set: Annotated[str, typer.Option(
        "--phone-set", help="Phone set of the labels (default: the clone's).")] = "",
    approximate: Annotated[bool, typer.Option(
        "--approximate/--no-approximate", help="Map symbols outside the phone table by articulatory "
        "features (docs/formats.md).")] = True,
    language: Language = None,
    max_duration: Annotated[float | None, typer.Option(
        "--max-duration", help="Longest utterance in seconds (default: the service's max_duration, 120).")
    ] = None,
) -> None:
    """Trajectories (CSV with a header of parameter names, or JSON) and gestural boundaries (HTK)."""
    from .. import labels as _labels
    from .. import phones as _phones
    from ..clone import load_clone
    from ._common import check_file_out, check_positive, default_max_duration, usage

    # Every output checked first: a fault found after the trajectories are written left half an answer.
    gpath = gestures or (out.with_name(out.stem + ".gestures.lab") if out is not None
                         else Path.cwd() / f"{labels.stem}.{system}.gestures.lab")
    if out is not None:
        check_file_out("--out", out, [labels])
    check_file_out("--gestures", gpath, [labels])
    if out is not None and gpath.resolve() == out.resolve():
        raise usage("--gestures", f"{gpath} is also the trajectory file")
    limit = default_max_duration() if max_duration is None else max_duration
    check_positive("--max-duration", limit)
    segs = read_htk(labels, limit)
    clone = load_clone(model)
    mapped = _phones.map_segments(segs, phone_set or str(clone.meta.get("phone_set", "internal")),
                                  language=language, approximate=approximate)
    echo_warnings(mapped.approximations)
    segs = mapped.segments
    syn = clone.control.synthesize(segs, system)
    params = list(clone.control.parameters)
    if as_json:
        text = json.dumps({"system": system, "frame_rate": syn.frame_rate, "parameters": params,
                           "frames": [[round(float(v), 6) for v in row] for row in syn.frames],
                           "gestures": [{"phone": g.phone, "start": g.start, "end": g.end}
                                        for g in syn.gestures]}) + "\n"
    else:
        rows = [",".join(params)] + [",".join(f"{v:.6g}" for v in row) for row in syn.frames]
        text = "\n".join(rows) + "\n"
    gtext = _labels.write_htk(syn.gestures)
    if out is None:
        sys.stdout.write(text)
    else:
        out.write_text(text)
    gpath.write_text(gtext)
    typer.echo(f"{len(syn.frames)} frames at {syn.frame_rate:g} Hz; gestural boundaries in {gpath}", err=True)


def evaluate_cmd(
    model: Annotated[Path, typer.Option("--model", help="MODEL_DIR written by `lipsync train`.")],
    corpus: Annotated[Path, typer.Option("--corpus", help="Test corpus (lipsync-corpus/1) at the model's "
                                         "frame rate, with its parameters.")],
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the report as JSON here.")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="PNG of one utterance, like figure 7.")] = None,
    utterance: Annotated[str, typer.Option(
        "--utterance", help="Utterance id to plot (default: the first).")] = "",
    system: Annotated[list[str] | None, typer.Option(
        "--system", "-s", help="Systems to evaluate (repeatable; default: all).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Correlation and RMSE of every system on a test corpus; gestural boundary errors where known."""
    from ..clone import load_clone
    from ..control.evaluate import evaluate, format_table
    from ..corpus import load_corpus
    from ._common import check_file_out, usage

    if json_path is not None:
        check_file_out("--json", json_path)
    if plot is not None:
        check_file_out("--plot", plot, suffixes=(".png", ".svg", ".pdf"))
    if utterance and plot is None:
        raise usage("--utterance", "names the utterance to plot: give --plot too")
    ctrl = load_clone(model).control
    data = load_corpus(corpus)
    if utterance and utterance not in data.ids():
        ids = data.ids()
        raise usage("--utterance", f"{utterance!r} is not in the corpus ({len(ids)} utterances: "
                                   f"{', '.join(ids[:5])}{', ...' if len(ids) > 5 else ''})")
    report = evaluate(ctrl, data, system or None, progress=not quiet)
    typer.echo(format_table(report))
    if json_path is not None:
        json_path.write_text(json.dumps(report, indent=2) + "\n")
        typer.echo(f"wrote {json_path}")
    if plot is not None:
        from ..control.plot import plot_utterance

        utt = data.utterance(utterance) if utterance else data.utterances[0]
        plot_utterance(ctrl, utt, plot)
        typer.echo(f"wrote {plot}")


def register(app: typer.Typer) -> None:
    """Add this group's commands to ``app``."""
    app.command("train")(train_cmd)
    app.command("synthesize")(synthesize_cmd)
    app.command("evaluate")(evaluate_cmd)
