"""MP4 encoding (H.264 yuv420p, AAC audio) through imageio-ffmpeg, audio checks, and read-back.

ffmpeg runs in its own process, fed raw RGBA frames through a pipe, so encoding overlaps rendering.
"""

from __future__ import annotations

import io
import os
import re
import subprocess
import tempfile
import wave
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from ..errors import BadAudio, FieldError

#: Largest accepted difference (s) between the audio's and the labels' durations. Larger means the
#: audio is not the recording the labels describe (or is truncated); smaller differences are the
#: usual rounding of segment ends and encoder padding, and are absorbed by padding/trimming the audio.
AUDIO_TOLERANCE = 0.5


#: x264 preset. Rendering (llvmpipe, both cores) and encoding share 2 cores, so the encoder's CPU
#: time decides whether a 5 s utterance at 512 px is done in 2.5 s: in alternating runs "ultrafast"
#: took 2.02-2.35 s and "superfast" 2.08-2.62 s, for 647 vs 382 KB (about 1.0 vs 0.6 Mbit/s);
#: "veryfast" (157 KB) was slower still. Pass ``preset=`` for smaller files.
DEFAULT_PRESET = "ultrafast"


@dataclass(frozen=True)
class WavInfo:
    path: Path
    duration: float
    sample_rate: int
    channels: int


AudioSource = str | os.PathLike[str] | bytes | IO[bytes]


def _as_path(audio: AudioSource, workdir: Path) -> Path:
    if isinstance(audio, (str, os.PathLike)):
        return Path(audio)
    data = audio if isinstance(audio, bytes) else audio.read()
    path = workdir / "audio.wav"
    path.write_bytes(data)
    return path


def _wav_header(path: Path) -> tuple[int, int, int]:
    """(sample frames, sample rate, channels) of a WAV file (:func:`lipsync.render.wav.read_header`:
    PCM, float or extensible, accepted or refused by name, declared and actual lengths agreeing);
    ValueError when it is not one."""
    from .wav import read_header

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(str(exc)) from exc
    h = read_header(data)
    return h.frames, h.rate, h.channels


def check_wav(audio: AudioSource, expected: float, workdir: Path, *, field: str = "audio",
              tolerance: float = AUDIO_TOLERANCE) -> WavInfo:
    """Validate a WAV (PCM, float or extensible; a path, bytes or a binary file) against the
    labels' duration ``expected`` (s); bytes and files are written into ``workdir``. Raises
    :class:`BadAudio` naming ``field``."""
    path = _as_path(audio, workdir)
    if not path.is_file():
        raise BadAudio(f"audio file {path} does not exist", [FieldError(field, "file not found")])
    # bytes from a request are written to a scratch file whose name means nothing to the caller
    what = path.name if isinstance(audio, (str, os.PathLike)) else "the audio"
    try:
        n, rate, ch = _wav_header(path)
    except ValueError as exc:
        raise BadAudio(f"{what} is not a readable WAV file: {exc}",
                       [FieldError(field, f"not a WAV file (PCM, float or extensible): {exc}")]) from exc
    if n == 0 or rate <= 0:
        raise BadAudio(f"{what} contains no audio samples", [FieldError(field, "empty WAV (0 samples)")])
    dur = n / rate
    if abs(dur - expected) > tolerance:
        raise BadAudio(
            f"the audio lasts {dur:.3f} s but the labels {expected:.3f} s (more than {tolerance} s apart)",
            [FieldError(field, f"duration {dur:.3f} s differs from the labels' {expected:.3f} s "
                               f"by more than {tolerance} s")])
    return WavInfo(path=path, duration=dur, sample_rate=rate, channels=ch)


