"""Idle behaviour of a talking head: blinks, small head motion and gaze shifts, pure and seeded.

``idle_track(duration, rate, seed)`` samples the behaviour at ``rate`` Hz (frame ``i`` at time
``i / rate``); the same seed gives the same track, so renders are reproducible. The figures follow
the usual ones for conversation: a spontaneous blink every 2-6 s (uniform), the first within 0.4-2.5 s,
each 100-300 ms long (fast closing, a short hold, slower opening); the head drifts by a few degrees
(sums of slow sinusoids, 0.1-0.6 Hz); the gaze rests on the camera and shifts now and then by a few
degrees (a saccade of ~50 ms, then a fixation of 0.8-3 s).

Angles are radians: ``head`` (N, 3) is (yaw, pitch, roll), yaw positive turning towards image right,
pitch positive up, roll positive counter-clockwise seen from the camera; ``gaze`` (N, 2) (yaw, pitch)
relative to the head. ``blink`` (N, 2) is the closure of the (left, right) eyelids in [0, 1]. No GL
and no service imports here: the renderer and the API's ARKit output both read this track.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Blink interval range (s), duration range (s), and where the first blink may fall (s).
BLINK_INTERVAL = (2.0, 6.0)
BLINK_DURATION = (0.10, 0.30)
FIRST_BLINK = (0.4, 2.5)
#: Head-motion amplitude (degrees) of yaw, pitch, roll.
HEAD_AMPLITUDE = (2.5, 1.8, 1.2)
#: Gaze shift range (degrees) of yaw and pitch, and fixation durations (s).
GAZE_RANGE = (7.0, 4.0)
FIXATION = (0.8, 3.0)


@dataclass(frozen=True)
class IdleTrack:
    """``rate`` Hz samples: ``blink`` (N, 2) closures, ``head`` (N, 3) and ``gaze`` (N, 2) radians;
    ``blinks`` (M, 2): each blink's (start, end) in seconds."""

    rate: float
    blink: np.ndarray
    head: np.ndarray
    gaze: np.ndarray
    blinks: np.ndarray

    def __len__(self) -> int:
        return len(self.blink)


def _blink_profile(t: np.ndarray, start: float, dur: float) -> np.ndarray:
    """Closure (N,) of one blink: closes in 35 % of ``dur`` (raised cosine), shut for 15 %, opens in 50 %."""
    u = (t - start) / dur
    close = 0.5 - 0.5 * np.cos(np.pi * np.clip(u / 0.35, 0, 1))
    opening = 0.5 + 0.5 * np.cos(np.pi * np.clip((u - 0.5) / 0.5, 0, 1))
    return np.where(u < 0.35, close, np.where(u < 0.5, 1.0, opening)) * ((u >= 0) & (u <= 1))


def idle_track(duration: float, rate: float, seed: int = 0, *, n_frames: int | None = None) -> IdleTrack:
    """The idle behaviour for ``duration`` s at ``rate`` Hz (``n_frames``, default round(duration
    rate), frames), deterministic for ``seed``. Each blink's fully shut phase is aligned on a frame,
    so even at 25 fps every blink shows the eyes closed."""
    n = int(round(duration * rate)) if n_frames is None else int(n_frames)
    t = np.arange(n) / rate
    # One random stream per component, so that a longer track starts with the shorter one (a live
    # stream's frames match the whole utterance's) whatever the number of blinks drawn.
    blink_rng, head_rng, gaze_rng = (np.random.default_rng(s) for s in
                                     np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 15]).spawn(3))
    rng = blink_rng
    blink = np.zeros(n)
    blinks = []
    at = rng.uniform(*FIRST_BLINK)
    while at < duration:
        dur = rng.uniform(*BLINK_DURATION)
        # Put the middle of the shut phase (42.5 % in) on a frame time.
        mid = round((at + 0.425 * dur) * rate) / rate
        start = mid - 0.425 * dur
        blink = np.maximum(blink, _blink_profile(t, start, dur))
        blinks.append((start, start + dur))
        at += dur + rng.uniform(*BLINK_INTERVAL)
    head = np.zeros((n, 3))
    rng = head_rng
    for axis, amp in enumerate(HEAD_AMPLITUDE):
        freqs = rng.uniform(0.1, 0.6, 3)
        phases = rng.uniform(0, 2 * np.pi, 3)
        weights = rng.uniform(0.5, 1.0, 3)
        wave = (weights[:, None] * np.sin(2 * np.pi * freqs[:, None] * t[None] + phases[:, None])).sum(0)
        head[:, axis] = np.radians(amp) * wave / weights.sum()
    gaze = np.zeros((n, 2))
    rng = gaze_rng
    at, prev = 0.0, np.zeros(2)
    while at < duration:
        fix = rng.uniform(*FIXATION)
        # Half of the fixations are back on the camera.
        target = np.zeros(2) if rng.uniform() < 0.5 else np.radians(
            rng.uniform(-1, 1, 2) * np.asarray(GAZE_RANGE))
        s = np.clip((t - at) / 0.05, 0, 1)
        s = s * s * (3 - 2 * s)
        inside = t >= at
        gaze[inside] = prev + s[inside, None] * (target - prev)
        prev, at = target, at + fix
    return IdleTrack(rate=float(rate), blink=np.stack([blink, blink], 1), head=head, gaze=gaze,
                     blinks=np.asarray(blinks, np.float64).reshape(-1, 2))


