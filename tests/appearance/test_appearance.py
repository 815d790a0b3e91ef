"""Appearance model: rasteriser, shape-free warp, visibility weights, regression, inner mouth, bundle."""

from __future__ import annotations

import io

import numpy as np
import pytest
from lipsync.appearance import (
    AppearanceModel,
    RegressionAccumulator,
    ShapeFree,
    build_default_appearance,
    build_mouth,
    framing_camera,
    psnr,
    triangle_visibility,
)
from lipsync.appearance.mouth import MARGIN
from lipsync.appearance.raster import rasterize
from standins import sample_params, standin_shape_model


@pytest.fixture(scope="module")
def shape():
    return standin_shape_model()


@pytest.fixture(scope="module")
def model(shape):
    return build_default_appearance(shape, sample_params(24), texture_size=128, image_size=160)


def test_rasterize_square_coverage_and_barycentrics():
    pts = np.array([[2.0, 2.0], [10.0, 2.0], [10.0, 10.0], [2.0, 10.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    ras = rasterize(pts, tris, (12, 12))
    assert ras.mask.sum() == 64  # pixel centres 2.5 .. 9.5 in both axes
    assert ras.covered.sum() >= 64
    b = ras.bary[ras.mask]
    np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-6)
    # Interpolating the vertex coordinates gives back the pixel centres.
    xy = ras.interpolate(pts, tris)
    i, j = 5, 7
    np.testing.assert_allclose(xy[i, j], [j + 0.5, i + 0.5], atol=1e-5)


def test_rasterize_depth_keeps_the_nearest_triangle():
    pts = np.array([[0, 0], [20, 0], [0, 20], [0, 0], [20, 0], [0, 20]], float)
    tris = np.array([[0, 1, 2], [3, 4, 5]])
    depth = np.array([5, 5, 5, 1, 1, 1], float)
    ras = rasterize(pts, tris, (20, 20), depth=depth)
    assert set(np.unique(ras.tri[ras.mask])) == {1}
    assert ras.won[0] == 0 and ras.won[1] == ras.covered[1] > 0


def test_visibility_discards_hidden_and_back_facing_triangles():
    cam = framing_camera("face", 128)
    # Triangle 0 in front (z = 10), triangle 1 right behind it (z = 0), triangle 2 faces away.
    v = np.array([[-20, -20, 10], [20, -20, 10], [0, 20, 10],
                  [-20, -20, 0], [20, -20, 0], [0, 20, 0],
                  [40, -20, 0], [40, 20, 0], [60, -20, 0]], float)
    tris = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])  # the third is clockwise seen from the front
    w, _ = triangle_visibility(v, tris, cam)
    assert w.tolist() == [1.0, 0.0, 0.0]


