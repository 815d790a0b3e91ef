"""REST client (httpx), synchronous :class:`LipsyncClient` and asynchronous :class:`AsyncLipsyncClient`,
with the same methods as the gRPC clients: ``speakers``, ``speaker``, ``avatars``, ``trajectories``,
``boundaries``, ``render`` (and ``trajectories_csv``, ``health``, ``ready``). :class:`_RestBase` owns
everything but the I/O (request bodies, answers, faults), shared by both; each client adds its
``httpx`` client and one ``_send``.

Faults come back as :class:`~lipsync_client.models.ProblemError` (the RFC 7807 body the service sends),
unreachable servers as :class:`~lipsync_client.models.TransportError`; 503s and the like are retried as
:class:`~lipsync_client.retry.RetryPolicy` says, honouring ``Retry-After``.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, TypeVar
from urllib.parse import quote

import httpx

from . import __version__
from .avatars import GLB_MEDIA_TYPE, Avatar, AvatarLike, avatar_input, avatars_from_json
from .base import Awaiting, Blocking, Call, ClientBase
from .models import (
    Boundaries,
    Labels,
    PhoneLike,
    ProblemError,
    Speaker,
    Speakers,
    Trajectories,
    TransportError,
    Video,
    check_speaker_id,
    utterance_body,
)
from .retry import Fault, RetryPolicy, parse_retry_after

DEFAULT_URL = "http://127.0.0.1:8000"

AudioLike = bytes | str | os.PathLike[str] | None
T = TypeVar("T")


def _audio_bytes(audio: AudioLike) -> bytes | None:
    if audio is None or isinstance(audio, bytes):
        return audio
    return Path(audio).read_bytes()


def base_url(url: str) -> str:
    """``url`` without its trailing ``/``; ``ValueError`` unless it is ``http://`` or ``https://`` with a
    host (``127.0.0.1:8000`` alone would fail every call with httpx's ``UnsupportedProtocol``)."""
    try:
        parsed = httpx.URL(url)
    except httpx.InvalidURL as exc:
        raise ValueError(f"url {url!r}: {exc}") from None
    if parsed.scheme not in ("http", "https") or not parsed.host:
        raise ValueError(f"url {url!r}: give the scheme and host, e.g. http://127.0.0.1:8000")
    return url.rstrip("/")


def speaker_path(sid: str) -> str:
    """``/v1/speakers/<id>`` with the id as one path segment, whatever it holds (``/``, ``..``, spaces).
    ``.`` and ``..`` are escaped too: httpx would remove them as dot segments (RFC 3986 §5.2.4)."""
    segment = quote(check_speaker_id(sid), safe="")
    if segment in (".", ".."):
        segment = segment.replace(".", "%2E")
    return f"/v1/speakers/{segment}"


def _problem(response: httpx.Response, attempts: int) -> ProblemError:
    retry_after = parse_retry_after(response.headers.get("retry-after"))
    data: Any = None
    if "json" in response.headers.get("content-type", ""):
        try:
            data = response.json()
        except ValueError:
            data = None
    if isinstance(data, Mapping):
        err = ProblemError.from_problem(data, status=response.status_code, retry_after=retry_after)
        if err.status != response.status_code:  # a body that lies about its status: trust the wire
            err.status = response.status_code
    else:
        err = ProblemError(
            response.status_code,
            response.reason_phrase or "Error",
            response.text[:500],
            retry_after=retry_after,
        )
    err.attempts = attempts
    return err


# Transport faults worth retrying: the request did not reach a server or the connection broke.
# A read timeout is not among them (the server may still be rendering).
_RETRIED_TRANSPORT = (
    httpx.ConnectError,
    httpx.ConnectTimeout,
    httpx.RemoteProtocolError,
    httpx.ReadError,
    httpx.WriteError,
    httpx.PoolTimeout,
)


def _json_as(parse: Callable[[Any], T]) -> Callable[[httpx.Response], T]:
    """A decoder reading the answer's JSON body with ``parse``."""
    return lambda response: parse(response.json())


_json = _json_as(dict)


def _text(response: httpx.Response) -> str:
    return response.text


def _response(response: httpx.Response) -> httpx.Response:
    return response


def _video(response: httpx.Response) -> Video:
    return Video(response.content, response.headers.get("content-type", "video/mp4"))


class _RestBase(ClientBase):
    """What the sync and async clients share: URL, headers, request bodies, result parsing, and the
    judging of answers and transport faults for the retry policy."""

    errors: ClassVar[tuple[type[Exception], ...]] = (httpx.TransportError,)

    def __init__(
        self,
        url: str | None,
        *,
        timeout: float,
        render_timeout: float,
        retry: RetryPolicy | None,
        api_key: str | None,
        headers: Mapping[str, str] | None,
    ) -> None:
        super().__init__(timeout=timeout, render_timeout=render_timeout, retry=retry, api_key=api_key)
        self.url = base_url(url or os.environ.get("LIPSYNC_URL") or DEFAULT_URL)
        self.headers = {"User-Agent": f"lipsync-client/{__version__}", **(headers or {})}
        if self.api_key:
            self.headers["Authorization"] = f"Bearer {self.api_key}"

    # -- sans-I/O halves of a try ---------------------------------------------------------------------

    def _judge(self, outcome: httpx.Response | Exception) -> Fault | None:
        if isinstance(outcome, httpx.Response):
            if outcome.is_success:
                return None
            retry_after = parse_retry_after(outcome.headers.get("retry-after"))
            return Fault(status=outcome.status_code, retry_after=retry_after)
        # A read timeout or a proxy's refusal is a fault with nothing retryable about it.
        return Fault(connection=isinstance(outcome, _RETRIED_TRANSPORT))

    def _error(self, call: Call[Any], outcome: httpx.Response | Exception, attempts: int) -> Exception:
        if isinstance(outcome, httpx.Response):
            return _problem(outcome, attempts)
        where = f"{call.request['method']} {self.url}{call.request['url']}"
        if isinstance(outcome, httpx.TimeoutException) and not isinstance(outcome, _RETRIED_TRANSPORT):
            return TransportError(f"{where}: no answer within the time limit")
        return TransportError(f"{where}: {type(outcome).__name__}: {outcome}")

    def _call(self, method: str, path: str, decode: Callable[[httpx.Response], T],
              timeout: float | None = None, **kw: Any) -> Call[T]:
        """The :class:`Call` of ``method path`` with httpx's arguments ``kw``."""
        request = {"method": method, "url": path, **kw}
        return Call(f"{method} {path}", request, decode, timeout or self.timeout)

    # -- the operations, as calls ------------------------------------------------------------------------

    def _speakers(self) -> Call[Speakers]:
        return self._call("GET", "/v1/speakers", _json_as(Speakers.from_json))

    def _speaker(self, speaker_id: str) -> Call[Speaker]:
        return self._call("GET", speaker_path(speaker_id), _json_as(Speaker.from_json))

    def _avatars(self) -> Call[list[Avatar]]:
        return self._call("GET", "/v1/avatars", _json_as(avatars_from_json))

    def _trajectories(self, phones: Sequence[PhoneLike] | None, labels: Labels | None, speaker: str | None,
                      system: str, phone_set: str | None, language: str | None, approximate: bool | None,
                      frame_rate: float | None, target: str, csv: bool = False) -> Call[Any]:
        """``POST /v1/trajectories``, read as :class:`Trajectories` or, with ``csv``, as the CSV text."""
        body = utterance_body(phones, labels, speaker=speaker, system=system, phone_set=phone_set,
                              frame_rate=frame_rate, target=target, language=language,
                              approximate=approximate)
        if csv:
            return self._call("POST", "/v1/trajectories", _text, json=body, headers={"Accept": "text/csv"})
        return self._call("POST", "/v1/trajectories", _json_as(Trajectories.from_json), json=body)

    def _boundaries(self, phones: Sequence[PhoneLike] | None, labels: Labels | None, speaker: str | None,
                    system: str, phone_set: str | None, language: str | None,
                    approximate: bool | None) -> Call[Boundaries]:
        body = utterance_body(phones, labels, speaker=speaker, system=system, phone_set=phone_set,
                              language=language, approximate=approximate)
        return self._call("POST", "/v1/boundaries", _json_as(Boundaries.from_json), json=body)

    def _render(self, phones: Sequence[PhoneLike] | None, labels: Labels | None, audio: AudioLike,
                size: int | None, fps: float | None, speaker: str | None, system: str,
                phone_set: str | None, language: str | None, approximate: bool | None,
                multipart: bool, avatar: AvatarLike = None) -> Call[Video]:
        """``POST /v1/render``: multipart (a ``request`` JSON part, the ``audio`` WAV part and the
        ``avatar`` GLB part, no base64 inflation) when there is audio and ``multipart``, or a GLB
        avatar (which has no JSON field); else one JSON body with the audio in base64. A server-side
        avatar's id is the JSON field ``avatar``."""
        body = utterance_body(phones, labels, speaker=speaker, system=system, phone_set=phone_set,
                              language=language, approximate=approximate)
        if size is not None:
            body["size"] = int(size)
        if fps is not None:
            body["fps"] = float(fps)
        chosen = avatar_input(avatar)
        glb = chosen.glb if chosen is not None else None
        if chosen is not None and chosen.id is not None:
            body["avatar"] = chosen.id
        wav = _audio_bytes(audio)
        kw: dict[str, Any] = {"json": body}
        if (wav is not None and multipart) or glb is not None:
            files: dict[str, tuple[str, bytes, str]] = {}
            if wav is not None:
                files["audio"] = ("audio.wav", wav, "audio/wav")
            if glb is not None:
                files["avatar"] = ("avatar.glb", glb, GLB_MEDIA_TYPE)
            kw = {"data": {"request": json.dumps(body)}, "files": files}
        elif wav is not None:
            body["audio"] = base64.b64encode(wav).decode("ascii")
        headers = {"Accept": "video/mp4"}
        return self._call("POST", "/v1/render", _video, self.render_timeout, headers=headers, **kw)


class LipsyncClient(_RestBase, Blocking):
    """Synchronous REST client. ``url`` defaults to ``$LIPSYNC_URL`` or ``http://127.0.0.1:8000``;
    ``timeout`` (s) applies to every call but ``render``, which gets ``render_timeout``; ``api_key`` (or
    ``$LIPSYNC_API_KEY``) is sent as a bearer token; ``sleep`` is how the client waits between tries
    (tests inject a recorder); ``transport`` is an ``httpx`` transport (``httpx.MockTransport`` in tests).
    """

    def __init__(
        self,
        url: str | None = None,
        *,
        timeout: float = 30.0,
        render_timeout: float = 300.0,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
        headers: Mapping[str, str] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        super().__init__(
            url, timeout=timeout, render_timeout=render_timeout, retry=retry, api_key=api_key, headers=headers
        )
        self.sleep = sleep
        self._http = httpx.Client(
            base_url=self.url, headers=self.headers, timeout=timeout, transport=transport
        )

    def _send(self, call: Call[Any]) -> httpx.Response:
        return self._http.request(**call.request, timeout=call.timeout)

    def close(self) -> None:
        self._http.close()

    def request(self, method: str, path: str, *, timeout: float | None = None, **kw: Any) -> httpx.Response:
        """One call with retries; returns a 2xx response, raises ProblemError / TransportError."""
        return self._run(self._call(method, path, _response, timeout, **kw))

    # -- operations ---------------------------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        return self._run(self._call("GET", "/healthz", _json))

    def ready(self) -> dict[str, Any]:
        """``/readyz`` (raises ProblemError with status 503 while the server is not ready)."""
        return self._run(self._call("GET", "/readyz", _json))

    def speakers(self) -> Speakers:
        return self._run(self._speakers())

    def speaker(self, speaker_id: str) -> Speaker:
        return self._run(self._speaker(speaker_id))

    def avatars(self) -> list[Avatar]:
        """The server-side avatars (``GET /v1/avatars``); pass an ``id`` as ``render(avatar=...)``."""
        return self._run(self._avatars())

    def trajectories(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> Trajectories:
        """Trajectories of ``target`` (docs/avatars.md): ``parameters`` (the clone's), ``arkit`` (52
        blendshape weights), ``oculus`` (15 viseme weights), ``azure`` (viseme ``events``, no
        columns), ``mouth`` (four distances in mm) or ``landmarks`` (3D points in mm); ``frame_rate``
        resamples (1-1000 Hz, the server's limits)."""
        call: Call[Trajectories] = self._trajectories(
            phones, labels, speaker, system, phone_set, language, approximate, frame_rate, target
        )
        return self._run(call)

    def trajectories_csv(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> str:
        """The trajectories as the server writes them in CSV (``Accept: text/csv``): header
        ``time,<column names of the target>``; ``azure`` has no columns (its events are only in
        :meth:`trajectories`)."""
        call: Call[str] = self._trajectories(
            phones, labels, speaker, system, phone_set, language, approximate, frame_rate, target, csv=True
        )
        return self._run(call)

    def boundaries(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
    ) -> Boundaries:
        return self._run(self._boundaries(phones, labels, speaker, system, phone_set, language, approximate))

    def render(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        audio: AudioLike = None,
        size: int | None = None,
        fps: float | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        multipart: bool = True,
        avatar: AvatarLike = None,
    ) -> Video:
        """An MP4 of the speaker articulating the phones; ``audio`` (WAV bytes or a path) is muxed in,
        sent as a multipart part (or in base64 inside the JSON body when not ``multipart``).
        ``avatar``: your GLB (bytes or a path; always sent as a multipart part) or a server-side
        avatar's id (:meth:`avatars`), rendered instead of the speaker's face; a local file that is
        missing or not a GLB raises :class:`~lipsync_client.avatars.InputError` before sending."""
        return self._run(
            self._render(phones, labels, audio, size, fps, speaker, system, phone_set, language, approximate,
                         multipart, avatar)
        )


class AsyncLipsyncClient(_RestBase, Awaiting):
    """Asynchronous REST client; the same arguments and methods as :class:`LipsyncClient`, awaited.
    ``sleep`` is awaited between tries (default :func:`asyncio.sleep`)."""

    def __init__(
        self,
        url: str | None = None,
        *,
        timeout: float = 30.0,
        render_timeout: float = 300.0,
        retry: RetryPolicy | None = None,
        api_key: str | None = None,
        headers: Mapping[str, str] | None = None,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        super().__init__(
            url, timeout=timeout, render_timeout=render_timeout, retry=retry, api_key=api_key, headers=headers
        )
        self.sleep = sleep
        self._http = httpx.AsyncClient(
            base_url=self.url, headers=self.headers, timeout=timeout, transport=transport
        )

    async def _send(self, call: Call[Any]) -> httpx.Response:
        return await self._http.request(**call.request, timeout=call.timeout)

    async def close(self) -> None:
        await self._http.aclose()

    async def request(
        self, method: str, path: str, *, timeout: float | None = None, **kw: Any
    ) -> httpx.Response:
        return await self._run(self._call(method, path, _response, timeout, **kw))

    async def health(self) -> dict[str, Any]:
        return await self._run(self._call("GET", "/healthz", _json))

    async def ready(self) -> dict[str, Any]:
        return await self._run(self._call("GET", "/readyz", _json))

    async def speakers(self) -> Speakers:
        return await self._run(self._speakers())

    async def speaker(self, speaker_id: str) -> Speaker:
        return await self._run(self._speaker(speaker_id))

    async def avatars(self) -> list[Avatar]:
        return await self._run(self._avatars())

    async def trajectories(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> Trajectories:
        call: Call[Trajectories] = self._trajectories(
            phones, labels, speaker, system, phone_set, language, approximate, frame_rate, target
        )
        return await self._run(call)

    async def trajectories_csv(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> str:
        call: Call[str] = self._trajectories(
            phones, labels, speaker, system, phone_set, language, approximate, frame_rate, target, csv=True
        )
        return await self._run(call)

    async def boundaries(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
    ) -> Boundaries:
        call = self._boundaries(phones, labels, speaker, system, phone_set, language, approximate)
        return await self._run(call)

    async def render(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        audio: AudioLike = None,
        size: int | None = None,
        fps: float | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        language: str | None = None,
        approximate: bool | None = None,
        multipart: bool = True,
        avatar: AvatarLike = None,
    ) -> Video:
        return await self._run(
            self._render(phones, labels, audio, size, fps, speaker, system, phone_set, language, approximate,
                         multipart, avatar)
        )
