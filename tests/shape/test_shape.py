"""Face mesh and guided-PCA shape model."""

from __future__ import annotations

import numpy as np
import pytest
from lipsync.shape.facemesh import FaceMesh, build_face_mesh, projected_areas


@pytest.fixture(scope="module")
def mesh() -> FaceMesh:
    return build_face_mesh()


def _point_in_polygon(p: np.ndarray, poly: np.ndarray) -> bool:
    x, y = p
    inside = False
    n = len(poly)
    for i in range(n):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def test_mesh_sizes_and_types(mesh: FaceMesh) -> None:
    assert 400 <= mesh.vertices.shape[0] <= 900
    assert mesh.vertices.dtype == np.float64 and mesh.vertices.shape[1] == 3
    assert mesh.triangles.dtype == np.int32 and mesh.triangles.shape[1] == 3
    assert mesh.triangles.min() >= 0 and mesh.triangles.max() < mesh.vertices.shape[0]
    assert np.all((mesh.uv >= 0) & (mesh.uv <= 1)) and mesh.uv.shape == (mesh.vertices.shape[0], 2)
    # every vertex is used by some triangle
    assert len(np.unique(mesh.triangles)) == mesh.vertices.shape[0]


def test_triangles_counter_clockwise_from_front(mesh: FaceMesh) -> None:
    assert np.all(projected_areas(mesh.vertices, mesh.triangles) > 0)
    # The face normals point to the camera (+z) on the front of the face.
    n = mesh.vertex_normals()
    front = mesh.regions["cheeks"]
    assert np.mean(n[front, 2] > 0) > 0.9


def test_manifold_edges(mesh: FaceMesh) -> None:
    # Each directed edge occurs once (consistent orientation): no edge is shared by two triangles
    # in the same direction.
    t = mesh.triangles
    edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    assert len({tuple(e) for e in edges}) == len(edges)


def test_regions_present(mesh: FaceMesh) -> None:
    for name in ("upper_lip_outer", "upper_lip_inner", "lower_lip_outer", "lower_lip_inner",
                 "lip_corners", "chin", "jaw_line", "cheeks", "nose", "larynx", "skin"):
        idx = mesh.regions[name]
        assert len(idx) > 0, name
        assert idx.max() < mesh.vertices.shape[0]
    v = mesh.vertices
    assert v[mesh.regions["upper_lip_outer"], 1].mean() > v[mesh.regions["lower_lip_outer"], 1].mean()
    assert v[mesh.regions["nose"], 2].max() > v[mesh.regions["lips"], 2].max()  # nose tip is ahead
    assert v[mesh.regions["larynx"], 1].max() < v[mesh.regions["chin"], 1].min()


def test_mouth_opening_is_a_hole(mesh: FaceMesh) -> None:
    loop = mesh.vertices[mesh.mouth_opening, :2]
    # ordered loop: consecutive points are close, and it is counter-clockwise (positive area)
    steps = np.linalg.norm(np.diff(np.vstack([loop, loop[:1]]), axis=0), axis=1)
    assert steps.max() < 5.0
    area = 0.5 * np.sum(loop[:, 0] * np.roll(loop[:, 1], -1) - np.roll(loop[:, 0], -1) * loop[:, 1])
    assert area > 10.0
    cents = mesh.vertices[mesh.triangles, :2].mean(axis=1)
    near = np.flatnonzero(np.linalg.norm(cents, axis=1) < 30)
    assert not any(_point_in_polygon(cents[i], loop) for i in near)
    assert set(mesh.mouth_opening) <= set(mesh.regions["upper_lip_inner"]) | set(
        mesh.regions["lower_lip_inner"]) | set(mesh.regions["lip_corners"])


# --- guided PCA ------------------------------------------------------------------------------------

def _synthetic_markers(mesh: FaceMesh, t: int = 400, seed: int = 0, noise: float = 0.0) -> np.ndarray:
    """Frames (T, V, 3): the neutral mesh moved by three independent known factors (jaw drop of the
    chin/jaw region, protrusion of the lips, larynx up/down), plus optional noise."""
    rng = np.random.default_rng(seed)
    v = mesh.vertices
    jaw = np.zeros_like(v)
    jaw[mesh.regions["chin"], 1] = -1.0
    jaw[mesh.regions["jaw_line"], 1] = -0.8
    jaw[mesh.regions["lower_lip"], 1] = -0.6
    lips = np.zeros_like(v)
    lips[mesh.regions["lips"], 2] = 1.0
    lar = np.zeros_like(v)
    lar[mesh.regions["larynx"], 1] = 1.0
    f = rng.normal(size=(t, 3)) * np.array([4.0, 2.0, 3.0])
    out = v[None] + f[:, 0, None, None] * jaw + f[:, 1, None, None] * lips + f[:, 2, None, None] * lar
    return out + noise * rng.normal(size=out.shape)


