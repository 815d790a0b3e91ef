"""Headless rendering and MP4 encoding (small sizes, few frames: CI has 2 cores)."""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
import pytest
from lipsync.appearance import framing_camera
from lipsync.errors import BadAudio, InvalidInput
from lipsync.render import Renderer, probe, render_mp4, validate_options, wav_bytes
from standins import Trajectories, demo_clone, syllables

SIZE = 256
MAGENTA = (255, 0, 255)


@pytest.fixture(scope="module")
def clone():
    return demo_clone(texture_size=128, n_images=16, image_size=160)


@pytest.fixture(scope="module")
def renderer():
    with Renderer(SIZE, framing="face", background=MAGENTA) as r:
        yield r


def _params(clone, **values: float) -> np.ndarray:
    p = np.zeros(len(clone.parameters))
    for name, v in values.items():
        p[clone.parameters.index(name)] = v
    return p


def _pixels(clone, region: str, size: int = SIZE) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the projected neutral vertices of a region."""
    px, _ = framing_camera("face", size).project(clone.shape.mean[clone.shape.mesh.regions[region]])
    return px[:, 1].astype(int), px[:, 0].astype(int)


@pytest.mark.parametrize("kwargs, field", [
    ({"size": 128}, "size"), ({"size": 2000}, "size"), ({"size": 257}, "size"), ({"size": "big"}, "size"),
    ({"fps": 24}, "fps"), ({"framing": "torso"}, "framing"), ({"background": (0, 0)}, "background"),
    ({"background": (0, 0, 300)}, "background"),
])
def test_out_of_range_options_name_the_field(kwargs, field):
    with pytest.raises(InvalidInput) as exc:
        validate_options(**kwargs)
    assert [e.field for e in exc.value.errors] == [field]


def test_valid_options_pass():
    o = validate_options(size=1080, fps=60, framing="head_and_shoulders", background=(1, 2, 3))
    assert (o.size, o.fps, o.framing, o.background) == (1080, 60, "head_and_shoulders", (1, 2, 3))


def test_frames_are_not_blank(renderer, clone):
    img = renderer.render(clone, _params(clone))
    assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8 and img.flags["C_CONTIGUOUS"]
    face = np.any(img != MAGENTA, axis=-1)
    assert 0.2 < face.mean() < 0.95
    assert img[face].std() > 5  # textured, not a flat colour
    # Upright: the nose (above the mouth) is drawn above the chin.
    nose_r, _ = _pixels(clone, "nose")
    chin_r, _ = _pixels(clone, "chin")
    assert nose_r.mean() < chin_r.mean()


def test_jaw1_changes_the_mouth_region_and_barely_the_rest(renderer, clone):
    a = renderer.render(clone, _params(clone)).astype(float)
    b = renderer.render(clone, _params(clone, jaw1=2.5)).astype(float)
    diff = np.abs(a - b).mean(axis=-1)
    r, c = _pixels(clone, "lips")
    mouth = diff[r.min():r.max() + 1, c.min():c.max() + 1].mean()
    r, c = _pixels(clone, "upper_face")
    upper = diff[r.min():r.max() + 1, c.min():c.max() + 1].mean()
    assert mouth > 10.0
    assert upper < 0.1 * mouth


def test_open_mouth_shows_no_hole(renderer, clone):
    for jaw in (1.0, 3.0):
        img = renderer.render(clone, _params(clone, jaw1=jaw, lips3=1.0))
        hole = np.all(img == MAGENTA, axis=-1)
        # Inside the projected inner lip loop nothing may be background.
        face = clone.shape.reconstruct(_params(clone, jaw1=jaw, lips3=1.0)[None])[0]
        loop = face[clone.appearance.mouth.loop]
        px, _ = framing_camera("face", SIZE).project(loop)
        r0, r1 = int(px[:, 1].min()) + 1, int(px[:, 1].max())
        c0, c1 = int(px[:, 0].min()) + 1, int(px[:, 0].max())
        assert r1 - r0 > 5  # the mouth is open
        assert not hole[r0:r1, c0:c1].any()
        # Teeth: bright, low-saturation pixels are visible in the opening.
        box = img[r0:r1, c0:c1].astype(int)
        teeth = (box.min(axis=-1) > 150) & (box.max(axis=-1) - box.min(axis=-1) < 50)
        assert teeth.any()


def test_renderer_changes_size_and_framing_in_place(clone):
    with Renderer(256, framing="face") as r:
        a = r.render(clone, _params(clone))
        r.configure(size=320, framing="head_and_shoulders")
        b = r.render(clone, _params(clone))
    assert a.shape == (256, 256, 3) and b.shape == (320, 320, 3)
    bg = np.array(r.options.background)
    # The wider framing shows more background.
    assert np.all(b == bg, axis=-1).mean() > np.all(a == bg, axis=-1).mean()


def test_mp4_has_the_expected_frames_rate_size_and_duration(tmp_path, renderer, clone):
    syn = syllables(1.0)  # 50 frames at 50 Hz
    out = tmp_path / "a.mp4"
    res = render_mp4(clone, syn, out, size=SIZE, fps=25, renderer=renderer)
    info = probe(out)
    assert res.frames == 25
    assert (info.width, info.height, info.fps, info.frames) == (SIZE, SIZE, 25.0, 25)
    assert (info.codec, info.pix_fmt) == ("h264", "yuv420p")
    assert abs(info.duration - 1.0) <= 1 / 25
    assert info.audio is None
    assert [p.name for p in tmp_path.iterdir()] == ["a.mp4"]  # no temporary file left


def test_mp4_with_audio_has_an_aac_stream_of_the_video_length(tmp_path, renderer, clone):
    syn = Trajectories(frames=syllables(0.8).frames, frame_rate=50.0)
    wav = tmp_path / "a.wav"
    wav.write_bytes(wav_bytes(0.9))  # 0.1 s longer than the labels: trimmed
    buf = io.BytesIO()
    res = render_mp4(clone, syn, buf, size=SIZE, fps=50, audio_wav=wav, renderer=renderer)
    out = tmp_path / "b.mp4"
    out.write_bytes(buf.getvalue())
    info = probe(out)
    assert res.audio and info.audio == "aac"
    assert info.frames == 40
    assert abs(info.duration - 0.8) <= 1 / 50 + 0.03  # AAC frames are 64 ms at 16 kHz
    assert info.start == 0.0


@pytest.mark.parametrize("audio, reason", [
    (b"this is not a wav file", "not a WAV file"),
    (wav_bytes(0.0), "empty"),
    (wav_bytes(2.0), "differs from the labels"),
])
def test_bad_audio_is_refused_with_a_clear_error(tmp_path, renderer, clone, audio, reason):
    out = tmp_path / "c.mp4"
    with pytest.raises(BadAudio) as exc:
        render_mp4(clone, syllables(1.0), out, size=SIZE, fps=25, audio_wav=audio, renderer=renderer)
    assert exc.value.errors[0].field == "audio"
    assert reason in exc.value.errors[0].reason
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_missing_audio_file_is_bad_audio(tmp_path, renderer, clone):
    with pytest.raises(BadAudio):
        render_mp4(clone, syllables(0.5), tmp_path / "d.mp4", size=SIZE, fps=25,
                   audio_wav=tmp_path / "none.wav", renderer=renderer)


def test_clone_without_appearance_cannot_be_rendered(tmp_path, renderer, clone):
    from lipsync.clone import Clone

    bare = Clone(meta=dict(clone.meta), control=None, shape=clone.shape)
    with pytest.raises(InvalidInput) as exc:
        render_mp4(bare, syllables(0.5), tmp_path / "e.mp4", size=SIZE, fps=25, renderer=renderer)
    assert exc.value.errors[0].field == "clone/appearance"
    assert not any(Path(tmp_path).iterdir())


def test_no_shader_is_compiled_per_frame(renderer, clone):
    list(renderer.frames(clone, syllables(0.2).frames))
    st = renderer._state
    n = len(st.renderer._program_cache._stable)
    list(renderer.frames(clone, syllables(0.4).frames))
    assert len(st.renderer._program_cache._stable) == n <= 4
    assert os.environ.get("PYOPENGL_PLATFORM") in ("osmesa", "egl")


@pytest.fixture(scope="module")
def clone_dir(tmp_path_factory, clone):
    """A complete clone on disk: synthetic control model + the stand-in shape + appearance."""
    from lipsync.clone import Clone, save_clone
    from lipsync.control import TrainConfig, train
    from lipsync.control.synthetic import make_corpus
    from lipsync.shape.model import ShapeModel

    corpus = make_corpus(20)
    control = train(corpus, TrainConfig(n_iterations=1), progress=False)
    sh = clone.shape
    shape = ShapeModel(parameters=list(sh.parameters), mean=sh.mean, basis=sh.basis, triangles=sh.triangles,
                       uv=sh.uv, regions=sh.mesh.regions, mouth_opening=sh.mesh.mouth_opening)
    meta = {"name": "t", "frame_rate": 50.0, "parameters": list(corpus.parameters), "phone_set": "internal"}
    out = tmp_path_factory.mktemp("clone") / "t"
    save_clone(out, Clone(meta=meta, control=control, shape=shape, appearance=clone.appearance))
    return out


def test_cli_render_writes_the_mp4_with_audio(tmp_path, clone_dir):
    from lipsync.cli import app
    from lipsync.labels import write_htk
    from lipsync.segments import from_durations
    from typer.testing import CliRunner

    segs = from_durations([("pau", 0.2), ("hh", 0.08), ("ah", 0.12), ("l", 0.07), ("ow", 0.2), ("pau", 0.13)])
    lab = tmp_path / "u.lab"
    lab.write_text(write_htk(segs))
    wav = tmp_path / "u.wav"
    wav.write_bytes(wav_bytes(0.8))
    out = tmp_path / "u.mp4"
    res = CliRunner().invoke(app, ["render", "--model", str(clone_dir), str(lab), "--audio", str(wav),
                                   "--size", "256", "--fps", "25", "-o", str(out)])
    assert res.exit_code == 0, res.output
    info = probe(out)
    assert (info.frames, info.width, info.audio) == (20, 256, "aac")
    bad = CliRunner().invoke(app, ["render", "--model", str(clone_dir), str(lab), "--size", "100",
                                   "-o", str(tmp_path / "x.mp4")])
    assert bad.exit_code == 2 and "size" in bad.output


def test_cli_say_speaks_with_festival(tmp_path, clone_dir):
    import shutil

    from lipsync.cli import app
    from typer.testing import CliRunner

    if shutil.which("festival") is None:
        pytest.skip("festival is not installed")
    out = tmp_path / "s.mp4"
    res = CliRunner().invoke(app, ["say", "Hello there.", "--model", str(clone_dir), "--size", "256",
                                   "--fps", "25", "-o", str(out)])
    assert res.exit_code == 0, res.output
    info = probe(out)
    assert info.audio == "aac" and info.frames > 10


def test_concurrent_renders_on_one_renderer_keep_their_own_options(tmp_path, renderer, clone):
    from concurrent.futures import ThreadPoolExecutor

    def job(size: int) -> int:
        out = tmp_path / f"{size}.mp4"
        render_mp4(clone, syllables(0.4), out, size=size, fps=25, renderer=renderer)
        return probe(out).width

    with ThreadPoolExecutor(2) as ex:
        assert list(ex.map(job, [256, 320, 256])) == [256, 320, 256]


def test_texture_patch_upload_matches_pyrenders_own_upload(renderer, clone):
    import copy

    from lipsync.clone import Clone

    center = clone.appearance.center.astype(float)
    frozen = copy.copy(clone.appearance)
    frozen._patch = (0, 0, 0, 0)  # no per-frame upload: pyrender's initial upload only
    still = Clone(meta=dict(clone.meta), control=None, shape=clone.shape, appearance=frozen)
    a = renderer.render(still, center).astype(int)
    b = renderer.render(clone, center).astype(int)  # same texture, through the flipped RGBA patch
    assert np.abs(a - b).max() <= 2
    c = renderer.render(clone, center + 2.0).astype(int)
    assert np.abs(a - c).max() > 20  # and the patch does change the picture


def test_empty_or_non_finite_trajectories_are_invalid(tmp_path, renderer, clone):
    k = len(clone.parameters)
    for frames in (np.zeros((0, k)), np.full((10, k), np.nan)):
        with pytest.raises(InvalidInput) as exc:
            render_mp4(clone, Trajectories(frames, 50.0), tmp_path / "f.mp4", size=SIZE, renderer=renderer)
        assert exc.value.errors[0].field == "frames"
    assert not any(tmp_path.iterdir())


def test_float_wav_is_accepted(tmp_path):
    import struct

    from lipsync.render import check_wav

    rate, n = 16000, 8000
    data = np.zeros(n, np.float32).tobytes()
    fmt = struct.pack("<HHIIHH", 3, 1, rate, rate * 4, 4, 32)
    body = (b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt
            + b"data" + struct.pack("<I", len(data)) + data)
    path = tmp_path / "f.wav"
    path.write_bytes(b"RIFF" + struct.pack("<I", len(body)) + body)
    info = check_wav(path, 0.5, tmp_path)
    assert abs(info.duration - 0.5) < 1e-9 and info.sample_rate == rate
    with pytest.raises(BadAudio):
        check_wav(path, 2.0, tmp_path)


def test_labels_duration_sets_the_frame_count_at_60_fps(tmp_path, renderer, clone):
    # 0.309 s of labels: 15 trajectory frames at 50 Hz (0.300 s) would give 18 frames at 60 fps,
    # the labels' own end gives round(0.309 * 60) = 19.
    syn = Trajectories(frames=syllables(0.3).frames, frame_rate=50.0)
    out = tmp_path / "g.mp4"
    res = render_mp4(clone, syn, out, size=SIZE, fps=60, renderer=renderer, duration=0.309)
    assert res.frames == 19 == probe(out).frames
    with pytest.raises(InvalidInput):
        render_mp4(clone, syn, out, size=SIZE, fps=60, renderer=renderer, duration=-1.0)


def test_frames_after_the_first_are_drawn_as_pyrender_draws_them(renderer, clone):
    # The first frame of a call goes through pyrender's forward pass, the later ones through the
    # DrawPlan of its GL calls (lipsync.render.plan): the same parameters must give the same pixels.
    p = _params(clone, jaw1=1.5, lips2=-1.0)
    frames = list(renderer.frames(clone, np.stack([p, p, p])))
    assert renderer._state is not None and renderer._state.plan is not None
    assert np.array_equal(frames[0], frames[1]) and np.array_equal(frames[1], frames[2])
    moved = list(renderer.frames(clone, np.stack([p, _params(clone, jaw1=-1.5)])))
    assert np.abs(moved[0].astype(int) - moved[1].astype(int)).max() > 20  # and the plan draws anew


def test_texture_level_follows_the_texels_per_pixel(clone):
    from lipsync.appearance.model import texture_level

    shape = clone.shape
    neutral = shape.reconstruct(np.zeros((1, len(shape.parameters))))[0]

    def level(framing: str, size: int, texture: int) -> int:
        return texture_level(neutral, shape.triangles, shape.uv, texture, framing_camera(framing, size))

    # a 1024-texel texture seen small is reduced; a 128-texel one at 720 px is not
    assert level("head_and_shoulders", 256, 1024) == 2
    assert level("face", 720, 128) == 0
    assert level("head", 256, 1024) >= level("head", 720, 1024)
    assert level("head", 512, 1024) > level("face", 512, 1024)


def test_a_reduced_texture_is_the_box_mean_of_the_full_one(clone):
    app = clone.appearance
    half = app.reduced(1)
    assert half.size == app.size // 2
    rng = np.random.default_rng(3)
    for _ in range(3):
        p = app.center + rng.normal(0, 1, len(app.parameters)) * app.scale
        full = app.texture_float(p)
        box = full.reshape(half.size, 2, half.size, 2, 3).mean(axis=(1, 3))
        assert np.abs(half.texture_float(p) - box).max() < 1e-3
    assert app.reduced(0) is app
    with pytest.raises(ValueError):
        app.reduced(4)  # 128 / 16 texels is below the smallest texture
