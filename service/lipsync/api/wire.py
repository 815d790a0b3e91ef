"""Wire helpers shared by the HTTP and gRPC adapters (:mod:`lipsync.api.http`,
:mod:`lipsync.api.grpc`): problem documents and the size-limit fault, bearer tokens, reading a body
or a JSON-lines stream within a byte limit, and the encoders of domain results (the compiled
fixed-point JSON formatter of trajectory frames, trajectory JSON and CSV, viseme events, live-stream
headers). Protocol-free: it imports neither FastAPI/Starlette nor grpc.
"""

from __future__ import annotations

import functools
import hmac
import json
from collections.abc import AsyncIterator, Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import boundedjson
from ..core.types import PhoneBoundary, SpeakerInfo, Trajectory
from ..errors import FieldError, InvalidInput, PayloadTooLarge
from ..jit import jit
from ..rigs import registry as targets

FloatArray = NDArray[np.float64]

#: the media type of every error body (RFC 7807)
PROBLEM = "application/problem+json"

# ---------------------------------------------------------------------------------------------------
# problems, limits, tokens


def problem_document(status: int, title: str, detail: str,
                     errors: Sequence[FieldError] = ()) -> dict[str, Any]:
    """An RFC 7807 problem for a fault that is no :class:`lipsync.errors.LipsyncError` (those have
    ``exc.problem()``): the framework's own 404/405, an internal error."""
    slug = title.lower().replace(" ", "-")
    return {
        "type": f"https://lipsync.dev/problems/{slug}",
        "title": title,
        "status": status,
        "detail": detail,
        "errors": [e.as_dict() for e in errors],
    }


def too_large(what: str, limit: int) -> PayloadTooLarge:
    """The fault of a ``what`` (body, request, stream) over ``limit`` bytes."""
    return PayloadTooLarge(f"the {what} exceeds the limit of {limit} bytes",
                           [FieldError("body" if what == "stream" else what, f"at most {limit} bytes")])


def bearer_ok(authorization: str, keys: Sequence[bytes]) -> bool:
    """Whether an ``Authorization`` value is ``Bearer <one of keys>`` (compared in constant time)."""
    scheme, _, token = authorization.partition(" ")
    return scheme.lower() == "bearer" and any(hmac.compare_digest(token.strip().encode(), k) for k in keys)


async def read_limited(chunks: AsyncIterator[bytes], limit: int) -> bytes:
    """The bytes of ``chunks``; :class:`PayloadTooLarge` past ``limit`` bytes."""
    parts: list[bytes] = []
    size = 0
    async for chunk in chunks:
        size += len(chunk)
        if size > limit:
            raise too_large("body", limit)
        parts.append(chunk)
    return b"".join(parts)


async def json_lines(chunks: AsyncIterator[bytes], limit: int, max_lines: int | None = None
                     ) -> AsyncIterator[Any]:
    """Parsed JSON objects of a JSON-lines byte stream (blank lines skipped), as they arrive;
    :class:`PayloadTooLarge` past ``limit`` bytes or ``max_lines`` lines, :class:`InvalidInput`
    naming the bad line. Each chunk is split once (the rest of a line kept for the next): linear
    in the body, where splitting one line at a time off a growing buffer was quadratic."""
    pending: list[bytes] = []  # the start of a line whose end has not arrived
    size = 0
    line_no = 0
    async for chunk in chunks:
        size += len(chunk)
        if size > limit:
            raise too_large("stream", limit)
        if b"\n" not in chunk:
            pending.append(chunk)
            continue
        head, *lines = chunk.split(b"\n")
        lines[:0] = [b"".join((*pending, head))]
        pending = [lines.pop()]
        for line in lines:
            line_no += 1
            if max_lines is not None and line_no > max_lines:
                raise PayloadTooLarge(f"the stream exceeds the limit of {max_lines} lines",
                                      [FieldError("body", f"at most {max_lines} lines")])
            if line.strip():
                yield parse_line(line, line_no)
    rest = b"".join(pending)
    if rest.strip():
        yield parse_line(rest, line_no + 1)


def parse_line(line: bytes, line_no: int) -> Any:
    """One JSON value; :class:`InvalidInput` naming ``line_no`` of the body when it is none."""
    try:
        return boundedjson.loads(line)
    except boundedjson.JsonFault as exc:  # a depth or integer limit too, never a 500 or a cut stream
        raise InvalidInput(f"line {line_no} is not JSON", [FieldError("body", exc.reason, line_no)]) from None


