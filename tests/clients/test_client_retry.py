"""Retry and fault handling of the REST client, against ``httpx.MockTransport`` servers that answer
503 + Retry-After (or fail to connect) a given number of times. Waits go through an injected sleep
that records them: nothing here is timed."""

from __future__ import annotations

import asyncio
import email
import email.message
import json
from collections.abc import Callable
from datetime import datetime, timedelta, timezone
from email.utils import format_datetime
from typing import Any

import httpx
import pytest
from lipsync_client import (
    AsyncLipsyncClient,
    Labels,
    LipsyncClient,
    Phone,
    ProblemError,
    RetryPolicy,
    TransportError,
    parse_retry_after,
)

TRAJ = {"speaker": "jd3", "system": "phmm", "frame_rate": 50.0, "parameters": ["jaw", "lips"], "start": 0.0,
        "frames": [[0.0, 1.0], [0.5, 1.5]]}
PHONES = [Phone("pau", 0.0, 0.1), Phone("m", 0.1, 0.2)]


def overloaded(retry_after: str | None = "2") -> httpx.Response:
    headers = {"Retry-After": retry_after} if retry_after is not None else {}
    return httpx.Response(503, headers=headers, json={
        "type": "https://lipsync.dev/problems/overloaded", "title": "Service overloaded", "status": 503,
        "detail": "4 renders are running or queued; retry later", "errors": []})


class Server:
    """A mock server: the first ``fail`` calls get ``failure()``, the rest ``TRAJ``; records requests."""

    def __init__(self, fail: int, failure: Callable[[], httpx.Response]) -> None:
        self.fail = fail
        self.failure = failure
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        if len(self.requests) <= self.fail:
            return self.failure()
        return httpx.Response(200, json=TRAJ)


def client(server: Callable[[httpx.Request], httpx.Response], waits: list[float],
           **kw: Any) -> LipsyncClient:
    return LipsyncClient("http://lipsync.test", transport=httpx.MockTransport(server), sleep=waits.append,
                         **kw)


def test_503_is_retried_after_the_delay_the_server_asked() -> None:
    server, waits = Server(2, lambda: overloaded("2")), list[float]()
    traj = client(server, waits).trajectories(PHONES)
    assert len(server.requests) == 3
    assert waits == [2.0, 2.0]
    assert traj.frames == TRAJ["frames"]
    bodies = {r.content for r in server.requests}
    assert len(bodies) == 1, "every retry sends the same request"
    assert json.loads(bodies.pop())["phones"][1] == {"phone": "m", "start": 0.1, "end": 0.2}


def test_retry_after_as_http_date() -> None:
    when = datetime.now(timezone.utc) + timedelta(seconds=30)
    server, waits = Server(1, lambda: overloaded(format_datetime(when, usegmt=True))), list[float]()
    client(server, waits).trajectories(PHONES)
    assert len(waits) == 1 and 25.0 <= waits[0] <= 30.0


def test_gives_up_after_the_attempts_with_the_problem_details() -> None:
    server, waits = Server(10, lambda: overloaded("1")), list[float]()
    with pytest.raises(ProblemError) as info:
        client(server, waits, retry=RetryPolicy(attempts=3)).trajectories(PHONES)
    err = info.value
    assert len(server.requests) == 3 and waits == [1.0, 1.0]
    assert (err.status, err.retry_after, err.attempts) == (503, 1.0, 3)
    assert "overloaded" in err.type and "retry later" in err.detail


def test_a_retry_after_beyond_max_delay_is_not_shortened() -> None:
    server, waits = Server(10, lambda: overloaded("120")), list[float]()
    with pytest.raises(ProblemError) as info:
        client(server, waits, retry=RetryPolicy(max_delay=30)).trajectories(PHONES)
    assert len(server.requests) == 1 and waits == []
    assert info.value.retry_after == 120.0


def test_without_retry_after_the_backoff_is_exponential() -> None:
    server, waits = Server(3, lambda: overloaded(None)), list[float]()
    policy = RetryPolicy(attempts=4, backoff=0.5, multiplier=2.0, jitter=0.0)
    client(server, waits, retry=policy).trajectories(PHONES)
    assert waits == [0.5, 1.0, 2.0]


def test_jitter_stays_within_its_band() -> None:
    lo = RetryPolicy(backoff=1.0, jitter=0.2, random=lambda: 0.0)
    hi = RetryPolicy(backoff=1.0, jitter=0.2, random=lambda: 1.0)
    assert lo.delay(0, None) == pytest.approx(0.8) and hi.delay(0, None) == pytest.approx(1.2)
    assert lo.delay(0, 3.0) == 3.0, "a server's Retry-After gets no jitter"


def test_client_faults_are_not_retried_and_name_each_field() -> None:
    def unknown_phone() -> httpx.Response:
        return httpx.Response(422, headers={"content-type": "application/problem+json"}, content=json.dumps({
            "type": "https://lipsync.dev/problems/unknown-phone", "title": "Unknown phone symbol",
            "status": 422, "detail": "1 unknown phone symbol(s)",
            "errors": [{"field": "phones/1/phone", "reason": "unknown symbol 'xx'"}]}).encode())

    server, waits = Server(10, unknown_phone), list[float]()
    with pytest.raises(ProblemError) as info:
        client(server, waits).trajectories([("pau", 0.0, 0.1), ("xx", 0.1, 0.2)])
    assert len(server.requests) == 1 and waits == []
    assert info.value.status == 422
    assert [(e.field, e.reason) for e in info.value.errors] == [("phones/1/phone", "unknown symbol 'xx'")]
    assert "phones/1/phone" in str(info.value)


