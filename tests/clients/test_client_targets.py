"""The client's ``target`` option (docs/avatars.md) and the live ``stream_utterance`` against a real
server: uvicorn on a free port and the gRPC server on port 0 over one ``LipsyncService`` whose clone
has a control model, a guided-PCA shape model and rig maps (``avatar_support.build_face_clone``),
so ARKit, Oculus and Azure outputs are the service's real ones. Expected values come from the same
service called in-process (``LipsyncService.trajectories``), so what is checked is what crosses the
wire on each protocol, plus the targets' own invariants (ranges, row sums, viseme id range).
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lipsync import core
from lipsync.rigs import ARKIT_NAMES, OCULUS_NAMES
from lipsync.segments import Segment
from lipsync.settings import Settings
from lipsync_client import (
    AsyncGrpcClient,
    GrpcClient,
    LipsyncClient,
    Phone,
    ProblemError,
    Trajectories,
    VisemeEvent,
)
from test_client import KINDS, _where, new_client, running

PHONES = [
    Phone("pau", 0.0, 0.25),
    Phone("m", 0.25, 0.33),
    Phone("aa", 0.33, 0.5),
    Phone("p", 0.5, 0.58),
    Phone("iy", 0.58, 0.72),
    Phone("b", 0.72, 0.8),
    Phone("uw", 0.8, 0.95),
    Phone("pau", 0.95, 1.25),
]
DURATION = 1.25


@dataclass
class FaceServers:
    service: core.LipsyncService
    url: str
    grpc_target: str


@pytest.fixture(scope="module")
def servers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FaceServers]:
    from avatar_support import build_face_clone

    root = tmp_path_factory.mktemp("face-models")
    build_face_clone(root / "face")
    service = core.LipsyncService(Settings(models=root, workers=0, grpc_port=0), start_renderer=False)
    try:
        with running(service) as (url, grpc_target):
            yield FaceServers(service, url, grpc_target)
    finally:
        service.close()


@pytest.fixture(params=KINDS)
def client(request: pytest.FixtureRequest, servers: FaceServers) -> Iterator[Any]:
    c = new_client(request.param, servers.url, servers.grpc_target)
    try:
        yield c
    finally:
        c.close()


def offline(service: core.LipsyncService, target: str, frame_rate: float | None = None) -> core.Trajectory:
    """The service's own answer, in-process (no wire)."""
    specs = [core.PhoneSpec(p.phone, start=p.start, end=p.end) for p in PHONES]
    return service.trajectories(core.TrajectoryRequest(phones=specs, frame_rate=frame_rate, target=target))


def _close_to(got: Trajectories, want: core.Trajectory) -> None:
    assert got.parameters == list(want.parameters)
    # REST writes 5 decimals; gRPC sends doubles
    np.testing.assert_allclose(got.as_array(), want.frames, atol=1e-5 + 1e-12)


# --- target on the four clients -------------------------------------------------------------------------


def test_arkit_gives_the_52_blendshapes_in_0_1(client: Any, servers: FaceServers) -> None:
    t = client.trajectories(PHONES, target="arkit")
    assert t.target == "arkit" and t.names == list(ARKIT_NAMES) and len(t.names) == 52
    a = t.as_array()
    assert a.shape == (int(DURATION * t.frame_rate + 0.5), 52)  # half-up, as the service rounds
    assert a.min() >= 0.0 and a.max() <= 1.0
    # the toy clone's jaw moves a fraction of a mm (jawOpen = 1 is 25 mm of real opening)
    jaw = a[:, t.names.index("jawOpen")]
    assert jaw.max() > jaw.min(), "the jaw moves over /aa/"
    assert t.events == []
    _close_to(t, offline(servers.service, "arkit"))


def test_oculus_gives_15_visemes_summing_to_one(client: Any, servers: FaceServers) -> None:
    t = client.trajectories(PHONES, target="oculus")
    assert t.target == "oculus" and t.names == list(OCULUS_NAMES)
    o = t.as_array()
    assert o.shape[1] == 15 and o.min() >= 0.0 and o.max() <= 1.0
    np.testing.assert_allclose(o.sum(axis=1), 1.0, atol=1e-4)
    # the middle of /aa/'s *gestural* segment (the visemes follow PHMM's boundaries, not the acoustic ones)
    control = servers.service.clones["face"].control
    g = control.synthesize([Segment(p.phone, p.start, p.end) for p in PHONES], "phmm").gestures[2]
    assert g.phone == "aa"
    mid_aa = o[round(0.5 * (g.start + g.end) * t.frame_rate)]
    assert mid_aa[t.names.index("aa")] > 0.1
    assert mid_aa.sum() - mid_aa[t.names.index("aa")] - mid_aa[t.names.index("sil")] < 1e-6, "aa + rest only"
    _close_to(t, offline(servers.service, "oculus"))


