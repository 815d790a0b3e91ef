"""gRPC edge cases on a real port: error trailers within the metadata limit, the bound on live
streams, calls the client leaves, the live stream's input checks, frame_rate presence, undecodable
requests."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from lipsync.api.grpc import (
    DETAILS_BYTES,
    PROBLEM_BYTES,
    PROBLEM_KEY,
    GrpcServer,
    wire_details,
    wire_problem,
)
from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc
from lipsync.core import LipsyncService
from lipsync.errors import FieldError, InvalidInput
from lipsync.settings import Settings
from service_support import PHONES

Req = pb.StreamUtteranceRequest


@pytest.fixture(scope="module")
def server(service: LipsyncService) -> Iterator[GrpcServer]:
    srv = GrpcServer(service, "127.0.0.1", 0).start()
    yield srv
    srv.stop(1)


@pytest.fixture(scope="module")
def channel(server: GrpcServer) -> Iterator[grpc.Channel]:
    with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
        yield ch


@pytest.fixture(scope="module")
def stub(channel: grpc.Channel) -> pb_grpc.LipsyncStub:
    return pb_grpc.LipsyncStub(channel)


def timed(phones: list[dict[str, Any]]) -> list[pb.Phone]:
    return [pb.Phone(phone=p["phone"], start=p["start"], end=p["end"]) for p in phones]


def utterance(phones: list[dict[str, Any]] = PHONES, **kw: Any) -> pb.Utterance:
    return pb.Utterance(phones=pb.PhoneList(phones=timed(phones)), **kw)


def failure(call: Callable[[], Any]) -> tuple[grpc.StatusCode, dict[str, Any], str]:
    """The code, the parsed problem metadata and the details of a call that must fail."""
    with pytest.raises(grpc.RpcError) as info:
        call()
    err = info.value
    meta = dict(err.trailing_metadata() or ())
    return err.code(), json.loads(meta[PROBLEM_KEY]), err.details()


def fields(problem: dict[str, Any]) -> list[str]:
    return [e["field"] for e in problem["errors"]]


class Gate:
    """A request stream: ``first``, then nothing until ``open()`` (then ``end``) or ``timeout``."""

    def __init__(self, first: Any, timeout: float = 30.0) -> None:
        self.first, self.timeout, self.event = first, timeout, threading.Event()

    def __iter__(self) -> Iterator[Any]:
        yield self.first
        if self.event.wait(self.timeout):
            yield Req(end=True)

    def open(self) -> None:
        self.event.set()


def first_message() -> Any:
    return Req(options=pb.StreamOptions(), phones=timed(PHONES[:1]))


def requests_total(service: LipsyncService, endpoint: str, status: str) -> float:
    labels = {"endpoint": endpoint, "protocol": "grpc", "status": status}
    return service.metrics.registry.get_sample_value("lipsync_requests_total", labels) or 0.0


def wait_for(cond: Callable[[], bool], seconds: float = 10.0) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


# --- 1. error trailers within the metadata limit -----------------------------------------------------


def check_bounded(problem: dict[str, Any], details: str, n_faults: int) -> None:
    assert len(json.dumps(problem)) <= PROBLEM_BYTES and len(details.encode()) <= DETAILS_BYTES
    kept = [e for e in problem["errors"] if e["field"] != "errors"]
    if len(kept) < n_faults:
        note = problem["errors"][-1]
        assert note["field"] == "errors" and note["reason"].startswith(f"{n_faults - len(kept)} more")


def test_400_unknown_phones_keep_invalid_argument(stub: pb_grpc.LipsyncStub) -> None:
    phones = [{"phone": f"xx{i}", "start": i * 0.1, "end": (i + 1) * 0.1} for i in range(400)]
    req = pb.TrajectoryRequest(utterance=utterance(phones))
    for call in (lambda: stub.Trajectories(req), lambda: list(stub.StreamTrajectories(req))):
        code, problem, details = failure(call)
        assert code == grpc.StatusCode.INVALID_ARGUMENT and problem["status"] == 422
        assert problem["type"].endswith("unknown-phone") and "phones/0" in fields(problem)
        check_bounded(problem, details, 400)
        assert fields(problem)[-1] == "errors"  # 400 entries cannot all fit


def test_300_bad_label_lines_keep_invalid_argument(stub: pb_grpc.LipsyncStub) -> None:
    text = "".join(f"bad line {i}\n" for i in range(300))
    req = pb.TrajectoryRequest(utterance=pb.Utterance(labels=pb.Labels(format="htk", text=text)))
    code, problem, details = failure(lambda: stub.Trajectories(req))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and problem["status"] == 400
    check_bounded(problem, details, 300)  # every line is at fault
    assert problem["errors"][0].get("line") == 1 and fields(problem)[-1] == "errors"


def test_20kb_speaker_name_keeps_not_found(stub: pb_grpc.LipsyncStub) -> None:
    name = "s" * 20000
    for call in (
        lambda: stub.Trajectories(pb.TrajectoryRequest(utterance=utterance(speaker=name))),
        lambda: stub.GetSpeaker(pb.GetSpeakerRequest(id=name)),
        lambda: list(stub.StreamUtterance(iter([Req(options=pb.StreamOptions(speaker=name))]))),
    ):
        code, problem, details = failure(call)
        assert code == grpc.StatusCode.NOT_FOUND and problem["status"] == 404
        assert problem["detail"].endswith("...") and problem["errors"][0]["reason"].endswith("...")
        check_bounded(problem, details, 1)


def test_wire_problem_bounds_any_text() -> None:
    """Non-ASCII text grows when escaped (JSON ``\\uXXXX``, percent-encoding): the bounds hold."""
    exc = InvalidInput("é" * 5000, [FieldError("ф" * 900, "€😀" * 900, line=i) for i in range(60)])
    problem, details = wire_problem(exc), wire_details(exc)
    assert len(json.dumps(problem)) <= PROBLEM_BYTES
    assert sum(1 if 0x20 <= b <= 0x7E and b != 0x25 else 3 for b in details.encode()) <= DETAILS_BYTES
    kept = [e for e in problem["errors"] if e["field"] != "errors"]
    assert kept and kept[0]["line"] == 0 and problem["errors"][-1]["reason"].startswith(f"{60 - len(kept)} ")
    assert details.splitlines()[-1].strip().startswith("...")
    small = InvalidInput("bad", [FieldError("phones/1", "unknown")])
    assert wire_problem(small) == small.problem() and wire_details(small) == str(small)


# --- 2. live streams are bounded -----------------------------------------------------------------------


@pytest.fixture
def small_server(service_models: Path) -> Iterator[tuple[GrpcServer, grpc.Channel]]:
    svc = LipsyncService(Settings(models=service_models, workers=0, grpc_threads=6), start_renderer=False)
    srv = GrpcServer(svc, "127.0.0.1", 0).start()
    ch = grpc.insecure_channel(f"127.0.0.1:{srv.port}")
    try:
        yield srv, ch
    finally:
        ch.close()
        srv.stop(1)
        svc.close()


def open_streams(stub: pb_grpc.LipsyncStub, n: int) -> tuple[list[Any], list[grpc.RpcError], list[Gate]]:
    accepted, refused, gates = [], [], []
    for _ in range(n):
        gate = Gate(first_message())
        gates.append(gate)
        call = stub.StreamUtterance(iter(gate), timeout=60)
        try:
            next(call)  # the header chunk: the server holds the stream
            accepted.append(call)
        except grpc.RpcError as err:
            refused.append(err)
    return accepted, refused, gates


def test_live_streams_leave_threads_for_unary_calls(small_server: tuple[GrpcServer, grpc.Channel]) -> None:
    _, ch = small_server
    stub = pb_grpc.LipsyncStub(ch)
    limit = 6 - 4  # grpc_threads - 4
    accepted, refused, gates = open_streams(stub, 6)
    try:
        assert len(accepted) == limit and len(refused) == 6 - limit
        err = refused[0]
        problem = json.loads(dict(err.trailing_metadata() or ())[PROBLEM_KEY])
        assert err.code() == grpc.StatusCode.RESOURCE_EXHAUSTED and problem["status"] == 503
        assert str(limit) in problem["detail"] and fields(problem) == ["StreamUtterance"]
        # the server still answers unary calls and health checks
        health = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service=""), timeout=5)
        assert health.status == health_pb2.HealthCheckResponse.SERVING
        assert [s.id for s in stub.ListSpeakers(pb.ListSpeakersRequest(), timeout=5).speakers] == ["tiny"]
    finally:
        for call in accepted:
            call.cancel()
        for gate in gates:
            gate.open()
    # every exit path gives its place back: cancelled (above), finished, failed
    assert wait_for(lambda: len(open_streams_closed(stub, limit)) == limit)
    whole = [Req(options=pb.StreamOptions(), phones=timed(PHONES), end=True)]
    bad = [Req(options=pb.StreamOptions(), phones=timed([{"phone": "qq", "start": 0, "end": 0.2}]))]
    for _ in range(limit + 1):
        assert list(stub.StreamUtterance(iter(whole)))[-1].last
        code, _, _ = failure(lambda: list(stub.StreamUtterance(iter(bad))))
        assert code == grpc.StatusCode.INVALID_ARGUMENT
    assert len(open_streams_closed(stub, limit)) == limit


def open_streams_closed(stub: pb_grpc.LipsyncStub, n: int) -> list[Any]:
    """Open ``n`` idle streams at once; the accepted ones are closed again before returning."""
    accepted, _, gates = open_streams(stub, n)
    for gate in gates:
        gate.open()
    for call in accepted:
        assert list(call)[-1].last
    return accepted


# --- 3. calls the client leaves ------------------------------------------------------------------------


def test_cancelled_and_expired_streams_are_not_internal(
    stub: pb_grpc.LipsyncStub, service: LipsyncService, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG, logger="lipsync.api.grpc")
    count = {
        s: requests_total(service, "StreamUtterance", s)
        for s in ("CANCELLED", "DEADLINE_EXCEEDED", "INTERNAL")
    }
    gate = Gate(first_message())
    call = stub.StreamUtterance(iter(gate))  # no deadline: a cancellation only
    next(call)
    call.cancel()
    assert wait_for(lambda: requests_total(service, "StreamUtterance", "CANCELLED") == count["CANCELLED"] + 1)
    gate.open()

    late = Gate(first_message(), timeout=5)
    with pytest.raises(grpc.RpcError) as info:
        list(stub.StreamUtterance(iter(late), timeout=1.0))
    code = info.value.code()
    assert code == grpc.StatusCode.DEADLINE_EXCEEDED
    assert wait_for(
        lambda: (
            requests_total(service, "StreamUtterance", "DEADLINE_EXCEEDED") == count["DEADLINE_EXCEEDED"] + 1
        )
    )
    late.open()
    assert requests_total(service, "StreamUtterance", "INTERNAL") == count["INTERNAL"]
    loud = [
        r for r in caplog.records if r.levelno >= logging.WARNING and r.name.startswith(("lipsync", "grpc"))
    ]
    assert not loud, [r.getMessage() for r in loud]
    assert any("left the call" in r.getMessage() for r in caplog.records)


# --- 4. the live stream checks its input as the unary calls do ----------------------------------------


def test_stream_refuses_duration_with_times(stub: pb_grpc.LipsyncStub) -> None:
    both = pb.Phone(phone="m", start=0.1, end=0.3, duration=0.2)
    code, problem, _ = failure(
        lambda: list(stub.StreamUtterance(iter([Req(options=pb.StreamOptions(), phones=[both])])))
    )
    assert code == grpc.StatusCode.INVALID_ARGUMENT and fields(problem) == ["phones/0"]
    assert "not both" in problem["errors"][0]["reason"]
    unary = pb.TrajectoryRequest(utterance=pb.Utterance(phones=pb.PhoneList(phones=[both])))
    code, problem, _ = failure(lambda: stub.Trajectories(unary))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and fields(problem) == ["phones/0/duration"]
    assert "not both" in problem["errors"][0]["reason"]
    # a duration alone still follows the previous phone
    ok = [
        Req(options=pb.StreamOptions(), phones=timed(PHONES[:1])),
        Req(phones=[pb.Phone(phone="m", duration=0.2)]),
    ]
    assert list(stub.StreamUtterance(iter(ok)))[-1].last


def test_stream_refuses_options_after_the_first_message(stub: pb_grpc.LipsyncStub) -> None:
    msgs = [
        Req(options=pb.StreamOptions(), phones=timed(PHONES[:1])),
        Req(options=pb.StreamOptions(target="arkit"), phones=timed(PHONES[1:2])),
    ]
    code, problem, _ = failure(lambda: list(stub.StreamUtterance(iter(msgs))))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and fields(problem) == ["options"]


# --- 5. GetSpeaker needs an id -------------------------------------------------------------------------


def test_get_speaker_without_id_is_not_found(stub: pb_grpc.LipsyncStub) -> None:
    code, problem, _ = failure(lambda: stub.GetSpeaker(pb.GetSpeakerRequest(id="")))
    assert code == grpc.StatusCode.NOT_FOUND and fields(problem) == ["id"]


# --- 6. frame_rate: unset is the clone's rate, a value is checked ------------------------------------


@pytest.mark.parametrize("rate", [0.0, -1.0])
def test_frame_rate_given_is_checked(stub: pb_grpc.LipsyncStub, rate: float) -> None:
    u = utterance(frame_rate=rate)
    assert u.HasField("frame_rate")
    for call in (
        lambda: stub.Trajectories(pb.TrajectoryRequest(utterance=u)),
        lambda: list(stub.StreamTrajectories(pb.TrajectoryRequest(utterance=u))),
        lambda: stub.Boundaries(pb.BoundaryRequest(utterance=u)),
        lambda: list(stub.StreamUtterance(iter([Req(options=pb.StreamOptions(frame_rate=rate), end=True)]))),
    ):
        code, problem, _ = failure(call)
        assert code == grpc.StatusCode.INVALID_ARGUMENT and fields(problem) == ["frame_rate"]


def test_frame_rate_unset_is_the_clones(stub: pb_grpc.LipsyncStub) -> None:
    assert stub.Trajectories(pb.TrajectoryRequest(utterance=utterance())).frame_rate == 50.0
    assert stub.Trajectories(pb.TrajectoryRequest(utterance=utterance(frame_rate=60.0))).frame_rate == 60.0
    out = list(stub.StreamUtterance(iter([Req(options=pb.StreamOptions(), phones=timed(PHONES), end=True)])))
    assert out[0].frame_rate == 50.0


# --- 7. undecodable requests ---------------------------------------------------------------------------


def test_undecodable_request_is_invalid_argument(channel: grpc.Channel) -> None:
    raw = channel.unary_unary(
        "/lipsync.v1.Lipsync/Trajectories", request_serializer=None, response_deserializer=None
    )
    raw_stream = channel.stream_stream(
        "/lipsync.v1.Lipsync/StreamUtterance", request_serializer=None, response_deserializer=None
    )
    junk = b"\x0a\x05\x2a\x03\x0a\x01\xff"  # a string field that is not UTF-8
    for call in (
        lambda: raw(b"\xff\xff\xff", timeout=5),
        lambda: raw(junk, timeout=5),
        lambda: list(raw_stream(iter([b"\xff\xff\xff"]), timeout=5)),
    ):
        code, problem, _ = failure(call)
        assert code == grpc.StatusCode.INVALID_ARGUMENT and problem["status"] == 400
        assert fields(problem) == ["request"]


def test_the_time_limit_is_the_servers_not_the_clients_time_left() -> None:
    """_after compares the work's duration with the server's limit: comparing it with the client's
    time left *after* the work counted the work twice (0.8 s of work, 0.7 s left of a 1.5-s deadline
    was refused as over a 10-s limit)."""
    import time as _time

    from lipsync.api.grpc import LipsyncServicer
    from lipsync.errors import DeadlineExceeded

    class Context:
        def time_remaining(self) -> float:
            return 0.7

    t0 = _time.perf_counter() - 0.8
    LipsyncServicer._after(object(), Context(), t0, 10.0)  # type: ignore[arg-type]
    with pytest.raises(DeadlineExceeded):
        LipsyncServicer._after(object(), Context(), t0, 0.5)  # type: ignore[arg-type]
