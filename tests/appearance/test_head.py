"""The default clone's whole head (lipsync.appearance.head) and the idle behaviour (lipsync.idle):
geometry without GL, then a few small renders (256 px, few frames)."""

from __future__ import annotations

import numpy as np
import pytest
from lipsync.appearance import framing_camera
from lipsync.appearance.head import border_loop, build_whole_head, hair_mask, head_for
from lipsync.idle import idle_track, still_track
from lipsync.render import Renderer
from lipsync.shape.facemesh import build_face_mesh
from standins import demo_clone, syllables

SIZE = 256
BG = (255, 0, 255)


@pytest.fixture(scope="module")
def clone():
    return demo_clone(texture_size=128, n_images=16, image_size=160)


@pytest.fixture(scope="module")
def renderer():
    with Renderer(SIZE, framing="head", background=BG) as r:
        yield r


def test_border_is_the_outer_ring_of_the_default_mesh():
    m = build_face_mesh()
    loop = border_loop(m.triangles, m.vertices)
    n = 60
    assert sorted(loop.tolist()) == list(range(len(m.vertices) - n, len(m.vertices)))


def test_shell_starts_on_the_border_and_follows_it_when_the_jaw_opens(clone):
    head = head_for(clone)
    b = len(head.border)
    neutral = clone.shape.mean
    assert np.allclose(head.vertices[:b], neutral[head.border], atol=1e-4)
    k = clone.parameters.index("jaw1")
    p = np.zeros((1, len(clone.parameters)))
    p[0, k] = 3.0
    face = clone.shape.reconstruct(p)
    moved = face[0, head.border] - neutral[head.border]
    assert np.abs(moved).max() > 0.5  # the stand-in jaw moves the border (neck and jaw line)
    hv = head.frame_vertices(face)
    # No crack: ring 0 of the shell is exactly where the face's border went.
    assert np.allclose(hv[0, :b], face[0, head.border], atol=1e-3)
    # And the first ring moves almost as much (the following fades out, it does not jump).
    ring1 = hv[0, b:b + 2 * b] - head.vertices[b:b + 2 * b]
    assert np.abs(ring1).max() > 0.5 * np.abs(moved).max()


def test_the_head_is_deterministic_and_closed_over_its_columns(clone):
    m = build_face_mesh()
    a = build_whole_head(m.vertices, m.triangles, m.uv)
    b = build_whole_head(m.vertices, m.triangles, m.uv)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.colors, b.colors)
    assert a.triangles.max() < len(a.vertices) and a.triangles.min() >= 0
    # Hair on top, skin in front of the eyes' level.
    top = a.vertices[np.argmax(a.vertices[:, 1])]
    assert hair_mask(top[None].astype(float))[0] == 1.0


def test_eyelids_close_over_the_eyeballs(clone):
    head = head_for(clone)
    face = clone.shape.mean[None]
    a, b = head.lids
    open_ = head.frame_vertices(face, blink=np.zeros(1))[0, a:b]
    shut = head.frame_vertices(face, blink=np.ones(1))[0, a:b]
    upper = head.lid_upper
    # The upper lid's edge comes down below the eye centre, onto the lower lid.
    edge = head.lid_uv[:, 2] == 0
    centre = np.abs(head.lid_uv[:, 1]) < 0.05
    for e in range(2):
        sel = edge & centre & upper & (head.lid_uv[:, 0] == e)
        assert (open_[sel, 1] > head.eyes[e, 1] + 3).all()
        assert (shut[sel, 1] < head.eyes[e, 1] - 3).all()


def test_idle_track_is_seeded_and_blinks_every_two_to_six_seconds():
    a = idle_track(30.0, 50.0, seed=7)
    b = idle_track(30.0, 50.0, seed=7)
    c = idle_track(30.0, 50.0, seed=8)
    assert np.array_equal(a.blink, b.blink) and np.array_equal(a.head, b.head)
    assert not np.array_equal(a.blink, c.blink)
    starts = a.blinks[:, 0]
    durations = a.blinks[:, 1] - a.blinks[:, 0]
    assert 5 <= len(starts) <= 15
    gaps = np.diff(starts) - durations[:-1]
    # (each blink moves by up to half a frame to put its shut phase on a frame)
    assert gaps.min() >= 2.0 - 0.02 and gaps.max() <= 6.0 + 0.02
    assert durations.min() >= 0.1 and durations.max() <= 0.3
    assert np.abs(a.head).max() < np.radians(4) and np.abs(a.head).max() > np.radians(0.5)
    # Every blink shows fully shut eyes on some frame, even at 25 fps.
    for seed in range(20):
        t = idle_track(6.0, 25.0, seed=seed)
        assert len(t.blinks) >= 1
        for s, e in t.blinks[t.blinks[:, 1] < 6.0 - 0.04]:  # not one the end cuts off
            frames = t.blink[int(np.floor(s * 25)):int(np.ceil(e * 25)) + 1, 0]
            assert frames.max() > 0.99


def _box(px: np.ndarray, r: int = 2) -> tuple[slice, slice]:
    c, rr = int(round(px[0])), int(round(px[1]))
    return slice(rr - r, rr + r + 1), slice(c - r, c + r + 1)


