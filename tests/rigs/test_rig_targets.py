"""The rigs in physical units on the default clone (models/jd3) and the ``mouth`` / ``landmarks``
targets: REST (JSON, CSV), gRPC, the live stream, and each landmark a vertex of the mesh that
``/v1/export`` animates. Properties, not numbers: they must hold on any clone of the service
(issue 14's "Done when"), on sentences of this file's own (written by hand, and timed by Festival
where it is installed)."""

from __future__ import annotations

import csv
import io
import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from lipsync.core import LipsyncService
from lipsync.rigs import ARKIT_NAMES, OCULUS_NAMES
from lipsync.rigs.landmarks import COLUMNS as LANDMARK_COLUMNS
from lipsync.segments import Segment, from_durations
from lipsync.settings import Settings

MODELS = Path(__file__).resolve().parents[2] / "models"
FPS = 60.0

#: Hand-timed running speech: "we moved five boats" / "she knew the old man" (seconds per phone).
BY_HAND = [
    [("pau", 0.3), ("w", 0.06), ("iy", 0.09), ("m", 0.07), ("uw", 0.14), ("v", 0.06), ("d", 0.05),
     ("f", 0.09), ("ay", 0.16), ("v", 0.06), ("b", 0.07), ("ow", 0.15), ("t", 0.07), ("s", 0.1),
     ("pau", 0.3)],
    [("pau", 0.3), ("sh", 0.1), ("iy", 0.1), ("n", 0.06), ("uw", 0.12), ("dh", 0.04), ("ah", 0.05),
     ("ow", 0.16), ("l", 0.06), ("d", 0.05), ("m", 0.08), ("ae", 0.16), ("n", 0.09), ("pau", 0.3)],
    [("pau", 0.3), ("p", 0.08), ("aa", 0.16), ("p", 0.08), ("ah", 0.08), ("f", 0.09), ("ao", 0.14),
     ("t", 0.06), ("w", 0.07), ("uh", 0.1), ("d", 0.08), ("pau", 0.3)],
]
TEXTS = ["The old man moved two blue boats before the storm.",
         "Please leave five of the good apples by the window.",
         "We thought about the fine view from the small room."]

pytestmark = pytest.mark.skipif(not (MODELS / "jd3" / "manifest.json").is_file(),
                                reason="models/jd3 is not in this checkout")


@pytest.fixture(scope="module")
def service() -> Iterator[LipsyncService]:
    svc = LipsyncService(Settings(models=MODELS, workers=0), start_renderer=False)
    yield svc
    svc.close()


@pytest.fixture(scope="module")
def client(service: LipsyncService) -> Any:
    from fastapi.testclient import TestClient
    from lipsync.api.http import create_app

    with TestClient(create_app(service)) as c:
        yield c


@pytest.fixture(scope="module")
def sentences(tmp_path_factory: pytest.TempPathFactory) -> list[list[Segment]]:
    out = [from_durations(u) for u in BY_HAND]
    if shutil.which("festival"):
        from lipsync.tts import festival_batch

        out += [s.segments for s in festival_batch(TEXTS, tmp_path_factory.mktemp("festival"))]
    return out


def _post(client: Any, segs: list[Segment], target: str, **kw: Any) -> dict[str, Any]:
    phones = [{"phone": s.phone, "start": s.start, "end": s.end} for s in segs]
    r = client.post("/v1/trajectories", json={"phones": phones, "target": target, "frame_rate": FPS, **kw})
    assert r.status_code == 200, r.text
    return r.json()  # type: ignore[no-any-return]


def _col(out: dict[str, Any], name: str) -> np.ndarray:
    return np.array(out["frames"])[:, out["parameters"].index(name)]


def _at(out: dict[str, Any], name: str, t: float) -> float:
    col = _col(out, name)
    return float(col[min(int(round(t * FPS)), len(col) - 1)])


