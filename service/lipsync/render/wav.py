"""The WAV reader of render audio (issue 19, attack 9): a RIFF/WAVE file (Microsoft's "Multimedia
Programming Interface and Data Specifications 1.0", and the WAVE_FORMAT_EXTENSIBLE addendum) whose
format is accepted or refused *by name*, and whose ``data`` chunk holds the bytes it declares.

Accepted (what ffmpeg encodes to AAC): integer PCM of 8, 16, 24 or 32 bits, IEEE float of 32 or
64 bits, and WAVE_FORMAT_EXTENSIBLE whose sub-format is one of those two. Refused, naming the
format: A-law, mu-law, ADPCM and every other tag; an extensible file of another sub-format; sample
sizes that do not match the block size; a ``data`` chunk that declares more bytes than follow (a
header claiming 1 s over 10 ms of samples, once answered 200 with a silent track) or whose length
is unknown (``0xFFFFFFFF``, a streamed WAV). Integer PCM is read by the standard library's
:mod:`wave` too, which must agree on every field. Stdlib only.
"""

from __future__ import annotations

import io
import struct
import wave
from dataclasses import dataclass

#: format tags by name (mmreg.h); the first two are accepted
TAG_NAMES = {1: "PCM", 3: "IEEE float", 2: "Microsoft ADPCM", 6: "A-law", 7: "mu-law", 0x11: "IMA ADPCM",
             0x55: "MPEG layer 3", 0xFFFE: "extensible"}
_ACCEPTED_BITS = {1: (8, 16, 24, 32), 3: (32, 64)}
#: the tail every WAVE_FORMAT_EXTENSIBLE sub-format GUID shares (its first two bytes are the tag)
_GUID_TAIL = bytes.fromhex("000000001000800000aa00389b71")


@dataclass(frozen=True)
class WavHeader:
    frames: int
    rate: int
    channels: int
    format: str
    bits: int


def _name(tag: int) -> str:
    return TAG_NAMES.get(tag, f"format tag 0x{tag:04x}")


def read_header(data: bytes) -> WavHeader:
    """The header of a WAV file given as bytes; ``ValueError`` naming what is refused."""
    if len(data) < 12 or data[:4] != b"RIFF" or data[8:12] != b"WAVE":
        raise ValueError(f"no RIFF/WAVE header (the first bytes are {data[:12]!r})")
    pos = 12
    fmt: tuple[int, int, int, int, int, bool] | None = None
    while True:
        if pos + 8 > len(data):
            raise ValueError("no data chunk")
        cid, size = data[pos:pos + 4], struct.unpack_from("<I", data, pos + 4)[0]
        body = pos + 8
        if cid == b"fmt ":
            if size < 16 or body + size > len(data):
                raise ValueError("truncated fmt chunk")
            tag, channels, rate, _, block, bits = struct.unpack_from("<HHIIHH", data, body)
            plain = tag == 1  # the wave module (before Python 3.12) reads no extensible file
            if tag == 0xFFFE:
                if size < 40:
                    raise ValueError("extensible fmt chunk shorter than 40 bytes")
                guid = data[body + 24:body + 40]
                sub = struct.unpack_from("<H", guid)[0]
                if guid[2:] != _GUID_TAIL or sub not in _ACCEPTED_BITS:
                    raise ValueError(f"extensible WAV of sub-format {_name(sub)} (accepted: PCM, IEEE float)")
                tag = sub
            if tag not in _ACCEPTED_BITS:
                raise ValueError(f"{_name(tag)} audio is not accepted "
                                 "(PCM 8/16/24/32-bit or IEEE float 32/64-bit)")
            if bits not in _ACCEPTED_BITS[tag]:
                raise ValueError(f"{bits}-bit {_name(tag)} is not accepted (bits: {_ACCEPTED_BITS[tag]})")
            if channels == 0 or rate == 0 or block != channels * bits // 8:
                raise ValueError(f"inconsistent fmt chunk ({channels} channels, {rate} Hz, block {block} "
                                 f"bytes for {bits}-bit samples)")
            fmt = (tag, channels, rate, block, bits, plain)
        elif cid == b"data":
            if fmt is None:
                raise ValueError("data chunk before fmt chunk")
            tag, channels, rate, block, bits, plain = fmt
            present = len(data) - body
            if size == 0xFFFFFFFF:
                raise ValueError("the data chunk's length is unknown (a streamed WAV): write its length")
            if size > present:
                raise ValueError(f"the data chunk declares {size} bytes ({size // block / rate:.3f} s) but "
                                 f"{present} follow ({present // block / rate:.3f} s)")
            if size % block:
                raise ValueError(f"the data chunk's {size} bytes are not whole {block}-byte sample frames")
            header = WavHeader(size // block, rate, channels, _name(tag), bits)
            if plain:
                _agree_with_wave(data, header)
            return header
        pos = body + size + (size & 1)


def _agree_with_wave(data: bytes, h: WavHeader) -> None:
    """The standard library's reading of an integer-PCM file must be ours."""
    try:
        with wave.open(io.BytesIO(data), "rb") as w:
            seen = (w.getnframes(), w.getframerate(), w.getnchannels(), 8 * w.getsampwidth())
            got = len(w.readframes(w.getnframes())) // (w.getnchannels() * w.getsampwidth())
    except (wave.Error, EOFError) as exc:
        raise ValueError(f"not a readable PCM WAV: {exc}") from exc
    if seen != (h.frames, h.rate, h.channels, h.bits) or got != h.frames:
        raise ValueError(f"the wave module reads {got} frames at {seen[1]} Hz, the header says {h.frames}")