def test_shape_free_warp_of_the_neutral_shape_is_the_identity():
    size = 64
    uv = np.array([[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    sf = ShapeFree(uv, tris, size)
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, (size, size, 3)).astype(np.float32)
    pts = np.stack([uv[:, 0] * size, (1 - uv[:, 1]) * size], 1)  # image == texture layout
    out = sf.warp(img, pts)
    np.testing.assert_allclose(out[sf.mask], img[sf.mask], atol=1e-3)
    # A shifted image is undone by the warp: the texture stays the same.
    shifted = np.roll(img, (3, 5), axis=(0, 1))
    out2 = sf.warp(shifted, pts + [5, 3])
    inner = sf.mask.copy()
    inner[:12] = inner[-12:] = False
    inner[:, :12] = inner[:, -12:] = False
    np.testing.assert_allclose(out2[inner], img[inner], atol=1e-3)


def test_regression_recovers_a_linear_texture_model_and_ignores_zero_weight_pixels():
    rng = np.random.default_rng(1)
    s, k, n = 8, 3, 40
    mean = rng.uniform(50, 200, (s, s, 3))
    coef = rng.normal(0, 10, (k, s, s, 3))
    params = rng.normal(0, 1, (n, k))
    acc = RegressionAccumulator(s, k)
    acc.set_center(np.zeros(k))
    for p in params:
        tex = mean + np.tensordot(p, coef, axes=1)
        w = np.ones((s, s))
        if rng.random() < 0.3:
            tex[0, 0] = 0.0  # an occluded pixel: garbage that must not count
            w[0, 0] = 0.0
        acc.add(tex, w, p)
    m, c, seen = acc.solve(np.ones(k))
    assert seen.all()
    np.testing.assert_allclose(m, mean, atol=0.05)
    np.testing.assert_allclose(c, coef, rtol=5e-3, atol=0.05)  # the light ridge shrinks by ~1e-3


def test_default_appearance_beats_the_mean_texture_on_held_out_frames(model):
    r = model.report
    assert r["held_out"] >= 3
    assert r["psnr_held_out_db"] > 35.0
    assert r["psnr_held_out_db"] > r["psnr_held_out_mean_only_db"] + 1.0


def test_jaw_opening_changes_the_lower_face_texture_more_than_the_upper(model):
    k = len(model.parameters)
    closed, opened = np.zeros(k), np.zeros(k)
    opened[model.parameters.index("jaw1")] = 2.5
    a = model.texture(closed).astype(float)
    b = model.texture(opened).astype(float)
    assert a.shape == (128, 128, 3) and model.texture(closed).dtype == np.uint8
    d = np.abs(a - b).mean(axis=-1)
    # Texel rows: 0 is the top of the uv layout (under the eyes), the mouth is about 1/3 down.
    upper, lower = d[:25].mean(), d[50:100].mean()
    assert lower > 3 * upper
    assert lower > 0.5


def test_texture_patch_matches_texture_and_outside_is_static(model):
    p = sample_params(1, len(model.parameters), seed=5)[0]
    r0, r1, c0, c1 = model.patch_box()
    full = model.texture(p).astype(int)
    np.testing.assert_array_less(np.abs(full[r0:r1, c0:c1] - model.texture_patch(p).astype(int)), 2)
    outside = np.ones(full.shape[:2], bool)
    outside[r0:r1, c0:c1] = False
    static = model.static_texture().astype(int)
    assert np.abs(full[outside] - static[outside]).max(initial=0) <= 1


def test_bundle_round_trip_is_within_quantisation_and_has_no_objects(model):
    section, arrays = model.to_bundle()
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as npz:
        loaded = AppearanceModel.from_bundle(section, {k: npz[k] for k in npz.files})
    p = sample_params(3, len(model.parameters), seed=7)
    for row in p:
        ref = model.texture(row).astype(float)
        est = loaded.texture(row).astype(float)
        assert psnr(ref, est, np.ones(ref.shape[:2])) > 40.0
    assert arrays["coefficients"].dtype == np.int8 and arrays["mean"].dtype == np.uint8
    # A 512 px model: mean + K int8 maps, about 5.5 MB: the clone stays far below 20 MB.
    assert 512 * 512 * 3 * (1 + len(model.parameters)) < 6_000_000


def test_from_bundle_rejects_mismatched_arrays(model):
    section, arrays = model.to_bundle()
    bad = dict(arrays, mean=arrays["mean"][:10])
    with pytest.raises(ValueError, match="mean"):
        AppearanceModel.from_bundle(section, bad)


def test_inner_mouth_follows_the_loop_and_the_jaw_and_stays_behind_the_skin(shape):
    mesh = shape.mesh
    neutral = shape.mean
    mouth = build_mouth(neutral, shape.triangles, mesh.mouth_opening, mesh.regions["chin"])
    k = len(shape.parameters)
    p = np.zeros((1, k))
    p[0, shape.parameters.index("jaw1")] = 2.0
    face = shape.reconstruct(p)[0]
    mv = mouth.frame_vertices(face)
    L = len(mesh.mouth_opening)
    np.testing.assert_allclose(mv[:L], face[mesh.mouth_opening], atol=1e-4)
    d = mouth.jaw_displacement(face)
    assert d[1] < -3.0  # the jaw went down
    rest = mouth.frame_vertices(neutral)
    moved = mv - rest
    carried = mouth.jaw_weight == 1.0
    np.testing.assert_allclose(moved[carried][:, 1], d[1], atol=1e-4)
    fixed = (mouth.jaw_weight == 0.0) & (np.arange(len(mv)) >= L)
    assert np.abs(moved[fixed]).max() < 1e-4
    # Every layer vertex that has skin in front of it at rest lies MARGIN mm behind it: use the
    # orthographic depth of the face at the vertex's (x, y).
    lo = neutral[:, :2].min(0) - 1
    res = 0.5
    px = np.stack([(neutral[:, 0] - lo[0]) / res, (neutral[:, :2].max(0)[1] + 1 - neutral[:, 1]) / res], 1)
    hgt = int(np.ceil((neutral[:, 1].max() + 1 - lo[1]) / res))
    wid = int(np.ceil((neutral[:, 0].max() + 1 - lo[0]) / res))
    ras = rasterize(px, shape.triangles, (hgt, wid), depth=-neutral[:, 2])
    z = ras.interpolate(neutral[:, 2:3], shape.triangles)[..., 0]
    pts = rest[L:]
    j = np.clip(((pts[:, 0] - lo[0]) / res).astype(int), 0, wid - 1)
    i = np.clip(((neutral[:, 1].max() + 1 - pts[:, 1]) / res).astype(int), 0, hgt - 1)
    cov = ras.tri[i, j] >= 0
    assert cov.any()
    assert np.all(pts[cov, 2] <= z[i[cov], j[cov]] - MARGIN + 0.5)