# ---------------------------------------------------------------------------------------------------
# encoders


@jit
def fixed_json(x: FloatArray, decimals: int) -> NDArray[np.uint8]:
    """``x`` (T, D) as the ASCII bytes of a JSON array of rows, each number rounded half-even to
    ``decimals`` places and written with exactly that many (``-0.20457``, ``1.00000``): what
    ``json.dumps(np.round(x, decimals).tolist())`` gives up to trailing zeros, several times faster
    than any float formatter (shortest round-trip repr is not needed for a fixed precision). An
    empty array where ``x`` holds a number that is not finite or not below ``1e12`` in magnitude
    (beyond the integers used here)."""
    T, D = x.shape
    scale = 10.0 ** decimals
    out = np.empty(2 + T * (3 + D * (14 + decimals)), dtype=np.uint8)
    digits = np.empty(24, dtype=np.uint8)
    ten = np.uint64(10)
    hundred = np.uint64(100)
    unit = np.uint64(10 ** decimals)
    pairs = np.empty(200, dtype=np.uint8)  # "00" .. "99"
    for k in range(100):
        pairs[2 * k] = 48 + k // 10
        pairs[2 * k + 1] = 48 + k % 10
    n = 0
    out[n] = 91  # [
    n += 1
    for t in range(T):
        if t:
            out[n] = 44  # ,
            n += 1
        out[n] = 91
        n += 1
        for d in range(D):
            if d:
                out[n] = 44
                n += 1
            v = x[t, d]
            if not abs(v) < 1e12:  # not finite, or too large for the integers below
                return np.empty(0, dtype=np.uint8)
            v = np.rint(v * scale)
            if v < 0.0:
                out[n] = 45  # -
                n += 1
                v = -v
            q = np.uint64(v)  # unsigned: division by a constant compiles to a multiplication
            if decimals == 5:  # the service's precision: a constant divisor
                ip = q // np.uint64(100000)
            else:
                ip = q // unit
            fr = q - ip * unit
            if ip < ten:  # the usual case
                out[n] = 48 + ip
                n += 1
            else:
                m = 0
                while ip > 0:  # integer digits, least significant first
                    digits[m] = 48 + ip % ten
                    ip //= ten
                    m += 1
                for j in range(m - 1, -1, -1):
                    out[n] = digits[j]
                    n += 1
            if decimals > 0:
                out[n] = 46  # .
                j = decimals
                while j > 1:  # two digits at a time, from the right
                    pair = fr % hundred
                    fr //= hundred
                    out[n + j - 1] = pairs[2 * pair]
                    out[n + j] = pairs[2 * pair + 1]
                    j -= 2
                if j == 1:
                    out[n + 1] = 48 + fr
                n += decimals + 1
        out[n] = 93  # ]
        n += 1
    out[n] = 93
    n += 1
    return out[:n]