def open_writer(path: Path, size: int, fps: int, n_frames: int, audio: WavInfo | None,
                preset: str = DEFAULT_PRESET, crf: int = 20) -> Any:
    """A primed imageio-ffmpeg writer generator: ``send(frame (S, S, 4) uint8 RGBA)``, ``close()``.
    With ``audio`` its track is padded with silence or trimmed to exactly ``n_frames / fps``, so the
    file's duration is the video's and both streams start at 0."""
    import imageio_ffmpeg

    # write_frames appends to the list it is given: build a fresh one per call.
    params: list[str] = ["-preset", preset, "-crf", str(crf), "-movflags", "+faststart", "-f", "mp4"]
    if audio is not None:
        params += ["-af", "apad", "-t", f"{n_frames / fps:.6f}"]
    gen = imageio_ffmpeg.write_frames(
        str(path), (size, size), pix_fmt_in="rgba", pix_fmt_out="yuv420p", fps=fps, codec="libx264",
        quality=None, macro_block_size=2, ffmpeg_log_level="error", output_params=params,
        audio_path=None if audio is None else str(audio.path), audio_codec=None if audio is None else "aac")
    gen.send(None)
    return gen


def temp_target(out: str | os.PathLike[str] | IO[bytes]) -> tuple[Path, Path | None]:
    """(temporary file to encode into, final path or None for a file object). The temporary file is
    a hidden sibling of the target, so the final rename is atomic on one file system."""
    if isinstance(out, (str, os.PathLike)):
        final = Path(out)
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".part.mp4", dir=final.parent)
        os.close(fd)
        return Path(tmp), final
    fd, tmp = tempfile.mkstemp(prefix="lipsync-", suffix=".mp4")
    os.close(fd)
    return Path(tmp), None


def finish(tmp: Path, final: Path | None, out: Any) -> None:
    """Move the finished ``tmp`` into place (rename) or copy it into the file object ``out``."""
    if final is not None:
        os.replace(tmp, final)
        return
    with open(tmp, "rb") as f:
        while chunk := f.read(1 << 20):
            out.write(chunk)
    tmp.unlink()


@dataclass(frozen=True)
class MediaInfo:
    """What ffmpeg reports about a file: ``duration`` s, ``start`` s, video ``width``/``height``,
    ``fps``, ``codec``, ``pix_fmt``, decoded ``frames``, and ``audio`` codec (None without audio)."""

    duration: float
    start: float
    width: int
    height: int
    fps: float
    codec: str
    pix_fmt: str
    frames: int
    audio: str | None
    audio_start: float | None = None


def probe(path: str | os.PathLike[str]) -> MediaInfo:
    """Read a media file back with the ffmpeg binary imageio-ffmpeg ships (no ffprobe): stream
    headers from ``ffmpeg -i`` and the exact frame count from decoding to ``-f null``."""
    import imageio_ffmpeg

    exe = imageio_ffmpeg.get_ffmpeg_exe()
    res = subprocess.run([exe, "-hide_banner", "-i", str(path), "-map", "0:v:0", "-f", "null", "-"],
                         capture_output=True, text=True, check=False)
    log = res.stderr
    m = re.search(r"Duration: (\d+):(\d+):([\d.]+), start: ([-\d.]+)", log)
    if not m:
        raise ValueError(f"ffmpeg cannot read {path}: {log[-500:]}")
    duration = int(m[1]) * 3600 + int(m[2]) * 60 + float(m[3])
    v = re.search(r"Stream #0:\d+.*?: Video: (\w+).*?, (\w+)\(?.*?, (\d+)x(\d+).*?, ([\d.]+) fps", log)
    if not v:
        raise ValueError(f"no video stream in {path}")
    a = re.search(r"Stream #0:\d+.*?: Audio: (\w+)", log)
    frames = re.findall(r"frame=\s*(\d+)", log)
    return MediaInfo(duration=duration, start=float(m[4]), codec=v[1], pix_fmt=v[2], width=int(v[3]),
                     height=int(v[4]), fps=float(v[5]), frames=int(frames[-1]) if frames else 0,
                     audio=a[1] if a else None)


def wav_bytes(duration: float, rate: int = 16000) -> bytes:
    """A silent mono 16-bit PCM WAV of ``duration`` s (tests, examples)."""
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(b"\0\0" * int(round(duration * rate)))
    return buf.getvalue()
