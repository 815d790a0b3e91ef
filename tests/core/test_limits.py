"""The pieces of issue 19's limits on their own, in process: the cost budget and deadlines
(:mod:`lipsync.core.budget`), bounded JSON, the WAV reader, the viseme activation against its
all-pieces definition, and the error cap shared by both protocols."""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from concurrent.futures import Future
from typing import Any

import numpy as np
import pytest
from hostile_support import wav_bytes
from lipsync import boundedjson
from lipsync.core import budget
from lipsync.errors import DeadlineExceeded, FieldError, InvalidInput, LabelParseError, Overloaded
from lipsync.render.wav import read_header
from lipsync.rigs.visemes import OCULUS_NAMES, viseme_activation
from lipsync.segments import Segment

# --- cost and deadlines ---------------------------------------------------------------------------


def test_the_cost_is_checked_before_work(service: Any) -> None:
    from lipsync.core import PhoneSpec, TrajectoryRequest
    from service_support import PHONES

    specs = [PhoneSpec(x["phone"], start=x["start"], end=x["end"]) for x in PHONES]
    p = service.prepare(TrajectoryRequest(phones=specs, frame_rate=1000.0, target="oculus"))
    frames = math.ceil(p.duration * 1000.0) + 1
    model = (math.ceil(p.duration * p.clone.frame_rate) + 1) * len(p.clone.parameters)
    assert budget.request_cost(p) == model + frames * 15 + len(p.phones)
    budget.check_cost(p, budget.request_cost(p))  # at the limit: admitted
    with pytest.raises(InvalidInput) as err:
        budget.check_cost(p, budget.request_cost(p) - 1)
    assert "LIPSYNC_MAX_REQUEST_COST" in err.value.errors[0].reason


def test_label_lines_beyond_what_max_phones_needs_are_refused() -> None:
    budget.check_label_lines("a\n" * (8 * 10 + 1000), 10)
    with pytest.raises(InvalidInput):
        budget.check_label_lines("a\n" * (8 * 10 + 1001), 10)


def test_a_job_past_its_deadline_stops_at_its_next_checkpoint() -> None:
    stages: list[int] = []

    def job() -> None:
        for i in range(100):
            budget.checkpoint()
            stages.append(i)
            time.sleep(0.01)

    t0 = time.monotonic()
    with pytest.raises(DeadlineExceeded):
        budget.run_until(time.monotonic() + 0.1, job)
    assert 3 <= len(stages) < 50 and time.monotonic() - t0 < 1.0
    budget.checkpoint()  # no deadline outside run_until
    with budget.deadline_in(0.0):
        time.sleep(0.001)
        with pytest.raises(DeadlineExceeded):
            budget.checkpoint()


def test_a_lane_refuses_beyond_its_threads_and_queue() -> None:
    lane = budget.Lane("test", threads=1, queue=1, retry_after=3.0)
    gate = threading.Event()
    futures: list[Future[bool]] = [lane.submit(None, gate.wait, 5) for _ in range(2)]
    with pytest.raises(Overloaded) as err:
        lane.submit(None, gate.wait, 5)
    assert err.value.retry_after == 3.0 and lane.admitted == 2
    gate.set()
    assert all(f.result(5) for f in futures)
    time.sleep(0.05)
    assert lane.admitted == 0 and lane.submit(None, lambda: 1).result(5) == 1
    lane.shutdown()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread priority is Linux's")
def test_a_lane_with_nice_runs_below_the_callers_priority() -> None:
    base = os.getpriority(os.PRIO_PROCESS, 0)
    lane = budget.Lane("test", threads=1, queue=0, retry_after=1.0, nice=5)
    theirs = lane.submit(None, lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id())).result(5)
    assert theirs == min(base + 5, 19) and os.getpriority(os.PRIO_PROCESS, 0) == base  # ours unchanged
    lane.shutdown()


def test_slots_are_given_back_once() -> None:
    slots = budget.Slots("streams", 1, "LIPSYNC_X", 1.0)
    s = slots.take()
    with pytest.raises(Overloaded) as err:
        slots.take("StreamUtterance")
    assert err.value.errors[0].field == "StreamUtterance" and "LIPSYNC_X" in err.value.errors[0].reason
    s.release()
    s.release()
    assert slots.held == 0
    slots.take().release()


# --- bounded JSON -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    [
        b"[" * 5000 + b"]" * 5000,
        b"[" * 65 + b"]" * 65,
        b"[1" + b"0" * 5000 + b"]",
        b"[NaN]",
        b"\xff",
        b"{",
        b'{"a": [1, {"b": ' + b"[" * 70 + b"]" * 70 + b"}]}",
    ],
)
def test_bounded_json_refuses_with_a_reason(text: bytes) -> None:
    with pytest.raises(boundedjson.JsonFault) as err:
        boundedjson.loads(text)
    assert err.value.reason


def test_bounded_json_reads_ordinary_documents() -> None:
    doc = {"phones": [{"phone": "aa", "start": 0, "end": 12345678901234567890}], "x": [[[]]]}
    import json

    assert boundedjson.loads(json.dumps(doc)) == doc
    assert boundedjson.loads(b"[" * 64 + b"]" * 64) is not None


def test_espeak_labels_too_deep_are_a_parse_error() -> None:
    from lipsync.labels import espeak

    with pytest.raises(LabelParseError):
        espeak.parse_lines("[" * 5000 + "]" * 5000)


