"""REST API through FastAPI's TestClient over a real tiny clone (tests/service_support.py)."""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from lipsync.api.http import create_app
from lipsync.core import LipsyncService
from lipsync.settings import Settings
from service_support import BAD_INPUTS, BAD_RENDERS, HTK, PHONES, BadInput, segments, write_wav

PROBLEM = "application/problem+json"


@pytest.fixture(scope="module")
def client(service: LipsyncService) -> TestClient:
    return TestClient(create_app(service))


def assert_problem(r, status: int, field: str | None = None) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert {"type", "title", "status", "detail", "errors"} <= set(body)
    assert body["status"] == status
    assert "Traceback" not in r.text
    if field is not None:
        assert any(field in e["field"] for e in body["errors"]), body
    return body


def test_trajectories_json(client: TestClient, service: LipsyncService) -> None:
    r = client.post("/v1/trajectories", json={"phones": PHONES})
    assert r.status_code == 200, r.text
    body = r.json()
    clone = service.clones["tiny"]
    assert body["speaker"] == "tiny" and body["system"] == "phmm"
    assert body["parameters"] == clone.parameters
    assert body["frame_rate"] == clone.frame_rate and body["start"] == 0.0
    frames = np.array(body["frames"])
    assert frames.shape == (round(0.5 * clone.frame_rate), len(clone.parameters))
    direct = clone.control.synthesize(segments(PHONES), system="phmm").frames
    np.testing.assert_allclose(frames, direct, atol=1e-5)


def test_trajectories_frame_rate_and_systems(client: TestClient) -> None:
    r = client.post("/v1/trajectories", json={"phones": PHONES, "frame_rate": 100.0, "system": "hmm"})
    assert r.status_code == 200
    assert np.array(r.json()["frames"]).shape[0] == 50
    a = np.array(client.post("/v1/trajectories", json={"phones": PHONES, "system": "tda"}).json()["frames"])
    b = np.array(client.post("/v1/trajectories", json={"phones": PHONES, "system": "conc"}).json()["frames"])
    assert a.shape == b.shape and not np.allclose(a, b)


