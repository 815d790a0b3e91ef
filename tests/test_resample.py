"""Resampling to the caller's frame rate on the audio clock (lipsync.resample)."""

from __future__ import annotations

import numpy as np
import pytest
from lipsync.errors import InvalidInput
from lipsync.resample import Resampler, check_fps, frame_count, resample


def _signal(t: np.ndarray) -> np.ndarray:
    return np.stack([np.sin(2 * np.pi * 2.0 * t), np.cos(2 * np.pi * 3.0 * t) + 0.5 * t], axis=1)


@pytest.mark.parametrize("fps", [24, 25, 30, 50, 60, 90, 120])
def test_resample_follows_the_audio_clock(fps: float) -> None:
    rate, duration = 100.0, 2.37
    n = int(round(duration * rate))
    x = _signal(np.arange(n) / rate)
    times, y = resample(x, rate, fps, duration)
    assert len(times) == int(duration * fps + 0.5) and y.shape == (len(times), 2)  # halves round up
    np.testing.assert_allclose(times, np.arange(len(times)) / fps)
    inner = (times > 0.1) & (times < duration - 0.1)
    # slow articulatory movements (<= 3 Hz) survive the anti-aliasing filter and the cubic
    assert np.abs(y[inner] - _signal(times[inner])).max() < 0.01


def test_equal_rates_are_identity_and_upsampling_passes_through_frames() -> None:
    x = _signal(np.arange(120) / 60.0)
    _, same = resample(x, 60.0, 60.0)
    np.testing.assert_allclose(same, x, atol=1e-12)
    _, up = resample(x, 60.0, 120.0)
    np.testing.assert_allclose(up[::2], x, atol=1e-12)  # Catmull-Rom interpolates


@pytest.mark.parametrize("fps", [24, 60, 120])
def test_incremental_resampling_equals_offline(fps: float) -> None:
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.normal(size=(333, 3)), axis=0)
    _, offline = resample(x, 100.0, fps)
    r = Resampler(100.0, fps)
    parts, times = [], []
    for a in range(0, len(x), 17):
        t, y = r.push(x[a:a + 17])
        parts.append(y)
        times.append(t)
    t, y = r.finish()
    parts.append(y)
    times.append(t)
    streamed = np.concatenate(parts)
    np.testing.assert_allclose(np.concatenate(times), np.arange(len(offline)) / fps)
    np.testing.assert_allclose(streamed, offline, atol=1e-12)
    # and frames do come out before the end
    assert sum(len(p) for p in parts[:-1]) > 0.8 * len(offline)


@pytest.mark.parametrize("bad", [23.9, 121, float("nan"), "fast"])
def test_fps_out_of_range_is_invalid_input(bad: object) -> None:
    with pytest.raises(InvalidInput) as exc:
        check_fps(bad)  # type: ignore[arg-type]
    assert exc.value.errors[0].field == "fps"


@pytest.mark.parametrize("duration", [0.5, 1.0, 1.99, 2.0, 2.5])
def test_resample_gives_the_duration_s_frame_count_even_below_the_source(duration: float) -> None:
    frames = np.random.default_rng(0).normal(size=(100, 3))  # 2 s at 50 Hz
    times, out = resample(frames, 50.0, 25.0, duration)
    assert len(out) == len(times) == frame_count(duration, 25.0)