def test_a_rendered_frame_shows_a_whole_head(renderer, clone):
    head = head_for(clone)
    img = renderer.render(clone, np.zeros(len(clone.parameters)), idle=still_track(1, 50)).astype(int)
    cam = framing_camera("head", SIZE)
    (eye_px, _), (fore_px, _) = cam.project(head.eyes), cam.project(np.array([[0.0, 125.0, -20.0]]))
    skin = img[_box(fore_px[0], 3)].reshape(-1, 3).mean(0)
    assert not np.any(np.all(img[_box(fore_px[0], 3)] == BG, axis=-1))
    for e in range(2):
        patch = img[_box(eye_px[e], 2)].reshape(-1, 3)
        # Iris and pupil: much darker than the forehead's skin.
        assert patch.mean(0).sum() < 0.6 * skin.sum()
    # Hair: the top of the head is dark brown, not skin and not background.
    shell = head.vertices
    hair = shell[(hair_mask(shell.astype(float)) > 0.99) & (shell[:, 2] > -40) & (shell[:, 1] > 150)]
    hair_px, _ = cam.project(hair.mean(0)[None])
    h = img[_box(hair_px[0], 2)].reshape(-1, 3).mean(0)
    assert h.sum() < 0.5 * skin.sum() and abs(h - BG).sum() > 200
    # Ears stand out of the silhouette on both sides: their outermost point is drawn, and the same
    # column is background higher up, beside the skull.
    for side in (-1, 1):
        ear = shell[(np.abs(shell[:, 1] - 56) < 8) & (side * shell[:, 0] > 0)]
        tip = ear[np.argmax(side * ear[:, 0])]
        tip_px, _ = cam.project(np.array([tip - [side * 1.5, 0, 0]]))
        r, c = int(round(tip_px[0, 1])), int(round(tip_px[0, 0]))
        assert not np.all(img[r, c] == BG)
        above, _ = cam.project(np.array([[tip[0], 118.0, tip[2]]]))
        assert np.all(img[int(above[0, 1]), c] == BG)
    # Brows: dark above each eye.
    for e in range(2):
        brow_px, _ = cam.project(np.array([[head.eyes[e, 0], 99.0, head.eyes[e, 2] + 14.0]]))
        column = img[int(brow_px[0, 1]) - 6:int(brow_px[0, 1]) + 7, int(round(brow_px[0, 0]))]
        assert column.sum(1).min() < 0.55 * skin.sum()


def test_six_seconds_of_speech_move_the_mouth_and_blink_the_eyes(renderer, clone):
    fps = 25
    syn = syllables(6.0)
    from lipsync.resample import resample

    _, params = resample(syn.frames, 50.0, fps, 6.0, check=False)
    track = idle_track(6.0, fps, seed=3, n_frames=len(params))
    head = head_for(clone)
    cam = framing_camera("head", SIZE)
    eye_px, _ = cam.project(head.eyes)
    mouth_px, _ = cam.project(np.array([[0.0, -3.0, 10.0]]))
    eyes, mouth = [], []
    for frame in renderer.frames(clone, params, idle=track):
        f = frame[..., :3].astype(int)
        eyes.append(np.mean([f[_box(eye_px[e], 2)].mean() for e in range(2)]))
        mouth.append(f[_box(mouth_px[0], 3)].mean())
    eyes_a, mouth_a = np.array(eyes), np.array(mouth)
    shut = track.blink[:, 0] > 0.99
    assert shut.any() and (~shut).any()
    # Closed lids (skin) are much brighter than the iris and pupil.
    assert eyes_a[shut].min() > eyes_a[track.blink[:, 0] < 0.01].mean() + 25
    assert mouth_a.max() - mouth_a.min() > 30


def test_idle_is_optional_and_reproducible(renderer, clone):
    p = np.zeros((3, len(clone.parameters)))
    t = idle_track(1.0, 50, seed=1, n_frames=3)
    a = [f.copy() for f in renderer.frames(clone, p, idle=t)]
    b = [f.copy() for f in renderer.frames(clone, p, idle=t)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    with pytest.raises(ValueError):
        list(renderer.frames(clone, np.zeros((5, len(clone.parameters))), idle=t))


def test_a_longer_idle_track_starts_with_the_shorter_one():
    a, b = idle_track(3.0, 50, seed=4), idle_track(9.0, 50, seed=4)
    n = len(a)
    assert np.array_equal(a.blink, b.blink[:n]) and np.array_equal(a.head, b.head[:n])
    assert np.array_equal(a.gaze, b.gaze[:n])


def test_triangles_left_out_of_the_draw_face_away_from_every_framing(clone):
    # WholeHead.front_triangles drops the back of the skull; with the head turned by up to three
    # times the idle amplitude, no dropped triangle may face any framing's camera.
    from lipsync.appearance.camera import FRAMINGS
    from lipsync.idle import HEAD_AMPLITUDE, rotations

    head = head_for(clone)
    eyes = np.array([framing_camera(name, SIZE).eye for name in FRAMINGS])
    kept = {tuple(t) for t in head.front_triangles(eyes).tolist()}
    dropped = np.array([t for t in head.triangles.tolist() if tuple(t) not in kept])
    assert len(dropped) > len(head.triangles) // 5  # the back of the head is not drawn
    v = head.vertices.astype(float)
    for yaw in (-3, 0, 3):
        for pitch in (-3, 3):
            rot = rotations(np.radians([[yaw * HEAD_AMPLITUDE[0], pitch * HEAD_AMPLITUDE[1], 0.0]]))[0]
            w = (v - np.array([0.0, -95.0, -75.0])) @ rot.T + np.array([0.0, -95.0, -75.0])
            n = np.cross(w[dropped[:, 1]] - w[dropped[:, 0]], w[dropped[:, 2]] - w[dropped[:, 0]])
            centre = w[dropped].mean(axis=1)
            for eye in eyes:
                assert np.all(np.einsum("fd,fd->f", n, eye - centre) <= 0)
