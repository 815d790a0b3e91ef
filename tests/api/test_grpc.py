"""gRPC API on port 0 with a real channel, over the same tiny clone as the REST tests."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from lipsync.api.grpc import PROBLEM_KEY, SERVICE_NAME, GrpcServer
from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc
from lipsync.core import LipsyncService
from lipsync.errors import STATUS_TABLE
from lipsync.settings import Settings
from service_support import BAD_INPUTS, BAD_RENDERS, HTK, PHONES, BadInput, segments


@pytest.fixture(scope="module")
def channel(service: LipsyncService) -> Iterator[grpc.Channel]:
    server = GrpcServer(service, "127.0.0.1", 0).start()
    ch = grpc.insecure_channel(f"127.0.0.1:{server.port}")
    yield ch
    ch.close()
    server.stop(1)


@pytest.fixture(scope="module")
def stub(channel: grpc.Channel) -> pb_grpc.LipsyncStub:
    return pb_grpc.LipsyncStub(channel)


def utterance(body: dict) -> pb.Utterance:
    """The JSON request body of the REST API as an Utterance message."""
    u = pb.Utterance(
        speaker=body.get("speaker", ""),
        system=body.get("system", ""),
        phone_set=body.get("phone_set", ""),
    )
    if "frame_rate" in body:  # optional: unset is the clone's rate, 0 is refused
        u.frame_rate = body["frame_rate"]
    if "labels" in body:
        u.labels.CopyFrom(pb.Labels(**body["labels"]))
    else:
        u.phones.CopyFrom(pb.PhoneList(phones=[pb.Phone(**p) for p in body["phones"]]))
    return u


def code_of(call) -> tuple[grpc.StatusCode, dict]:
    with pytest.raises(grpc.RpcError) as info:
        call()
    err = info.value
    meta = dict(err.trailing_metadata() or ())
    return err.code(), json.loads(meta[PROBLEM_KEY])


def test_trajectories(stub: pb_grpc.LipsyncStub, service: LipsyncService) -> None:
    r = stub.Trajectories(pb.TrajectoryRequest(utterance=utterance({"phones": PHONES})))
    clone = service.clones["tiny"]
    assert r.speaker == "tiny" and list(r.parameters) == clone.parameters
    frames = np.array(r.values).reshape(r.num_frames, len(r.parameters))
    direct = clone.control.synthesize(segments(PHONES), system="phmm").frames
    np.testing.assert_allclose(frames, direct, atol=1e-9)


def test_stream_trajectories(stub: pb_grpc.LipsyncStub) -> None:
    whole = stub.Trajectories(pb.TrajectoryRequest(utterance=utterance({"phones": PHONES})))
    chunks = list(
        stub.StreamTrajectories(pb.TrajectoryRequest(utterance=utterance({"phones": PHONES}), chunk_frames=7))
    )
    assert len(chunks) == -(-whole.num_frames // 7)
    assert chunks[0].speaker == "tiny" and list(chunks[0].parameters) == list(whole.parameters)
    assert [c.first_frame for c in chunks] == list(range(0, whole.num_frames, 7))
    assert chunks[-1].last and not any(c.last for c in chunks[:-1])
    np.testing.assert_allclose(np.concatenate([c.values for c in chunks]), whole.values)


def test_boundaries_and_labels(stub: pb_grpc.LipsyncStub) -> None:
    a = stub.Boundaries(pb.BoundaryRequest(utterance=utterance({"phones": PHONES})))
    b = stub.Boundaries(pb.BoundaryRequest(utterance=utterance({"labels": {"format": "htk", "text": HTK}})))
    assert [p.phone for p in a.phones] == [p["phone"] for p in PHONES]
    assert [(p.phone, p.gesture_start) for p in a.phones] == [(p.phone, p.gesture_start) for p in b.phones]
    durs = [{"phone": p["phone"], "duration": p["end"] - p["start"]} for p in PHONES]
    c = stub.Boundaries(pb.BoundaryRequest(utterance=utterance({"phones": durs})))
    np.testing.assert_allclose(
        [p.gesture_end for p in c.phones], [p.gesture_end for p in a.phones], atol=1e-9
    )


def test_speakers(stub: pb_grpc.LipsyncStub) -> None:
    r = stub.ListSpeakers(pb.ListSpeakersRequest())
    assert r.default_speaker == "tiny" and [s.id for s in r.speakers] == ["tiny"]
    assert stub.GetSpeaker(pb.GetSpeakerRequest(id="tiny")).frame_rate == 50.0
    code, problem = code_of(lambda: stub.GetSpeaker(pb.GetSpeakerRequest(id="nobody")))
    assert code == grpc.StatusCode.NOT_FOUND and problem["status"] == 404


@pytest.mark.parametrize("case", BAD_INPUTS, ids=lambda c: c.id)
def test_bad_inputs(stub: pb_grpc.LipsyncStub, case: BadInput) -> None:
    req = pb.TrajectoryRequest(utterance=utterance(case.body))
    for call in (
        lambda: stub.Trajectories(req),
        lambda: list(stub.StreamTrajectories(req)),
        lambda: stub.Boundaries(pb.BoundaryRequest(utterance=req.utterance)),
    ):
        code, problem = code_of(call)
        assert code.name == case.grpc_code and problem["status"] == case.status
        assert any(case.field in e["field"] for e in problem["errors"]), problem


@pytest.mark.parametrize("case", [c for c in BAD_RENDERS if "audio" not in c.body], ids=lambda c: c.id)
def test_bad_renders(stub: pb_grpc.LipsyncStub, case: BadInput) -> None:
    req = pb.RenderRequest(
        utterance=utterance(case.body), size=case.body.get("size", 0), fps=case.body.get("fps", 0)
    )
    for call in (lambda: stub.Render(req), lambda: list(stub.StreamRender(req))):
        code, problem = code_of(call)
        assert code.name == case.grpc_code and any(case.field in e["field"] for e in problem["errors"])


def test_bad_audio(stub: pb_grpc.LipsyncStub) -> None:
    req = pb.RenderRequest(utterance=utterance({"phones": PHONES}), audio_wav=b"RIFF not a wav")
    code, problem = code_of(lambda: stub.Render(req))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and problem["type"].endswith("bad-audio")


def test_codes_follow_status_table(stub: pb_grpc.LipsyncStub) -> None:
    code, problem = code_of(
        lambda: stub.Trajectories(
            pb.TrajectoryRequest(utterance=utterance({"speaker": "nobody", "phones": PHONES}))
        )
    )
    assert STATUS_TABLE["NotFound"] == (problem["status"], code.name)


def test_size_limit_and_auth(service_models: Path) -> None:
    svc = LipsyncService(
        Settings(models=service_models, workers=0, max_body_bytes=500, api_keys=["k1"]), start_renderer=False
    )
    server = GrpcServer(svc, "127.0.0.1", 0).start()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
            stub = pb_grpc.LipsyncStub(ch)
            small = pb.TrajectoryRequest(utterance=utterance({"phones": PHONES}))
            code, _ = code_of(lambda: stub.Trajectories(small))
            assert code == grpc.StatusCode.UNAUTHENTICATED
            code, _ = code_of(
                lambda: list(stub.StreamTrajectories(small, metadata=[("authorization", "Bearer no")]))
            )
            assert code == grpc.StatusCode.UNAUTHENTICATED
            auth = [("authorization", "Bearer k1")]
            assert stub.Trajectories(small, metadata=auth).num_frames == 25
            big = pb.TrajectoryRequest(
                utterance=utterance({"phones": [{"phone": "aa", "duration": 0.01}] * 100})
            )
            code, problem = code_of(lambda: stub.Trajectories(big, metadata=auth))
            assert code.name == STATUS_TABLE["PayloadTooLarge"][1] and problem["status"] == 413
            assert str(svc.settings.text_limit) in problem["errors"][0]["reason"]
            # health stays open without a token
            h = health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest(service=""))
            assert h.status == health_pb2.HealthCheckResponse.SERVING
    finally:
        server.stop(1)
        svc.close()


def test_health_and_reflection(channel: grpc.Channel) -> None:
    import time

    health = health_pb2_grpc.HealthStub(channel)
    deadline = time.monotonic() + 30
    status = None
    while time.monotonic() < deadline:
        status = health.Check(health_pb2.HealthCheckRequest(service=SERVICE_NAME)).status
        if status == health_pb2.HealthCheckResponse.SERVING:
            break
        time.sleep(0.1)
    assert status == health_pb2.HealthCheckResponse.SERVING
    refl = reflection_pb2_grpc.ServerReflectionStub(channel)
    resp = next(refl.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")])))
    names = {s.name for s in resp.list_services_response.service}
    assert {SERVICE_NAME, "grpc.health.v1.Health"} <= names


def test_proto_descriptors_match_the_proto() -> None:
    """The committed generated code means what the .proto says: the same messages, fields and
    services, whatever protoc version generated it."""
    from google.protobuf import descriptor_pb2
    from lipsync.api import gen_proto

    committed = descriptor_pb2.FileDescriptorProto()
    pb.DESCRIPTOR.CopyToProto(committed)
    compiled = gen_proto.descriptor_set()
    assert gen_proto.without_json_names(committed) == compiled, (
        "lipsync.proto changed but its generated code did not: run `python -m lipsync.api.gen_proto` "
        "(with the grpcio-tools of constraints.txt) and commit the result"
    )


def test_proto_is_regenerated(tmp_path: Path) -> None:
    """The committed generated code is byte for byte what `python -m lipsync.api.gen_proto` writes with
    the grpcio-tools version that generated it (the one pinned in constraints.txt)."""
    import re

    from lipsync.api import gen_proto

    src = gen_proto.PROTO.parent
    grpc_code = (src / "lipsync_pb2_grpc.py").read_text()
    generated_by = re.search(r"^GRPC_GENERATED_VERSION = '([^']+)'", grpc_code, re.M)
    assert generated_by, "lipsync_pb2_grpc.py names no GRPC_GENERATED_VERSION"
    installed = gen_proto.tools_version()
    if installed != generated_by.group(1):
        pytest.skip(f"the code was generated by grpcio-tools {generated_by.group(1)}, {installed} is "
                    "installed: install constraints.txt, or regenerate and commit after a lock update")
    gen_proto.generate(tmp_path)
    for name in gen_proto.GENERATED:
        assert (tmp_path / "lipsync" / "v1" / name).read_text() == (src / name).read_text(), (
            f"{name} differs from a fresh generation: run `python -m lipsync.api.gen_proto` and commit"
        )