def test_trajectories_csv(client: TestClient) -> None:
    js = client.post("/v1/trajectories", json={"phones": PHONES}).json()
    r = client.post("/v1/trajectories", json={"phones": PHONES}, headers={"Accept": "text/csv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    lines = r.text.strip().splitlines()
    assert lines[0] == "time," + ",".join(js["parameters"])
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    np.testing.assert_allclose(rows[:, 1:], np.array(js["frames"]), atol=1e-5)
    np.testing.assert_allclose(rows[:, 0], np.arange(len(rows)) / js["frame_rate"], atol=1e-5)
    # the same numbers as the JSON to the digit: 5 decimals each (Python's repr wrote "-7e-05")
    first = lines[1].split(",")
    assert all(len(v.split(".")[1]) == 5 for v in first)
    assert json.loads("[" + ",".join(first[1:]) + "]") == js["frames"][0]
    assert_problem(
        client.post("/v1/trajectories", json={"phones": PHONES}, headers={"Accept": "image/png"}), 406
    )


def test_trajectories_csv_of_the_azure_target_lists_the_events(client: TestClient) -> None:
    js = client.post("/v1/trajectories", json={"phones": PHONES, "target": "azure"}).json()
    r = client.post("/v1/trajectories", json={"phones": PHONES, "target": "azure"},
                    headers={"Accept": "text/csv"})
    lines = r.text.strip().splitlines()
    assert lines[0] == "viseme_id,offset,audio_offset_ticks" and len(lines) == 1 + len(js["events"]) > 1
    for line, e in zip(lines[1:], js["events"], strict=True):
        vid, offset, ticks = line.split(",")
        assert (int(vid), int(ticks)) == (e["viseme_id"], e["audio_offset_ticks"])
        assert float(offset) == pytest.approx(e["offset"], abs=1e-6)


def test_durations_equal_timed(client: TestClient) -> None:
    durs = [{"phone": p["phone"], "duration": p["end"] - p["start"]} for p in PHONES]
    a = client.post("/v1/trajectories", json={"phones": PHONES}).json()["frames"]
    b = client.post("/v1/trajectories", json={"phones": durs}).json()["frames"]
    np.testing.assert_allclose(a, b, atol=1e-5)


LABELS = {
    "htk": HTK,
    "hts": "0 2200000 x^x-pau+dh=ah@1_1/A:0\n2200000 2570000 x^pau-dh+ah=pau@1_1/A:0\n"
    "2570000 3300000 pau^dh-ah+pau=x@1_1/A:0\n3300000 5000000 dh^ah-pau+x=x@1_1/A:0\n",
    "mbrola": "_ 220\nD 37\n@ 73\n_ 170\n",
    "festival": "#\n0.2200 100 pau\n0.2570 100 dh\n0.3300 100 ah\n0.5000 100 pau\n",
    "espeak": json.dumps(
        [
            {"phone": "_", "start": 0.0, "end": 0.22},
            {"phone": "D", "start": 0.22, "end": 0.257},
            {"phone": "@", "start": 0.257, "end": 0.33},
            {"phone": "_", "start": 0.33, "end": 0.5},
            {"phone": "_:", "start": 0.5, "end": 0.5},
        ]
    ),
    "textgrid": """File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 0.5
tiers? <exists>
size = 1
item []:
    item [1]:
        class = "IntervalTier"
        name = "phones"
        xmin = 0
        xmax = 0.5
        intervals: size = 4
        intervals [1]:
            xmin = 0
            xmax = 0.22
            text = ""
        intervals [2]:
            xmin = 0.22
            xmax = 0.257
            text = "DH"
        intervals [3]:
            xmin = 0.257
            xmax = 0.33
            text = "AH0"
        intervals [4]:
            xmin = 0.33
            xmax = 0.5
            text = ""
""",
}
CONTENT_TYPES = {
    "htk": "text/x-htk-label",
    "hts": "text/x-hts-label",
    "mbrola": "application/x-mbrola-pho",
    "festival": "text/x-festival-segs",
    "espeak": "application/x-espeak-events+json",
    "textgrid": "text/x-textgrid",
}


@pytest.mark.parametrize("fmt", sorted(LABELS))
def test_every_label_format(client: TestClient, fmt: str) -> None:
    expected = client.post("/v1/boundaries", json={"phones": PHONES}).json()
    r = client.post("/v1/boundaries", json={"labels": {"format": fmt, "text": LABELS[fmt]}})
    assert r.status_code == 200, r.text
    got = r.json()
    assert [p["phone"] for p in got["phones"]] == [p["phone"] for p in expected["phones"]]
    for a, b in zip(got["phones"], expected["phones"], strict=True):
        assert a["start"] == pytest.approx(b["start"], abs=2e-3) and a["end"] == pytest.approx(
            b["end"], abs=2e-3
        )
    raw = client.post(
        "/v1/boundaries", content=LABELS[fmt].encode(), headers={"content-type": CONTENT_TYPES[fmt]}
    )
    assert raw.status_code == 200 and raw.json() == got


def test_boundaries(client: TestClient, service: LipsyncService) -> None:
    r = client.post("/v1/boundaries", json={"phones": PHONES, "speaker": "tiny"})
    assert r.status_code == 200
    phones = r.json()["phones"]
    assert [p["phone"] for p in phones] == [p["phone"] for p in PHONES]
    syn = service.clones["tiny"].control.synthesize(segments(PHONES), system="phmm")
    for p, g in zip(phones, syn.gestures, strict=True):
        assert p["gesture_start"] == pytest.approx(g.start, abs=1e-6)
        assert p["lag"] == pytest.approx(p["gesture_start"] - p["start"], abs=1e-6)
    # PHMM predicts the lag the synthetic corpus was built with (positive: gestures after sounds)
    inner = [p["lag"] for p in phones[1:-1]]
    assert all(lag > 0 for lag in inner)


@pytest.mark.parametrize("case", BAD_INPUTS, ids=lambda c: c.id)
@pytest.mark.parametrize("endpoint", ["/v1/trajectories", "/v1/boundaries"])
def test_bad_inputs(client: TestClient, case: BadInput, endpoint: str) -> None:
    assert_problem(client.post(endpoint, json=case.body), case.status, case.field)


def test_unknown_phones_all_listed(client: TestClient) -> None:
    body = assert_problem(client.post("/v1/trajectories", json=BAD_INPUTS[0].body), 422)
    assert [e["field"] for e in body["errors"]] == ["phones/0", "phones/2"]


@pytest.mark.parametrize("case", BAD_RENDERS + BAD_INPUTS[:3], ids=lambda c: c.id)
def test_bad_renders(client: TestClient, case: BadInput) -> None:
    assert_problem(client.post("/v1/render", json=case.body), case.status, case.field)


def test_bad_multipart_audio(client: TestClient) -> None:
    r = client.post(
        "/v1/render",
        files={
            "request": (None, json.dumps({"phones": PHONES})),
            "audio": ("a.wav", b"RIFF....not a wave", "audio/wav"),
        },
    )
    body = assert_problem(r, 422, "audio")
    assert "audio.wav" not in body["detail"] and "()" not in body["errors"][0]["reason"]
    # the request part sent as a file, as `curl -F request=@req.json -F audio=@a.wav` does
    # (it was 400 "Too many files" with no errors)
    r = client.post(
        "/v1/render",
        files={
            "request": ("req.json", json.dumps({"phones": PHONES}).encode(), "application/json"),
            "audio": ("a.wav", b"hello", "audio/wav"),
        },
    )
    body = assert_problem(r, 422, "audio")
    assert "RIFF" in body["errors"][0]["reason"]  # the wave module's message was empty
    # the audio twice (a part and base64 in the request): refused, not one silently dropped
    r = client.post(
        "/v1/render",
        files={
            "request": (None, json.dumps({"phones": PHONES, "audio": base64.b64encode(b"x").decode()})),
            "audio": ("a.wav", b"RIFF....not a wave", "audio/wav"),
        },
    )
    assert_problem(r, 422, "audio")


def test_http_faults_name_what_is_wrong(client: TestClient) -> None:
    assert_problem(client.get("/v1/nowhere"), 404, "path")
    assert_problem(client.get("/v1/trajectories"), 405, "method")
    r = client.post("/v1/render", content=b"--x\r\nbroken", headers={"content-type": "multipart/form-data"})
    assert_problem(r, 400, "body")


def test_pydantic_errors_are_problems(client: TestClient) -> None:
    body = assert_problem(
        client.post("/v1/trajectories", json={"phones": [{"phone": "aa", "start": "x", "end": 1}]}), 422
    )
    assert body["errors"][0]["field"] == "phones/0/start"
    body = assert_problem(client.post("/v1/trajectories", json={"phones": PHONES, "system": "nope"}), 422,
                          "system")
    assert "phmm_iter1, " in body["errors"][0]["reason"]  # the systems the speaker lists
    assert_problem(client.post("/v1/trajectories", json={"phones": PHONES, "bogus": 1}), 422, "bogus")
    assert_problem(
        client.post("/v1/trajectories", content=b"{not json", headers={"content-type": "application/json"}),
        400,  # malformed, as openapi.yaml's 400 says; well-formed JSON with wrong fields is a 422
    )
    assert_problem(client.post("/v1/trajectories?frame_rate=abc", json={"phones": PHONES}), 422, "frame_rate")
    assert_problem(
        client.post("/v1/trajectories", json={"phones": PHONES, "labels": {"format": "htk", "text": HTK}}),
        422,
        "phones",
    )


def test_media_types_and_methods(client: TestClient) -> None:
    assert_problem(client.post("/v1/trajectories", content=b"x", headers={"content-type": "image/png"}), 415)
    assert_problem(client.get("/v1/trajectories"), 405)
    assert_problem(client.get("/v1/nothing-here"), 404)
    bad = client.post(
        "/v1/trajectories", content=b"zero 100 aa\n", headers={"content-type": "text/x-htk-label"}
    )
    body = assert_problem(bad, 400)
    assert body["errors"][0]["line"] == 1


def test_body_limit(service_models: Path) -> None:
    svc = LipsyncService(
        Settings(models=service_models, workers=0, max_body_bytes=2000), start_renderer=False
    )
    c = TestClient(create_app(svc))
    big = {"phones": [{"phone": "aa", "duration": 0.01}] * 200}
    assert_problem(c.post("/v1/trajectories", json=big), 413)
    # refused before routing, still counted under its endpoint (it was "other")
    assert 'endpoint="/v1/trajectories",protocol="http",status="413"' in c.get("/metrics").text

    def chunks():  # no Content-Length: the streamed body is counted
        for _ in range(10):
            yield b" " * 500

    assert_problem(
        c.post("/v1/trajectories", content=chunks(), headers={"content-type": "application/json"}), 413
    )
    # a chunked multipart render body too (its parser read all of it: 100 MB got a 422 about phones)
    boundary = "xyzzy"

    def multipart():
        yield (f"--{boundary}\r\ncontent-disposition: form-data; name=request\r\n\r\n{{}}\r\n"
               f"--{boundary}\r\ncontent-disposition: form-data; name=audio; filename=a.wav\r\n"
               "content-type: audio/wav\r\n\r\n").encode()
        for _ in range(20):
            yield b"\0" * 500
        yield f"\r\n--{boundary}--\r\n".encode()

    assert_problem(
        c.post("/v1/render", content=multipart(),
               headers={"content-type": f"multipart/form-data; boundary={boundary}"}), 413, "body"
    )


def test_speakers_health_metrics(client: TestClient, service: LipsyncService) -> None:
    r = client.get("/v1/speakers")
    assert r.status_code == 200 and r.json()["default"] == "tiny"
    s = client.get("/v1/speakers/tiny").json()
    assert (
        s["parameters"] and s["phone_set"] == "arpabet" and "phmm" in s["systems"] and s["frame_rate"] == 50.0
    )
    assert_problem(client.get("/v1/speakers/nobody"), 404)
    # one unit per parameter, from the manifest's {name: unit} (not the names themselves)
    units = service.clones["tiny"].meta["units"]
    assert s["units"] == [units[p] for p in s["parameters"]] and set(s["units"]) != set(s["parameters"])
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["ready"] is True
    client.post("/v1/trajectories", json={"phones": PHONES})
    text = client.get("/metrics").text
    assert 'lipsync_requests_total{endpoint="/v1/trajectories",protocol="http",status="200"}' in text
    assert "lipsync_request_seconds_bucket" in text and "lipsync_render_queue_length" in text
    assert "lipsync_frames_rendered_total" in text


def test_auth_and_cors(service_models: Path) -> None:
    svc = LipsyncService(
        Settings(models=service_models, workers=0, api_keys=["s3cret"], cors_origins=["https://app.example"]),
        start_renderer=False,
    )
    c = TestClient(create_app(svc))
    r = c.post("/v1/trajectories", json={"phones": PHONES})
    assert_problem(r, 401)
    assert r.headers["www-authenticate"] == "Bearer"
    assert_problem(
        c.post("/v1/trajectories", json={"phones": PHONES}, headers={"Authorization": "Bearer nope"}), 401
    )
    ok = c.post("/v1/trajectories", json={"phones": PHONES}, headers={"Authorization": "Bearer s3cret"})
    assert ok.status_code == 200
    assert c.get("/healthz").status_code == 200  # probes stay open
    pre = c.options(
        "/v1/trajectories", headers={"Origin": "https://app.example", "Access-Control-Request-Method": "POST"}
    )
    assert pre.headers.get("access-control-allow-origin") == "https://app.example"
    # a browser can read Retry-After and WWW-Authenticate of a refusal
    r = c.post("/v1/trajectories", json={"phones": PHONES}, headers={"Origin": "https://app.example"})
    exposed = {h.strip().lower() for h in r.headers.get("access-control-expose-headers", "").split(",")}
    assert {"retry-after", "www-authenticate", "content-disposition"} <= exposed


def test_auth_and_cors_off_by_default(client: TestClient) -> None:
    pre = client.options(
        "/v1/trajectories", headers={"Origin": "https://x.example", "Access-Control-Request-Method": "POST"}
    )
    assert "access-control-allow-origin" not in pre.headers
    assert (
        client.post(
            "/v1/trajectories", json={"phones": PHONES}, headers={"Authorization": "Bearer x"}
        ).status_code
        == 200
    )


def test_catch_all_hides_traceback(service: LipsyncService, monkeypatch: pytest.MonkeyPatch) -> None:
    c = TestClient(create_app(service), raise_server_exceptions=False)

    def boom(*a: object, **k: object) -> None:
        raise RuntimeError("secret internals")

    monkeypatch.setattr(service, "trajectories", boom)
    r = c.post("/v1/trajectories", json={"phones": PHONES})
    body = assert_problem(r, 500)
    assert "secret" not in r.text and body["title"] == "Internal error"


def test_render_without_renderer(client: TestClient) -> None:
    wav = base64.b64encode(write_wav(0.5)).decode()
    r = client.post("/v1/render", json={"phones": PHONES, "audio": wav})
    # no render workers: a fault of the configuration, not transient (no 503 for clients to retry)
    body = assert_problem(r, 501, "workers")
    assert body["type"].endswith("/disabled") and "Retry-After" not in r.headers


def test_every_listed_system_is_served(client: TestClient) -> None:
    """What GET /v1/speakers/{id} lists as systems, the POST endpoints take (they refused the phasing
    iterations and baselines it listed)."""
    systems = client.get("/v1/speakers/tiny").json()["systems"]
    assert {"phmm", "hmm", "conc", "tda"} <= set(systems) and len(systems) > 4
    for system in systems:
        r = client.post("/v1/trajectories", json={"phones": PHONES, "system": system})
        assert r.status_code == 200 and r.json()["system"] == system, (system, r.text)
        b = client.post("/v1/boundaries", json={"phones": PHONES, "system": system})
        assert b.status_code == 200, (system, b.text)


@pytest.mark.parametrize(
    ("path", "end", "frame_rate"),
    [
        ("/v1/trajectories", 0.001, None),  # no frame of the model: was 200 with "frames": []
        ("/v1/trajectories", 0.001, 1000.0),  # was one made-up frame of zeros
        ("/v1/trajectories", 0.3, 1.0),  # no output frame at 1 Hz: was 200 with "frames": []
        ("/v1/boundaries", 0.001, None),
        ("/v1/export", 0.3, 1.0),  # was a 500 (the exporter got no frame)
        ("/v1/export", 0.001, None),
    ],
)
def test_utterances_without_a_frame_are_refused(client: TestClient, path: str, end: float,
                                                 frame_rate: float | None) -> None:
    body: dict = {"phones": [{"phone": "ah", "start": 0.0, "end": end}]}
    if frame_rate is not None:
        body["frame_rate"] = frame_rate
    problem = assert_problem(client.post(path, json=body), 422, "phones")
    assert "too short" in problem["detail"]
    # the same through the per-segment path (labels)
    labels = {"labels": {"format": "mbrola", "text": f"ah {end * 1000:g}\n"}}
    if frame_rate is not None:
        labels["frame_rate"] = frame_rate
    assert_problem(client.post(path, json=labels), 422, "labels")


def test_large_answers_are_encoded_off_the_loop(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    """Past handlers.INLINE_VALUES the answer is encoded in a worker thread: the same bytes."""
    import lipsync.api.http.handlers as handlers
    from lipsync.api.http import create_app

    inline = client.post("/v1/trajectories", json={"phones": PHONES, "frame_rate": 60.0})
    inline_csv = client.post("/v1/trajectories", json={"phones": PHONES, "frame_rate": 60.0},
                             headers={"Accept": "text/csv"})
    encoded_in: list[str] = []
    real = handlers.trajectory_json

    def spy(t):  # type: ignore[no-untyped-def]
        import threading

        encoded_in.append(threading.current_thread().name)
        return real(t)

    monkeypatch.setattr(handlers, "INLINE_VALUES", 0)
    monkeypatch.setattr(handlers, "trajectory_json", spy)
    app_client = TestClient(create_app(client.app.state.service))
    off = app_client.post("/v1/trajectories", json={"phones": PHONES, "frame_rate": 60.0})
    off_csv = app_client.post("/v1/trajectories", json={"phones": PHONES, "frame_rate": 60.0},
                              headers={"Accept": "text/csv"})
    assert off.content == inline.content and off_csv.content == inline_csv.content
    assert encoded_in and encoded_in[0].startswith("lipsync-large")  # the lane of large requests


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"phones": PHONES, "frame_rate": True}, "frame_rate"),  # was 1 Hz (and no frames)
        ({"phones": [{"phone": "ah", "start": False, "end": True}]}, "phones/0/start"),
        ({"phones": PHONES, "frame_rate": "60"}, "frame_rate"),
        ({"phones": PHONES, "speaker": ""}, "speaker"),  # was the default speaker
        ({"phones": PHONES, "phone_set": ""}, "phone_set"),
    ],
)
def test_json_types_are_strict(client: TestClient, body: dict, field: str) -> None:
    assert_problem(client.post("/v1/trajectories", json=body), 422, field)


