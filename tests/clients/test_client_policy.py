"""The retry policy driven with no I/O at all: its flow is sent fake faults and its decisions
(``Send``, ``Sleep(s)``, the end with the tries made) are asserted; the two drivers run it over
scripted outcomes; the REST and gRPC judges turn fake answers and exceptions into faults. No server,
socket, channel call or clock is involved."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from typing import Any

import grpc
import httpx
import pytest
from lipsync_client import GrpcClient, LipsyncClient, RetryPolicy
from lipsync_client.retry import Fault, Flow, Send, Sleep, Tried, drive, drive_async

OVERLOADED = Fault(status=503, retry_after=2.0)


def decisions(flow: Flow, outcomes: list[Fault | None]) -> tuple[list[Send | Sleep], int]:
    """Runs ``flow``, answering each ``Send`` with the next outcome: the decisions and the tries."""
    seen: list[Send | Sleep] = []
    answers: Iterator[Fault | None] = iter(outcomes)
    step = next(flow)
    try:
        while True:
            seen.append(step)
            step = flow.send(next(answers) if isinstance(step, Send) else None)
    except StopIteration as stop:
        return seen, stop.value


def test_a_success_ends_the_flow_after_one_try() -> None:
    assert decisions(RetryPolicy().flow(), [None]) == ([Send()], 1)


def test_retry_after_is_waited_exactly_then_the_try_repeats() -> None:
    seen, tries = decisions(RetryPolicy().flow(), [OVERLOADED, Fault(status=429, retry_after=0.5), None])
    assert seen == [Send(), Sleep(2.0), Send(), Sleep(0.5), Send()]
    assert tries == 3


def test_the_last_attempt_is_final() -> None:
    seen, tries = decisions(RetryPolicy(attempts=3).flow(), [OVERLOADED] * 3)
    assert seen == [Send(), Sleep(2.0), Send(), Sleep(2.0), Send()] and tries == 3


def test_a_retry_after_above_max_delay_gives_up_rather_than_wait_less() -> None:
    assert decisions(RetryPolicy(max_delay=30).flow(), [Fault(status=503, retry_after=31.0)]) == ([Send()], 1)


def test_without_retry_after_the_backoff_grows_within_max_delay() -> None:
    policy = RetryPolicy(attempts=5, backoff=0.5, multiplier=3.0, max_delay=4.0, jitter=0.0)
    seen, _ = decisions(policy.flow(), [Fault(status=502)] * 4 + [None])
    assert [s.seconds for s in seen if isinstance(s, Sleep)] == [0.5, 1.5, 4.0, 4.0]


def test_jitter_moves_the_backoff_by_the_injected_random() -> None:
    policy = RetryPolicy(backoff=1.0, jitter=0.2, random=lambda: 0.75)
    seen, _ = decisions(policy.flow(), [Fault(status=503), None])
    assert isinstance(seen[1], Sleep) and seen[1].seconds == pytest.approx(1.1)


@pytest.mark.parametrize("fault", [
    Fault(status=501), Fault(code="UNIMPLEMENTED"), Fault(status=504), Fault(status=422),
    Fault(code="INVALID_ARGUMENT"), Fault(code="DEADLINE_EXCEEDED"), Fault(),  # a read timeout
], ids=repr)
def test_faults_the_policy_does_not_retry(fault: Fault) -> None:
    assert decisions(RetryPolicy().flow(), [fault]) == ([Send()], 1)


def test_not_implemented_is_not_retried_even_by_a_policy_forced_to_list_it() -> None:
    policy = RetryPolicy()
    object.__setattr__(policy, "statuses", frozenset({501, 503}))  # what __post_init__ refuses
    object.__setattr__(policy, "codes", frozenset({"UNIMPLEMENTED"}))
    assert not policy.retries(Fault(status=501)) and not policy.retries(Fault(code="UNIMPLEMENTED"))
    assert policy.retries(Fault(status=503))


def test_grpc_codes_are_retried_with_their_retry_after() -> None:
    seen, tries = decisions(RetryPolicy().flow(), [Fault(code="RESOURCE_EXHAUSTED", retry_after=1.5), None])
    assert seen == [Send(), Sleep(1.5), Send()] and tries == 2


def test_connection_faults_follow_retry_transport_errors() -> None:
    refused = Fault(connection=True)
    assert decisions(RetryPolicy(jitter=0.0).flow(), [refused, None]) == ([Send(), Sleep(0.25), Send()], 2)
    off = RetryPolicy(retry_transport_errors=False)
    assert decisions(off.flow(), [refused]) == ([Send()], 1)
    # gRPC's refused connection is UNAVAILABLE: a policy that drops the code does not retry it
    no_codes = RetryPolicy(codes=frozenset())
    assert decisions(no_codes.flow(), [Fault(code="UNAVAILABLE", connection=True)]) == ([Send()], 1)


@pytest.mark.parametrize("kw", [{"attempts": 0}, {"statuses": frozenset({501, 503})},
                                {"codes": frozenset({"UNIMPLEMENTED"})}])
def test_policies_that_cannot_work_are_refused(kw: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        RetryPolicy(**kw)


# --- the drivers, over scripted outcomes ------------------------------------------------------------


class Script:
    """A fake transport: each try returns (or raises) the next outcome; tries and sleeps recorded."""

    def __init__(self, *outcomes: Any) -> None:
        self.outcomes = list(outcomes)
        self.tries = 0
        self.sleeps: list[float] = []

    def send(self) -> Any:
        self.tries += 1
        outcome = self.outcomes.pop(0)
        if isinstance(outcome, Exception):
            raise outcome
        return outcome

    @staticmethod
    def judge(outcome: Any) -> Fault | None:
        if isinstance(outcome, Exception):
            return Fault(connection=True)
        return None if outcome == "ok" else Fault(status=int(outcome), retry_after=1.0)


def test_drive_hands_out_the_success_after_the_waits() -> None:
    s = Script(ConnectionError("refused"), "503", "ok")
    tried = drive(RetryPolicy(jitter=0.0), s.send, s.judge, s.sleeps.append, (ConnectionError,))
    assert tried == Tried("ok", None, 3)
    assert s.sleeps == [0.25, 1.0] and s.tries == 3


def test_drive_lets_exceptions_that_are_not_the_transports_through() -> None:
    s = Script(KeyError("a bug"))
    with pytest.raises(KeyError):
        drive(RetryPolicy(), s.send, s.judge, s.sleeps.append, (ConnectionError,))


def test_tried_result_raises_the_mapped_error_chained_to_the_transports() -> None:
    s = Script(ConnectionError("refused"), ConnectionError("still refused"))
    tried = drive(RetryPolicy(attempts=2, jitter=0.0), s.send, s.judge, s.sleeps.append, (ConnectionError,))
    assert tried.attempts == 2 and tried.fault == Fault(connection=True)
    with pytest.raises(RuntimeError, match="2 tries: still refused") as info:
        tried.result(lambda outcome, attempts: RuntimeError(f"{attempts} tries: {outcome}"))
    assert isinstance(info.value.__cause__, ConnectionError)


def test_drive_async_awaits_the_same_decisions() -> None:
    s = Script("503", "503", "ok")

    async def send() -> Any:
        return s.send()

    async def sleep(seconds: float) -> None:
        s.sleeps.append(seconds)

    tried = asyncio.run(drive_async(RetryPolicy(), send, s.judge, sleep, (ConnectionError,)))
    assert tried == Tried("ok", None, 3) and s.sleeps == [1.0, 1.0]


# --- the protocols' judges: fake answers and exceptions to faults -----------------------------------


def test_rest_judge() -> None:
    c = LipsyncClient("http://lipsync.test", transport=httpx.MockTransport(lambda r: httpx.Response(200)))
    request = httpx.Request("GET", "http://lipsync.test/v1/speakers")
    assert c._judge(httpx.Response(200)) is None
    assert c._judge(httpx.Response(503, headers={"Retry-After": "2"})) == OVERLOADED
    assert c._judge(httpx.Response(422)) == Fault(status=422)
    assert c._judge(httpx.ConnectError("refused", request=request)) == Fault(connection=True)
    assert c._judge(httpx.ReadTimeout("slow", request=request)) == Fault(), "a read timeout is not retried"
    c.close()


class FakeRpcError(grpc.RpcError):
    def __init__(self, code: grpc.StatusCode, metadata: tuple[tuple[str, str | bytes], ...] = ()) -> None:
        self._code, self._metadata = code, metadata

    def code(self) -> grpc.StatusCode:
        return self._code

    def trailing_metadata(self) -> tuple[tuple[str, str | bytes], ...]:
        return self._metadata

    def details(self) -> str:
        return "fake"


def test_grpc_judge() -> None:
    c = GrpcClient("127.0.0.1:1")  # a channel connects on its first call: none is made here
    problem = ("lipsync-problem-bin", b'{"status": 503, "title": "Service overloaded"}')
    busy = FakeRpcError(grpc.StatusCode.RESOURCE_EXHAUSTED, (("retry-after", "3"), problem))
    assert c._judge("an answer") is None
    assert c._judge(busy) == Fault(code="RESOURCE_EXHAUSTED", retry_after=3.0)
    assert c._judge(FakeRpcError(grpc.StatusCode.UNAVAILABLE)) == Fault(code="UNAVAILABLE", connection=True)
    assert c._judge(FakeRpcError(grpc.StatusCode.UNAVAILABLE, (problem,))) == Fault(code="UNAVAILABLE")
    c.close()
