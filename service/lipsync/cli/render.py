"""`lipsync` commands of the render group: ``render`` (labels -> MP4) and ``say`` (text -> MP4)."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Annotated, Any

import typer


def default_model() -> Path:
    """The default clone: ``$LIPSYNC_MODELS`` (a clone, or a directory holding ``jd3``), else
    ``models/jd3`` at the repository root."""
    import lipsync

    repo_models = Path(lipsync.__file__).resolve().parents[2] / "models"
    root = Path(os.environ.get("LIPSYNC_MODELS", "") or repo_models)
    return root if (root / "manifest.json").is_file() else root / "jd3"


def _fail(exc: Exception) -> typer.Exit:
    typer.echo(f"error: {exc}", err=True)
    return typer.Exit(code=1)


def _background(text: str) -> tuple[int, int, int]:
    from ..errors import FieldError, InvalidInput

    try:
        r, g, b = (int(x) for x in text.replace(" ", "").lstrip("#").split(","))
    except ValueError as exc:
        raise InvalidInput("bad background colour",
                           [FieldError("background", f"expected R,G,B, got {text!r}")]) from exc
    return r, g, b


Model = Annotated[Path | None, typer.Option("--model", help="Clone directory (default: models/jd3, or "
                                            "$LIPSYNC_MODELS).")]
Size = Annotated[int, typer.Option("--size", help="Frame side in pixels (256..1080, even).")]
Fps = Annotated[int, typer.Option("--fps", help="Video frame rate: 25, 30, 50 or 60.")]
System = Annotated[str, typer.Option("--system", "-s", help="Control system (phmm, hmm, conc, tda, ...).")]
Framing = Annotated[str, typer.Option("--framing", help="face or head_and_shoulders.")]
Background = Annotated[str, typer.Option("--background", help="Background colour R,G,B (0..255).")]
Out = Annotated[Path, typer.Option("--out", "-o", help="MP4 file to write.")]
Preset = Annotated[str, typer.Option("--preset", help="x264 preset: ultrafast (fastest, default), superfast, "
                                     "veryfast (smallest files)...")]


def _render(model: Path | None, segments: Any, out: Path, *, audio: Path | None, size: int, fps: int,
            system: str, framing: str, background: str, phone_set: str, fallback: bool,
            preset: str) -> None:
    from .. import phones as _phones
    from ..clone import load_clone
    from ..render import render_mp4, validate_options

    bg = _background(background)
    validate_options(size=size, fps=fps, framing=framing, background=bg)  # fail before loading anything
    clone = load_clone(model or default_model())
    if phone_set != "internal":
        phone_set = phone_set or str(clone.meta.get("phone_set", "internal"))
        segments = _phones.normalize_segments(segments, phone_set, fallback)
    t0 = time.perf_counter()
    syn = clone.control.synthesize(segments, system)
    t1 = time.perf_counter()
    res = render_mp4(clone, syn, out, size=size, fps=fps, framing=framing, background=bg, audio_wav=audio,
                     duration=segments[-1].end, preset=preset)
    typer.echo(f"wrote {out}: {res.frames} frames at {res.fps} fps ({res.duration:.2f} s, {res.size} px"
               f"{', with audio' if res.audio else ''}); synthesis {t1 - t0:.2f} s, render+encode "
               f"{res.seconds:.2f} s ({res.duration / max(res.seconds, 1e-9):.1f}x real time)", err=True)


def render_cmd(
    labels: Annotated[Path, typer.Argument(help="Label file of timed phones (acoustic boundaries).")],
    out: Out,
    model: Model = None,
    audio: Annotated[Path | None, typer.Option("--audio", help="PCM WAV of the utterance.")] = None,
    fmt: Annotated[str, typer.Option("--format", help="Label format: htk, hts, mbrola, textgrid, festival, "
                                     "espeak.")] = "htk",
    size: Size = 512,
    fps: Fps = 50,
    system: System = "phmm",
    framing: Framing = "face",
    background: Background = "40,44,52",
    phone_set: Annotated[str, typer.Option("--phone-set", help="Phone set of the labels (default: the "
                                           "clone's).")] = "",
    fallback: Annotated[bool, typer.Option("--fallback", help="Map unknown phones to a class.")] = False,
    preset: Preset = "ultrafast",
) -> None:
    """Render the clone articulating LABELS to an MP4 (H.264), with the audio if given."""
    from .. import labels as _labels
    from ..errors import LipsyncError

    try:
        segs = _labels.parse_labels(labels.read_text(), fmt)
        _render(model, segs, out, audio=audio, size=size, fps=fps, system=system, framing=framing,
                background=background, phone_set=phone_set, fallback=fallback, preset=preset)
    except (LipsyncError, OSError) as exc:
        raise _fail(exc) from exc


def say_cmd(
    text: Annotated[str, typer.Argument(help="English text to speak.")],
    out: Out,
    model: Model = None,
    size: Size = 512,
    fps: Fps = 50,
    system: System = "phmm",
    framing: Framing = "face",
    background: Background = "40,44,52",
    voice: Annotated[str, typer.Option("--voice", help="Festival voice.")] = "kal_diphone",
    preset: Preset = "ultrafast",
) -> None:
    """Speak TEXT with the local TTS front end (Festival: phone timings and audio) and render the
    clone saying it, audio included."""
    import tempfile

    from .. import tts
    from ..errors import LipsyncError

    try:
        with tempfile.TemporaryDirectory(prefix="lipsync-say-") as tmp:
            speech = tts.festival(text, Path(tmp) / "say.wav", voice=voice)
            typer.echo(f"festival: {len(speech.segments)} phones, {speech.duration:.2f} s", err=True)
            _render(model, speech.segments, out, audio=speech.wav, size=size, fps=fps, system=system,
                    framing=framing, background=background, phone_set="internal", fallback=False,
                    preset=preset)
    except (LipsyncError, OSError) as exc:
        raise _fail(exc) from exc


def register(app: typer.Typer) -> None:
    """Add this group's commands to ``app``."""
    app.command("render")(render_cmd)
    app.command("say")(say_cmd)