def frames_json(frames: np.ndarray) -> bytes:
    """``frames`` (T, D) as a JSON array of rows, each number with 5 decimals (``-0.20457``), written
    by the compiled :func:`fixed_json`: Python's float repr was most of the cost of a trajectory
    response (docs/service.md)."""
    out = fixed_json(np.ascontiguousarray(frames, dtype=np.float64), 5)
    if len(out):
        return out.tobytes()
    if not np.all(np.isfinite(frames)):
        raise ValueError("non-finite trajectory values")
    # beyond the formatter's integers; never an articulator
    return json.dumps(np.round(frames, 5).tolist(), separators=(",", ":")).encode()


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`fixed_json` before the first request, for
    writeable frames and for read-only ones (the synthesis cache's): numba specialises on the
    flag, and loading that second version held the event loop ~0.1 s on the first cached answer."""
    frames = np.zeros((2, 2))
    fixed_json(frames, 5)
    frames.flags.writeable = False
    fixed_json(frames, 5)


def events_json(events: Iterable[Any]) -> list[dict[str, Any]]:
    """Azure viseme events (:class:`lipsync.rigs.VisemeEvent`) as JSON objects."""
    return [
        {"viseme_id": e.viseme_id, "offset": e.offset, "audio_offset_ticks": e.audio_offset_ticks}
        for e in events
    ]


def warnings_json(warnings: Iterable[Any]) -> list[dict[str, Any]]:
    """Approximated input symbols (:class:`lipsync.phones.Approximation`) as JSON objects."""
    out = []
    for w in warnings:
        d: dict[str, Any] = {"field": w.field, "symbol": w.symbol, "phones": list(w.phones), "ipa": w.ipa,
                             "distance": w.distance, "reason": w.reason}
        if w.line is not None:
            d["line"] = w.line
        out.append(d)
    return out


@functools.lru_cache(maxsize=256)
def _trajectory_head(speaker: str, system: str, frame_rate: float, parameters: tuple[str, ...], start: float,
                     target: str) -> bytes:
    """The JSON of a trajectory up to its ``events``, without the closing brace (the same few heads
    come back on every request)."""
    head = {"speaker": speaker, "system": system, "frame_rate": frame_rate, "parameters": list(parameters),
            "start": start, "target": target}
    return json.dumps(head, separators=(",", ":"))[:-1].encode()


def trajectory_json(t: Trajectory) -> bytes:
    """A trajectory as its JSON document; the frames' JSON is kept in ``t.memo`` (a cached synthesis
    is encoded once)."""
    head = _trajectory_head(t.speaker, t.system, t.frame_rate, tuple(t.parameters), t.start, t.target)
    events = json.dumps(events_json(t.events), separators=(",", ":")).encode() if t.events else b"[]"
    frames = t.memo.get("frames_json")
    if frames is None:
        frames = t.memo["frames_json"] = frames_json(t.frames)
    pose = b"" if t.head is None else b',"head":' + frames_json(t.head)
    warnings = (b',"warnings":' + json.dumps(warnings_json(t.warnings), separators=(",", ":"),
                                             ensure_ascii=False).encode()) if t.warnings else b""
    # one copy of the frames
    return b"".join((head, b',"events":', events, pose, warnings, b',"frames":', frames, b"}"))


def trajectory_csv(t: Trajectory) -> bytes:
    """Header ``time,<parameters...>``, one row per frame, every number with 5 decimals as in the
    JSON (the same compiled formatter); for ``azure`` (no columns) the viseme events instead:
    header ``viseme_id,offset,audio_offset_ticks``, one row per event (as the Python client's
    ``Trajectories.to_csv``)."""
    if targets.get(t.target).events:
        rows = [f"{e.viseme_id},{e.offset:.6f},{e.audio_offset_ticks}\n" for e in t.events]
        return ("viseme_id,offset,audio_offset_ticks\n" + "".join(rows)).encode()
    head = ("time," + ",".join(t.parameters) + "\n").encode()
    n = t.frames.shape[0]
    if n == 0:
        return head
    times = t.start + np.arange(n) / t.frame_rate
    body = frames_json(np.column_stack([times, t.frames]))  # [[t,a,...],[t,a,...]]: no other brackets
    return head + body[2:-2].replace(b"],[", b"\n") + b"\n"


def stream_header(live: Any) -> dict[str, Any]:
    """What both protocols send first on a live stream (:class:`lipsync.streaming.LiveStream`)."""
    s = live.session
    return {
        "speaker": live.speaker,
        "system": live.system,
        "target": s.target,
        "frame_rate": s.fps,
        "names": live.names,
        "start": 0.0,
        "lookahead_s": s.engine.lookahead_s,
        "lookahead_phones": s.engine.lookahead_phones,
    }


def speaker_fields(s: SpeakerInfo) -> dict[str, Any]:
    """A speaker's fields as both protocols name them (gRPC sends ``report`` as JSON text)."""
    return {
        "id": s.id,
        "name": s.name,
        "frame_rate": s.frame_rate,
        "parameters": s.parameters,
        "units": s.units,
        "phone_set": s.phone_set,
        "systems": s.systems,
        "can_render": s.can_render,
        "report": s.report,
    }


def boundary_fields(p: PhoneBoundary) -> dict[str, Any]:
    """One phone's boundaries as both protocols name them: full doubles over both, so that the
    clients' ``Boundaries`` compare equal."""
    return {
        "phone": p.phone,
        "start": p.start,
        "end": p.end,
        "gesture_start": p.gesture_start,
        "gesture_end": p.gesture_end,
        "lag": p.lag,
    }