# --- WAV ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("tag", "bits", "ext"),
    [
        (1, 16, False),
        (1, 24, False),
        (1, 32, False),
        (1, 8, False),
        (3, 32, False),
        (3, 64, False),
        (1, 16, True),
        (3, 32, True),
    ],
)
def test_wav_formats_accepted(tag: int, bits: int, ext: bool) -> None:
    h = read_header(wav_bytes(tag, bits, 16000 * bits // 8, ext=ext))
    assert (h.frames, h.rate, h.channels, h.bits) == (16000, 16000, 1, bits)


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (wav_bytes(6, 8, 100), "A-law"),
        (wav_bytes(7, 8, 100), "mu-law"),
        (wav_bytes(2, 4, 100), "ADPCM"),
        (wav_bytes(6, 8, 100, ext=True), "sub-format A-law"),
        (wav_bytes(1, 12, 96), "12-bit"),
        (wav_bytes(1, 16, 320, declared=32000), "declares 32000 bytes"),
        (wav_bytes(3, 32, 64, declared=0xFFFFFFFF), "unknown"),
        (wav_bytes(1, 16, 3), "whole"),
        (b"RIFF\0\0\0\0WAVEjunk", "no data chunk"),
        (b"ID3\0", "no RIFF"),
    ],
)
def test_wav_refused_by_name(data: bytes, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        read_header(data)


# --- visemes in O(frames + phones) ---------------------------------------------------------------


def _reference(t: np.ndarray, segs: list[Segment], crossfade: float = 0.06) -> np.ndarray:
    """The definition: every piece's product of soft steps at every time (O(frames x phones))."""
    from lipsync.phones import info

    starts, ends, vis, prev = [], [], [], -math.inf
    for s in segs:
        if s.start > prev + 1e-9:
            starts.append(prev), ends.append(s.start), vis.append(0)
        starts.append(s.start), ends.append(s.end), vis.append(OCULUS_NAMES.index(info(s.phone).oculus))
        prev = s.end
    starts.append(prev), ends.append(math.inf), vis.append(0)
    st, en = np.array(starts), np.array(ends)
    dur = en - st

    def step(at: float, half: float) -> np.ndarray:
        if half <= 0:
            return (t >= at).astype(float)
        return 0.5 - 0.5 * np.cos(np.pi * np.clip((t - (at - half)) / (2 * half), 0, 1))

    out = np.zeros((len(t), 15))
    for k in range(len(st)):
        rise = step(st[k], min(crossfade / 2, dur[k - 1] / 2, dur[k] / 2)) if k else 1.0
        fall = 1 - step(en[k], min(crossfade / 2, dur[k] / 2, dur[k + 1] / 2)) if k < len(st) - 1 else 1.0
        out[:, vis[k]] += rise * fall
    return out


def test_viseme_activation_equals_its_definition() -> None:
    rng = np.random.default_rng(3)
    segs, t = [], 0.02
    for i in range(300):
        t += rng.uniform(0, 0.03) if rng.random() < 0.2 else 0.0
        d = rng.uniform(0.004, 0.15)
        segs.append(Segment(("p", "aa", "m", "iy", "s", "f", "uw")[i % 7], t, t + d))
        t += d
    times = np.arange(0, t + 0.2, 0.002)
    assert np.array_equal(viseme_activation(times, segs), _reference(times, segs))


# --- the error cap ----------------------------------------------------------------------------------


def test_rest_and_grpc_answer_the_same_capped_problem() -> None:
    from lipsync.api.caps import PROBLEM_BYTES, wire_problem
    from lipsync.api.http.problems import problem_response

    exc = LabelParseError("many", [FieldError("labels", "x" * 50, i) for i in range(100_000)])
    body = problem_response(exc).body
    import json

    assert len(body) <= PROBLEM_BYTES and json.loads(body) == wire_problem(exc)
    assert json.loads(body)["errors"][-1]["reason"].endswith("more fault(s) left out")
    # only the faults that can fit are converted; the count of those left out stays exact
    for n in (3, 150, 100_000):
        many = LabelParseError("many", [FieldError("labels", f"bad {i}", i) for i in range(n)])
        doc = wire_problem(many)
        shown = [e for e in doc["errors"] if e["field"] != "errors"]
        left = [e for e in doc["errors"] if e["field"] == "errors"]
        assert shown == [e.as_dict() for e in many.errors[: len(shown)]]
        assert len(shown) + (int(left[0]["reason"].split()[0]) if left else 0) == n
        assert len(json.dumps(doc)) <= PROBLEM_BYTES


def test_an_unwritable_temp_dir_fails_the_pool_with_its_cause(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch, service: Any
) -> None:
    import tempfile

    from lipsync.core.metrics import Metrics
    from lipsync.core.pool import RenderPool, _Frames, storage_fault
    from lipsync.errors import InsufficientStorage

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "gone"))
    assert storage_fault() is not None and "gone" in str(storage_fault())
    pool = RenderPool({}, 1, 1, Metrics(), {}, 1.0)
    restarted: list[bool] = []
    monkeypatch.setattr(pool, "restart", lambda: restarted.append(True))
    try:
        pool.start()
        assert pool.state == "failed" and pool.error and "not writable" in pool.error
        with pytest.raises(InsufficientStorage) as err:
            pool.submit("tiny", _Frames(np.zeros((3, 2)), 50.0), 256, 25, None)
        assert err.value.status == 507
        pool._tick()  # still unwritable: no restart
        assert not restarted
        monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
        pool._tick()  # writable again: started once
        assert restarted == [True] and pool.storage_error is None
    finally:
        pool.close(wait=False)
