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
