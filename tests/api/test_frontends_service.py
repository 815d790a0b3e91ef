"""Every TTS front end, every language, through the service (issue 17): espeak-ng phoneme events of
a sentence in each of 39 languages, mnemonics and IPA, generated here with the installed espeak-ng,
give 200 over REST with trajectories of the right length; French /y/ comes out rounded and
protruded like /uw/ on the shipped clone; language, approximate, auto and warnings on REST, gRPC and
the live stream."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from espeak_sentences import SENTENCES
from fastapi.testclient import TestClient
from lipsync import tts
from lipsync.api.http import create_app
from lipsync.core import LipsyncService

HAVE_ESPEAK = tts.available()["espeak"]


@pytest.fixture(scope="module")
def client(service: LipsyncService) -> TestClient:
    return TestClient(create_app(service))


def test_the_sentences_cover_the_families() -> None:
    families = Counter(f for f, _ in SENTENCES.values())
    assert len(SENTENCES) >= 30
    for f in ("Romance", "Germanic", "Slavic", "Uralic", "Turkic", "Semitic", "Indo-Iranian", "Sino-Tibetan",
              "Japanese", "Korean", "Austronesian", "Bantu"):
        assert families[f] >= 1, f


def _events(voice: str, text: str, ipa: bool) -> tuple[str, float]:
    """espeak-ng's phoneme events of ``text`` as the espeak label format, and their end (s)."""
    sp = tts.espeak(text, voice=voice, ipa=ipa)
    items = [{"phone": s.phone, "start": round(s.start, 4), "end": round(s.end, 4)} for s in sp.raw]
    return json.dumps(items, ensure_ascii=False), items[-1]["end"]


@pytest.mark.skipif(not HAVE_ESPEAK, reason="espeak-ng not installed")
@pytest.mark.parametrize("ipa", [False, True], ids=["mnemonics", "ipa"])
def test_espeak_events_of_every_language_give_trajectories(client: TestClient, ipa: bool) -> None:
    failures = []
    approximated = 0
    for voice, (_family, text) in SENTENCES.items():
        labels, end = _events(voice, text, ipa)
        body = {"labels": {"format": "espeak", "text": labels}, "language": voice,
                "phone_set": "ipa" if ipa else "espeak"}
        r = client.post("/v1/trajectories", json=body)
        if r.status_code != 200:
            failures.append((voice, r.status_code, r.text[:300]))
            continue
        doc = r.json()
        assert len(doc["frames"]) == math.floor(end * doc["frame_rate"] + 0.5), voice
        approximated += len(doc.get("warnings", []))
    assert not failures, failures
    assert approximated > 0  # non-English symbols were mapped by features, and said so


@pytest.mark.skipif(not HAVE_ESPEAK, reason="espeak-ng not installed")
def test_auto_detects_espeak_ipa(client: TestClient) -> None:
    labels, _ = _events("fr", SENTENCES["fr"][1], ipa=True)
    r = client.post("/v1/trajectories", json={"labels": {"format": "espeak", "text": labels},
                                              "phone_set": "auto", "language": "fr"})
    assert r.status_code == 200, r.text
    w = r.json()["warnings"]
    assert any(x["symbol"] == "y" and x["phones"] == ["uw"] for x in w)
    assert all(x["field"].startswith("labels/") for x in w)  # JSON items, as espeak faults are


