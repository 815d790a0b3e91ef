"""Text-to-speech front ends: text -> timed phones (+ the audio), for ``lipsync say``, the clients and
the clone-recording recipe.

Two front ends, both external programs installed from Debian packages:

* **Festival** (``festival --batch``, voice ``kal_diphone``): a Scheme script synthesizes each text and
  writes its segments (``utt.save.segs``: one ``end_time 100 phone`` line per phone, US radio phones)
  and its 16 kHz WAV (``utt.save.wave``). :func:`festival_batch` runs many texts in one process.
* **espeak-ng** through its C API (ctypes on ``libespeak-ng.so.1``): the command line prints no
  durations, but synthesis in ``AUDIO_OUTPUT_SYNCHRONOUS`` mode with phoneme events reports each
  phoneme's start (``audio_position``, ms) while the samples arrive in the callback.

Both return :class:`Speech`: the segments in internal phones (:func:`lipsync.phones.normalize_segments`),
the front end's own symbols, and the WAV. This module imports only the standard library and
:mod:`lipsync.phones` / :mod:`lipsync.segments` at load time.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import shutil
import subprocess
import tempfile
import threading
import wave
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import FieldError, InvalidInput, Unavailable
from .segments import Segment

#: Longest text accepted by the front ends (characters).
MAX_TEXT = 5000


@dataclass
class Speech:
    """One synthesized text. ``segments``: internal phones with acoustic boundaries (seconds);
    ``raw``: the front end's own symbols with the same times before normalisation; ``wav``: the
    audio file (or None); ``sample_rate`` of that audio (Hz); ``engine``: ``festival`` or ``espeak``."""

    text: str
    segments: list[Segment]
    raw: list[Segment]
    wav: Path | None
    sample_rate: int
    engine: str

    @property
    def duration(self) -> float:
        return self.segments[-1].end if self.segments else 0.0


def _check_text(text: str, field: str = "text") -> str:
    clean = " ".join(text.split())
    if not clean:
        raise InvalidInput("no text to speak", [FieldError(field, "the text is empty")])
    if len(clean) > MAX_TEXT:
        raise InvalidInput("text too long", [FieldError(field, f"{len(clean)} characters exceed {MAX_TEXT}")])
    return clean


def available() -> dict[str, bool]:
    """Which front ends can run here: ``{"festival": bool, "espeak": bool}``."""
    return {"festival": shutil.which("festival") is not None, "espeak": _espeak_library() is not None}


# --- Festival ----------------------------------------------------------------------------------------

def _scheme_string(text: str) -> str:
    """``text`` as a Scheme string literal (backslashes and quotes escaped)."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def parse_festival_segs(text: str, source: str = "segs") -> list[Segment]:
    """Segments from Festival's ``utt.save.segs`` output (:func:`lipsync.labels.parse_labels` with
    format ``festival``: zero-length segments dropped, times in seconds from 0). ``source`` names the
    file in the error."""
    from .errors import LabelParseError
    from .labels import parse_labels

    try:
        return parse_labels(text, "festival")
    except LabelParseError as exc:
        raise LabelParseError(f"{source}: {exc.detail}",
                              [FieldError(source, e.reason, e.line) for e in exc.errors]) from exc


