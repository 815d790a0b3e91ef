"""A dialog-manager loop: text in, synchronized audio + face out.

    python clients/examples/dialog_loop.py --url http://localhost:8000 --out turns/
    python clients/examples/dialog_loop.py --grpc localhost:50051 --mode trajectories

Each user line goes to a (toy) dialog manager that writes the agent's reply; the reply goes through
the local TTS front end (Festival or espeak-ng: timed phones + WAV) and then to the lipsync service:

* ``--mode video``: one MP4 per turn with the TTS audio muxed in (``turns/turn-001.mp4``), ready for a
  player; audio and face are synchronized because both come from the same phone timings.
* ``--mode trajectories``: the articulatory parameters at the clone's frame rate, handed to an avatar
  (here :func:`print_frame`) frame by frame on the audio clock, the way a game-engine face rig would
  consume them while the WAV plays.

The turns are pipelined with asyncio: while the service renders turn *n*, the front end already
synthesizes turn *n + 1*, so a long render does not stall the conversation. Replace
:func:`respond` with your dialog manager and :func:`print_frame` with your renderer.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from collections.abc import AsyncIterator, Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lipsync_client import AsyncLipsyncClient, Trajectories
from lipsync_client.cli import speak


def respond(user: str) -> str:
    """A toy dialog manager: the agent's reply to one user line."""
    text = user.strip().rstrip("?!.")
    if not text:
        return "Sorry, I did not catch that."
    if text.lower() in {"hi", "hello", "hey"}:
        return "Hello! What would you like to talk about?"
    if user.strip().endswith("?"):
        return f"Good question. Let me think about {text.split()[-1]}."
    return f"You said: {text}."


@dataclass
class Turn:
    index: int
    user: str
    reply: str
    wav: Path
    phones: list[Any]
    duration: float


def print_frame(t: float, names: list[str], values: list[float]) -> None:
    """The avatar hook: one frame of parameters at time ``t`` (s) of the turn's audio."""
    shown = ", ".join(f"{n}={v:+.2f}" for n, v in list(zip(names, values, strict=True))[:4])
    print(f"  t={t:5.2f}s  {shown}")


async def play_on_audio_clock(traj: Trajectories, on_frame: Callable[[float, list[str], list[float]], None],
                              *, realtime: bool = True, clock: Callable[[], float] = time.monotonic) -> int:
    """Hand each frame to ``on_frame`` when the audio clock reaches its time (start the audio player
    at the same moment). ``realtime=False`` hands them over at once (tests, offline use)."""
    t0 = clock()
    for i, row in enumerate(traj.frames):
        t = traj.start + i / traj.frame_rate
        if realtime:
            delay = t0 + t - clock()
            if delay > 0:
                await asyncio.sleep(delay)
        on_frame(t, traj.parameters, row)
    return len(traj.frames)


async def synthesize_turns(lines: Iterable[str], work: Path, engine: str) -> AsyncIterator[Turn]:
    """Dialog manager + TTS for each user line. Reading a line (stdin) and the front end block, so
    both run in a worker thread and the face of the previous turn keeps going meanwhile."""
    it = iter(lines)
    i = 0
    while (user := await asyncio.to_thread(next, it, None)) is not None:
        i += 1
        if not user.strip():
            continue
        reply = respond(user)
        wav = work / f"turn-{i:03d}.wav"
        speech = await asyncio.to_thread(speak, reply, engine, None, wav)
        yield Turn(i, user, reply, wav, speech.segments, speech.duration)


FrameHook = Callable[[float, list[str], list[float]], None]


async def dialog(client: Any, lines: Iterable[str], out: Path, *, mode: str = "video", engine: str = "auto",
                 realtime: bool = True, on_frame: FrameHook = print_frame) -> list[Path]:
    """Run the loop over ``lines``; returns the files written (MP4s, or trajectory JSONs)."""
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    pending: asyncio.Task[Path] | None = None

    async def face(turn: Turn) -> Path:
        if mode == "video":
            video = await client.render(turn.phones, audio=turn.wav.read_bytes(), phone_set="internal")
            return video.save(out / f"turn-{turn.index:03d}.mp4")
        traj = await client.trajectories(turn.phones, phone_set="internal")
        print(f"face:  {len(traj.frames)} frames at {traj.frame_rate:g} Hz, on the audio clock")
        await play_on_audio_clock(traj, on_frame, realtime=realtime)
        return traj.save(out / f"turn-{turn.index:03d}.json")

    async for turn in synthesize_turns(lines, out, engine):
        print(f"user:  {turn.user}\nagent: {turn.reply}  [{turn.duration:.2f} s of speech]")
        if pending is not None:
            written.append(await pending)  # keep turns in order: one face at a time
        pending = asyncio.create_task(face(turn))
    if pending is not None:
        written.append(await pending)
    for path in written:
        print(f"wrote {path}")
    return written


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    where = p.add_mutually_exclusive_group()
    where.add_argument("--url", help="REST base URL (default http://127.0.0.1:8000)")
    where.add_argument("--grpc", metavar="HOST:PORT", help="use gRPC")
    p.add_argument("--mode", choices=("video", "trajectories"), default="video")
    p.add_argument("--tts", choices=("auto", "festival", "espeak"), default="auto")
    p.add_argument("--out", type=Path, default=Path("turns"), help="folder for the turns' files")
    p.add_argument("lines", nargs="*", help="user lines (default: read stdin, one per line)")
    args = p.parse_args(argv)
    lines = args.lines or (line.rstrip("\n") for line in sys.stdin)

    async def go() -> None:
        if args.grpc:
            from lipsync_client import AsyncGrpcClient

            client: Any = AsyncGrpcClient(args.grpc)
        else:
            client = AsyncLipsyncClient(args.url)
        try:
            await dialog(client, lines, args.out, mode=args.mode, engine=args.tts)
        finally:
            await client.close()

    asyncio.run(go())
    return 0


if __name__ == "__main__":
    sys.exit(main())