def test_azure_gives_viseme_events(client: Any, servers: FaceServers) -> None:
    t = client.trajectories(PHONES, target="azure")
    assert t.target == "azure" and t.parameters == [] and all(row == [] for row in t.frames)
    assert t.events and all(isinstance(e, VisemeEvent) for e in t.events)
    assert all(0 <= e.viseme_id <= 21 for e in t.events)
    offsets = [e.offset for e in t.events]
    assert offsets == sorted(offsets) and 0.0 <= offsets[0] and offsets[-1] < DURATION
    for e in t.events:
        assert e.audio_offset_ticks == pytest.approx(e.offset * 1e7, abs=10)
    want = offline(servers.service, "azure").events
    assert [e.viseme_id for e in t.events] == [e.viseme_id for e in want]
    assert offsets == pytest.approx([e.offset for e in want], abs=1e-6)
    assert [e.audio_offset_ticks for e in t.events] == [e.audio_offset_ticks for e in want]
    assert {0, 21} <= {e.viseme_id for e in t.events}, "silence and the bilabials m/p/b"


@pytest.mark.parametrize("target", ["parameters", "arkit", "oculus"])
def test_frame_rate_60_gives_the_expected_frame_count(client: Any, servers: FaceServers, target: str) -> None:
    t = client.trajectories(PHONES, target=target, frame_rate=60.0)
    assert t.frame_rate == 60.0 and len(t.frames) == round(DURATION * 60.0) == 75
    assert t.times[-1] == pytest.approx(74 / 60.0)
    _close_to(t, offline(servers.service, target, 60.0))


def test_unknown_target_is_the_servers_problem(client: Any) -> None:
    with pytest.raises(ProblemError) as info:
        client.trajectories(PHONES, target="blender")
    assert info.value.status in (400, 422) and "target" in [e.field for e in info.value.errors]


def test_default_target_is_the_clones_parameters(client: Any, servers: FaceServers) -> None:
    t = client.trajectories(PHONES)
    assert t.target == "parameters" and t.parameters[0] == "jaw1"
    _close_to(t, offline(servers.service, "parameters"))


def test_results_save_with_their_names_and_events(tmp_path: Path, servers: FaceServers) -> None:
    with LipsyncClient(servers.url) as c:
        ark = c.trajectories(PHONES, target="arkit")
        az = c.trajectories(PHONES, target="azure")
    rows = ark.save(tmp_path / "a.csv").read_text().splitlines()
    assert rows[0].split(",") == ["time", *ARKIT_NAMES] and len(rows) == 1 + len(ark.frames)
    rows = az.save(tmp_path / "z.csv").read_text().splitlines()
    assert rows[0] == "viseme_id,offset,audio_offset_ticks" and len(rows) == 1 + len(az.events)
    assert [int(r.split(",")[0]) for r in rows[1:]] == [e.viseme_id for e in az.events]
    back = json.loads(az.save(tmp_path / "z.json").read_text())
    assert back["target"] == "azure" and Trajectories.from_json(back).events == az.events


@pytest.mark.parametrize("kind", ["rest", "rest-async"])
def test_trajectories_csv_names_the_targets_columns(kind: str, servers: FaceServers) -> None:
    c = new_client(kind, servers.url, servers.grpc_target)
    try:
        text = c.trajectories_csv(PHONES, target="oculus", frame_rate=60.0)
    finally:
        c.close()
    rows = text.splitlines()
    assert rows[0].split(",") == ["time", *OCULUS_NAMES] and len(rows) == 1 + 75
    values = np.array([[float(v) for v in r.split(",")[1:]] for r in rows[1:]])
    np.testing.assert_allclose(values.sum(axis=1), 1.0, atol=1e-4)


# --- gRPC streams --------------------------------------------------------------------------------------


def test_grpc_stream_trajectories_with_a_target(servers: FaceServers) -> None:
    with GrpcClient(servers.grpc_target) as c:
        chunks = list(c.stream_trajectories(PHONES, target="arkit", frame_rate=60.0, chunk_frames=20))
        whole = c.trajectories(PHONES, target="arkit", frame_rate=60.0)
        azure = list(c.stream_trajectories(PHONES, target="azure", chunk_frames=20))
        azure_whole = c.trajectories(PHONES, target="azure")
    assert [ch.first_frame for ch in chunks] == [0, 20, 40, 60]
    assert all(ch.target == "arkit" and ch.parameters == list(ARKIT_NAMES) for ch in chunks)
    assert [row for ch in chunks for row in ch.frames] == whole.frames
    # azure: every viseme event with the first chunk, the same as the unary call's
    assert azure_whole.events and azure[0].events == azure_whole.events
    assert not any(ch.events for ch in azure[1:]) and azure[-1].last
    assert all(ch.target == "azure" for ch in azure)


