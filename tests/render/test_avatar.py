"""The caller's avatar (lipsync.avatar, render.avatar_gl): GLBs the tests build themselves
(glb_support: trimesh + pygltflib), their validation, and small renders (256 px, few frames)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from glb_support import EYES, MOUTH_AT, build_glb, png
from lipsync.avatar import avatar_ids, canonical_target, load_avatar, read_avatar_file
from lipsync.errors import BadAvatar, NotFound, PayloadTooLarge
from lipsync.render import Renderer, probe, render_mp4, wav_bytes
from lipsync.render.avatar_gl import avatar_camera

SIZE = 256
JD3 = Path(__file__).resolve().parents[2] / "models" / "jd3"


@pytest.fixture(scope="module")
def avatar():
    return load_avatar(build_glb("arkit"), "test")


@pytest.fixture(scope="module")
def renderer():
    with Renderer(SIZE, framing="head") as r:
        yield r


def test_a_glb_with_arkit_targets_loads(avatar):
    assert avatar.drives_mouth_with == "arkit"
    assert {"jawOpen", "mouthClose", "eyeBlinkLeft", "eyeBlinkRight"} <= set(avatar.arkit)
    prim = avatar.primitives[0]
    # Metres became millimetres; the face box holds the lips and lids the targets move.
    assert 1400 < prim.positions[:, 1].mean() < 1700
    lo, hi = avatar.face_box
    assert lo[1] < MOUTH_AT[1] * 1000 < hi[1] and lo[1] < EYES[0, 1] * 1000 < hi[1]


def test_sparse_morph_targets_read_the_same(avatar):
    sparse = load_avatar(build_glb("arkit", sparse=True))
    np.testing.assert_allclose(sparse.primitives[0].targets, avatar.primitives[0].targets)


def test_oculus_viseme_names_are_accepted():
    a = load_avatar(build_glb("oculus"))
    assert a.drives_mouth_with == "oculus"
    assert {"sil", "PP", "aa", "oh"} <= set(a.oculus)
    assert canonical_target("blendShape1.jawOpen") == ("arkit", "jawOpen")
    assert canonical_target("viseme_U") == ("oculus", "ou")
    assert canonical_target("viseme_zz") is None


def _glb(doc: dict, binary: bytes = b"") -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary += b"\0" * (-len(binary) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(binary), 0x004E4942) + binary
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


@pytest.mark.parametrize("data, field, words", [
    (b"hello, not a model at all", "avatar", "not a GLB"),
    (b"glTF" + struct.pack("<II", 1, 20) + b"\0" * 8, "avatar/version", "version 1"),
    (_glb({"asset": {"version": "2.0"}}), "avatar/meshes", "no mesh"),
    (b"glTF" + struct.pack("<II", 2, 28) + struct.pack("<II", 8, 0x4E4F534A) + b"{nope!!}", "avatar", "JSON"),
    (_glb({"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 5}}]}]}), "avatar/accessors/5", "accessor"),
])
def test_malformed_glbs_are_refused_naming_the_field(data, field, words):
    with pytest.raises(BadAvatar) as exc:
        load_avatar(data)
    assert [e.field for e in exc.value.errors] == [field]
    assert words in str(exc.value)
    assert exc.value.status == 422


def test_no_usable_morph_targets_lists_what_is_missing_and_what_was_found():
    with pytest.raises(BadAvatar) as exc:
        load_avatar(build_glb("none"))
    err = exc.value.errors[0]
    assert err.field == "avatar/morph_targets"
    assert "jawOpen" in err.reason and "viseme_" in err.reason and "smile" in err.reason


def test_unreadable_textures_and_size_limits_are_refused():
    with pytest.raises(BadAvatar) as exc:
        load_avatar(build_glb("arkit", texture=b"\x89PNG but not really"))
    assert exc.value.errors[0].field == "avatar/images/0"
    data = build_glb("arkit")
    with pytest.raises(PayloadTooLarge) as big:
        load_avatar(data, max_bytes=len(data) - 1)
    assert big.value.errors[0].field == "avatar" and big.value.status == 413


def test_server_side_avatars_by_id(tmp_path):
    (tmp_path / "alice.glb").write_bytes(build_glb("arkit"))
    (tmp_path / "notes.txt").write_text("x")
    assert avatar_ids(tmp_path) == ["alice"] and avatar_ids(None) == []
    assert read_avatar_file(tmp_path, "alice").name == "alice"
    with pytest.raises(NotFound):
        read_avatar_file(tmp_path, "bob")


def _at(avatar, framing, points_m):
    px, _ = avatar_camera(avatar, framing, SIZE).project(np.asarray(points_m) * 1000.0)
    return px.round().astype(int)


def _patch(img, p, r=3):
    return img[p[1] - r:p[1] + r + 1, p[0] - r:p[0] + r + 1].astype(int)


def test_targets_move_the_mouth_and_close_the_eyes(avatar, renderer):
    w = np.zeros((3, len(avatar.target_names)))
    w[1, avatar.arkit["jawOpen"]] = 1.0
    w[2, avatar.arkit["eyeBlinkLeft"]] = w[2, avatar.arkit["eyeBlinkRight"]] = 1.0
    rest, jaw, blink = (f[..., :3].copy() for f in renderer.avatar_frames(avatar, w))
    m = _at(avatar, "head", [MOUTH_AT - [0, 0.006, 0]])[0]
    assert np.abs(_patch(rest, m) - _patch(jaw, m)).mean() > 40
    for e in _at(avatar, "head", EYES):
        assert _patch(rest, e).mean() < 60  # the dark eye
        assert _patch(blink, e).mean() > _patch(rest, e).mean() + 60  # the lid over it
    # A textured avatar renders too (texture x lighting).
    t = load_avatar(build_glb("arkit", texture=png((40, 200, 40))))
    img = next(iter(renderer.avatar_frames(t, np.zeros((1, len(t.target_names))))))
    fore = _at(t, "head", [[0.0, 1.68, 0.08]])[0]
    g = _patch(img[..., :3], fore).mean(axis=(0, 1))
    assert g[1] > g[0] + 40 and g[1] > g[2] + 40


def test_back_faces_are_culled_as_gltf_says_and_mirrored_nodes_keep_their_fronts(renderer):
    # glTF materials are single-sided unless they say doubleSided: culling the back faces of a
    # closed mesh must change no pixel, and under a mirroring node the front faces are the ones
    # wound clockwise in the mesh's own space (counter-clockwise once placed).
    def frame(**kw):
        av = load_avatar(build_glb("arkit", **kw))
        w = np.zeros((1, len(av.target_names)))
        w[0, av.arkit["jawOpen"]] = 0.6
        return av, next(iter(renderer.avatar_frames(av, w)))[..., :3].astype(int)

    culled, a = frame()
    both, b = frame(double_sided=True)
    mirrored, c = frame(mirrored=True)
    assert not culled.primitives[0].double_sided and both.primitives[0].double_sided
    assert np.abs(a - b).max() <= 1
    assert np.abs(a - c).mean() < 0.5  # the same picture (culling the mirrored mesh's fronts would
    _, d = frame(mirrored=True, double_sided=False)  # leave holes: the background shows through)
    assert np.array_equal(c, d)


@pytest.mark.skipif(not (JD3 / "manifest.json").is_file(), reason="models/jd3 is not in this checkout")
@pytest.mark.parametrize("kind", ["arkit", "oculus"])
def test_an_avatar_mp4_says_m_and_aa_and_blinks(tmp_path, renderer, kind):
    """The default clone drives the avatar through its ARKit (or, for a viseme-only avatar, Oculus)
    output: the lips close on /m/ and open on /aa/; the idle behaviour blinks; the MP4 has the audio
    and the labels' duration."""
    import imageio_ffmpeg
    from lipsync.clone import load_clone
    from lipsync.idle import idle_track
    from lipsync.segments import from_durations

    avatar = load_avatar(build_glb(kind))
    assert avatar.drives_mouth_with == kind
    clone = load_clone(JD3)
    segs = from_durations([("pau", 0.3), ("m", 0.25), ("aa", 0.35), ("m", 0.25), ("aa", 0.35), ("pau", 1.5)])
    syn = clone.control.synthesize(segs, "phmm")
    end = segs[-1].end
    fps = 25
    wav = wav_bytes(end)
    out = tmp_path / "avatar.mp4"
    res = render_mp4(clone, syn, out, size=SIZE, fps=fps, avatar=avatar, audio_wav=wav, duration=end,
                     renderer=renderer, seed=5)
    info = probe(out)
    assert info.frames == res.frames == round(end * fps) and info.audio == "aac"
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    w, h = meta["size"]
    frames = np.stack([np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader])
    m = _at(avatar, "head", [MOUTH_AT - [0, 0.006, 0]])[0]
    mouth = np.array([_patch(f, m).mean() for f in frames])
    t = (np.arange(len(frames)) + 0.5) / fps
    g = syn.gestures
    mid = [(s.start + s.end) / 2 for s in g]
    at_m = [mouth[np.argmin(np.abs(t - mid[k]))] for k in (1, 3)]
    at_aa = [mouth[np.argmin(np.abs(t - mid[k]))] for k in (2, 4)]
    # Open: the dark mouth shows; closed: the lips cover it (every /m/ brighter than every /aa/).
    assert min(at_m) > max(at_aa) + 10 and np.mean(at_m) > np.mean(at_aa) + 20
    track = idle_track(res.frames / fps, fps, 5, n_frames=res.frames)
    shut = track.blink[:, 0] > 0.99
    assert shut.any()
    eye = _at(avatar, "head", EYES)[0]
    eyes = np.array([_patch(f, eye).mean() for f in frames])
    assert eyes[shut].min() > eyes[track.blink[:, 0] < 0.01].mean() + 40


