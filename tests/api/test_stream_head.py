"""The live stream's head rotation (REST JSON lines and gRPC ``StreamUtterance``) against the offline
ARKit response's ``head`` for the same utterance and seed, over a clone with control + shape + rigs
(fixtures ``face_service``, ``face_client``: tests/conftest.py).

Why the tolerances. Both sides evaluate :func:`lipsync.idle.idle_track` at the same frame times
``i / rate`` with the same seeded draws (a longer track starts with the shorter one), so the doubles
are the same: gRPC, which carries doubles, is compared to 1e-12. REST writes 5 decimals on both
routes, so its values may differ by one unit in the last place written (1e-5) where the offline
formatter and the stream's rounding break a tie differently."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from lipsync.core import LipsyncService
from lipsync.idle import idle_track

PHONES = [
    {"phone": "pau", "start": 0.0, "end": 0.25},
    {"phone": "m", "start": 0.25, "end": 0.33},
    {"phone": "aa", "start": 0.33, "end": 0.5},
    {"phone": "p", "start": 0.5, "end": 0.58},
    {"phone": "iy", "start": 0.58, "end": 0.72},
    {"phone": "pau", "start": 0.72, "end": 1.2},
]
RATE, SEED = 60.0, 7


@pytest.fixture(scope="module")
def stub(face_service: LipsyncService) -> Iterator[Any]:
    import grpc
    from lipsync.api.grpc import GrpcServer
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

    server = GrpcServer(face_service, "127.0.0.1", 0).start()
    with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
        yield pb_grpc.LipsyncStub(ch)
    server.stop(1)


def _rest_stream(client: Any, **options: Any) -> list[dict[str, Any]]:
    """The ``frames`` messages of a JSON-lines stream of PHONES sent one by one."""
    body = json.dumps({"frame_rate": RATE, **options}) + "\n"
    body += "".join(json.dumps(p) + "\n" for p in PHONES) + '{"end": true}\n'
    r = client.post("/v1/trajectories/stream", content=body, headers={"content-type": "application/x-ndjson"})
    assert r.status_code == 200, r.text
    msgs = [json.loads(x) for x in r.text.splitlines() if x.strip()]
    assert msgs[-1]["type"] == "frames" and msgs[-1]["final"], msgs[-1]
    return [m for m in msgs if m["type"] == "frames"]


def _rest_offline(client: Any, **kw: Any) -> dict[str, Any]:
    r = client.post("/v1/trajectories", json={"phones": PHONES, "frame_rate": RATE, **kw})
    assert r.status_code == 200, r.text
    return r.json()


def test_rest_stream_head_equals_the_offline_head(face_client: Any) -> None:
    off = _rest_offline(face_client, target="arkit", seed=SEED)
    want = np.array(off["head"])
    msgs = _rest_stream(face_client, target="arkit", seed=SEED)
    assert len(msgs) > 2  # the head arrives chunk by chunk, not only at the end
    for m in msgs:
        assert np.array(m["head"]).reshape(-1, 3).shape == (len(m["frames"]), 3)
    got = np.concatenate([np.array(m["head"]).reshape(-1, 3) for m in msgs])
    assert got.shape == want.shape == (len(off["frames"]), 3) and np.abs(want).max() > 1e-3
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    # radians (yaw, pitch, roll), as lipsync.idle draws them for this seed
    np.testing.assert_allclose(got, idle_track(len(got) / RATE, RATE, SEED, n_frames=len(got)).head,
                               atol=1e-5, rtol=0)
    unseeded = _rest_stream(face_client, target="arkit")
    other = np.concatenate([np.array(m["head"]).reshape(-1, 3) for m in unseeded])
    assert np.abs(other - got).max() > 1e-3  # the seed is the stream's, not a constant


def test_rest_stream_without_idle_or_arkit_has_no_head(face_client: Any) -> None:
    assert all("head" not in m for m in _rest_stream(face_client, target="arkit", idle=False, seed=SEED))
    assert all("head" not in m for m in _rest_stream(face_client, target="oculus", seed=SEED))


@pytest.mark.parametrize("options, field", [({"seed": -1}, "seed"), ({"seed": 2**31}, "seed"),
                                             ({"seed": True}, "seed"), ({"idle": "yes"}, "idle")])
def test_rest_stream_refuses_a_bad_seed_or_idle(face_client: Any, options: dict[str, Any],
                                                field: str) -> None:
    body = json.dumps({"target": "arkit", **options}) + "\n"
    r = face_client.post("/v1/trajectories/stream", content=body,
                         headers={"content-type": "application/x-ndjson"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == field, r.text


def test_grpc_stream_head_equals_the_offline_head(stub: Any) -> None:
    import grpc
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb

    utt = pb.Utterance(phones=pb.PhoneList(phones=[pb.Phone(**p) for p in PHONES]), frame_rate=RATE)
    off = stub.Trajectories(pb.TrajectoryRequest(utterance=utt, target="arkit", seed=SEED))
    want = np.array(off.head).reshape(-1, 3)

    def stream(**options: Any) -> list[Any]:
        def requests() -> Iterator[Any]:
            yield pb.StreamUtteranceRequest(options=pb.StreamOptions(frame_rate=RATE, **options))
            for p in PHONES:
                yield pb.StreamUtteranceRequest(phones=[pb.Phone(**p)])
            yield pb.StreamUtteranceRequest(end=True)

        return list(stub.StreamUtterance(requests()))

    chunks = stream(target="arkit", seed=SEED)
    assert all(len(c.head) == 3 * c.num_frames for c in chunks)
    got = np.concatenate([np.array(c.head).reshape(-1, 3) for c in chunks])
    assert got.shape == want.shape == (off.num_frames, 3) and np.abs(want).max() > 1e-3
    np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
    assert sum(len(c.head) for c in chunks[:-1]) > 0
    assert all(len(c.head) == 0 for c in stream(target="arkit", idle=False, seed=SEED))
    assert all(len(c.head) == 0 for c in stream(target="parameters", seed=SEED))
    with pytest.raises(grpc.RpcError) as info:
        stream(target="arkit", seed=2**31)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