def _gated_phones(gate: threading.Event, released: list[bool]) -> Iterator[Phone]:
    """The first half of the phones, then wait (10 s at most) until the caller has seen frames:
    a stream that only answered after the last phone would time out here."""
    yield from PHONES[:5]
    released.append(gate.wait(10))
    yield from PHONES[5:]


def test_grpc_stream_utterance_yields_frames_while_phones_still_come(servers: FaceServers) -> None:
    gate, released = threading.Event(), list[bool]()
    chunks = []
    with GrpcClient(servers.grpc_target) as c:
        for ch in c.stream_utterance(_gated_phones(gate, released), target="oculus", frame_rate=60.0,
                                     lookahead_s=0.3):
            chunks.append(ch)
            if ch.frames:
                gate.set()
    assert released == [True], "frames arrived before the utterance was complete"
    assert chunks[-1].last and not any(ch.last for ch in chunks[:-1])
    assert all(ch.target == "oculus" and ch.parameters == list(OCULUS_NAMES) for ch in chunks)
    firsts = [ch.first_frame for ch in chunks if ch.frames]
    sizes = [len(ch.frames) for ch in chunks if ch.frames]
    assert firsts == [0, *np.cumsum(sizes)[:-1].tolist()], "contiguous frames"
    frames = np.array([row for ch in chunks for row in ch.frames])
    times = [t for ch in chunks for t in ch.times]
    assert frames.shape == (75, 15) and times == pytest.approx(np.arange(75) / 60.0)
    np.testing.assert_allclose(frames.sum(axis=1), 1.0, atol=1e-6)
    # the live result agrees with the offline one within the streaming tolerance (docs/avatars.md)
    assert np.abs(frames - offline(servers.service, "oculus", 60.0).frames).max() < 5e-2


def test_grpc_stream_utterance_azure_events_and_durations(servers: FaceServers) -> None:
    by_duration = [(p.phone, p.end - p.start) for p in PHONES]
    with GrpcClient(servers.grpc_target) as c:
        chunks = list(c.stream_utterance(iter(by_duration), target="azure"))
    events = [e for ch in chunks for e in ch.events]
    want = offline(servers.service, "azure").events
    assert events and all(0 <= e.viseme_id <= 21 for e in events)
    assert [e.viseme_id for e in events] == [e.viseme_id for e in want]
    assert [e.offset for e in events] == pytest.approx([e.offset for e in want], abs=1e-6)


def test_async_grpc_stream_utterance_takes_an_async_iterable(servers: FaceServers) -> None:
    async def go() -> tuple[list[Any], list[bool]]:
        gate, released = asyncio.Event(), []

        async def phones() -> AsyncIterator[Phone]:
            for p in PHONES[:5]:
                yield p
            try:
                await asyncio.wait_for(gate.wait(), 10)
                released.append(True)
            except asyncio.TimeoutError:  # (not the builtin before 3.11)
                released.append(False)
            for p in PHONES[5:]:
                yield p

        out = []
        async with AsyncGrpcClient(servers.grpc_target) as c:
            async for ch in c.stream_utterance(phones(), target="arkit", frame_rate=60.0):
                out.append(ch)
                if ch.frames:
                    gate.set()
        return out, released

    chunks, released = asyncio.run(go())
    assert released == [True] and chunks[-1].last
    frames = np.array([row for ch in chunks for row in ch.frames])
    assert frames.shape == (75, 52) and frames.min() >= 0.0 and frames.max() <= 1.0


@pytest.mark.parametrize("async_", [False, True])
def test_grpc_stream_utterance_faults_are_problems(servers: FaceServers, async_: bool) -> None:
    overlapping = [Phone("pau", 0.0, 0.3), Phone("m", 0.2, 0.4)]

    def run(target: str, phones: list[Phone]) -> list[Any]:
        if not async_:
            with GrpcClient(servers.grpc_target) as c:
                return list(c.stream_utterance(phones, target=target))

        async def live() -> AsyncIterator[Phone]:
            # as a TTS front end does: the next phone is not ready at once. (grpc.aio reports a
            # write racing the server's end of the call as INTERNAL, grpc/grpc#36066.)
            for p in phones:
                yield p
            await asyncio.sleep(1.0)

        async def go() -> list[Any]:
            async with AsyncGrpcClient(servers.grpc_target) as c:
                return [ch async for ch in c.stream_utterance(live(), target=target)]

        return asyncio.run(go())

    with pytest.raises(ProblemError) as info:
        run("nope", PHONES)
    assert info.value.status in (400, 422) and "target" in [e.field for e in info.value.errors]
    with pytest.raises(ProblemError) as info:
        run("parameters", overlapping)
    assert info.value.status in (400, 422) and info.value.errors, str(info.value)


class TtsCrashed(Exception):
    pass