def arkit_idle(names: list[str] | tuple[str, ...], frames: np.ndarray, track: IdleTrack) -> np.ndarray:
    """ARKit weights (T, 52) with the idle ``track``'s blinks (``eyeBlinkLeft/Right`` raised to the
    closure) and gaze (``eyeLook*``, full weight at 25 degrees) merged in; ``names`` the columns."""
    out = np.array(frames, dtype=np.float64, copy=True)
    t_n = min(len(out), len(track))
    col = {n: i for i, n in enumerate(names)}
    for side, name in enumerate(("eyeBlinkLeft", "eyeBlinkRight")):
        if name in col:
            out[:t_n, col[name]] = np.maximum(out[:t_n, col[name]], track.blink[:t_n, side])
    full = np.radians(25.0)
    yaw, pitch = track.gaze[:t_n, 0] / full, track.gaze[:t_n, 1] / full
    for name, v in (("eyeLookOutLeft", yaw), ("eyeLookInRight", yaw), ("eyeLookInLeft", -yaw),
                    ("eyeLookOutRight", -yaw), ("eyeLookUpLeft", pitch), ("eyeLookUpRight", pitch),
                    ("eyeLookDownLeft", -pitch), ("eyeLookDownRight", -pitch)):
        if name in col:
            out[:t_n, col[name]] = np.clip(np.maximum(out[:t_n, col[name]], v), 0.0, 1.0)
    return out


def still_track(n_frames: int, rate: float) -> IdleTrack:
    """No idle behaviour (eyes open, head and gaze straight), ``n_frames`` at ``rate`` Hz."""
    return IdleTrack(rate=float(rate), blink=np.zeros((n_frames, 2)), head=np.zeros((n_frames, 3)),
                     gaze=np.zeros((n_frames, 2)), blinks=np.zeros((0, 2)))


def rotations(head: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (yaw, pitch, roll) rows (N, 3): R = Ry(yaw) Rx(-pitch) Rz(roll)."""
    h = np.asarray(head, np.float64).reshape(-1, 3)
    yaw, pitch, roll = h[:, 0], -h[:, 1], h[:, 2]
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    one, zero = np.ones_like(yaw), np.zeros_like(yaw)
    ry = np.stack([np.stack([cy, zero, sy], -1), np.stack([zero, one, zero], -1),
                   np.stack([-sy, zero, cy], -1)], -2)
    rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cp, -sp], -1),
                   np.stack([zero, sp, cp], -1)], -2)
    rz = np.stack([np.stack([cr, -sr, zero], -1), np.stack([sr, cr, zero], -1),
                   np.stack([zero, zero, one], -1)], -2)
    return ry @ rx @ rz


def pose_weight(y: np.ndarray, bottom: float, top: float) -> np.ndarray:
    """How much of the head rotation points at height ``y`` (N,) follow: 0 below ``bottom``, 1 above
    ``top``, smooth between (the neck bends; the shoulders stay)."""
    s = np.clip((np.asarray(y, np.float64) - bottom) / (top - bottom), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def apply_pose(vertices: np.ndarray, rot: np.ndarray, pivot: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Rotate vertices (T, N, 3) by ``rot`` (T, 3, 3) about ``pivot`` (3,), blended per vertex by
    ``weight`` (N,) or (T, N) (linear blend skinning with one bone: v + w (R (v - p) + p - v))."""
    v = np.asarray(vertices)
    v = v if v.dtype == np.float32 else v.astype(np.float64)
    w = np.asarray(weight, v.dtype)
    r = np.asarray(rot, v.dtype)
    p = np.asarray(pivot, v.dtype)
    # einsum with optimize is ~8x faster than a batched matmul of 3x3 matrices here, and in-place
    # arithmetic over whole arrays much faster than gathering the moving vertices.
    turned = np.einsum("tnj,tij->tni", v - p, r, optimize=True)
    turned += p
    turned -= v
    turned *= w[..., None] if w.ndim == 2 else w[None, :, None]
    turned += v
    return turned