def test_render_numbers_are_strict_in_json_and_converted_in_the_query(client: TestClient) -> None:
    assert_problem(client.post("/v1/render", json={"phones": PHONES, "size": "512"}), 422, "size")
    htk = {"content-type": "text/x-htk-label"}
    text = "0 2200000 pau\n2200000 5000000 ah\n5000000 7000000 pau\n"
    assert_problem(client.post("/v1/trajectories?frame_rate=fast", content=text, headers=htk), 422,
                   "frame_rate")
    r = client.post("/v1/trajectories?frame_rate=100", content=text, headers=htk)
    assert r.status_code == 200 and r.json()["frame_rate"] == 100.0


def test_label_text_encodings(client: TestClient) -> None:
    htk = "0 2200000 pau\n2200000 5000000 ah\n5000000 7000000 pau\n"
    plain = client.post("/v1/trajectories", content=htk, headers={"content-type": "text/x-htk-label"})
    assert plain.status_code == 200
    for body, ctype in (
        (htk.encode("utf-16"), "text/x-htk-label"),  # BOM-marked UTF-16, as Praat writes TextGrids
        (htk.encode("latin-1"), "text/x-htk-label; charset=latin-1"),
    ):
        r = client.post("/v1/trajectories", content=body, headers={"content-type": ctype})
        assert r.status_code == 200 and r.content == plain.content, (ctype, r.text)
    # a BOM inside the JSON string (it was a 400 from the parser)
    r = client.post("/v1/trajectories", json={"labels": {"format": "htk", "text": "\ufeff" + htk}})
    assert r.status_code == 200 and r.json()["frames"] == plain.json()["frames"]
    assert_problem(client.post("/v1/trajectories", content=htk.encode(),
                               headers={"content-type": "text/x-htk-label; charset=klingon"}), 422,
                   "content-type")
    # a codec that raises UnicodeError, not UnicodeDecodeError (it was a 500)
    r = client.post("/v1/trajectories", content=b"999999999",
                    headers={"content-type": "text/x-htk-label; charset=punycode"})
    assert r.status_code < 500 and r.headers["content-type"].startswith("application/problem+json")


