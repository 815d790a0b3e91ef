"""Audio given with a render request: base64 decoding and the WAV check (duration against the
utterance's) run before a render is admitted, so a bad file is a quick 422, not a worker's fault."""

from __future__ import annotations

import base64
import binascii
import tempfile
from pathlib import Path

from ..errors import BadAudio, FieldError


def decode_base64_audio(text: str, field_name: str = "audio") -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise BadAudio("the audio is not valid base64", [FieldError(field_name, str(exc))]) from exc


def check_wav(data: bytes, expected: float, field_name: str = "audio") -> float:
    """Duration (s) of a WAV given as bytes (PCM, float or extensible: :func:`lipsync.render.check_wav`,
    the renderer's own reader) that lasts ``expected`` seconds within the renderer's tolerance; anything
    else raises :class:`BadAudio`. Checked before a render is admitted, so a bad file is a quick 422."""
    from ..render import check_wav as render_check_wav  # no GL is loaded by this import

    with tempfile.TemporaryDirectory(prefix="lipsync-wav-") as tmp:
        return float(render_check_wav(data, expected, Path(tmp), field=field_name).duration)