@pytest.mark.parametrize("async_", [False, True])
@pytest.mark.parametrize("after", [0, 2])
def test_grpc_stream_utterance_raises_the_phones_own_exception(servers: FaceServers, async_: bool,
                                                               after: int) -> None:
    """A TTS generator that fails after ``after`` phones: the caller gets that very exception (not an
    UNKNOWN "Exception iterating requests!" problem, nor the aio call's CancelledError)."""
    crash = TtsCrashed("tts crashed")

    def phones() -> Iterator[Phone]:
        yield from PHONES[:after]
        raise crash

    async def aphones() -> AsyncIterator[Phone]:
        for p in PHONES[:after]:
            yield p
            await asyncio.sleep(0.05)
        raise crash

    async def go() -> list[Any]:
        async with AsyncGrpcClient(servers.grpc_target) as c:
            return [ch async for ch in c.stream_utterance(aphones(), target="oculus")]

    with pytest.raises(TtsCrashed) as info:
        if async_:
            asyncio.run(go())
        else:
            with GrpcClient(servers.grpc_target) as c:
                list(c.stream_utterance(phones(), target="oculus"))
    assert info.value is crash
    # a phone the client cannot read is the caller's fault too, raised as such
    with GrpcClient(servers.grpc_target) as c, pytest.raises(ValueError, match="phone tuple"):
        list(c.stream_utterance([PHONES[0], ("m",)]))
    # and the server still answers the next stream
    with GrpcClient(servers.grpc_target) as c:
        assert list(c.stream_utterance(iter(PHONES), target="oculus"))[-1].last


# --- the command line ----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["rest", "grpc"])
def test_cli_trajectories_target(kind: str, servers: FaceServers, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    from lipsync_client.cli import main

    phones = " ".join(f"{p.phone}:{p.end - p.start:.3f}" for p in PHONES)
    out = tmp_path / "a.csv"
    rc = main([*_where(kind, servers), "trajectories", "--phones", phones, "--target", "arkit",
               "--frame-rate", "60", "-o", str(out)])
    assert rc == 0, capsys.readouterr().err
    rows = out.read_text().splitlines()
    assert rows[0].split(",") == ["time", *ARKIT_NAMES] and len(rows) == 1 + 75
    assert main([*_where(kind, servers), "trajectories", "--phones", phones, "--target", "azure"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["target"] == "azure" and [e["viseme_id"] for e in got["events"]] == [
        e.viseme_id for e in offline(servers.service, "azure").events]


@pytest.mark.parametrize("kind", ["rest", "grpc"])
def test_cli_say_target(kind: str, servers: FaceServers, tmp_path: Path,
                        capsys: pytest.CaptureFixture[str]) -> None:
    from lipsync import tts
    from lipsync_client.cli import main

    video = str(tmp_path / "x.mp4")
    assert main([*_where(kind, servers), "say", "Hi.", "--target", "arkit", "-o", video]) == 2
    assert "--target" in capsys.readouterr().err
    if not any(tts.available().values()):
        pytest.skip("neither festival nor espeak-ng is installed")
    out = tmp_path / "hello.json"
    rc = main([*_where(kind, servers), "say", "Hello there.", "--target", "oculus", "-o", str(out)])
    assert rc == 0, capsys.readouterr().err
    got = json.loads(out.read_text())
    o = np.array(got["frames"])
    assert got["target"] == "oculus" and got["parameters"] == list(OCULUS_NAMES) and o.shape[0] > 20
    np.testing.assert_allclose(o.sum(axis=1), 1.0, atol=1e-4)
    out = tmp_path / "hello.csv"
    assert main([*_where(kind, servers), "say", "Hello there.", "--target", "azure", "-o", str(out)]) == 0
    rows = out.read_text().splitlines()
    assert rows[0] == "viseme_id,offset,audio_offset_ticks" and len(rows) > 3
    assert all(0 <= int(r.split(",")[0]) <= 21 for r in rows[1:])



def test_grpc_answers_without_a_target_read_as_parameters() -> None:
    """An answer names its target (an older server, which knew none, answers the clone's own
    parameters whatever was asked); a stream's later chunks take the first one's."""
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
    from lipsync_client.grpc_codec import _ChunkReader, _trajectories

    t = pb.Trajectory(speaker="s", system="phmm", frame_rate=50.0, parameters=["jaw1"], num_frames=1,
                      values=[0.5])
    assert _trajectories(t).target == "parameters"
    read = _ChunkReader()
    first = read(pb.TrajectoryChunk(speaker="s", system="phmm", frame_rate=60.0, parameters=["a"],
                                    target="arkit", num_frames=1, values=[0.1]))
    later = read(pb.TrajectoryChunk(first_frame=1, num_frames=1, values=[0.2], last=True))
    assert (first.target, later.target) == ("arkit", "arkit")
    assert later.parameters == ["a"] and later.frame_rate == 60.0
