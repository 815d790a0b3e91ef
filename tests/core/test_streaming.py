"""Incremental synthesis: sliding-window MLPG (lipsync.streaming) against the full solve."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
from lipsync.control.mlpg import mlpg, mlpg_dense
from lipsync.errors import InvalidInput
from lipsync.segments import Segment, from_durations
from lipsync.streaming import Statistics, StreamingSynthesizer, mlpg_conditioned, sliding_mlpg

RATE = 100.0


def _h(s: str) -> int:
    return sum(map(ord, s))


def _synthetic(T: int, D: int, seed: int,
               dyn: tuple[float, float] = (5.0, 10.0)) -> tuple[np.ndarray, np.ndarray]:
    """HMM-like statistics: piecewise-constant static means/precisions, zero-mean dynamics."""
    rng = np.random.default_rng(seed)
    bounds = np.sort(rng.choice(np.arange(5, T - 5), T // 10, replace=False))
    seg = np.searchsorted(bounds, np.arange(T), side="right")
    levels = rng.normal(size=(len(bounds) + 1, D))
    prec = rng.uniform(0.5, 2.0, size=(len(bounds) + 1, D))
    mean = np.concatenate([levels[seg], np.zeros((T, 2 * D))], axis=1)
    precision = np.concatenate([prec[seg], np.full((T, D), dyn[0]), np.full((T, D), dyn[1])], axis=1)
    return mean, precision


def test_conditioned_solve_with_exact_past_is_exact() -> None:
    mean, prec = _synthetic(200, 3, 0)
    full = mlpg_dense(mean, prec)
    for a in (2, 4, 37, 150):
        c = mlpg_conditioned(mean[a - 2:], prec[a - 2:], full[a - 2:a])
        np.testing.assert_allclose(c, full[a:], atol=1e-10)
    np.testing.assert_allclose(mlpg_conditioned(mean, prec, full[:0]), full, atol=1e-10)


@pytest.mark.parametrize("dyn,lookahead,tol", [((5.0, 10.0), 20, 1e-3), ((5.0, 10.0), 30, 1e-5),
                                               ((20.0, 50.0), 40, 1e-2)])
def test_sliding_window_matches_full_solve(dyn: tuple[float, float], lookahead: int, tol: float) -> None:
    mean, prec = _synthetic(400, 4, 1, dyn)
    full = mlpg(mean, prec)
    arrivals = list(range(12, 400, 9)) + [400]
    out, fixed = sliding_mlpg(mean, prec, arrivals, lookahead)
    assert np.abs(out - full).max() < tol
    # frames are fixed incrementally, `lookahead` behind what has arrived
    assert fixed[5] == arrivals[5] - lookahead and fixed == sorted(fixed) and fixed[-1] == 400


def test_sliding_window_keeps_the_edge_frames_static_targets() -> None:
    # Strong static targets on the first and last frame: the windows (the first starts at frame 0,
    # the last ends at frame T-1) keep those static rows, as the offline solve does.
    mean, prec = _synthetic(150, 2, 4)
    mean[0, :2], mean[-1, :2] = 5.0, -5.0
    prec[[0, -1], :2] = 50.0
    full = mlpg_dense(mean, prec)
    assert (full[0] > 4.0).all() and (full[-1] < -4.0).all()
    out, _ = sliding_mlpg(mean, prec, list(range(10, 150, 11)) + [150], 30)
    np.testing.assert_allclose(out[[0, 1, -2, -1]], full[[0, 1, -2, -1]], atol=1e-6)
    assert np.abs(out - full).max() < 1e-3
    c = mlpg_conditioned(mean[-6:], prec[-6:], full[-6:-4])  # the last window, conditioned
    np.testing.assert_allclose(c, full[-4:], atol=1e-10)


def test_error_shrinks_with_lookahead() -> None:
    mean, prec = _synthetic(300, 2, 2, (20.0, 50.0))
    full = mlpg(mean, prec)
    arrivals = list(range(10, 300, 7)) + [300]
    errs = [np.abs(sliding_mlpg(mean, prec, arrivals, la)[0] - full).max() for la in (5, 15, 30)]
    assert errs[0] > errs[1] > errs[2]


class _Toy:
    """A context-dependent toy model: each phone's frames have a static mean set by the phone and by
    the next phone (right context), and the gesture starts ``lag`` s after the acoustic start."""

    def __init__(self, lag: float = 0.02) -> None:
        self.lag = lag
        self.calls = 0

    def __call__(self, segments: Sequence[Segment]) -> Statistics:
        self.calls += 1
        T = int(round(segments[-1].end * RATE))
        D = 2
        gest = [Segment(s.phone, s.start + (self.lag if i else 0.0), s.end + self.lag)
                for i, s in enumerate(segments)]
        gest[-1] = Segment(gest[-1].phone, gest[-1].start, segments[-1].end)
        mean = np.zeros((T, 3 * D))
        prec = np.zeros((T, 3 * D))
        prec[:, D:2 * D] = 8.0
        prec[:, 2 * D:] = 16.0
        for i, g in enumerate(gest):
            a, b = int(round(g.start * RATE)), min(T, int(round(g.end * RATE)))
            nxt = segments[i + 1].phone if i + 1 < len(segments) else "#"
            mean[a:b, 0] = (_h(g.phone) % 7) - 3 + 0.3 * ((_h(nxt) % 5) - 2)
            mean[a:b, 1] = len(g.phone) + 0.1 * len(nxt)
            prec[a:b, :D] = 1.0 + (_h(g.phone) % 3)
        return Statistics(mean=mean, precision=prec, frame_rate=RATE, gestures=gest)


def _phones() -> list[Segment]:
    names = ["pau", "dh", "ah", "l", "ae", "k", "ah", "v", "eh", "m", "p", "l", "oy", "pau"]
    durs = [0.2, 0.05, 0.08, 0.07, 0.12, 0.09, 0.06, 0.07, 0.1, 0.08, 0.09, 0.06, 0.2, 0.25]
    return from_durations(list(zip(names, durs, strict=True)))


def test_engine_matches_offline_and_emits_early() -> None:
    toy = _Toy()
    segs = _phones()
    stats = toy(segs)
    offline = mlpg(stats.mean, stats.precision)
    eng = StreamingSynthesizer(toy, RATE, lookahead_phones=1, lookahead_s=0.3)
    chunks = [eng.feed([s]) for s in segs]
    chunks.append(eng.finish())
    frames = np.concatenate([c.frames for c in chunks])
    times = np.concatenate([c.times for c in chunks])
    assert frames.shape == offline.shape
    np.testing.assert_allclose(times, np.arange(len(frames)) / RATE)
    assert chunks[-1].final and not chunks[0].final
    assert np.abs(frames - offline).max() < 1e-3
    # most frames were fixed before the end of the input
    assert sum(len(c) for c in chunks[:-1]) > 0.5 * len(frames)
    # and no frame is fixed before its own phone's right context has arrived
    for k, c in enumerate(chunks[:-1]):
        if len(c):
            last_t = c.times[-1]
            assert last_t < segs[k].start


def test_engine_without_phone_lookahead_context_would_differ() -> None:
    """The phone look-ahead matters: fixing frames up to the last received phone's end (what a
    look-ahead of 0 phones would do) gives frames that the next phone changes."""
    toy = _Toy()
    segs = _phones()
    partial = toy(segs[:5])
    whole = toy(segs)
    n = partial.mean.shape[0]
    assert not np.allclose(partial.mean[:n], whole.mean[:n])


def test_engine_rejects_out_of_order_and_late_phones() -> None:
    eng = StreamingSynthesizer(_Toy(), RATE)
    eng.feed([Segment("pau", 0.0, 0.2)])
    with pytest.raises(InvalidInput) as exc:
        eng.feed([Segment("ah", 0.1, 0.3)])
    assert exc.value.errors[0].field.startswith("phones/1")
    eng.feed([Segment("ah", 0.2, 0.3)])
    eng.finish()
    with pytest.raises(InvalidInput):
        eng.feed([Segment("b", 0.3, 0.4)])
    with pytest.raises(ValueError):
        StreamingSynthesizer(_Toy(), RATE, lookahead_phones=0)


@pytest.fixture(scope="module")
def control() -> object:
    from lipsync.control import train
    from lipsync.control.synthetic import make_corpus

    return train(make_corpus(30, seed=1), progress=False)


@pytest.mark.parametrize("lookahead_phones,lookahead_s,tol", [(1, 0.2, 1e-2), (1, 0.3, 2e-3), (2, 0.3, 5e-4)])
def test_streaming_equals_offline_phmm(control: object, lookahead_phones: int, lookahead_s: float,
                                       tol: float) -> None:
    from lipsync.control.synthetic import make_corpus
    from lipsync.streaming import control_statistics

    model: object = control
    worst = 0.0
    for utt in make_corpus(4, seed=99).utterances:
        offline = model.synthesize(utt.segments, "phmm")  # type: ignore[attr-defined]
        eng = StreamingSynthesizer(control_statistics(model), offline.frame_rate,
                                   lookahead_phones=lookahead_phones, lookahead_s=lookahead_s)
        chunks = [eng.feed([s]) for s in utt.segments] + [eng.finish()]
        frames = np.concatenate([c.frames for c in chunks])
        assert frames.shape == offline.frames.shape
        assert sum(len(c) for c in chunks[:-1]) > 0.4 * len(frames)
        worst = max(worst, float(np.abs(frames - offline.frames).max()))
        assert [g.start for g in eng.gestures] == [g.start for g in offline.gestures]
    assert worst < tol


def test_gesture_index_with_gaps() -> None:
    from lipsync.streaming import gesture_index

    segs = [Segment("ah", 0.1, 0.2), Segment("b", 0.2, 0.3), Segment("aa", 0.4, 0.5)]
    # the control model completes this to pau ah b pau aa
    assert [gesture_index(segs, k, 5) for k in range(3)] == [1, 2, 4]
    assert [gesture_index(segs, k, 3) for k in range(3)] == [0, 1, 2]
    assert gesture_index(segs, 0, 7) is None


@pytest.mark.parametrize("target,fps", [("parameters", None), ("arkit", 60.0), ("oculus", 24.0),
                                        ("azure", 120.0)])
def test_session_targets_stream_like_offline(control: object, target: str, fps: float | None) -> None:
    from avatar_support import linear_shape_model
    from lipsync.control.synthetic import make_corpus
    from lipsync.resample import resample
    from lipsync.rigs import fit_rig_maps, target_output
    from lipsync.streaming import StreamSession

    model: object = control
    rigs = fit_rig_maps(linear_shape_model())
    utt = make_corpus(1, seed=7).utterances[0]
    offline = model.synthesize(utt.segments, "phmm")  # type: ignore[attr-defined]
    rate = offline.frame_rate
    if fps is None:
        times, frames = np.arange(len(offline.frames)) / rate, offline.frames
    else:
        times, frames = resample(offline.frames, rate, fps, utt.segments[-1].end)
    ref = target_output(target, frames, times, offline.gestures, model.parameters, rigs,  # type: ignore[attr-defined]
                        utt.segments)
    sess = StreamSession(model, target=target, fps=fps, rigs=rigs, lookahead_s=0.3)
    chunks = [sess.feed([s]) for s in utt.segments] + [sess.finish()]
    got = np.concatenate([c.output.frames for c in chunks])
    np.testing.assert_allclose(np.concatenate([c.output.times for c in chunks]), ref.times)
    assert got.shape == ref.frames.shape and [c.first_frame for c in chunks][-1] <= len(got)
    if got.size:
        assert np.abs(got - ref.frames).max() < 2e-3
    assert sum((c.output.events for c in chunks), []) == ref.events
    if target == "azure":
        assert len(ref.events) >= 3 and sum(len(c.output.events) for c in chunks[:-1]) > 0


def test_live_stream_normalizes_and_indexes_faults(control: object) -> None:
    from types import SimpleNamespace as P

    from lipsync.core.prepare import StreamPhones
    from lipsync.errors import UnknownPhone
    from lipsync.streaming import LiveStream, StreamSession

    live = LiveStream(StreamSession(control, target="oculus"), StreamPhones("arpabet", max_phones=8))
    c1 = live.feed([P(phone="pau", start=0.0, end=0.25, duration=None),
                    P(phone="M", start=None, end=None, duration=0.08)])
    c2 = live.feed([P(phone="AA1", start=None, end=None, duration=0.15)])
    with pytest.raises(UnknownPhone) as exc:
        live.feed([P(phone="pau", start=None, end=None, duration=0.1),
                   P(phone="qq", start=None, end=None, duration=0.1)])
    assert exc.value.errors[0].field == "phones/4"
    with pytest.raises(InvalidInput) as exc2:
        live.feed([P(phone="pau", start=0.4, end=None, duration=None)])
    assert exc2.value.errors[0].field == "phones/3"
    c3 = live.feed([P(phone="pau", start=None, end=None, duration=0.3)])
    end = live.finish()
    assert live.names[1] == "PP" and end.final
    n = sum(len(c) for c in (c1, c2, c3, end))
    assert n == round(0.78 * 50) and len(c2) > 0
    with pytest.raises(InvalidInput):
        live.feed([P(phone="pau", start=None, end=None, duration=0.3)] * 9)


def test_streaming_equals_offline_on_the_default_clone() -> None:
    """models/jd3 models the utterance-initial pause (rest posture, prephonatory gesture) with very
    high dynamic precisions: a fixed MLPG look-ahead is not enough there, the adaptive one is."""
    from pathlib import Path

    import lipsync
    from lipsync.clone import load_clone
    from lipsync.control.synthetic import make_corpus
    from lipsync.streaming import control_statistics

    path = Path(lipsync.__file__).resolve().parents[2] / "models" / "jd3"
    if not (path / "manifest.json").is_file():
        pytest.skip("models/jd3 is not in this checkout")
    model = load_clone(path).control
    worst = 0.0
    for utt in make_corpus(6, seed=1234).utterances:
        offline = model.synthesize(utt.segments, "phmm").frames
        eng = StreamingSynthesizer(control_statistics(model), model.frame_rate)  # tolerance 1e-3
        chunks = [eng.feed([s]) for s in utt.segments] + [eng.finish()]
        frames = np.concatenate([c.frames for c in chunks])
        worst = max(worst, float(np.abs(frames - offline).max()))
        assert sum(len(c) for c in chunks[:-1]) > 0.4 * len(frames)
    assert worst < 1e-2


@pytest.fixture(scope="module")
def jd3_service() -> Any:
    """A LipsyncService over the shipped models/ (renderer off); skipped without models/jd3."""
    from pathlib import Path

    import lipsync
    from lipsync.core import LipsyncService
    from lipsync.settings import Settings

    models = Path(lipsync.__file__).resolve().parents[2] / "models"
    if not (models / "jd3" / "manifest.json").is_file():
        pytest.skip("models/jd3 is not in this checkout")
    service = LipsyncService(Settings(models=models, workers=0), start_renderer=False)
    yield service
    service.close()


def _live_and_offline(service: Any, phones: list[Any], one_by_one: bool) -> tuple[np.ndarray, np.ndarray]:
    """Frames of a live stream with default options (fed all phones at once, or one phone per
    call), and the offline trajectory of the same phones."""
    from lipsync.core import TrajectoryRequest
    from lipsync.streaming import StreamOptions

    offline = service.trajectories(TrajectoryRequest(phones=phones)).frames
    live = service.open_stream(StreamOptions())
    batches = [[p] for p in phones] if one_by_one else [phones]
    frames = np.concatenate([live.feed(b).output.frames for b in batches] + [live.finish().output.frames])
    return frames, offline


def test_live_streams_read_arpabet_by_default_like_offline_requests(jd3_service: Any) -> None:
    """models/jd3 names its own phone set ``internal``: a stream without ``phone_set`` took that and
    refused the ARPAbet symbols (``AX0``, ``dx``) that every offline request accepts."""
    from lipsync.core import PhoneSpec

    phones = [PhoneSpec("pau", 0.0, 0.2), PhoneSpec("AX0", 0.2, 0.3), PhoneSpec("dx", 0.3, 0.36),
              PhoneSpec("AA1", 0.36, 0.5)]
    frames, offline = _live_and_offline(jd3_service, phones, one_by_one=False)
    assert frames.shape == offline.shape


def test_end_settled_boundaries_are_those_of_every_continuation() -> None:
    """PHMM's end clip (each gesture >= min_dur) pulls a prefix's last gestural boundaries back from
    its end when its last phone is short; :func:`end_settled` says before when the prefix's
    boundaries are final. Checked against shift_boundaries of the whole utterance (which ends on a
    long phone, so its own end clip moves nothing), for every prefix of random utterances."""
    from lipsync.control.phmm import shift_boundaries
    from lipsync.streaming import end_settled

    rng = np.random.default_rng(7)
    min_dur = 0.03
    naive_wrong = 0
    for _ in range(200):
        n_full = int(rng.integers(4, 14))
        dur = rng.uniform(0.02, 0.15, size=n_full)
        dur[-1] = 0.5
        b = np.concatenate([[0.0], np.cumsum(dur)])
        lags = rng.uniform(-0.05, 0.08, size=n_full - 1)
        full = shift_boundaries(b, lags, min_dur)
        for n in range(2, n_full):
            g = shift_boundaries(b[: n + 1], lags[: n - 1], min_dur)
            t = end_settled(g, min_dur)
            # boundaries 1..n-1 end the gestures 0..n-2; the last gesture (n-1) is the phone look-ahead's
            for i in range(1, n):
                if g[i - 1] < t:
                    assert g[i] == pytest.approx(full[i], abs=1e-12), (n, i, t)
            naive_wrong += int(not np.allclose(g[1:n], full[1:n], atol=1e-12, rtol=0))
    assert naive_wrong > 20  # the clip does move boundaries: without end_settled these would be trusted


def test_end_settled_edge_cases() -> None:
    from lipsync.streaming import end_settled

    assert end_settled(np.array([0.0, 0.5]), 0.03) == np.inf  # one phone: nothing shifted
    assert end_settled(np.array([0.0, 0.2, 0.4, 0.6]), 0.03) == np.inf  # nothing at the clip
    # the last two boundaries at b_N - k * min_dur: the gesture ending at the first of them starts at 0.2
    assert end_settled(np.array([0.0, 0.2, 0.54, 0.57, 0.6]), 0.03) == pytest.approx(0.2)
    # a prefix shorter than N * min_dur: every boundary depends on its end
    assert end_settled(np.array([0.0, 0.02, 0.04, 0.05]), 0.03) == 0.0


def test_short_last_phone_does_not_fix_frames_whose_durations_change(control: object) -> None:
    """A prefix ending in a 40 ms phone: the end clip pulls the previous gesture's end back by ~50 ms,
    so that gesture's ML state durations, hence statistics before the acoustic start of the last
    phone (the old stable limit), change once the next phone arrives. No frame may be fixed there."""
    import math

    from lipsync.streaming import control_statistics

    model: object = control
    segs = from_durations([("pau", 0.25), ("eh", 0.1), ("aa", 0.15), ("ow", 0.04), ("t", 0.1), ("pau", 0.25)])
    fn = control_statistics(model)
    full, prefix = fn(segs), fn(segs[:4])
    changed = np.flatnonzero((prefix.mean != full.mean[: len(prefix.mean)]).any(axis=1)
                             | (prefix.precision != full.precision[: len(prefix.mean)]).any(axis=1))
    rate = float(model.frame_rate)  # type: ignore[attr-defined]
    old_limit = math.floor(min(segs[3].start, prefix.gestures[3].start) * rate + 1e-9)
    assert len(changed) and changed[0] < old_limit  # the case reproduces the pull-back
    eng = StreamingSynthesizer(fn, rate, lookahead_s=0.0, tolerance=None)
    for s in segs[:4]:
        eng.feed([s])
    assert 0 < eng.stable_frames(prefix) <= changed[0]
    assert 0 < eng.n_fixed <= changed[0]
    # streamed with a 0.1 s frame look-ahead (no adaptive one): 0.069 off when those frames were fixed
    eng = StreamingSynthesizer(fn, rate, lookahead_s=0.1, tolerance=None)
    chunks = [eng.feed([s]) for s in segs] + [eng.finish()]
    frames = np.concatenate([c.frames for c in chunks])
    offline = model.synthesize(segs, "phmm").frames  # type: ignore[attr-defined]
    assert frames.shape == offline.shape
    assert np.abs(frames - offline).max() < 5e-3


def _jd3_test() -> tuple[Any, list[Any]]:
    from pathlib import Path

    import lipsync
    from lipsync.clone import load_clone
    from lipsync.corpus import load_corpus

    root = Path(lipsync.__file__).resolve().parents[2]
    if not (root / "models" / "jd3" / "manifest.json").is_file() or not (root / "corpora/jd3-test").is_dir():
        pytest.skip("models/jd3 or corpora/jd3-test is not in this checkout")
    utts = load_corpus(root / "corpora/jd3-test").utterances
    return load_clone(root / "models" / "jd3").control, list(utts)


def test_stable_limit_statistics_are_final_on_jd3_test() -> None:
    """Every prefix of every held-out jd3 sentence: the statistics before the stable limit are the
    whole utterance's, exactly (before the end clip was accounted for, 24 prefixes failed, e.g. jd3_0010's
    'k' gesture ended at 0.667 s in the prefix, 0.689 s in the utterance)."""
    from lipsync.streaming import control_statistics

    model, utts = _jd3_test()
    fn = control_statistics(model)
    eng = StreamingSynthesizer(fn, model.frame_rate)
    checked = 0
    for utt in utts:
        segs = utt.segments
        whole = fn(segs)
        for k in range(1, len(segs)):
            eng.segments = list(segs[:k])
            stats = fn(segs[:k])
            n = min(eng.stable_frames(stats), len(stats.mean))
            assert np.array_equal(stats.mean[:n], whole.mean[:n]), (utt.id, k)
            assert np.array_equal(stats.precision[:n], whole.precision[:n]), (utt.id, k)
            checked += n > 0
    assert len(utts) == 35 and checked > 900


def test_streaming_equals_offline_on_jd3_test() -> None:
    """Every held-out jd3 sentence streamed phone by phone with the defaults is within 1e-2 of the
    offline trajectory (it reached 0.29 on jd3_0210 while the end clip moved fixed frames' statistics)."""
    from lipsync.streaming import control_statistics

    model, utts = _jd3_test()
    fn = control_statistics(model)
    worst: dict[str, float] = {}
    for utt in utts:
        segs = utt.segments
        eng = StreamingSynthesizer(fn, model.frame_rate)
        chunks = [eng.feed([s]) for s in segs] + [eng.finish()]
        frames = np.concatenate([c.frames for c in chunks])
        offline = model.synthesize(segs, "phmm").frames
        assert frames.shape == offline.shape
        worst[utt.id] = float(np.abs(frames - offline).max())
    assert len(worst) == 35
    assert max(worst.values()) < 1e-2, sorted(worst.items(), key=lambda kv: -kv[1])[:3]


def test_two_short_phones_at_the_end_move_no_emitted_frame(jd3_service: Any) -> None:
    """A 35-ms and then a 5-ms phone at the end: the second pins boundaries the first left free, so
    an earlier gesture's durations change; end_settled's slack margin keeps those frames back (a
    frame went out at 0.60 sd that offline is 1.00)."""
    from lipsync.core import PhoneSpec

    phones = [PhoneSpec("pau", 0.0, 0.2), PhoneSpec("m", 0.2, 0.3), PhoneSpec("eh", 0.3, 0.8),
              PhoneSpec("m", 0.8, 0.835), PhoneSpec("p", 0.835, 0.84)]
    frames, offline = _live_and_offline(jd3_service, phones, one_by_one=True)
    assert frames.shape == offline.shape
    assert np.abs(frames - offline).max() < 2e-2


def test_a_live_stream_without_a_system_takes_the_clones_default(jd3_service: Any) -> None:
    # the stream defaulted to phmm whatever the clone's default_system said (offline requests
    # follow it); a default that cannot stream falls back to phmm, an explicit system wins
    from lipsync.streaming import StreamOptions

    clone = jd3_service.clones[jd3_service.default_speaker]
    saved = clone.meta.get("default_system")
    try:
        clone.meta["default_system"] = "hmm"
        assert jd3_service.open_stream(StreamOptions()).system == "hmm"
        assert jd3_service.open_stream(StreamOptions(system="phmm")).system == "phmm"
        clone.meta["default_system"] = "conc"  # a concatenative system cannot stream
        assert jd3_service.open_stream(StreamOptions()).system == "phmm"
    finally:
        if saved is None:
            clone.meta.pop("default_system", None)
        else:
            clone.meta["default_system"] = saved