def test_mouth_and_arkit_properties(client: Any, sentences: list[list[Segment]]) -> None:
    """mouthClose <= jawOpen in every frame; mouthPress only where the lips touch; jawOpen is the
    jaw opening over 25 mm; the open vowels open the jaw more than the bilabials."""
    open_v, bil = [], []
    for segs in sentences:
        mouth = _post(client, segs, "mouth")
        ark = _post(client, segs, "arkit")
        assert mouth["parameters"] == ["lip_aperture", "mouth_width", "lip_protrusion", "jaw_opening"]
        jaw, close = _col(ark, "jawOpen"), _col(ark, "mouthClose")
        assert np.all(close <= jaw)
        press = np.maximum(_col(ark, "mouthPressLeft"), _col(ark, "mouthPressRight"))
        assert np.all(_col(mouth, "lip_aperture")[press > 0] <= 0.5)
        np.testing.assert_allclose(jaw, np.clip(_col(mouth, "jaw_opening") / 25.0, 0, 1), atol=1e-4)
        width = _col(mouth, "mouth_width")
        assert np.all((width > 20) & (width < 90)), "a human-sized mouth, in mm"
        for s in segs:
            mid = 0.5 * (s.start + s.end)
            if s.phone in ("aa", "ae", "ao"):
                open_v.append((_at(mouth, "lip_aperture", mid), _at(ark, "jawOpen", mid)))
            if s.phone in ("p", "b", "m"):
                bil.append((_at(mouth, "lip_aperture", mid), _at(ark, "jawOpen", mid)))
    ov, bl = np.array(open_v), np.array(bil)
    assert ov[:, 0].mean() > bl[:, 0].mean() + 2.0 and ov[:, 1].mean() > bl[:, 1].mean()


def test_rounding_spreading_and_labiodentals(client: Any, sentences: list[list[Segment]]) -> None:
    """/uw ow w/ pucker more (and protrude more) than /iy/; /iy/ stretches more than /uw/; /f v/ roll
    the lower lip in more than the other consonants."""
    acc: dict[str, list[float]] = {k: [] for k in ("pk_round", "pk_iy", "st_round", "st_iy", "pr_round",
                                                   "pr_iy", "roll_fv", "roll_other")}
    for segs in sentences:
        mouth = _post(client, segs, "mouth")
        ark = _post(client, segs, "arkit")
        for s in segs:
            mid = 0.5 * (s.start + s.end)
            key = "round" if s.phone in ("uw", "ow", "w") else "iy" if s.phone == "iy" else None
            if key:
                acc[f"pk_{key}"].append(_at(ark, "mouthPucker", mid))
                acc[f"st_{key}"].append(_at(ark, "mouthStretchLeft", mid))
                acc[f"pr_{key}"].append(_at(mouth, "lip_protrusion", mid))
            if s.phone in ("f", "v"):
                acc["roll_fv"].append(_at(ark, "mouthRollLower", mid))
            elif s.phone not in ("pau",):
                acc["roll_other"].append(_at(ark, "mouthRollLower", mid))
    m = {k: float(np.mean(v)) for k, v in acc.items()}
    assert m["pk_round"] > m["pk_iy"] + 0.1 and m["pr_round"] > m["pr_iy"]
    assert m["st_iy"] > m["st_round"]
    assert m["roll_fv"] > m["roll_other"] + 0.2


def test_dominant_oculus_viseme(client: Any, sentences: list[list[Segment]]) -> None:
    """At each phone's (acoustic) midpoint the phone's own Oculus viseme has the highest weight for
    at least 90 % of the tokens, rounded vowels included; Azure's active event likewise."""
    from lipsync.phones import info

    right = n = az_right = 0
    rounded = rounded_right = 0
    for segs in sentences:
        ocu = _post(client, segs, "oculus")
        frames = np.array(ocu["frames"])
        events = _post(client, segs, "azure")["events"]
        for s in segs:
            mid = 0.5 * (s.start + s.end)
            dom = OCULUS_NAMES[int(np.argmax(frames[min(int(round(mid * FPS)), len(frames) - 1)]))]
            good = dom == info(s.phone).oculus
            right += good
            n += 1
            if s.phone in ("uw", "ow", "uh", "w"):
                rounded += 1
                rounded_right += good
            active = [e["viseme_id"] for e in events if e["offset"] <= mid]
            az_right += (active[-1] if active else 0) == info(s.phone).azure
    assert right / n >= 0.9 and az_right / n >= 0.9
    assert rounded_right / rounded >= 0.8


