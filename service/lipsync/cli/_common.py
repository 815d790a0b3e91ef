"""What every ``lipsync`` command shares: the exit statuses, the one place where errors become
messages, and the checks of inputs and outputs that run before any work.

Exit statuses (the same as ``lipsync-client``'s and ``lipsync serve``'s): 0 done; 2 bad usage or
data (an option, an input file, a corpus or clone, an output refused: every
:class:`~lipsync.errors.LipsyncError`, and typer's own usage errors); 1 ``clone check`` found faults
(its answer, not a failure). Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import errno
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from ..errors import FieldError, InvalidInput, LabelParseError, LipsyncError

#: Exit status of usage and data faults.
EXIT_USAGE = 2
#: Exit status of ``clone check`` when the clone has faults.
EXIT_FAULTS = 1

#: x264's presets, fastest first (``x264 --fullhelp``): anything else makes ffmpeg fail mid-render.
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower",
                "veryslow", "placebo")


#: Set by :func:`skip_teardown`; read by :func:`lipsync.cli.main`.
_skip_teardown = False


def skip_teardown() -> None:
    """Let the process leave without the interpreter's teardown if its command succeeds: call it
    once the command's output is complete. After a render, freeing the GL context, llvmpipe's and
    LLVM's state and a few hundred modules took 0.4-0.5 s (2-core host, 2026-12-25) of a one-shot
    command whose budget is the utterance's duration. Only :func:`lipsync.cli.main` acts on it, so
    commands run in-process (tests, ``CliRunner``) end as usual."""
    global _skip_teardown
    _skip_teardown = True


def teardown_skipped() -> bool:
    return _skip_teardown


class LipsyncGroup(TyperGroup):
    """The command group that turns a :class:`LipsyncError` (or a file's ``OSError``) raised by any
    command into ``error: <detail and every field:line>`` on stderr and exit status 2."""

    def invoke(self, ctx: Any) -> Any:
        try:
            return super().invoke(ctx)
        except LipsyncError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(EXIT_USAGE) from None
        except OSError as exc:
            if exc.errno == errno.EPIPE:  # typer quiets a closed stdout itself
                raise
            where = f"{exc.filename}: " if exc.filename else ""
            typer.echo(f"error: {where}{exc.strerror or exc}", err=True)
            raise typer.Exit(EXIT_USAGE) from None


def usage(option: str, reason: str) -> InvalidInput:
    """An :class:`InvalidInput` naming the command-line ``option``."""
    return InvalidInput(f"invalid {option}", [FieldError(option, reason)])


def _overlaps(a: Path, b: Path) -> bool:
    ra, rb = a.resolve(), b.resolve()
    return ra == rb or ra in rb.parents or rb in ra.parents


def check_bundle_out(out: Path, corpus: Path | None = None, option: str = "--out") -> None:
    """Refuse, before any work, a clone directory ``out`` that would destroy something: one that is,
    holds or lies inside the training ``corpus``, or any that :func:`lipsync.bundle.target_fault`
    refuses (a file, no name, an existing directory that is not a clone bundle)."""
    from ..bundle import target_fault

    if corpus is not None and out.name not in ("", ".", "..") and _overlaps(out, corpus):
        raise usage(option, f"{out} is, holds or lies inside the corpus {corpus}: the clone would replace it")
    fault = target_fault(out)
    if fault is not None:
        raise usage(option, fault)


def check_corpus_out(out: Path, inputs: Sequence[Path] = (), option: str = "--out",
                     marks: Sequence[str] = ("corpus.json",)) -> None:
    """Refuse a corpus directory ``out`` that is a file, has no name, is one of the ``inputs`` (its
    files would be overwritten), or exists, is not empty and holds none of ``marks`` (a corpus, a
    recording's cache): a corpus written into someone's folder would mix with and overwrite its files."""
    if out.name in ("", ".", ".."):
        raise usage(option, f"{str(out)!r} names no directory of its own (give a path ending in the "
                            "corpus's name)")
    for inp in inputs:
        if out.resolve() == inp.resolve():
            raise usage(option, f"{out} is the input folder: its files would be overwritten")
    if out.exists() and not out.is_dir():
        raise usage(option, f"{out} is a file, not a corpus directory")
    if out.is_dir() and next(out.iterdir(), None) is not None and not any((out / m).exists() for m in marks):
        raise usage(option, f"{out} exists and is not a corpus (no {' or '.join(marks)}): choose a new or "
                            "empty directory")
    _writable_ancestor(option, out)


def _writable_ancestor(option: str, path: Path) -> None:
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise usage(option, f"{ancestor} is a file, so {path} cannot be created")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise usage(option, f"{ancestor} is not writable")


def check_control_out(out: Path, option: str = "--out") -> None:
    """``lipsync train`` writes a control-only clone: refuse an ``out`` that is a full clone (shape,
    appearance or rig maps), whose other components the control-only bundle would drop."""
    import json

    manifest = out / "manifest.json"
    if not manifest.is_file():
        return
    try:
        meta = json.loads(manifest.read_text())
    except (OSError, ValueError):
        return  # target_fault names a broken bundle
    parts = [k for k in ("shape", "appearance", "rigs") if isinstance(meta, dict) and meta.get(k)]
    if parts:
        raise usage(option, f"{out} is a full clone ({', '.join(parts)}): `lipsync train` writes the control "
                            "model only and would drop them; rebuild it with `lipsync clone build` or "
                            "choose another --out")


def check_file_out(option: str, path: Path, inputs: Sequence[Path] = (),
                   suffixes: Sequence[str] = ()) -> None:
    """Refuse an output file whose folder is missing or not writable, that is a folder, that is one
    of the ``inputs``, whose suffix is not one of ``suffixes`` (when given), or that lies in a
    corpus directory (its reference files would be overwritten)."""
    if (path.parent / "corpus.json").is_file():
        raise usage(option, f"{path} is in a corpus directory: its reference files would be overwritten")
    if suffixes and path.suffix.lower() not in suffixes:
        raise usage(option, f"{path}: expected a {' or '.join(suffixes)} file")
    if path.is_dir():
        raise usage(option, f"{path} is a folder")
    folder = path.parent
    if not folder.is_dir():
        raise usage(option, f"{path}: no folder {str(folder)!r}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise usage(option, f"{path}: folder {str(folder)!r} is not writable")
    for inp in inputs:
        if path.exists() and inp.exists() and path.resolve() == inp.resolve():
            raise usage(option, f"{path} is an input file: it would be overwritten")


def check_positive(option: str, value: float, *, integer: bool = False, minimum: float = 0.0,
                   inclusive: bool = False) -> None:
    """Refuse a number that is not finite or not above ``minimum`` (at least it when ``inclusive``)."""
    ok = math.isfinite(value) and (value >= minimum if inclusive else value > minimum)
    if not ok:
        bound = f">= {minimum:g}" if inclusive else f"> {minimum:g}"
        raise usage(option, f"must be a{'n integer' if integer else ' number'} {bound}, got {value!r}")


def check_name(option: str, name: str) -> None:
    """A speaker or clone name: not blank, no path separator, no control character."""
    if not name.strip() or any(c in name for c in "/\\") or any(ord(c) < 32 or ord(c) == 127 for c in name):
        raise usage(option, f"{name!r} is not a name (not blank, no '/', '\\\\' or control characters)")


def check_preset(preset: str) -> None:
    if preset not in X264_PRESETS:
        raise usage("--preset", f"{preset!r} is not an x264 preset: {', '.join(X264_PRESETS)}")


def read_text(path: Path) -> str:
    """A label file's text: UTF-8 (a BOM dropped) or UTF-16 with its BOM, as the REST API reads
    bodies. Bytes that are neither raise :class:`LabelParseError` naming the file and line."""
    data = path.read_bytes()
    codec = "utf-16" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else "utf-8-sig"
    try:
        return data.decode(codec).lstrip("\ufeff")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise LabelParseError(f"{path} is not a text file",
                              [FieldError(path.name, f"not {'UTF-16' if codec == 'utf-16' else 'UTF-8'} "
                                                     f"text (byte {exc.start})", line)]) from None


def named(exc: LabelParseError, name: str) -> LabelParseError:
    """``exc`` with its generic ``labels`` fields renamed to the file ``name``."""
    errors = [FieldError(name if e.field == "labels" else e.field, e.reason, e.line) for e in exc.errors]
    return LabelParseError(f"{name}: {exc.detail}", errors)


def check_duration(name: str, segments: Sequence[Any], max_duration: float, last_line: int | None) -> None:
    """Refuse labels that end after ``max_duration`` s (the service's ``max_duration``): the
    trajectories of a label ending at 1e8 s do not fit in memory."""
    if segments and segments[-1].end > max_duration:
        raise InvalidInput(f"{name}: the labels last {segments[-1].end:g} s, over the limit of "
                           f"{max_duration:g} s (--max-duration)",
                           [FieldError(name, f"ends at {segments[-1].end:g} s > {max_duration:g} s",
                                       last_line)])


def default_max_duration() -> float:
    """The service's ``max_duration`` default (s), so the CLI and the server refuse the same labels."""
    from ..settings import Settings

    return float(Settings.model_fields["max_duration"].default)


def honour_umask(path: Path) -> None:
    """Give a file written through a private temporary file (``mkstemp``: 0600) the mode a plain
    ``open`` would have (0666 less the umask)."""
    from ..bundle import new_file_mode

    os.chmod(path, new_file_mode())


#: ``--language`` of every command that reads labels (lipsync.phones.map_segments)
Language = Annotated[str | None, typer.Option(
    "--language", help="BCP-47 tag the label symbols are read in (espeak-ng mnemonics, IPA); "
    "default English.")]


def echo_warnings(approximations: Sequence[Any]) -> None:
    """Each symbol mapped by articulatory features, on stderr (``lipsync.phones.Approximation``)."""
    for a in approximations:
        typer.echo(f"warning: {a.field}: {a.message()}", err=True)
