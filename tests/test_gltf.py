"""glTF 2.0 export (lipsync.export_gltf): load the .glb back with pygltflib and trimesh."""

from __future__ import annotations

import io
import struct
from typing import Any

import numpy as np
import pygltflib
import pytest
from lipsync.export_gltf import export_glb, morph_weights
from lipsync.shape.facemesh import build_face_mesh

PARAMS = ["jaw1", "lips1", "lips2", "lips3", "jaw2", "lar1"]
FPS = 50.0


@pytest.fixture(scope="module")
def model() -> dict[str, Any]:
    mesh = build_face_mesh()
    rng = np.random.default_rng(0)
    basis = rng.normal(scale=0.5, size=(6, mesh.n_vertices, 3))
    T = 87
    t = np.arange(T) / FPS
    params = np.stack([np.sin(2 * np.pi * (k + 1) * 0.7 * t) * (1 + 0.3 * k) for k in range(6)], axis=1)
    tex = (rng.random((64, 48, 3)) * 255).astype(np.uint8)
    glb = export_glb(mesh.vertices, basis, mesh.triangles, mesh.uv, PARAMS, params, FPS, texture=tex)
    return {"mesh": mesh, "basis": basis, "params": params, "tex": tex, "glb": glb}


def _read(gltf: pygltflib.GLTF2, index: int) -> np.ndarray:
    acc = gltf.accessors[index]
    view = gltf.bufferViews[acc.bufferView]
    blob = gltf.binary_blob()
    dtype = {pygltflib.FLOAT: np.float32, pygltflib.UNSIGNED_SHORT: np.uint16,
             pygltflib.UNSIGNED_INT: np.uint32}[acc.componentType]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}[acc.type]
    start = (view.byteOffset or 0) + (acc.byteOffset or 0)
    arr = np.frombuffer(blob, dtype=dtype, count=acc.count * width, offset=start)
    return arr.reshape(acc.count, width) if width > 1 else arr


def test_glb_header_and_chunks(model: dict[str, Any]) -> None:
    glb: bytes = model["glb"]
    magic, version, length = struct.unpack("<4sII", glb[:12])
    assert magic == b"glTF" and version == 2 and length == len(glb)
    json_len, json_type = struct.unpack("<I4s", glb[12:20])
    assert json_type == b"JSON" and json_len % 4 == 0
    bin_len, bin_type = struct.unpack("<I4s", glb[20 + json_len:28 + json_len])
    assert bin_type == b"BIN\x00" and bin_len % 4 == 0


def test_round_trip_with_pygltflib(model: dict[str, Any]) -> None:
    gltf = pygltflib.GLTF2.load_from_bytes(model["glb"])
    mesh, params, basis = model["mesh"], model["params"], model["basis"]
    prim = gltf.meshes[0].primitives[0]
    pos = _read(gltf, prim.attributes.POSITION)
    np.testing.assert_allclose(pos, mesh.vertices * 1e-3, rtol=1e-6, atol=1e-7)
    tri = _read(gltf, prim.indices).reshape(-1, 3)
    np.testing.assert_array_equal(tri, mesh.triangles)
    assert len(prim.targets) == 2 * len(PARAMS)
    assert gltf.meshes[0].extras["targetNames"][:2] == ["jaw1+", "jaw1-"]
    np.testing.assert_allclose(_read(gltf, prim.targets[2]["POSITION"]), basis[1] * 1e-3,
                               rtol=1e-5, atol=1e-8)
    # the animation: one weights channel, duration (T-1)/fps, weights that give the parameters back
    assert len(gltf.animations) == 1
    anim = gltf.animations[0]
    assert len(anim.channels) == 1 and anim.channels[0].target.path == "weights"
    sampler = anim.samplers[anim.channels[0].sampler]
    times = _read(gltf, sampler.input)
    duration = gltf.accessors[sampler.input].max[0]
    assert duration == pytest.approx((len(params) - 1) / FPS, rel=1e-6)
    np.testing.assert_allclose(times, np.arange(len(params)) / FPS, rtol=1e-6)
    w = _read(gltf, sampler.output).reshape(len(params), 2 * len(PARAMS))
    assert w.min() >= 0
    np.testing.assert_allclose(w[:, 0::2] - w[:, 1::2], params, atol=1e-6)
    # the texture is embedded and decodes to the same pixels
    from PIL import Image

    img = gltf.images[0]
    view = gltf.bufferViews[img.bufferView]
    raw = gltf.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength]
    np.testing.assert_array_equal(np.asarray(Image.open(io.BytesIO(raw))), model["tex"])


def test_loads_with_trimesh(model: dict[str, Any]) -> None:
    import trimesh

    scene = trimesh.load(io.BytesIO(model["glb"]), file_type="glb")
    geoms = list(scene.geometry.values()) if hasattr(scene, "geometry") else [scene]
    assert len(geoms) == 1
    m = geoms[0]
    assert m.vertices.shape == model["mesh"].vertices.shape
    assert len(m.faces) == len(model["mesh"].triangles)
    np.testing.assert_allclose(np.sort(m.vertices[:, 1]), np.sort(model["mesh"].vertices[:, 1] * 1e-3),
                               atol=1e-6)


def test_morph_weights_split_signs() -> None:
    p = np.array([[1.5, -2.0], [0.0, 0.25]])
    w = morph_weights(p)
    np.testing.assert_array_equal(w, [[1.5, 0.0, 0.0, 2.0], [0.0, 0.0, 0.25, 0.0]])


def test_rejects_mismatched_shapes(model: dict[str, Any]) -> None:
    mesh = model["mesh"]
    with pytest.raises(ValueError):
        export_glb(mesh.vertices, model["basis"][:5], mesh.triangles, mesh.uv, PARAMS, model["params"],
                   FPS)
    with pytest.raises(ValueError):
        export_glb(mesh.vertices, model["basis"], mesh.triangles, mesh.uv, PARAMS, model["params"][:, :3],
                   FPS)


def test_export_clone_glb_embeds_static_texture_and_needs_a_shape() -> None:
    from types import SimpleNamespace

    from avatar_support import guided_pca_model
    from lipsync.errors import InvalidInput
    from lipsync.export_gltf import export_clone_glb

    shape = guided_pca_model()
    tex = np.zeros((32, 32, 3), np.uint8)
    tex[:, :, 0] = 200
    appearance = SimpleNamespace(static_texture=lambda: tex, texture=lambda p: tex * 0)
    clone = SimpleNamespace(name="face", shape=shape, appearance=appearance)
    glb = export_clone_glb(clone, np.zeros((10, 6)), 25.0)
    gltf = pygltflib.GLTF2.load_from_bytes(glb)
    from PIL import Image

    view = gltf.bufferViews[gltf.images[0].bufferView]
    raw = gltf.binary_blob()[view.byteOffset:view.byteOffset + view.byteLength]
    assert np.asarray(Image.open(io.BytesIO(raw)))[0, 0, 0] == 200  # the static texture, not texture(0)
    assert gltf.meshes[0].extras["targetNames"] == [f"{n}{s}" for n in shape.parameters for s in "+-"]
    with pytest.raises(InvalidInput):
        export_clone_glb(SimpleNamespace(name="c", shape=None, appearance=None), np.zeros((3, 6)), 25.0)