def test_landmarks_are_vertices_of_the_exported_mesh(client: Any) -> None:
    import pygltflib

    segs = from_durations(BY_HAND[0])
    lm = _post(client, segs, "landmarks")
    assert lm["parameters"] == LANDMARK_COLUMNS and lm["target"] == "landmarks"
    pts = np.array(lm["frames"]).reshape(len(lm["frames"]), -1, 3)
    phones = [{"phone": s.phone, "start": s.start, "end": s.end} for s in segs]
    r = client.post("/v1/export?format=gltf", json={"phones": phones, "frame_rate": FPS})
    assert r.status_code == 200
    gltf = pygltflib.GLTF2.load_from_bytes(r.content)
    prim = gltf.meshes[0].primitives[0]

    def read(index: int) -> np.ndarray:
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        width = {"SCALAR": 1, "VEC3": 3}[acc.type]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        arr = np.frombuffer(gltf.binary_blob(), dtype=np.float32, count=acc.count * width, offset=start)
        return arr.reshape(acc.count, width).astype(np.float64)

    base = read(prim.attributes.POSITION)
    targets = np.stack([read(t["POSITION"] if isinstance(t, dict) else t.POSITION)
                        for t in prim.targets])  # (2K, V, 3)
    weights = read(gltf.animations[0].samplers[0].output).reshape(len(pts), len(targets))
    meshes = 1000.0 * (base[None] + np.einsum("tk,kvd->tvd", weights, targets))  # mm
    # each landmark is one vertex of the exported mesh at that frame
    d = np.linalg.norm(meshes[:, :, None, :] - pts[:, None, :, :], axis=3)  # (T, V, N)
    assert d.min(axis=1).max() < 0.01
    idx = d[0].argmin(axis=0)
    assert len(set(idx.tolist())) == pts.shape[1]
    np.testing.assert_allclose(meshes[:, idx], pts, atol=0.01)
    names = lm["parameters"][::3]
    nose, chin = names.index("nose_tip.x"), names.index("chin.x")
    assert np.all(pts[:, nose, 1] > pts[:, chin, 1] + 30)  # the nose is well above the chin


def test_new_targets_as_csv_over_grpc_and_live(client: Any, service: LipsyncService) -> None:
    segs = from_durations(BY_HAND[1])
    phones = [{"phone": s.phone, "start": s.start, "end": s.end} for s in segs]
    js = _post(client, segs, "mouth")
    r = client.post("/v1/trajectories", json={"phones": phones, "target": "mouth", "frame_rate": FPS},
                    headers={"accept": "text/csv"})
    assert r.status_code == 200
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0][1:] == js["parameters"] or rows[0][-4:] == js["parameters"]
    got = np.array([[float(x) for x in row[-4:]] for row in rows[1:]])
    np.testing.assert_allclose(got, np.array(js["frames"]), atol=1e-3)
    r = client.post("/v1/trajectories", json={"phones": phones, "target": "landmarks"},
                    headers={"accept": "text/csv"})
    assert "chin.x" in r.text.splitlines()[0] and "nose_tip.z" in r.text.splitlines()[0]

    import grpc
    from lipsync.api.grpc import GrpcServer
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

    server = GrpcServer(service, "127.0.0.1", 0).start()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
            stub = pb_grpc.LipsyncStub(ch)
            u = pb.Utterance(phones=pb.PhoneList(phones=[pb.Phone(**p) for p in phones]), frame_rate=FPS)
            t = stub.Trajectories(pb.TrajectoryRequest(utterance=u, target="mouth"))
            assert list(t.parameters) == js["parameters"] and t.target == "mouth"
            np.testing.assert_allclose(np.array(t.values).reshape(t.num_frames, 4), np.array(js["frames"]),
                                       atol=1e-3)
            lm = stub.Trajectories(pb.TrajectoryRequest(utterance=u, target="landmarks"))
            assert list(lm.parameters) == LANDMARK_COLUMNS
    finally:
        server.stop(1)

    # the live stream (JSON lines): the same frames as offline, chunk by chunk
    body = json.dumps({"target": "mouth", "frame_rate": FPS, "lookahead_s": 0.3}) + "\n"
    body += "".join(json.dumps(p) + "\n" for p in phones) + '{"end": true}\n'
    r = client.post("/v1/trajectories/stream", content=body, headers={"content-type": "application/x-ndjson"})
    msgs = [json.loads(x) for x in r.text.splitlines() if x.strip()]
    assert msgs[0]["names"] == js["parameters"]
    live = np.concatenate([np.array(m["frames"]).reshape(-1, 4) for m in msgs if m["type"] == "frames"])
    assert live.shape == np.array(js["frames"]).shape
    assert np.abs(live - np.array(js["frames"])).max() < 0.1  # mm: the stream's MLPG window


def test_arkit_nonzero_shapes_are_the_mouths() -> None:
    """Shapes the rigs drive are the lips' and the jaw's; eyes, brows, cheeks, nose, tongue stay 0
    (the service's idle behaviour may add blinks and gaze on top)."""
    from lipsync.rigs.calibration import arkit_weights
    from lipsync.rigs.geometry import Articulation

    rng = np.random.default_rng(0)
    a = Articulation(**{k: rng.uniform(-5, 15, 50) for k in Articulation.__dataclass_fields__})
    w = arkit_weights(a, 48.0, ARKIT_NAMES)
    for name in ARKIT_NAMES:
        if name.startswith(("eye", "brow", "cheek", "nose", "tongue")):
            assert np.all(w[:, ARKIT_NAMES.index(name)] == 0), name
    assert np.all(w[:, ARKIT_NAMES.index("mouthClose")] <= w[:, ARKIT_NAMES.index("jawOpen")])
