"""The core service object and its helpers, without any wire."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from lipsync.core import (
    BoundaryRequest,
    LabelText,
    LipsyncService,
    PhoneSpec,
    RenderRequest,
    TrajectoryRequest,
    check_wav,
    discover_clones,
    phone_gestures,
    resample_frames,
)
from lipsync.errors import STATUS_TABLE, BadAudio, CloneError, Disabled, InvalidInput, NotFound, UnknownPhone
from lipsync.segments import Segment
from lipsync.settings import Settings
from service_support import PHONES, segments, write_wav


def timed(phones: list[dict]) -> list[PhoneSpec]:
    return [PhoneSpec(p["phone"], start=p["start"], end=p["end"]) for p in phones]


def test_resample_frames_is_linear_interpolation() -> None:
    t = np.arange(10) / 50.0
    frames = np.stack([t, 2 * t + 1], axis=1)  # (10, 2), linear in time
    out = resample_frames(frames, 50.0, 100.0, 19)
    np.testing.assert_allclose(out[:, 0], np.arange(19) / 100.0, atol=1e-12)
    np.testing.assert_allclose(out[:, 1], 2 * np.arange(19) / 100.0 + 1, atol=1e-12)
    np.testing.assert_array_equal(resample_frames(frames, 50.0, 50.0, 10), frames)
    held = resample_frames(frames, 50.0, 100.0, 25)  # past the end: the last frame is held
    np.testing.assert_array_equal(held[-1], frames[-1])
    assert resample_frames(frames, 50.0, 25.0, 0).shape == (0, 2)


def test_phone_gestures_skips_the_models_gap_pauses() -> None:
    segs = [Segment("dh", 0.22, 0.3), Segment("ah", 0.3, 0.4), Segment("t", 0.5, 0.6)]
    gestures = [
        Segment("pau", 0, 0.23),
        Segment("dh", 0.23, 0.31),
        Segment("ah", 0.31, 0.42),
        Segment("pau", 0.42, 0.52),
        Segment("t", 0.52, 0.6),
    ]
    assert [g.phone for g in phone_gestures(segs, gestures)] == ["dh", "ah", "t"]
    assert phone_gestures(segs, gestures[1:3] + gestures[4:]) == gestures[1:3] + gestures[4:]
    with pytest.raises(RuntimeError):
        phone_gestures(segs, gestures[:2])


def float_wav(seconds: float, rate: int = 16000) -> bytes:
    """An IEEE-float (format 3) mono WAV, which the stdlib ``wave`` module cannot read."""
    import struct

    data = (0.1 * np.sin(np.arange(int(seconds * rate)) / 20)).astype("<f4").tobytes()
    fmt = struct.pack("<HHIIHH", 3, 1, rate, rate * 4, 4, 32)
    body = (
        b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt + b"data" + struct.pack("<I", len(data)) + data
    )
    return b"RIFF" + struct.pack("<I", len(body)) + body


def test_check_wav() -> None:
    assert check_wav(write_wav(0.5), 0.5) == pytest.approx(0.5)
    assert check_wav(float_wav(0.5), 0.5) == pytest.approx(0.5)
    with pytest.raises(BadAudio) as info:
        check_wav(b"RIFF\x00\x00\x00\x00WAVEnope", 0.5)
    assert info.value.errors[0].field == "audio"
    with pytest.raises(BadAudio):
        check_wav(write_wav(0.0), 0.5)
    with pytest.raises(BadAudio):  # does not fit the labels
        check_wav(write_wav(3.0), 0.5)


def test_discover_clones(service_models: Path, tmp_path: Path) -> None:
    assert discover_clones(service_models) == {"tiny": service_models / "tiny"}
    assert discover_clones(service_models / "tiny") == {"tiny": service_models / "tiny"}
    with pytest.raises(CloneError):
        discover_clones(tmp_path)
    with pytest.raises(CloneError):
        discover_clones(tmp_path / "missing")


def test_settings_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LIPSYNC_PORT", "9001")
    monkeypatch.setenv("LIPSYNC_WORKERS", "3")
    monkeypatch.setenv("LIPSYNC_API_KEYS", '["a", "b"]')
    monkeypatch.setenv("LIPSYNC_MAX_DURATION", "30")
    s = Settings()
    assert (s.port, s.workers, s.api_keys, s.max_duration) == (9001, 3, ["a", "b"], 30.0)
    assert Settings(port=1234).port == 1234  # explicit values (the CLI options) win
    assert Settings().models.name == "models"


def test_several_clones_side_by_side(service_models: Path, tmp_path: Path) -> None:
    models = tmp_path / "models"
    shutil.copytree(service_models, models)
    shutil.copytree(models / "tiny", models / "other")
    svc = LipsyncService(Settings(models=models, workers=0, speaker="other"), start_renderer=False)
    assert [s.id for s in svc.speakers()] == ["other", "tiny"] and svc.default_speaker == "other"
    a = svc.trajectories(TrajectoryRequest(phones=timed(PHONES), speaker="tiny"))
    b = svc.trajectories(TrajectoryRequest(phones=timed(PHONES)))
    assert (a.speaker, b.speaker) == ("tiny", "other")
    np.testing.assert_allclose(a.frames, b.frames)
    with pytest.raises(NotFound):
        svc.trajectories(TrajectoryRequest(phones=timed(PHONES), speaker="nobody"))
    with pytest.raises(CloneError):
        LipsyncService(Settings(models=models, speaker="nobody"), start_renderer=False)


def test_trajectories_match_the_control_model(service: LipsyncService) -> None:
    t = service.trajectories(TrajectoryRequest(phones=timed(PHONES), system="hmm"))
    direct = service.clones["tiny"].control.synthesize(segments(PHONES), system="hmm")
    np.testing.assert_allclose(t.frames, direct.frames)
    fast = service.trajectories(TrajectoryRequest(phones=timed(PHONES), frame_rate=100.0))
    assert fast.frames.shape[0] == 50 and fast.frame_rate == 100.0


def test_a_request_without_a_system_gets_the_clone_default(service: LipsyncService) -> None:
    clone = service.clones["tiny"]
    old = clone.meta.get("default_system")
    try:
        for default in ("hmm", "conc"):
            clone.meta["default_system"] = default
            assert service.prepare(TrajectoryRequest(phones=timed(PHONES))).system == default
            assert service.prepare(TrajectoryRequest(phones=timed(PHONES), system="phmm")).system == "phmm"
        clone.meta.pop("default_system")
        assert service.prepare(TrajectoryRequest(phones=timed(PHONES))).system == "phmm"
    finally:
        if old is not None:
            clone.meta["default_system"] = old


def test_unknown_system(service: LipsyncService) -> None:
    with pytest.raises(InvalidInput) as info:
        service.prepare(TrajectoryRequest(phones=timed(PHONES), system="neural"))
    assert info.value.errors[0].field == "system"


def test_espeak_trailing_pause_and_ipa(service: LipsyncService) -> None:
    events = (
        '[{"phone": "ð", "start": 0.0, "end": 0.1}, {"phone": "ə", "start": 0.1, "end": 0.3},'
        ' {"phone": "", "start": 0.3, "end": 0.3}]'
    )
    p = service.prepare(BoundaryRequest(labels=LabelText("espeak", events), phone_set="ipa"))
    assert [s.phone for s in p.segments] == ["dh", "ah"]


def test_unknown_phones_are_all_listed(service: LipsyncService) -> None:
    with pytest.raises(UnknownPhone) as info:
        service.prepare(
            TrajectoryRequest(
                phones=[
                    PhoneSpec("xx", duration=0.1),
                    PhoneSpec("aa", duration=0.1),
                    PhoneSpec("yy", duration=0.1),
                ]
            )
        )
    assert [e.field for e in info.value.errors] == ["phones/0", "phones/2"]


def test_mixed_phone_forms_are_refused(service: LipsyncService) -> None:
    with pytest.raises(InvalidInput) as info:
        service.prepare(TrajectoryRequest(phones=[PhoneSpec("aa", duration=0.1), PhoneSpec("b", 0.1, 0.2)]))
    assert info.value.errors[0].field == "phones/1"


def test_trajectory_chunks_cover_the_trajectory(service: LipsyncService) -> None:
    req = TrajectoryRequest(phones=timed(PHONES))
    whole = service.trajectories(req).frames
    chunks = list(service.trajectory_chunks(req, 4))
    np.testing.assert_array_equal(np.concatenate([c.frames for c in chunks]), whole)
    assert chunks[-1].last and chunks[0].header.parameters == service.clones["tiny"].parameters
    assert not any(c.events for c in chunks)


def test_trajectory_chunks_of_the_azure_target_carry_the_events_first(service: LipsyncService) -> None:
    req = TrajectoryRequest(phones=timed(PHONES), target="azure")
    events = service.trajectories(req).events
    chunks = list(service.trajectory_chunks(req, 4))
    assert events and chunks[0].events == events and not any(c.events for c in chunks[1:])
    assert chunks[0].header.target == "azure"


def test_docs_print_the_status_table() -> None:
    text = (Path(__file__).resolve().parents[2] / "docs" / "service.md").read_text()
    found = re.findall(r"^\| `(\w+)` \| (\d+) \| `(\w+)` \|$", text, flags=re.M)
    assert {name: (int(http), code) for name, http, code in found} == STATUS_TABLE


def test_synthesis_cache(service_models: Path) -> None:
    svc = LipsyncService(Settings(models=service_models, workers=0, synthesis_cache=2), start_renderer=False)
    req = TrajectoryRequest(phones=timed(PHONES))

    def count(result: str) -> float:
        return svc.metrics.synthesis_cache.labels(result)._value.get()

    first = svc.trajectories(req)
    assert first.frames.flags.writeable and not svc.cache.entries  # seen once: not stored
    a = svc.trajectories(req)  # the second request admits it
    b = svc.trajectories(req)
    assert b.frames is a.frames and a.frames is not first.frames and not a.frames.flags.writeable
    np.testing.assert_array_equal(a.frames, first.frames)
    assert (count("hit"), count("miss")) == (1, 2)
    for system in ("hmm", "conc"):  # two more entries, each admitted on its second request
        for _ in range(2):
            svc.trajectories(TrajectoryRequest(phones=timed(PHONES), system=system))
    assert len(svc.cache.entries) == 2 and svc.trajectories(req).frames is not a.frames  # first evicted
    assert count("miss") == 7
    many = LipsyncService(Settings(models=service_models, workers=0, synthesis_cache=1), start_renderer=False)
    for k in range(10):  # one-off utterances are never stored and the doorkeeper stays bounded
        many.trajectories(TrajectoryRequest(phones=[PhoneSpec("pau", 0.0, 0.1 + 0.01 * k),
                                                    PhoneSpec("aa", 0.1 + 0.01 * k, 0.4)]))
    assert not many.cache.entries and len(many.cache.seen) == 4
    off = LipsyncService(Settings(models=service_models, workers=0, synthesis_cache=0), start_renderer=False)
    assert off.trajectories(req).frames is not off.trajectories(req).frames


DEFAULT_MODELS = Path(__file__).resolve().parents[2] / "models"


@pytest.mark.skipif(
    not (DEFAULT_MODELS / "jd3" / "manifest.json").is_file(), reason="models/jd3 not there yet"
)
def test_default_settings_serve_the_committed_clone() -> None:
    svc = LipsyncService(Settings(workers=0), start_renderer=False)
    assert svc.default_speaker == "jd3"
    info = svc.speaker("jd3")
    assert info.parameters and info.frame_rate > 0 and "phmm" in info.systems
    t = svc.trajectories(TrajectoryRequest(phones=timed(PHONES)))
    assert t.frames.shape == (round(0.5 * info.frame_rate), len(info.parameters))
    assert np.all(np.isfinite(t.frames))
    b = svc.boundaries(BoundaryRequest(phones=timed(PHONES)))
    assert [p.phone for p in b.phones] == [p["phone"] for p in PHONES]


def test_rendering_disabled_is_not_transient(service: LipsyncService) -> None:
    """workers = 0: renders are refused as a configuration (501 / UNIMPLEMENTED), not as a 503 that
    clients retry."""
    with pytest.raises(Disabled) as exc:
        service.render(RenderRequest(phones=timed(PHONES)))
    assert (exc.value.status, exc.value.grpc_code) == (501, "UNIMPLEMENTED")
    assert STATUS_TABLE["Disabled"] == (501, "UNIMPLEMENTED")