def test_a_body_that_is_no_json_is_a_400(client: TestClient) -> None:
    r = client.post("/v1/trajectories", content=b'{"phones": [', headers={"content-type": "application/json"})
    assert assert_problem(r, 400, "body")["title"] == "Bad request"
    # well-formed JSON with a wrong field stays a 422
    assert_problem(client.post("/v1/trajectories", json={"phones": "none"}), 422, "phones")


def test_unknown_phones_in_labels_are_named_by_line(client: TestClient) -> None:
    """Unknown symbols of a label text are addressed as its parser addresses faults: the line (the
    JSON item for espeak, zero-length items counted), not the index among the kept segments."""
    htk = ".\n\n0 2200000 pau\n2200000 4400000 xx\n4400000 6000000 ah\n"
    body = assert_problem(client.post("/v1/trajectories", content=htk,
                                      headers={"content-type": "text/x-htk-label"}), 422, "labels")
    assert [(e["field"], e.get("line")) for e in body["errors"]] == [("labels", 4)]
    events = json.dumps([{"phone": "_", "start": 0.0, "end": 0.0}, {"phone": "@", "start": 0.0, "end": 0.2},
                         {"phone": "{{", "start": 0.2, "end": 0.4}])  # no IPA reading
    r = client.post("/v1/trajectories", json={"labels": {"format": "espeak", "text": events}})
    body = assert_problem(r, 422, "labels")
    assert [e["field"] for e in body["errors"]] == ["labels/2"]


