"""``lipsync-client``: the lipsync service from the command line, over REST (``--url``) or gRPC
(``--grpc``).

    lipsync-client --url http://localhost:8000 say "Hello, I am your talking head." -o out.mp4
    lipsync-client --grpc localhost:50051 say "Hello." -o hello.csv        # trajectories as CSV
    lipsync-client render labels.lab --audio speech.wav -o out.mp4
    lipsync-client say "Hello." --avatar me.glb -o me.mp4                   # your GLB avatar
    lipsync-client avatars                                                  # the server's avatars
    lipsync-client trajectories labels.TextGrid -o traj.json
    lipsync-client trajectories labels.lab --target arkit --frame-rate 60 -o arkit.csv
    lipsync-client boundaries labels.pho
    lipsync-client speakers [ID]

``say`` runs the local TTS front end (Festival, or espeak-ng: ``--tts``) for timed phonemes and audio,
then asks the service for an MP4 with that audio (``.mp4``), or the trajectories (``.csv`` / ``.json``),
or the gestural boundaries (``--boundaries``, JSON). Exit status: 0 done, 1 the service refused (its
problem details on stderr), 2 bad usage or input, 3 service unreachable. Usage is checked before any
work (TTS, calls): input files readable, output folders there, output suffixes known (trajectories
``.csv`` / ``.json``, boundaries ``.json``), options that apply to the output asked for, timeouts > 0,
a REST URL with its ``http://`` / ``https://`` scheme.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from . import __version__
from .avatars import InputError, avatar_input
from .models import (
    LABEL_FORMATS,
    SYSTEMS,
    TARGETS,
    Labels,
    LipsyncClientError,
    PhoneDuration,
    ProblemError,
    TransportError,
)
from .retry import RetryPolicy

OUTPUT_KINDS = {".mp4": "video", ".csv": "trajectories", ".json": "trajectories"}

#: What each kind of output may be written as (by suffix, lower case).
SUFFIXES = {"video": (".mp4",), "trajectories": (".csv", ".json"), "boundaries": (".json",)}
_NOUNS = {"video": "videos", "trajectories": "trajectories", "boundaries": "boundaries"}

TARGET_HELP = (
    "columns: parameters (the clone's), arkit (52 blendshapes), oculus (15 visemes), "
    "azure (viseme events; CSV: one row per event), mouth (aperture, width, protrusion, jaw in mm), "
    "landmarks (3D feature points in mm: <name>.x, .y, .z)"
)


AVATAR_HELP = (
    "render this avatar instead of the speaker's face: your GLB file (ARKit or viseme_* morph targets) "
    "or the id of a server-side avatar (lipsync-client avatars)"
)


def _seconds(text: str) -> float:
    """A time limit: a finite number of seconds above 0 (0 would fail every call, confusingly)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: give a number of seconds above 0")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lipsync-client",
        description="Client of the lipsync service: timed phonemes or text in, trajectories, boundaries or "
        "a talking-face MP4 out.",
    )
    p.add_argument("--version", action="version", version=f"lipsync-client {__version__}")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--url", help="REST base URL [$LIPSYNC_URL; http://127.0.0.1:8000]")
    where.add_argument(
        "--grpc",
        metavar="HOST:PORT",
        help="use gRPC at this target (dns:///host:port balances over every address) "
        "[$LIPSYNC_GRPC when --url is not given]",
    )
    p.add_argument("--api-key", help="bearer token [$LIPSYNC_API_KEY]")
    p.add_argument("--timeout", type=_seconds, default=30.0, help="seconds per call (default 30)")
    p.add_argument("--render-timeout", type=_seconds, default=300.0, help="seconds per render (default 300)")
    p.add_argument(
        "--retries",
        type=int,
        default=3,
        help="retries on 503 / RESOURCE_EXHAUSTED and unreachable servers (default 3)",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def utterance_options(sp: argparse.ArgumentParser, labels: bool = True) -> None:
        sp.add_argument("--speaker", help="speaker id (default: the server's)")
        sp.add_argument("--system", choices=SYSTEMS, default="phmm", help="trajectory formation system")
        if labels:
            sp.add_argument(
                "labels",
                nargs="?",
                help="label file (htk .lab, hts, mbrola .pho, .TextGrid, "
                "festival .segs, espeak .json, Kaldi/MFA .ctm, .gentle, Polly .marks, Azure .visemes, "
                "MaryTTS .durations); '-' reads stdin",
            )
            sp.add_argument("--format", choices=LABEL_FORMATS, help="label format (default: from the name)")
            sp.add_argument(
                "--phones", help='instead of a file: "phone:duration ..." e.g. "pau:0.2 m:0.08 aa:0.15"'
            )
            sp.add_argument("--phone-set", help="phone set of the symbols, or auto (default: by input)")
            sp.add_argument("--language", help="BCP-47 tag the symbols are read in (default: English)")
            sp.add_argument("--approximate", action=argparse.BooleanOptionalAction, default=None,
                            help="map symbols outside the phone table by articulatory features "
                                 "(the server's default: yes; warnings go to stderr)")

    s = sub.add_parser("speakers", help="list the speakers, or show one")
    s.add_argument("id", nargs="?")

    sub.add_parser("avatars", help="list the server-side avatars (ids for --avatar)")

    sub.add_parser("health", help="liveness and readiness of the server")

    t = sub.add_parser("trajectories", help="articulatory trajectories of timed phones (JSON or CSV)")
    utterance_options(t)
    t.add_argument("--frame-rate", type=float, help="output frame rate (Hz; default: the clone's)")
    t.add_argument("--target", choices=TARGETS, default="parameters", help=TARGET_HELP)
    t.add_argument("-o", "--output", help="file (.csv or .json, by its suffix); default: JSON on stdout")

    b = sub.add_parser("boundaries", help="acoustic and gestural boundaries of timed phones (JSON)")
    utterance_options(b)
    b.add_argument("-o", "--output", help="JSON file (.json); default: stdout")

    r = sub.add_parser("render", help="an MP4 of the speaker articulating timed phones")
    utterance_options(r)
    r.add_argument("--audio", help="PCM WAV file to put in the video")
    r.add_argument("--size", type=int, help="pixels, 256-1080 (default 512)")
    r.add_argument("--fps", type=float, help="video frame rate (default 25)")
    r.add_argument("--avatar", metavar="PATH|ID", help=AVATAR_HELP)
    r.add_argument("-o", "--output", required=True, help="the .mp4 to write")

    y = sub.add_parser("say", help="text -> local TTS (phones + audio) -> the service -> MP4 / CSV / JSON")
    utterance_options(y, labels=False)
    y.add_argument("text", help="what to say")
    y.add_argument(
        "--tts",
        choices=("auto", "festival", "espeak"),
        default="auto",
        help="TTS front end (auto: Festival if installed, else espeak-ng)",
    )
    y.add_argument("--voice", help="TTS voice (festival: kal_diphone; espeak: en-us)")
    y.add_argument("--size", type=int, help="pixels, 256-1080 (default 512; .mp4 only)")
    y.add_argument("--fps", type=float, help="video frame rate (default 25; .mp4 only)")
    y.add_argument("--avatar", metavar="PATH|ID", help=AVATAR_HELP + " (.mp4 only)")
    y.add_argument("--frame-rate", type=float, help="trajectory frame rate (Hz; .csv / .json only)")
    y.add_argument(
        "--target", choices=TARGETS, default="parameters", help=TARGET_HELP + " (.csv / .json only)"
    )
    y.add_argument("--boundaries", action="store_true",
                   help="write the gestural boundaries (JSON, -o .json) instead")
    y.add_argument("--wav", help="also keep the TTS audio in this WAV file")
    y.add_argument("-o", "--output", required=True, help="out.mp4 (video with the audio), .csv or .json")
    return p


def make_client(args: argparse.Namespace) -> Any:
    retry = RetryPolicy(attempts=max(1, args.retries + 1))
    common = {
        "timeout": args.timeout,
        "render_timeout": args.render_timeout,
        "retry": retry,
        "api_key": args.api_key,
    }
    if args.grpc or (
        args.url is None and os.environ.get("LIPSYNC_GRPC") and not os.environ.get("LIPSYNC_URL")
    ):
        from .grpc import GrpcClient

        return GrpcClient(args.grpc, **common)
    from .rest import LipsyncClient

    return LipsyncClient(args.url, **common)


def _input(args: argparse.Namespace) -> dict[str, Any]:
    """``phones`` or ``labels`` keyword arguments from the label file / --phones."""
    if args.phones and args.labels:
        raise UsageError("give a label file or --phones, not both")
    if args.phones:
        phones = []
        for item in args.phones.split():
            sym, sep, dur = item.rpartition(":")
            if not sep or not sym:
                raise UsageError(f"--phones: {item!r} is not phone:duration")
            try:
                phones.append(PhoneDuration(sym, float(dur)))
            except ValueError:
                raise UsageError(f"--phones: {dur!r} is not a duration in seconds") from None
        return {"phones": phones}
    if not args.labels:
        raise UsageError("give a label file (or '-' for stdin) or --phones")
    if args.labels == "-":
        if not args.format:
            raise UsageError("--format is required when the labels come from stdin")
        return {"labels": Labels(args.format, sys.stdin.read())}
    try:
        return {"labels": Labels.from_file(args.labels, args.format)}
    except (OSError, ValueError) as exc:
        raise UsageError(str(exc)) from None


class UsageError(Exception):
    pass


def _writable(option: str, path: str | None, kind: str | None = None) -> None:
    """Refuse an output whose folder is missing (or not writable), or whose suffix does not say
    ``kind``: found after the work it would lose otherwise (a render, a TTS run)."""
    if path is None:
        return
    p = Path(path)
    if kind is not None and p.suffix.lower() not in SUFFIXES[kind]:
        raise UsageError(f"{option} {path}: {_NOUNS[kind]} are written as {' or '.join(SUFFIXES[kind])}")
    folder = p.parent
    if not folder.is_dir():
        raise UsageError(f"{option} {path}: no folder {str(folder)!r}")
    if not os.access(folder, os.W_OK):
        raise UsageError(f"{option} {path}: folder {str(folder)!r} is not writable")
    if p.is_dir():
        raise UsageError(f"{option} {path}: is a folder")


def _save(option: str, path: str, write: Any) -> None:
    try:
        write(path)
    except OSError as exc:
        raise UsageError(f"{option} {path}: {exc.strerror or exc}") from None


def _warn(warnings: Any) -> None:
    """Each approximated input symbol on stderr (the answer itself goes to stdout or the file)."""
    for w in warnings:
        where = f"{w.field} line {w.line}" if w.line else w.field
        print(f"warning: {where}: {w.symbol!r} (IPA {w.ipa}) approximated as {' '.join(w.phones)}: "
              f"{w.reason}", file=sys.stderr)


def _emit(text: str, output: str | None) -> None:
    text = text if text.endswith("\n") else text + "\n"
    if output:
        _save("-o", output, lambda path: Path(path).write_text(text, encoding="utf-8"))
        print(f"wrote {output}", file=sys.stderr)
    else:
        sys.stdout.write(text)


def speak(
    text: str, engine: str = "auto", voice: str | None = None, wav: str | os.PathLike[str] | None = None
) -> Any:
    """Run the local TTS front end: a ``lipsync.tts.Speech`` (internal phones, times, WAV file)."""
    import lipsync.tts as tts

    if engine == "auto":
        have = tts.available()
        engine = "festival" if have.get("festival") else "espeak" if have.get("espeak") else ""
        if not engine:
            raise UsageError(
                "no TTS front end: install festival (apt-get install festival festvox-kallpc16k) or espeak-ng"
            )
    if engine == "festival":
        return tts.festival(text, wav, **({"voice": voice} if voice else {}))
    return tts.espeak(text, wav, voice=voice) if voice else tts.espeak(text, wav)


def _say_kind(args: argparse.Namespace) -> str:
    """What ``say -o`` writes (video, trajectories, boundaries), its options checked against it."""
    if args.boundaries:
        kind = "boundaries"
    else:
        found = OUTPUT_KINDS.get(Path(args.output).suffix.lower())
        if found is None:
            raise UsageError(f"-o {args.output}: the output is .mp4, .csv or .json")
        kind = found
    _writable("-o", args.output, kind)
    _writable("--wav", args.wav)
    if kind != "trajectories":
        given = (("--target", args.target != "parameters"), ("--frame-rate", args.frame_rate is not None))
        for option, used in given:
            if used:
                raise UsageError(f"{option} applies to trajectories (-o .csv or .json), not {_NOUNS[kind]}")
    if kind != "video":
        for option, value in (("--size", args.size), ("--fps", args.fps), ("--avatar", args.avatar)):
            if value is not None:
                raise UsageError(f"{option} applies to videos (-o .mp4), not {_NOUNS[kind]}")
    return kind


def cmd_say(client: Any, args: argparse.Namespace, kind: str, avatar: bytes | str | None = None) -> None:
    with tempfile.TemporaryDirectory(prefix="lipsync-say-") as tmp:
        wav = Path(args.wav) if args.wav else Path(tmp) / "say.wav"
        speech = speak(args.text, args.tts, args.voice, wav)
        print(f"{speech.engine}: {len(speech.segments)} phones, {speech.duration:.2f} s", file=sys.stderr)
        # The front end's phones are already internal symbols (lipsync.tts normalises them).
        common = {
            "phones": speech.segments,
            "speaker": args.speaker,
            "system": args.system,
            "phone_set": "internal",
        }
        if kind == "video":
            video = client.render(audio=wav.read_bytes(), size=args.size, fps=args.fps, avatar=avatar,
                                  **common)
            _save("-o", args.output, video.save)
            print(f"wrote {args.output} ({len(video)} bytes)", file=sys.stderr)
        elif kind == "boundaries":
            _emit(client.boundaries(**common).to_json(), args.output)
        else:
            traj = client.trajectories(frame_rate=args.frame_rate, target=args.target, **common)
            _save("-o", args.output, traj.save)
            what = (
                f"{len(traj.events)} viseme events"
                if traj.target == "azure"
                else f"{len(traj.frames)} frames x {len(traj.parameters)}"
            )
            print(f"wrote {args.output} ({what})", file=sys.stderr)


def _prepare(args: argparse.Namespace) -> dict[str, Any]:
    """Everything the command needs from the local files, read and checked before any call: the
    phones / labels, the audio, the say output kind; outputs checked writable."""
    ready: dict[str, Any] = {}
    if args.command in ("trajectories", "boundaries", "render"):
        ready["input"] = _input(args)
        kind = {"trajectories": "trajectories", "boundaries": "boundaries", "render": "video"}[args.command]
        _writable("-o", args.output, kind)
    if args.command == "render" and args.audio:
        try:
            ready["audio"] = Path(args.audio).read_bytes()
        except OSError as exc:
            raise UsageError(f"--audio {args.audio}: {exc.strerror or exc}") from None
    if args.command == "say":
        ready["kind"] = _say_kind(args)
    if args.command in ("render", "say") and args.avatar is not None:
        ready["avatar"] = _avatar(args.avatar)
    return ready


def _avatar(given: str) -> bytes | str:
    """``--avatar``: the GLB file's bytes (read and checked now, before any TTS or call), or the
    server-side id as given."""
    try:
        chosen = avatar_input(given)
    except InputError as exc:
        raise UsageError(f"--avatar: {exc.errors[0].reason}") from None
    assert chosen is not None
    return chosen.glb if chosen.glb is not None else str(chosen.id)


def run(args: argparse.Namespace) -> None:
    ready = _prepare(args)
    try:
        client = make_client(args)
    except ValueError as exc:  # a URL without its scheme, a bad timeout
        raise UsageError(str(exc)) from None
    try:
        if args.command == "speakers":
            if args.id:
                _emit(json.dumps(asdict(client.speaker(args.id)), indent=2), None)
            else:
                got = client.speakers()
                _emit(
                    json.dumps({"default": got.default, "speakers": [asdict(s) for s in got]}, indent=2), None
                )
        elif args.command == "avatars":
            _emit(json.dumps({"avatars": [asdict(a) for a in client.avatars()]}, indent=2), None)
        elif args.command == "health":
            _emit(json.dumps({**client.health(), **client.ready()}), None)
        elif args.command == "trajectories":
            traj = client.trajectories(
                speaker=args.speaker,
                system=args.system,
                phone_set=args.phone_set,
                language=args.language,
                approximate=args.approximate,
                frame_rate=args.frame_rate,
                target=args.target,
                **ready["input"],
            )
            _warn(traj.warnings)
            if args.output:
                _save("-o", args.output, traj.save)
                print(f"wrote {args.output}", file=sys.stderr)
            else:
                _emit(traj.to_json(), None)
        elif args.command == "boundaries":
            b = client.boundaries(
                speaker=args.speaker, system=args.system, phone_set=args.phone_set, language=args.language,
                approximate=args.approximate, **ready["input"]
            )
            _warn(b.warnings)
            _emit(b.to_json(), args.output)
        elif args.command == "render":
            video = client.render(
                speaker=args.speaker,
                system=args.system,
                phone_set=args.phone_set,
                language=args.language,
                approximate=args.approximate,
                audio=ready.get("audio"),
                size=args.size,
                fps=args.fps,
                avatar=ready.get("avatar"),
                **ready["input"],
            )
            _save("-o", args.output, video.save)
            print(f"wrote {args.output} ({len(video)} bytes)", file=sys.stderr)
        elif args.command == "say":
            cmd_say(client, args, ready["kind"], ready.get("avatar"))
    finally:
        client.close()


def exit_status(exc: Exception) -> int | None:
    """The exit status of a failure (module docstring), or ``None`` for a bug, which is raised."""
    # The local TTS front end raises lipsync.errors classes (no text, no festival...): bad input.
    from lipsync.errors import LipsyncError

    kinds: tuple[tuple[type[Exception], int], ...] = (
        (UsageError, 2), (ProblemError, 1), (TransportError, 3), (LipsyncClientError, 1), (LipsyncError, 2),
    )
    return next((status for kind, status in kinds if isinstance(exc, kind)), None)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        run(args)
    except Exception as exc:
        status = exit_status(exc)
        if status is None:
            raise
        refused = "the service refused: " if isinstance(exc, ProblemError) else ""
        print(f"lipsync-client: {refused}{exc}", file=sys.stderr)
        return status
    return 0


if __name__ == "__main__":
    sys.exit(main())
