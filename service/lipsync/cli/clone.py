"""`lipsync clone ...`: record a virtual speaker, import motion capture, build and check a clone.

Heavy modules are imported inside the commands so that ``lipsync --help`` stays fast.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

clone_app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    help="Build a speaker clone: record (VocalTractLab), import-mocap, build, check.",
)


def _read_json(option: str, path: Path) -> object:
    """A JSON option file; a missing, unreadable or malformed one raises :class:`InvalidInput` naming
    the file (and line)."""
    from ..errors import FieldError, InvalidInput

    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InvalidInput(f"{option} {path}: {exc.strerror or exc}",
                           [FieldError(str(path), exc.strerror or str(exc))]) from None
    except UnicodeDecodeError:
        raise InvalidInput(f"{option} {path}: not UTF-8 text",
                           [FieldError(str(path), "not UTF-8 text")]) from None
    except json.JSONDecodeError as exc:
        raise InvalidInput(f"{option} {path}: not valid JSON",
                           [FieldError(str(path), f"bad JSON: {exc.msg}", exc.lineno)]) from None


@clone_app.command("record")
def record_cmd(
    out: Annotated[
        Path, typer.Option(help="training corpus directory (also the cache; rerun resumes)")
    ] = Path("corpora/jd3"),
    sentences: Annotated[int, typer.Option(help="sentences to select from the candidate pool (>= 2)")] = 350,
    jobs: Annotated[int, typer.Option(help="VocalTractLab worker processes")] = 2,
    test_out: Annotated[Path | None, typer.Option(help="held-out corpus (default: <out>-test)")] = None,
    pool: Annotated[int, typer.Option(help="candidate sentences generated")] = 6000,
) -> None:
    """Record the default virtual speaker: greedy sentence selection, Festival audio and timings,
    VocalTractLab JD3 articulation, face-mesh fleshpoints, guided-PCA shape model, corpora."""
    from ._common import EXIT_USAGE, check_corpus_out, usage

    # A recording's cache (script.tsv) may precede its corpus.json: rerunning resumes it.
    marks = ("corpus.json", "script.tsv")
    check_corpus_out(out, option="--out", marks=marks)
    held = test_out if test_out is not None else out.with_name(out.name + "-test")
    if held.resolve() == out.resolve():
        raise usage("--test-out", f"{held} is the training corpus (--out) too")
    check_corpus_out(held, option="--test-out", marks=marks)
    try:
        from ..clone.record import check_options, record
    except ImportError as exc:  # pragma: no cover - depends on the optional extra
        typer.echo(f"the recording recipe needs the record extra (pip install '.[record]'): {exc}", err=True)
        raise typer.Exit(EXIT_USAGE) from exc
    check_options(sentences, jobs, pool, out, held)
    summary = record(out, sentences, jobs, test_dir=str(held), pool_size=pool)
    sm = summary["shape_model"]
    typer.echo(
        json.dumps(
            {
                "sentences": summary["sentences"],
                "duration_s": round(summary["duration_s"], 1),
                "coverage": summary["coverage"],
                "variance_explained": round(sm["variance_explained_total"], 4),
                "held_out_rmse_mm": round(sm["held_out"]["rmse_mm"], 3),
            },
            indent=2,
        )
    )


@clone_app.command("import-mocap")
def import_mocap_cmd(
    inputs: Annotated[
        Path,
        typer.Argument(help="directory of <id>.c3d|<id>.csv with <id>.lab|<id>.TextGrid", exists=True,
                       file_okay=False),
    ],
    out: Annotated[Path, typer.Option(help="corpus directory to write (new, empty, or a corpus)")],
    regions: Annotated[
        Path,
        typer.Option(
            help="JSON: group name -> marker names (chin, jaw_line, lips, "
            "upper_lip, lower_lip, larynx, optional head)"
        ),
    ],
    phone_set: Annotated[str, typer.Option(help="phone set of the labels")] = "arpabet",
    name: Annotated[str, typer.Option(help="corpus name")] = "mocap",
    rate: Annotated[
        float | None, typer.Option(help="marker rate (Hz) for CSV files without a time column")
    ] = None,
    spec: Annotated[Path | None, typer.Option(help="guided-PCA spec JSON (default: the paper's six)")] = None,
    test: Annotated[list[str] | None, typer.Option(help="utterance id to hold out of the shape fit")] = None,
) -> None:
    """Import real motion capture (C3D or CSV markers + HTK/TextGrid phone labels) as a corpus."""
    import shutil

    from ..clone.mocap import check_options, import_mocap, pair_inputs
    from ._common import check_corpus_out, check_name, usage

    check_corpus_out(out, [inputs])
    check_name("--name", name)
    region_map = _read_json("--regions", regions)
    spec_list = _read_json("--spec", spec) if spec else None
    pairs = pair_inputs(inputs)
    if not pairs:
        raise usage("INPUTS", f"{inputs}: no <id>.c3d/.csv with a matching .lab/.TextGrid")
    check_options(pairs, region_map, phone_set=phone_set, rate=rate, spec=spec_list, test_ids=test or ())
    assert isinstance(region_map, dict)
    existed = out.exists()
    try:
        report = import_mocap(
            pairs,
            out,
            region_map,
            phone_set=phone_set,
            name=name,
            rate=rate,
            spec=spec_list,  # type: ignore[arg-type]  # checked by check_options
            test_ids=test or (),
        )
    except BaseException:
        if not existed:  # ours: no empty or half-written corpus is left behind
            shutil.rmtree(out, ignore_errors=True)
        raise
    typer.echo(
        json.dumps(
            {
                "utterances": len(pairs),
                "variance_explained": report["variance_explained_total"],
                "held_out": report.get("held_out"),
            },
            indent=2,
        )
    )


@clone_app.command("build")
def build_cmd(
    # No default: a forgotten --out replaced the shipped models/jd3.
    out: Annotated[Path, typer.Option(help="clone directory to write (new, empty, or a clone to replace)")],
    corpus: Annotated[
        Path, typer.Option(help="training corpus (with shape_model/ from the recording)")
    ] = Path("corpora/jd3"),
    name: Annotated[str, typer.Option(help="speaker id")] = "jd3",
    appearance: Annotated[bool, typer.Option(help="add the appearance model")] = True,
    rigs: Annotated[bool, typer.Option(help="add rig maps when lipsync.rigs is available")] = True,
    iterations: Annotated[int, typer.Option(help="PHMM phasing iterations")] = 4,
    tolerance: Annotated[
        float,
        typer.Option(
            help="stop phasing once boundaries move less than this (frames); 0 runs every iteration"
        ),
    ] = 0.0,
    min_context_count: Annotated[
        int, typer.Option(help="samples needed for a context-dependent model (the paper: 10)")
    ] = 10,
    select: Annotated[
        str,
        typer.Option(help="auto: phasing settings, iterations (at most --iterations) and the default "
                     "system chosen by cross-validation on the training sentences; none: as given"),
    ] = "none",
    folds: Annotated[int, typer.Option(help="cross-validation folds of --select auto")] = 5,
    default_system: Annotated[
        str, typer.Option(help="the clone's default system (default: the cross-validated winner, else phmm)")
    ] = "",
) -> None:
    """Train the control model (PHMM) on the corpus and write the clone with its shape model,
    appearance model and rig maps."""
    from ..clone.build import build_clone
    from ..control import TrainConfig
    from ..errors import CloneError, CorpusError, FieldError
    from ._common import check_bundle_out, check_name, check_positive
    from .control import check_selection

    check_bundle_out(out, corpus)
    check_name("--name", name)
    check_positive("--tolerance", tolerance, inclusive=True)
    TrainConfig(n_iterations=iterations, tolerance_frames=tolerance, min_context_count=min_context_count)
    check_selection(select, folds, default_system)
    if not corpus.is_dir():
        raise CorpusError(f"{corpus} is not a directory", [FieldError(str(corpus), "missing directory")])
    if not (corpus / "shape_model").is_dir():
        raise CloneError(f"{corpus} has no shape_model/ (written by `lipsync clone record` or import-mocap)",
                         [FieldError(f"{corpus}/shape_model", "missing directory")])
    path = build_clone(
        corpus,
        out,
        name=name,
        appearance=appearance,
        rigs=rigs,
        iterations=iterations,
        tolerance_frames=tolerance,
        min_context_count=min_context_count,
        select=select,
        folds=folds,
        default_system=default_system or None,
    )
    typer.echo(f"wrote {path}")


@clone_app.command("check")
def check_cmd(directory: Annotated[Path, typer.Argument(help="clone directory")]) -> None:
    """Check a clone: manifest, checksums, array shapes and dtypes, and that every component builds.
    Prints each fault; exit status 1 when there is any."""
    from ..clone import check_clone
    from ._common import EXIT_FAULTS

    faults = check_clone(directory)
    if faults:
        typer.echo(f"{directory}: {len(faults)} fault(s)", err=True)
        for f in faults:
            where = f"{f.field}:{f.line}" if f.line is not None else f.field
            typer.echo(f"  {where}: {f.reason}", err=True)
        raise typer.Exit(EXIT_FAULTS)
    typer.echo(f"{directory}: ok")


def register(app: typer.Typer) -> None:
    """Add this group's commands to ``app``."""
    app.add_typer(clone_app, name="clone")