def test_every_kind_of_fault_is_listed_at_once(client: TestClient) -> None:
    body = {"phones": [{"phone": "xx", "start": 0.0, "end": 0.3}, {"phone": "ah", "start": 0.5, "end": 0.4}]}
    problem = assert_problem(client.post("/v1/trajectories", json=body), 422)
    assert {e["field"] for e in problem["errors"]} == {"phones/0", "phones/1/end"}  # unknown, end < start
    problem = assert_problem(client.post("/v1/render", json={"phones": PHONES, "size": 255, "fps": 24}), 422)
    assert {"size", "fps"} <= {e["field"] for e in problem["errors"]}
    body = {"phones": [{"phone": "xx", "start": 0.0, "end": 0.3}], "size": 255}
    problem = assert_problem(client.post("/v1/render", json=body), 422)
    assert {"size", "phones/0"} <= {e["field"] for e in problem["errors"]}


def test_text_limit_is_derived_from_the_phones_limit_and_leaves_media_their_own(service_models: Path) -> None:
    s = Settings(models=service_models, workers=0, max_phones=100)
    assert s.text_limit == 512 * 100 + 64 * 1024 < s.max_body_bytes
    assert Settings(models=service_models, max_text_bytes=10**9).text_limit == s.max_body_bytes
    svc = LipsyncService(Settings(models=service_models, workers=0, max_text_bytes=4096),
                         start_renderer=False)
    c = TestClient(create_app(svc))
    over = {"phones": [{"phone": "aa", "duration": 0.01}] * 200}  # ~6 kB: under the body limit
    problem = assert_problem(c.post("/v1/trajectories", json=over), 413)
    assert "4096" in problem["errors"][0]["reason"]
    labels = "".join(f"{i} {i + 1} aa\n" for i in range(0, 4000, 1))
    assert_problem(c.post("/v1/boundaries", content=labels.encode(),
                          headers={"content-type": "text/x-htk-label"}), 413)
    ok = c.post("/v1/trajectories", json={"phones": [{"phone": "aa", "duration": 0.1}] * 3})
    assert ok.status_code == 200
    # a render's audio may be far larger than the text limit; its JSON part may not
    boundary = "xyzzy"
    big_request = json.dumps({"phones": [{"phone": "aa", "duration": 0.01}] * 200})
    body = (f"--{boundary}\r\ncontent-disposition: form-data; name=request\r\n\r\n{big_request}\r\n"
            f"--{boundary}--\r\n").encode()
    assert_problem(c.post("/v1/render", content=body,
                          headers={"content-type": f"multipart/form-data; boundary={boundary}"}), 413,
                   "request")
    wav = b"RIFF" + b"\0" * 20_000
    body = (f"--{boundary}\r\ncontent-disposition: form-data; name=request\r\n\r\n"
            '{"phones": [{"phone": "aa", "duration": 0.5}]}\r\n'
            f"--{boundary}\r\ncontent-disposition: form-data; name=audio; filename=a.wav\r\n"
            "content-type: audio/wav\r\n\r\n").encode() + wav + f"\r\n--{boundary}--\r\n".encode()
    multipart = {"content-type": f"multipart/form-data; boundary={boundary}"}
    r = c.post("/v1/render", content=body, headers=multipart)
    assert r.status_code != 413, r.text  # refused for what the audio is (or no renderer), not its size