def test_warnings_name_the_label_line_and_approximate_false_refuses(client: TestClient) -> None:
    htk = "0 2000000 pau\n2000000 4000000 b\n4000000 6000000 y\n6000000 8000000 pau\n"
    r = client.post("/v1/trajectories?phone_set=ipa&language=fr", content=htk,
                    headers={"content-type": "text/x-htk-label"})
    assert r.status_code == 200, r.text
    assert [(w["field"], w["line"], w["phones"]) for w in r.json()["warnings"]] == [("labels", 3, ["uw"])]
    r = client.post("/v1/trajectories?phone_set=ipa&language=fr&approximate=false", content=htk,
                    headers={"content-type": "text/x-htk-label"})
    assert r.status_code == 422
    assert [(e["field"], e.get("line")) for e in r.json()["errors"]] == [("labels", 3)]
    r = client.post("/v1/boundaries", json={"phones": [{"phone": "ø", "start": 0, "end": 0.3}],
                                            "phone_set": "ipa"})
    assert r.status_code == 200 and r.json()["warnings"][0]["field"] == "phones/0"
    r = client.post("/v1/trajectories", json={"phones": [{"phone": "a", "start": 0, "end": 0.3}],
                                              "phone_set": "ipa", "language": "not a tag"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "language"
    r = client.post("/v1/trajectories", json={"phones": [{"phone": "D", "start": 0, "end": 0.1},
                                                         {"phone": "aa", "start": 0.1, "end": 0.3}],
                                              "phone_set": "auto"})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "phone_set"


def test_timit_festival_label_with_the_default_set(client: TestClient) -> None:
    htk = ("0 2000000 h#\n2000000 2500000 dcl\n2500000 3000000 d\n3000000 4000000 ax\n4000000 4500000 epi\n"
           "4500000 5500000 dx\n5500000 7000000 axr\n7000000 9000000 h#\n")
    r = client.post("/v1/boundaries", content=htk, headers={"content-type": "text/x-htk-label"})
    assert r.status_code == 200, r.text
    got = [(p["phone"], round(p["start"], 3), round(p["end"], 3)) for p in r.json()["phones"]]
    assert got == [("pau", 0.0, 0.2), ("d", 0.2, 0.3), ("ah", 0.3, 0.45), ("d", 0.45, 0.55),
                   ("er", 0.55, 0.7), ("pau", 0.7, 0.9)]
    assert "warnings" not in r.json()


def test_grpc_carries_language_and_warnings(service: LipsyncService) -> None:
    import grpc
    from lipsync.api.grpc import GrpcServer
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2 as pb
    from lipsync.api.proto.lipsync.v1 import lipsync_pb2_grpc as pb_grpc

    server = GrpcServer(service, "127.0.0.1", 0).start()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
            stub = pb_grpc.LipsyncStub(ch)
            u = pb.Utterance(phone_set="espeak", language="fr",
                             phones=pb.PhoneList(phones=[pb.Phone(phone="b", start=0.0, end=0.2),
                                                         pb.Phone(phone="y", start=0.2, end=0.4),
                                                         pb.Phone(phone="r", start=0.4, end=0.6)]))
            t = stub.Trajectories(pb.TrajectoryRequest(utterance=u))
            assert [(w.field, list(w.phones)) for w in t.warnings] == [("phones/1", ["uw"]),
                                                                         ("phones/2", ["hh"])]
            u.approximate = False
            with pytest.raises(grpc.RpcError) as e:
                stub.Boundaries(pb.BoundaryRequest(utterance=u))
            assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "phones/1" in e.value.details() + \
                str(e.value.trailing_metadata())
            opts = pb.StreamOptions(phone_set="ipa", language="fr")
            chunks = list(stub.StreamUtterance(iter([pb.StreamUtteranceRequest(
                options=opts, phones=[pb.Phone(phone="b", start=0.0, end=0.2),
                                      pb.Phone(phone="ø", start=0.2, end=0.4)], end=True)])))
            assert [w.field for c in chunks for w in c.warnings] == ["phones/1"]
    finally:
        server.stop(1)


def test_live_stream_reads_the_language(service: LipsyncService) -> None:
    from lipsync.core import PhoneSpec
    from lipsync.streaming import StreamOptions

    live = service.open_stream(StreamOptions(phone_set="auto", language="fr"))
    # auto is decided on the first batch ("b y" alone would read as ARPAbet /b j/)
    c1 = live.feed([PhoneSpec("b", 0.0, 0.2), PhoneSpec("ɔ̃", 0.2, 0.4)])
    c2 = live.feed([PhoneSpec("ʁ", 0.4, 0.6), PhoneSpec("y", 0.6, 0.8)])
    live.finish()
    assert [w.field for w in c1.warnings] == ["phones/1"]
    assert [(w.field, w.phones) for w in c2.warnings] == [("phones/2", ("hh",)), ("phones/3", ("uw",))]


@pytest.fixture(scope="module")
def jd3_client() -> Any:
    import lipsync
    from lipsync.settings import Settings

    models = Path(lipsync.__file__).resolve().parents[2] / "models"
    if not (models / "jd3" / "manifest.json").is_file():
        pytest.skip("models/jd3 is not in this checkout")
    svc = LipsyncService(Settings(models=models, workers=0), start_renderer=False)
    yield TestClient(create_app(svc))
    svc.close()


def test_french_y_is_rounded_and_protruded_like_uw(jd3_client: TestClient) -> None:
    """lips1 of jd3 is protrusion with rounding (docs/clone.md): /y/ between two /b/ must reach /u/'s
    protrusion (within 30 %) and stay well above /i/'s; the nasal vowels follow their oral vowels."""

    def lips1(vowel: str) -> float:
        phones = [{"phone": "_", "start": 0.0, "end": 0.3}, {"phone": "b", "start": 0.3, "end": 0.38},
                  {"phone": vowel, "start": 0.38, "end": 0.58}, {"phone": "b", "start": 0.58, "end": 0.66},
                  {"phone": "_", "start": 0.66, "end": 0.9}]
        r = jd3_client.post("/v1/trajectories", json={"phones": phones, "phone_set": "ipa", "language": "fr"})
        assert r.status_code == 200, r.text
        doc = r.json()
        k = doc["parameters"].index("lips1")
        return float(doc["frames"][round(0.48 * doc["frame_rate"])][k])

    y, u, i = lips1("y"), lips1("u"), lips1("i")
    assert abs(y - u) <= 0.3 * abs(u)
    assert y - i > 0.5 * (u - i) and u > i
    for nasal, oral in (("ɔ̃", "ɔ"), ("ɛ̃", "ɛ"), ("ɑ̃", "ɑ")):
        assert lips1(nasal) == pytest.approx(lips1(oral), abs=1e-4)


def test_client_models_send_the_options_and_read_the_warnings(client: TestClient) -> None:
    from lipsync_client.models import Trajectories, utterance_body

    body = utterance_body([("b", 0.0, 0.2), ("y", 0.2, 0.4)], phone_set="ipa", language="fr",
                          approximate=True)
    assert body["language"] == "fr" and body["approximate"] is True
    t = Trajectories.from_json(client.post("/v1/trajectories", json=body).json())
    assert [(w.field, w.phones, w.ipa) for w in t.warnings] == [("phones/1", ["uw"], "y")]
    assert "language" not in utterance_body([("b", 0.0, 0.2)])  # unset: the server's default


def test_cli_synthesize_reads_the_language(tmp_path: Path) -> None:
    import lipsync
    from lipsync.cli import app
    from typer.testing import CliRunner

    model = Path(lipsync.__file__).resolve().parents[2] / "models" / "jd3"
    if not (model / "manifest.json").is_file():
        pytest.skip("models/jd3 is not in this checkout")
    lab = tmp_path / "bu.lab"
    lab.write_text("0 2000000 _\n2000000 3000000 b\n3000000 5000000 y\n5000000 7000000 _\n", encoding="utf-8")
    out = tmp_path / "bu.csv"
    runner = CliRunner()
    args = ["synthesize", "--model", str(model), str(lab), "--phone-set", "ipa", "--language", "fr",
            "-o", str(out), "--gestures", str(tmp_path / "g.lab")]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "approximated as uw" in r.output
    assert len(out.read_text().splitlines()) == 1 + 35  # header + 0.7 s at 50 Hz
    r = runner.invoke(app, [*args, "--no-approximate"])
    assert r.exit_code == 2 and "'y'" in r.output  # bad input (lipsync.cli._common)


def test_auto_reads_english_espeak_mnemonics(client: TestClient) -> None:
    # "h @ l oU" reads alike as espeak-ng mnemonics and X-SAMPA (espeak, the format's own set, is
    # preferred); ARPAbet cannot read "@"
    events = json.dumps([{"phone": p, "start": 0.1 * i, "end": 0.1 * (i + 1)}
                         for i, p in enumerate(["_", "h", "@", "l", "oU", "_"])])
    body = {"labels": {"format": "espeak", "text": events}, "phone_set": "auto"}
    r = client.post("/v1/boundaries", json=body)
    assert r.status_code == 200, r.text
    assert [p["phone"] for p in r.json()["phones"]] == ["pau", "hh", "ah", "l", "ow", "pau"]
