"""`lipsync` commands of the render group: ``render`` (labels -> MP4) and ``say`` (text -> MP4).

Start-up is part of a one-shot command's time (benchmarks/cli_startup.py): the GL context (and the
pyrender import before it, about a second) is started on the renderer's thread as soon as the
options are valid, so it overlaps Festival, the clone's loading and the synthesis; the HMM systems
are synthesized by the NumPy reference (frame statistics + banded MLPG, the same numbers as the
compiled kernels to 1e-9: tests/control/test_kernels.py), which needs no numba import and no compilation
(several seconds on a first run); nothing is drawn ahead of the frames themselves.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from ..labels import registry as label_formats
from ._common import Language, echo_warnings


def default_model() -> Path:
    """The default clone: ``$LIPSYNC_MODELS`` (a clone, or a directory holding ``jd3``), else
    ``models/jd3`` at the repository root."""
    import lipsync

    repo_models = Path(lipsync.__file__).resolve().parents[2] / "models"
    root = Path(os.environ.get("LIPSYNC_MODELS", "") or repo_models)
    return root if (root / "manifest.json").is_file() else root / "jd3"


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
Framing = Annotated[str, typer.Option("--framing", help="head, face or head_and_shoulders.")]
Background = Annotated[str, typer.Option("--background", help="Background colour R,G,B (0..255).")]
Avatar = Annotated[Path | None, typer.Option("--avatar", help="Your GLB avatar (ARKit or viseme_* morph "
                                             "targets) instead of the clone's face.", exists=True,
                                             dir_okay=False)]
Idle = Annotated[bool, typer.Option("--idle/--no-idle", help="Blinks, gaze shifts and head motion.")]
Seed = Annotated[int, typer.Option("--seed", help="Seed of the idle behaviour.", min=0)]
Out = Annotated[Path, typer.Option("--out", "-o", help="MP4 file to write.")]
Preset = Annotated[str, typer.Option("--preset", help="x264 preset: ultrafast (fastest, default), superfast, "
                                     "veryfast (smallest files)...")]
MaxDuration = Annotated[float | None, typer.Option(
    "--max-duration", help="Longest utterance in seconds (default: the service's max_duration, 120).")]


def _check_clone(clone: Any) -> None:
    """Refuse a clone that cannot be rendered before the video writer opens (it printed ffmpeg's "No
    frames have been written" and left nothing)."""
    from ..errors import FieldError, InvalidInput

    missing = [m for m in ("shape", "appearance") if getattr(clone, m, None) is None]
    if missing:
        where = clone.path or clone.name
        raise InvalidInput(f"the clone {where} has no {' or '.join(missing)} model, so it cannot be rendered "
                           "(`lipsync synthesize` gives its trajectories)",
                           [FieldError(f"{where}/manifest.json/{m}", "missing: build the clone with "
                                       "`lipsync clone build`") for m in missing])


def _start_renderer(size: int, fps: int, framing: str, background: str) -> Any:
    """Validate the render options (before anything is loaded) and start the process's renderer's
    GL context in the background (:meth:`lipsync.render.Renderer.prepare`); returns the renderer."""
    from ..render import shared_renderer, validate_options

    bg = _background(background)
    validate_options(size=size, fps=fps, framing=framing, background=bg)
    renderer = shared_renderer()
    renderer.configure(size=size, framing=framing, background=bg)
    renderer.prepare()
    return renderer


def _synthesize(control: Any, segments: Any, system: str) -> Any:
    """``control.synthesize(segments, system)``; the HMM systems through the NumPy reference
    (:meth:`~lipsync.control.model.ControlModel.frame_statistics` + :func:`~lipsync.control.mlpg.mlpg`)
    rather than the compiled kernels, whose import and first compilation cost a one-shot command
    more than the whole synthesis."""
    from ..control.mlpg import mlpg
    from ..control.systems import Synthesis

    if system in control.systems and (system == "hmm" or system.startswith("phmm")):
        mean, precision, gestures = control.frame_statistics(segments, system)
        return Synthesis(mlpg(mean, precision), control.frame_rate, gestures, system)
    return control.synthesize(segments, system)


def _render(model: Path | None, segments: Any, out: Path, *, audio: Path | None, size: int, fps: int,
            system: str, framing: str, background: str, phone_set: str, approximate: bool,
            preset: str, language: str | None = None, avatar: Path | None = None, idle: bool = True,
            seed: int = 0, renderer: Any = None) -> None:
    from .. import phones as _phones
    from ..clone import load_clone
    from ..render import render_mp4
    from ._common import honour_umask, skip_teardown

    if renderer is None:
        renderer = _start_renderer(size, fps, framing, background)  # fails before loading anything
    bg = _background(background)
    glb = None
    if avatar is not None:  # refused before anything is synthesized
        from ..avatar import load_avatar

        glb = load_avatar(avatar.read_bytes(), avatar.stem)
    clone = load_clone(model or default_model())
    _check_clone(clone)
    if phone_set != "internal":
        phone_set = phone_set or str(clone.meta.get("phone_set", "internal"))
        mapped = _phones.map_segments(segments, phone_set, language=language, approximate=approximate)
        echo_warnings(mapped.approximations)
        segments = mapped.segments
    t0 = time.perf_counter()
    syn = _synthesize(clone.control, segments, system)
    t1 = time.perf_counter()
    res = render_mp4(clone, syn, out, size=size, fps=fps, framing=framing, background=bg, audio_wav=audio,
                     duration=segments[-1].end, preset=preset, avatar=glb, idle=idle, seed=seed,
                     renderer=renderer)
    honour_umask(out)  # written through mkstemp (0600)
    typer.echo(f"wrote {out}: {res.frames} frames at {res.fps} fps ({res.duration:.2f} s, {res.size} px"
               f"{', with audio' if res.audio else ''}); synthesis {t1 - t0:.2f} s, render+encode "
               f"{res.seconds:.2f} s ({res.duration / max(res.seconds, 1e-9):.1f}x real time)", err=True)
    skip_teardown()  # the MP4 is in place: the process need not free the GL context on its way out


def _check_usage(out: Path, inputs: list[Path], preset: str, max_duration: float | None) -> float:
    """Options a render would fail on only after its work: the output, the preset, the duration
    limit. Returns the limit (s)."""
    from ._common import check_file_out, check_positive, check_preset, default_max_duration

    check_file_out("--out", out, inputs)
    check_preset(preset)
    limit = default_max_duration() if max_duration is None else max_duration
    check_positive("--max-duration", limit)
    return limit


def render_cmd(
    labels: Annotated[Path, typer.Argument(help="Label file of timed phones (acoustic boundaries).",
                                           exists=True, dir_okay=False)],
    out: Out,
    model: Model = None,
    audio: Annotated[Path | None, typer.Option("--audio", help="PCM WAV of the utterance.", exists=True,
                                               dir_okay=False)] = None,
    fmt: Annotated[str, typer.Option("--format", help=f"Label format: {', '.join(label_formats.names())}."
                                     )] = "htk",
    size: Size = 512,
    fps: Fps = 50,
    system: System = "phmm",
    framing: Framing = "head",
    background: Background = "40,44,52",
    phone_set: Annotated[str, typer.Option("--phone-set", help="Phone set of the labels (default: the "
                                           "clone's).")] = "",
    approximate: Annotated[bool, typer.Option(
        "--approximate/--no-approximate",
        help="Map symbols outside the phone table by articulatory features (docs/formats.md).")] = True,
    language: Language = None,
    preset: Preset = "ultrafast",
    max_duration: MaxDuration = None,
    avatar: Avatar = None,
    idle: Idle = True,
    seed: Seed = 0,
) -> None:
    """Render the clone articulating LABELS to an MP4 (H.264), with the audio if given."""
    from .. import labels as _labels
    from ..errors import LabelParseError
    from ._common import check_duration, named, read_text

    limit = _check_usage(out, [labels, *([audio] if audio else [])], preset, max_duration)
    text = read_text(labels)
    try:
        lines = _labels.parse_label_lines(text, fmt)
    except LabelParseError as exc:
        raise named(exc, labels.name) from None
    segs = [ll.segment for ll in lines]
    # espeak's numbers are JSON items and textgrid's none (0): no line to give
    by_line = lines and label_formats.get(fmt, "--format").addressing == "line"
    check_duration(labels.name, segs, limit, lines[-1].line if by_line else None)
    _render(model, segs, out, audio=audio, size=size, fps=fps, system=system, framing=framing,
            background=background, phone_set=phone_set, approximate=approximate, preset=preset,
            language=language, avatar=avatar, idle=idle, seed=seed)


def say_cmd(
    text: Annotated[str, typer.Argument(help="English text to speak.")],
    out: Out,
    model: Model = None,
    size: Size = 512,
    fps: Fps = 50,
    system: System = "phmm",
    framing: Framing = "head",
    background: Background = "40,44,52",
    voice: Annotated[str, typer.Option("--voice", help="Festival voice.")] = "kal_diphone",
    preset: Preset = "ultrafast",
    max_duration: MaxDuration = None,
    avatar: Avatar = None,
    idle: Idle = True,
    seed: Seed = 0,
) -> None:
    """Speak TEXT with the local TTS front end (Festival: phone timings and audio) and render the
    clone saying it, audio included."""
    import tempfile

    from .. import tts
    from ._common import check_duration

    limit = _check_usage(out, [], preset, max_duration)
    renderer = _start_renderer(size, fps, framing, background)  # its start overlaps Festival's run
    with tempfile.TemporaryDirectory(prefix="lipsync-say-") as tmp:
        speech = tts.festival(text, Path(tmp) / "say.wav", voice=voice)
        typer.echo(f"festival: {len(speech.segments)} phones, {speech.duration:.2f} s", err=True)
        check_duration("TEXT", speech.segments, limit, None)
        _render(model, speech.segments, out, audio=speech.wav, size=size, fps=fps, system=system,
                framing=framing, background=background, phone_set="internal", approximate=False,
                preset=preset, avatar=avatar, idle=idle, seed=seed, renderer=renderer)


def register(app: typer.Typer) -> None:
    """Add this group's commands to ``app``."""
    app.command("render")(render_cmd)
    app.command("say")(say_cmd)