def festival_batch(texts: Sequence[str], out_dir: str | os.PathLike[str], names: Sequence[str] | None = None,
                   *, voice: str = "kal_diphone", timeout: float | None = None) -> list[Speech]:
    """Synthesize ``texts`` in one Festival process; writes ``<name>.wav`` and ``<name>.segs`` under
    ``out_dir`` (names default to ``s0000``...) and returns one :class:`Speech` per text. ``timeout``
    defaults to 10 s + 2 s per text."""
    from .phones import normalize_segments

    if shutil.which("festival") is None:
        raise Unavailable("Festival is not installed (apt-get install festival festvox-kallpc16k)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clean = [_check_text(t, f"texts/{i}") for i, t in enumerate(texts)]
    names = list(names) if names is not None else [f"s{i:04d}" for i in range(len(clean))]
    if len(names) != len(clean):
        raise ValueError("names and texts differ in length")
    lines = [f"(voice_{voice})"]
    for name, t in zip(names, clean, strict=True):
        segs = _scheme_string(str((out / f"{name}.segs").resolve()))
        wav = _scheme_string(str((out / f"{name}.wav").resolve()))
        lines.append(f"(set! u (utt.synth (Utterance Text {_scheme_string(t)})))")
        lines.append(f"(utt.save.segs u {segs})")
        lines.append(f"(utt.save.wave u {wav} 'riff)")
    with tempfile.NamedTemporaryFile("w", suffix=".scm", delete=False) as f:
        f.write("\n".join(lines) + "\n")
        script = f.name
    try:
        proc = subprocess.run(["festival", "--batch", script], capture_output=True, text=True,
                              timeout=timeout if timeout is not None else 10 + 2 * len(clean))
    except subprocess.TimeoutExpired as exc:
        raise Unavailable("Festival did not finish in time") from exc
    finally:
        os.unlink(script)
    result: list[Speech] = []
    for i, (name, t) in enumerate(zip(names, clean, strict=True)):
        segs_path, wav_path = out / f"{name}.segs", out / f"{name}.wav"
        if proc.returncode != 0 or not segs_path.is_file() or not wav_path.is_file():
            raise Unavailable(f"Festival failed on text {i}: {proc.stderr.strip()[-500:]}",
                              [FieldError(f"texts/{i}", "no segments or audio came back")])
        raw = parse_festival_segs(segs_path.read_text(), str(segs_path))
        with wave.open(str(wav_path), "rb") as w:
            rate = w.getframerate()
        result.append(Speech(t, merge_pauses(normalize_segments(raw, "festival", field=f"texts/{i}")), raw,
                             wav_path, rate, "festival"))
    return result


def festival(text: str, wav_path: str | os.PathLike[str] | None = None, *,
             voice: str = "kal_diphone") -> Speech:
    """Synthesize one text with Festival. The WAV goes to ``wav_path`` (default: a temporary file
    that the caller owns)."""
    tmp = Path(tempfile.mkdtemp(prefix="lipsync-festival-"))
    try:
        speech = festival_batch([text], tmp, ["utt"], voice=voice)[0]
        target = Path(wav_path) if wav_path is not None else Path(
            tempfile.NamedTemporaryFile(suffix=".wav", delete=False).name)
        shutil.move(str(speech.wav), target)
        speech.wav = target
        return speech
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --- espeak-ng (C API) -------------------------------------------------------------------------------

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_PHONEME_EVENTS = 0x0001
_INITIALIZE_PHONEME_IPA = 0x0002
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_EVENT_LIST_TERMINATED = 0
_EVENT_PHONEME = 7
_EVENT_END = 5
_EVENT_MSG_TERMINATED = 6


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    """``espeak_EVENT`` of ``speak_lib.h``."""

    _fields_ = [
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),
        ("length", ctypes.c_int),
        ("audio_position", ctypes.c_int),
        ("sample", ctypes.c_int),
        ("user_data", ctypes.c_void_p),
        ("id", _EventId),
    ]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int,
                             ctypes.POINTER(_Event))
# espeak-ng keeps global state: one synthesis at a time per process.
_ESPEAK_LOCK = threading.Lock()
_espeak_state: dict[str, Any] = {}


def _espeak_library() -> str | None:
    for name in ("libespeak-ng.so.1", ctypes.util.find_library("espeak-ng")):
        if not name:
            continue
        try:
            ctypes.CDLL(name)
            return name
        except OSError:
            continue
    return None


def _espeak() -> tuple[ctypes.CDLL, int]:
    """The initialised library and its sample rate (initialised once per process)."""
    if "lib" in _espeak_state:
        return _espeak_state["lib"], int(_espeak_state["rate"])
    name = _espeak_library()
    if name is None:
        raise Unavailable("espeak-ng is not installed (apt-get install libespeak-ng1 espeak-ng)")
    lib = ctypes.CDLL(name)
    lib.espeak_Initialize.restype = ctypes.c_int
    lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
    lib.espeak_SetSynthCallback.argtypes = [_CALLBACK]
    lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
    lib.espeak_SetVoiceByName.restype = ctypes.c_int
    lib.espeak_Synth.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                 ctypes.c_uint, ctypes.c_uint, ctypes.POINTER(ctypes.c_uint), ctypes.c_void_p]
    lib.espeak_Synth.restype = ctypes.c_int
    rate = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, None, _INITIALIZE_PHONEME_EVENTS)
    if rate <= 0:
        raise Unavailable(f"espeak-ng failed to initialise ({rate})")
    _espeak_state.update(lib=lib, rate=rate)
    return lib, rate