SPEC3 = [
    {"name": "jaw1", "regions": ["chin", "jaw_line"], "axes": "xyz", "sign": {"axis": "y", "direction": -1}},
    {"name": "lips1", "regions": ["lips"], "axes": "xyz", "sign": {"axis": "z", "direction": 1}},
    {"name": "lar1", "regions": ["larynx"], "axes": "xyz", "sign": {"axis": "y", "direction": 1}},
]


def test_guided_pca_recovers_known_factors(mesh: FaceMesh) -> None:
    from lipsync.shape.model import fit_guided_pca

    x = _synthetic_markers(mesh)
    model, report = fit_guided_pca(x, SPEC3, mesh=mesh)
    assert model.parameters == ["jaw1", "lips1", "lar1"]
    assert report["variance_explained_total"] > 0.999
    p = model.invert(x)
    assert np.allclose(p.std(axis=0), 1.0, atol=1e-6)  # standardised on the training data
    # signs follow the spec: jaw1 > 0 opens (chin down), lips1 > 0 protrudes, lar1 > 0 raises
    chin = mesh.regions["chin"]
    assert model.basis[0, chin, 1].mean() < 0
    assert model.basis[1, mesh.regions["lips"], 2].mean() > 0
    assert model.basis[2, mesh.regions["larynx"], 1].mean() > 0
    # held-out frames of the same process are reconstructed almost exactly
    held = _synthetic_markers(mesh, 100, seed=1)
    ev = model.evaluate(held)
    assert ev["rmse_mm"] < 1e-6
    # the ranges are the 1st/99th percentiles of the training parameters
    lo, hi = model.ranges["jaw1"]
    assert -3.0 < lo < -1.5 and 1.5 < hi < 3.0


def test_guided_pca_order_matters_and_noise_shows(mesh: FaceMesh) -> None:
    from lipsync.shape.model import fit_guided_pca

    x = _synthetic_markers(mesh, noise=0.2)
    model, report = fit_guided_pca(x, SPEC3[:2], mesh=mesh)
    # without the larynx component the model misses its variance, and noise keeps RMSE above 0
    assert report["variance_explained_total"] < 0.99
    assert model.evaluate(x)["rmse_mm"] > 0.1


def test_reconstruct_invert_round_trip_and_subset(mesh: FaceMesh) -> None:
    from lipsync.shape.model import fit_guided_pca

    model, _ = fit_guided_pca(_synthetic_markers(mesh), SPEC3, mesh=mesh)
    p = np.array([[1.0, -0.5, 2.0], [0.0, 0.0, 0.0]])
    verts = model.reconstruct(p)
    assert verts.shape == (2, mesh.vertices.shape[0], 3)
    assert np.allclose(model.invert(verts), p, atol=1e-8)
    idx = np.concatenate([mesh.regions["chin"], mesh.regions["lips"], mesh.regions["larynx"]])
    assert np.allclose(model.invert(verts[:, idx], indices=idx), p, atol=1e-8)
    assert model.reconstruct(p[0]).shape == (mesh.vertices.shape[0], 3)
    with pytest.raises(ValueError):
        model.reconstruct(np.zeros((1, 2)))


def test_bundle_round_trip(mesh: FaceMesh, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from lipsync.bundle import read_bundle, write_bundle
    from lipsync.shape.model import ShapeModel, fit_guided_pca

    model, _ = fit_guided_pca(_synthetic_markers(mesh), SPEC3, mesh=mesh)
    section, arrays = model.to_bundle()
    write_bundle(tmp_path / "b", {"shape": section}, {"shape": arrays})
    manifest, files = read_bundle(tmp_path / "b")
    back = ShapeModel.from_bundle(manifest["shape"], files["shape"])
    assert back.parameters == model.parameters and back.spec == model.spec
    assert np.allclose(back.basis, model.basis, atol=1e-4)
    assert np.array_equal(back.regions["chin"], model.regions["chin"])
    assert np.array_equal(back.mouth_opening, mesh.mouth_opening)
    bad = dict(arrays)
    bad["basis"] = arrays["basis"][:, :-1]
    with pytest.raises(ValueError, match="basis"):
        ShapeModel.from_bundle(section, bad)


def test_unknown_region_in_spec(mesh: FaceMesh) -> None:
    from lipsync.shape.model import fit_guided_pca

    with pytest.raises(ValueError, match="unknown regions"):
        fit_guided_pca(_synthetic_markers(mesh, 20), [{"name": "x", "regions": ["eyebrows"]}], mesh=mesh)
