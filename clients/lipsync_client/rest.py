"""REST client (httpx), synchronous :class:`LipsyncClient` and asynchronous :class:`AsyncLipsyncClient`,
with the same methods as the gRPC clients: ``speakers``, ``speaker``, ``trajectories``, ``boundaries``,
``render`` (and ``trajectories_csv``, ``health``, ``ready``).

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
from typing import Any
from urllib.parse import quote

import httpx

from . import __version__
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
    check_timeout,
    utterance_body,
)
from .retry import RetryPolicy, parse_retry_after

DEFAULT_URL = "http://127.0.0.1:8000"

AudioLike = bytes | str | os.PathLike[str] | None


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


class _Base:
    """What the sync and async clients share: URL, headers, timeouts, request bodies, result parsing."""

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
        self.url = base_url(url or os.environ.get("LIPSYNC_URL") or DEFAULT_URL)
        self.timeout = check_timeout("timeout", timeout)
        self.render_timeout = check_timeout("render_timeout", render_timeout)
        self.retry = retry or RetryPolicy()
        self.headers = {"User-Agent": f"lipsync-client/{__version__}", **(headers or {})}
        key = api_key if api_key is not None else os.environ.get("LIPSYNC_API_KEY")
        if key:
            self.headers["Authorization"] = f"Bearer {key}"

    def _delay(self, retry: int, response: httpx.Response | None, exc: Exception | None) -> float | None:
        """Seconds to wait before retrying, or None to stop."""
        if exc is not None:
            if not self.retry.retry_transport_errors:
                return None
            return self.retry.delay(retry, None)
        assert response is not None
        if response.status_code not in self.retry.statuses:
            return None
        return self.retry.delay(retry, parse_retry_after(response.headers.get("retry-after")))

    @staticmethod
    def _render_kwargs(
        phones: Sequence[PhoneLike] | None,
        labels: Labels | None,
        audio: bytes | None,
        size: int | None,
        fps: float | None,
        multipart: bool,
        **kw: Any,
    ) -> dict[str, Any]:
        """httpx arguments of a render: multipart (a ``request`` JSON part and the ``audio`` WAV part,
        no base64 inflation) when there is audio and ``multipart``, else one JSON body with the audio
        in base64."""
        body = utterance_body(phones, labels, **kw)
        if size is not None:
            body["size"] = int(size)
        if fps is not None:
            body["fps"] = float(fps)
        headers = {"Accept": "video/mp4"}
        if audio is not None and multipart:
            return {
                "data": {"request": json.dumps(body)},
                "files": {"audio": ("audio.wav", audio, "audio/wav")},
                "headers": headers,
            }
        if audio is not None:
            body["audio"] = base64.b64encode(audio).decode("ascii")
        return {"json": body, "headers": headers}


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


class LipsyncClient(_Base):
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

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> LipsyncClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, method: str, path: str, *, timeout: float | None = None, **kw: Any) -> httpx.Response:
        """One call with retries; returns a 2xx response, raises ProblemError / TransportError."""
        retry = 0
        while True:
            response: httpx.Response | None = None
            try:
                response = self._http.request(method, path, timeout=timeout or self.timeout, **kw)
            except _RETRIED_TRANSPORT as exc:
                wait = self._delay(retry, None, exc)
                if wait is None:
                    raise TransportError(f"{method} {self.url}{path}: {type(exc).__name__}: {exc}") from exc
            except httpx.TimeoutException as exc:
                raise TransportError(f"{method} {self.url}{path}: no answer within the time limit") from exc
            except httpx.TransportError as exc:  # a proxy's refusal, a protocol fault: not worth a retry
                raise TransportError(f"{method} {self.url}{path}: {type(exc).__name__}: {exc}") from exc
            else:
                if response.is_success:
                    return response
                wait = self._delay(retry, response, None)
                if wait is None:
                    raise _problem(response, retry + 1)
            self.sleep(wait)
            retry += 1

    # -- operations ---------------------------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        return dict(self.request("GET", "/healthz").json())

    def ready(self) -> dict[str, Any]:
        """``/readyz`` (raises ProblemError with status 503 while the server is not ready)."""
        return dict(self.request("GET", "/readyz").json())

    def speakers(self) -> Speakers:
        return Speakers.from_json(self.request("GET", "/v1/speakers").json())

    def speaker(self, speaker_id: str) -> Speaker:
        return Speaker.from_json(self.request("GET", speaker_path(speaker_id)).json())

    def trajectories(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> Trajectories:
        """Trajectories of ``target`` (docs/avatars.md): ``parameters`` (the clone's), ``arkit`` (52
        blendshape weights), ``oculus`` (15 viseme weights), ``azure`` (viseme ``events``, no
        columns), ``mouth`` (four distances in mm) or ``landmarks`` (3D points in mm); ``frame_rate``
        resamples (1-1000 Hz, the server's limits)."""
        body = utterance_body(
            phones,
            labels,
            speaker=speaker,
            system=system,
            phone_set=phone_set,
            frame_rate=frame_rate,
            target=target,
        )
        return Trajectories.from_json(self.request("POST", "/v1/trajectories", json=body).json())

    def trajectories_csv(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> str:
        """The trajectories as the server writes them in CSV (``Accept: text/csv``): header
        ``time,<column names of the target>``; ``azure`` has no columns (its events are only in
        :meth:`trajectories`)."""
        body = utterance_body(
            phones,
            labels,
            speaker=speaker,
            system=system,
            phone_set=phone_set,
            frame_rate=frame_rate,
            target=target,
        )
        return self.request("POST", "/v1/trajectories", json=body, headers={"Accept": "text/csv"}).text

    def boundaries(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
    ) -> Boundaries:
        body = utterance_body(phones, labels, speaker=speaker, system=system, phone_set=phone_set)
        return Boundaries.from_json(self.request("POST", "/v1/boundaries", json=body).json())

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
        multipart: bool = True,
    ) -> Video:
        """An MP4 of the speaker articulating the phones; ``audio`` (WAV bytes or a path) is muxed in,
        sent as a multipart part (or in base64 inside the JSON body when not ``multipart``)."""
        kw = self._render_kwargs(
            phones,
            labels,
            _audio_bytes(audio),
            size,
            fps,
            multipart,
            speaker=speaker,
            system=system,
            phone_set=phone_set,
        )
        r = self.request("POST", "/v1/render", timeout=self.render_timeout, **kw)
        return Video(r.content, r.headers.get("content-type", "video/mp4"))


class AsyncLipsyncClient(_Base):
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

    async def close(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncLipsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def request(
        self, method: str, path: str, *, timeout: float | None = None, **kw: Any
    ) -> httpx.Response:
        retry = 0
        while True:
            response: httpx.Response | None = None
            try:
                response = await self._http.request(method, path, timeout=timeout or self.timeout, **kw)
            except _RETRIED_TRANSPORT as exc:
                wait = self._delay(retry, None, exc)
                if wait is None:
                    raise TransportError(f"{method} {self.url}{path}: {type(exc).__name__}: {exc}") from exc
            except httpx.TimeoutException as exc:
                raise TransportError(f"{method} {self.url}{path}: no answer within the time limit") from exc
            except httpx.TransportError as exc:  # a proxy's refusal, a protocol fault: not worth a retry
                raise TransportError(f"{method} {self.url}{path}: {type(exc).__name__}: {exc}") from exc
            else:
                if response.is_success:
                    return response
                wait = self._delay(retry, response, None)
                if wait is None:
                    raise _problem(response, retry + 1)
            await self.sleep(wait)
            retry += 1

    async def health(self) -> dict[str, Any]:
        return dict((await self.request("GET", "/healthz")).json())

    async def ready(self) -> dict[str, Any]:
        return dict((await self.request("GET", "/readyz")).json())

    async def speakers(self) -> Speakers:
        return Speakers.from_json((await self.request("GET", "/v1/speakers")).json())

    async def speaker(self, speaker_id: str) -> Speaker:
        return Speaker.from_json((await self.request("GET", speaker_path(speaker_id))).json())

    async def trajectories(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> Trajectories:
        body = utterance_body(
            phones,
            labels,
            speaker=speaker,
            system=system,
            phone_set=phone_set,
            frame_rate=frame_rate,
            target=target,
        )
        return Trajectories.from_json((await self.request("POST", "/v1/trajectories", json=body)).json())

    async def trajectories_csv(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
        frame_rate: float | None = None,
        target: str = "parameters",
    ) -> str:
        body = utterance_body(
            phones,
            labels,
            speaker=speaker,
            system=system,
            phone_set=phone_set,
            frame_rate=frame_rate,
            target=target,
        )
        r = await self.request("POST", "/v1/trajectories", json=body, headers={"Accept": "text/csv"})
        return r.text

    async def boundaries(
        self,
        phones: Sequence[PhoneLike] | None = None,
        *,
        labels: Labels | None = None,
        speaker: str | None = None,
        system: str = "phmm",
        phone_set: str | None = None,
    ) -> Boundaries:
        body = utterance_body(phones, labels, speaker=speaker, system=system, phone_set=phone_set)
        return Boundaries.from_json((await self.request("POST", "/v1/boundaries", json=body)).json())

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
        multipart: bool = True,
    ) -> Video:
        kw = self._render_kwargs(
            phones,
            labels,
            _audio_bytes(audio),
            size,
            fps,
            multipart,
            speaker=speaker,
            system=system,
            phone_set=phone_set,
        )
        r = await self.request("POST", "/v1/render", timeout=self.render_timeout, **kw)
        return Video(r.content, r.headers.get("content-type", "video/mp4"))