def test_connection_errors_are_retried_then_reported() -> None:
    calls: list[httpx.Request] = []

    def refuse(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        raise httpx.ConnectError("connection refused", request=request)

    waits: list[float] = []
    with pytest.raises(TransportError, match="connection refused"):
        client(refuse, waits, retry=RetryPolicy(attempts=3, backoff=0.1, jitter=0.0)).speakers()
    assert len(calls) == 3 and waits == pytest.approx([0.1, 0.2])


def test_read_timeouts_are_not_retried() -> None:
    calls: list[httpx.Request] = []

    def slow(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        raise httpx.ReadTimeout("timed out", request=request)

    with pytest.raises(TransportError, match="time limit"):
        client(slow, []).render(PHONES)
    assert len(calls) == 1


def test_timeouts_reach_the_transport() -> None:
    seen: list[dict[str, float | None]] = []

    def record(request: httpx.Request) -> httpx.Response:
        seen.append(dict(request.extensions["timeout"]))
        if request.url.path == "/v1/render":
            return httpx.Response(200, content=b"\x00\x00\x00\x18ftypmp42",
                                  headers={"content-type": "video/mp4"})
        return httpx.Response(200, json=TRAJ)

    c = client(record, [], timeout=3.0, render_timeout=90.0)
    c.trajectories(PHONES)
    video = c.render(PHONES, audio=b"RIFF....WAVE", size=256, fps=25)
    assert seen[0]["read"] == 3.0 and seen[1]["read"] == 90.0
    assert video.data.startswith(b"\x00\x00\x00\x18ftyp")


def _parts(request: httpx.Request) -> dict[str, tuple[str, bytes]]:
    """name -> (content type, payload) of a multipart/form-data request."""
    raw = b"Content-Type: " + request.headers["content-type"].encode() + b"\r\n\r\n" + request.content
    msg = email.message_from_bytes(raw)
    assert msg.is_multipart()
    out = {}
    for part in msg.get_payload():  # type: ignore[union-attr]
        assert isinstance(part, email.message.Message)
        payload = part.get_payload(decode=True)
        assert isinstance(payload, bytes)
        out[str(part.get_param("name", header="content-disposition"))] = (part.get_content_type(), payload)
    return out


def test_request_bodies_follow_the_contract() -> None:
    requests: list[httpx.Request] = []

    def record(request: httpx.Request) -> httpx.Response:
        requests.append(request)
        if request.url.path == "/v1/render":
            return httpx.Response(200, content=b"mp4")
        return httpx.Response(200, json=TRAJ)

    c = client(record, [], api_key="k1")
    c.trajectories(labels=Labels("htk", "0 1000000 pau\n"), frame_rate=100.0, system="hmm")
    c.render([("pau", 0.2), ("m", 0.1)], audio=b"WAV", size=300, speaker="jd3", multipart=False)
    c.render([Phone("pau", 0.0, 0.3)], audio=b"RIFFWAV", fps=30)
    assert json.loads(requests[0].content) == {
        "system": "hmm", "labels": {"format": "htk", "text": "0 1000000 pau\n"}, "frame_rate": 100.0}
    assert json.loads(requests[1].content) == {
        "system": "phmm", "speaker": "jd3", "size": 300, "audio": "V0FW",
        "phones": [{"phone": "pau", "duration": 0.2}, {"phone": "m", "duration": 0.1}]}
    parts = _parts(requests[2])
    assert parts["audio"] == ("audio/wav", b"RIFFWAV")
    assert json.loads(parts["request"][1]) == {"system": "phmm", "fps": 30.0,
                                               "phones": [{"phone": "pau", "start": 0.0, "end": 0.3}]}
    assert all(r.headers["authorization"] == "Bearer k1" for r in requests)
    assert requests[2].headers["accept"] == "video/mp4"


def test_async_client_retries_with_its_awaited_sleep() -> None:
    server = Server(2, lambda: overloaded("0.5"))
    waits: list[float] = []

    async def sleep(seconds: float) -> None:
        waits.append(seconds)

    async def go() -> list[list[float]]:
        async with AsyncLipsyncClient("http://lipsync.test", transport=httpx.MockTransport(server),
                                      sleep=sleep) as c:
            return (await c.trajectories(PHONES)).frames

    assert asyncio.run(go()) == TRAJ["frames"]
    assert waits == [0.5, 0.5] and len(server.requests) == 3


@pytest.mark.parametrize("value,expected", [("3", 3.0), (" 1.5 ", 1.5), ("-4", 0.0), ("soon", None),
                                            (None, None), ("nan", None)])
def test_parse_retry_after(value: str | None, expected: float | None) -> None:
    assert parse_retry_after(value) == expected