def espeak(text: str, wav_path: str | os.PathLike[str] | None = None, *, voice: str = "en-us",
           ipa: bool = False) -> Speech:
    """Synthesize one text with espeak-ng; phone times come from its phoneme events. The WAV (16-bit
    mono at espeak's rate, 22.05 kHz) goes to ``wav_path`` when given. Phonemes are the voice's
    mnemonics (``ipa``: espeak-ng's IPA for them), normalised in the voice's language (phone set
    ``espeak`` or ``ipa``, :func:`lipsync.phones.map_segments`); the time before the first phoneme and
    after the last one are pauses."""
    from .phones import normalize_segments
    from .phonology import valid_language

    clean = _check_text(text)
    lib, rate = _espeak()
    samples: list[bytes] = []
    events: list[tuple[int, str]] = []
    end_ms = [0]

    def on_synth(wav: ctypes._Pointer, n: int, ev: ctypes._Pointer) -> int:  # type: ignore[type-arg]
        if n > 0 and wav:
            samples.append(ctypes.string_at(wav, 2 * n))
        i = 0
        while True:
            e = ev[i]
            if e.type == _EVENT_LIST_TERMINATED:
                break
            if e.type == _EVENT_PHONEME:
                events.append((e.audio_position, e.id.string.decode("utf-8", "replace")))
            elif e.type in (_EVENT_END, _EVENT_MSG_TERMINATED):
                end_ms[0] = max(end_ms[0], e.audio_position)
            i += 1
        return 0

    callback = _CALLBACK(on_synth)
    data = clean.encode("utf-8") + b"\0"
    with _ESPEAK_LOCK:
        if bool(_espeak_state.get("ipa")) != ipa:  # IPA events are an option of espeak_Initialize
            lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, None,
                                  _INITIALIZE_PHONEME_EVENTS | (_INITIALIZE_PHONEME_IPA if ipa else 0))
            _espeak_state["ipa"] = ipa
        lib.espeak_SetSynthCallback(callback)
        if lib.espeak_SetVoiceByName(voice.encode()) != 0:
            raise InvalidInput(f"espeak-ng has no voice {voice!r}", [FieldError("voice", "unknown voice")])
        err = lib.espeak_Synth(data, len(data), 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None)
        lib.espeak_Synchronize()
    if err != 0:
        raise Unavailable(f"espeak-ng synthesis failed ({err})")
    audio = b"".join(samples)
    total = len(audio) / 2 / rate
    raw = espeak_events_to_segments(events, max(total, end_ms[0] / 1000.0), "_" if ipa else None)
    if wav_path is not None:
        with wave.open(str(wav_path), "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(rate)
            w.writeframes(audio)
    language = voice if valid_language(voice) else None
    segs = normalize_segments(raw, "ipa" if ipa else "espeak", language=language)
    return Speech(clean, merge_pauses(segs), raw,
                  Path(wav_path) if wav_path is not None else None, rate, "espeak")


def merge_pauses(segments: Sequence[Segment], pause: str = "pau") -> list[Segment]:
    """Contiguous segments with each run of adjacent ``pause`` segments merged into one."""
    out: list[Segment] = []
    for s in segments:
        if out and s.phone == pause and out[-1].phone == pause:
            out[-1] = Segment(pause, out[-1].start, s.end)
        else:
            out.append(s)
    return out


def espeak_events_to_segments(events: Sequence[tuple[int, str]], total: float,
                              empty: str | None = None) -> list[Segment]:
    """Segments from espeak phoneme events ``(audio_position_ms, mnemonic)``: each phoneme lasts until
    the next event; the last one until ``total`` (s). Empty mnemonics (word/clause markers) are
    dropped, or become ``empty`` when given (in IPA mode espeak-ng names its pauses ``_: _ _!``
    with nothing), repeated times merged, and a leading gap becomes a pause."""
    evs = [(ms / 1000.0, name.strip() or (empty or "")) for ms, name in events]
    evs = [e for e in evs if e[1]]
    evs.sort(key=lambda e: e[0])
    out: list[Segment] = []
    if evs and evs[0][0] > 0.0:
        out.append(Segment("_", 0.0, evs[0][0]))
    for k, (t, name) in enumerate(evs):
        end = evs[k + 1][0] if k + 1 < len(evs) else max(total, t + 0.01)
        if end <= t:
            continue  # a zero-length event (espeak emits some at clause ends)
        out.append(Segment(name, t, end))
    return out