@pytest.mark.skipif(not (JD3 / "manifest.json").is_file(), reason="models/jd3 is not in this checkout")
def test_cli_renders_an_avatar_and_refuses_a_bad_one(tmp_path):
    from lipsync.cli import app
    from lipsync.labels import write_htk
    from lipsync.segments import from_durations
    from typer.testing import CliRunner

    lab = tmp_path / "u.lab"
    lab.write_text(write_htk(from_durations([("pau", 0.2), ("m", 0.1), ("aa", 0.2), ("pau", 0.3)])))
    glb = tmp_path / "me.glb"
    glb.write_bytes(build_glb("arkit"))
    out = tmp_path / "u.mp4"
    args = ["render", "--model", str(JD3), str(lab), "--size", "256", "--fps", "25", "--seed", "2"]
    res = CliRunner().invoke(app, [*args, "--avatar", str(glb), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert probe(out).frames == 20
    glb.write_bytes(b"not a model")
    bad = CliRunner().invoke(app, [*args, "--avatar", str(glb), "-o", str(tmp_path / "x.mp4")])
    assert bad.exit_code != 0 and "not a GLB" in bad.output and not (tmp_path / "x.mp4").exists()


@pytest.mark.skipif(not (JD3 / "manifest.json").is_file(), reason="models/jd3 is not in this checkout")
def test_live_arkit_stream_blinks_like_the_whole_utterance():
    from lipsync.core import LipsyncService, PhoneSpec, TrajectoryRequest
    from lipsync.settings import Settings
    from lipsync.streaming import StreamOptions

    svc = LipsyncService(Settings(models=JD3, workers=0), start_renderer=False)
    try:
        specs = [PhoneSpec(p, start=a, end=b) for p, a, b in
                 [("pau", 0, 0.3), ("m", 0.3, 0.5), ("aa", 0.5, 0.9), ("pau", 0.9, 4.0)]]
        whole = svc.trajectories(TrajectoryRequest(phones=specs, target="arkit", frame_rate=50.0))
        live = svc.open_stream(StreamOptions(target="arkit", frame_rate=50.0))
        got = np.concatenate([c.output.frames for c in [*(live.feed([s]) for s in specs), live.finish()]])
        k = whole.parameters.index("eyeBlinkLeft")
        assert whole.frames[:, k].max() == 1.0  # a blink within the 4 s
        np.testing.assert_allclose(got[:, k], whole.frames[:, k], atol=1e-12)
    finally:
        svc.close()
