"""Builds small GLB avatars for the tests (trimesh for the parts, pygltflib for the file): a head
with eyes, eyelids and lips, and ARKit morph targets (jawOpen, mouthClose, eyeBlinkLeft/Right), or
Oculus visemes, or none; optionally textured, or with an unreadable texture."""

from __future__ import annotations

import io

import numpy as np
import pygltflib as g
import trimesh

SKIN = (0.85, 0.65, 0.55, 1.0)
DARK = (0.08, 0.06, 0.06, 1.0)
LIP = (0.75, 0.30, 0.32, 1.0)
MOUTH = (0.20, 0.03, 0.03, 1.0)
#: Head centre (m) and where the test looks for the eyes and mouth (m).
HEAD = np.array([0.0, 1.60, 0.0])
EYES = np.array([[-0.032, 1.63, 0.09], [0.032, 1.63, 0.09]])
MOUTH_AT = np.array([0.0, 1.535, 0.09])


def _part(kind: str, centre, scale, colour, subdiv: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=subdiv, radius=1.0)
    else:
        m = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=24)
    v = np.asarray(m.vertices) * np.asarray(scale) + np.asarray(centre)
    return v, np.asarray(m.faces), np.tile(colour, (len(v), 1))


def avatar_parts(head_subdiv: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """(vertices (N, 3) m, faces (F, 3), colours (N, 4), part name -> vertex indices)."""
    parts = {
        "head": _part("sphere", HEAD, (0.075, 0.095, 0.09), SKIN, head_subdiv),
        "neck": _part("cylinder", (0.0, 1.47, -0.01), (0.045, 0.12, 0.04), SKIN),
        "eye_l": _part("sphere", (-0.032, 1.63, 0.074), (0.013,) * 3, DARK),
        "eye_r": _part("sphere", (0.032, 1.63, 0.074), (0.013,) * 3, DARK),
        "lid_l": _part("sphere", (-0.032, 1.657, 0.089), (0.018, 0.012, 0.006), SKIN),
        "lid_r": _part("sphere", (0.032, 1.657, 0.089), (0.018, 0.012, 0.006), SKIN),
        "mouth": _part("sphere", (0.0, 1.535, 0.078), (0.026, 0.016, 0.008), MOUTH),
        "upper_lip": _part("sphere", (0.0, 1.545, 0.084), (0.028, 0.0085, 0.007), LIP),
        "lower_lip": _part("sphere", (0.0, 1.527, 0.084), (0.028, 0.0085, 0.007), LIP),
    }
    vs, fs, cs, idx = [], [], [], {}
    off = 0
    for name, (v, f, c) in parts.items():
        vs.append(v)
        fs.append(f + off)
        cs.append(c)
        idx[name] = np.arange(off, off + len(v))
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(cs), idx


def targets_for(v: np.ndarray, idx: dict[str, np.ndarray], kind: str) -> dict[str, np.ndarray]:
    """Morph target deltas (N, 3) by name: ``arkit``, ``oculus`` or ``none`` (unknown names)."""
    def delta(parts: dict[str, tuple[float, float, float]]) -> np.ndarray:
        d = np.zeros_like(v)
        for p, off in parts.items():
            d[idx[p]] = off
        return d

    jaw = delta({"lower_lip": (0.0, -0.022, 0.0)})
    close = delta({"lower_lip": (0.0, 0.004, 0.0), "upper_lip": (0.0, -0.003, 0.0)})
    blink_l = delta({"lid_l": (0.0, -0.026, 0.004)})
    blink_r = delta({"lid_r": (0.0, -0.026, 0.004)})
    if kind == "arkit":
        return {"jawOpen": jaw, "mouthClose": close, "eyeBlinkLeft": blink_r, "eyeBlinkRight": blink_l}
    if kind == "oculus":
        return {"viseme_sil": close * 0, "viseme_PP": close, "viseme_aa": jaw, "viseme_O": jaw * 0.6,
                "eyeBlinkLeft": blink_r, "eyeBlinkRight": blink_l}
    return {"smile": jaw, "frown": close}


def _png(rgb: tuple[int, int, int]) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (8, 8), rgb).save(buf, format="PNG")
    return buf.getvalue()


def build_glb(kind: str = "arkit", *, head_subdiv: int = 3, texture: bytes | None = None,
              sparse: bool = False, double_sided: bool | None = None, mirrored: bool = False) -> bytes:
    """A GLB avatar (see the module docstring). ``texture``: PNG (or deliberately broken) bytes
    used as the base colour texture; ``sparse``: store the morph deltas as sparse accessors;
    ``double_sided``: the material's flag (None: no material unless textured); ``mirrored``: the
    mesh stored mirrored in x, under a node scaled by (-1, 1, 1), so that it looks the same."""
    v, f, c, idx = avatar_parts(head_subdiv)
    targets = targets_for(v, idx, kind)
    if mirrored:  # the node's mirror undoes this; the stored triangles are then wound clockwise
        v = v * np.array([-1.0, 1.0, 1.0])
        targets = {k: d * np.array([-1.0, 1.0, 1.0]) for k, d in targets.items()}
    blob = bytearray()
    views: list[g.BufferView] = []
    accessors: list[g.Accessor] = []

    def add(arr: np.ndarray, kind_: str, ctype: int, target: int | None = None, minmax: bool = False) -> int:
        raw = np.ascontiguousarray(arr).tobytes()
        while len(blob) % 4:
            blob.append(0)
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(raw), target=target))
        blob.extend(raw)
        acc = g.Accessor(bufferView=len(views) - 1, componentType=ctype, count=len(arr), type=kind_)
        if minmax:
            acc.min = arr.min(0).tolist()
            acc.max = arr.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    def view(arr: np.ndarray) -> int:
        raw = np.ascontiguousarray(arr).tobytes()
        while len(blob) % 4:
            blob.append(0)
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(raw)))
        blob.extend(raw)
        return len(views) - 1

    pos = add(v.astype(np.float32), "VEC3", g.FLOAT, g.ARRAY_BUFFER, minmax=True)
    col = add(c.astype(np.float32), "VEC4", g.FLOAT, g.ARRAY_BUFFER)
    ind = add(f.astype(np.uint32).ravel(), "SCALAR", g.UNSIGNED_INT, g.ELEMENT_ARRAY_BUFFER)
    tgt = []
    for d in targets.values():
        d32 = d.astype(np.float32)
        if sparse:
            nz = np.flatnonzero(np.abs(d32).max(1) > 0).astype(np.uint32)
            acc = g.Accessor(componentType=g.FLOAT, count=len(v), type="VEC3",
                             sparse=g.Sparse(count=len(nz),
                                             indices=g.AccessorSparseIndices(bufferView=view(nz),
                                                                     componentType=g.UNSIGNED_INT),
                                             values=g.AccessorSparseValues(bufferView=view(d32[nz]))))
            accessors.append(acc)
            tgt.append({"POSITION": len(accessors) - 1})
        else:
            tgt.append({"POSITION": add(d32, "VEC3", g.FLOAT, g.ARRAY_BUFFER, minmax=True)})
    attrs = g.Attributes(POSITION=pos, COLOR_0=col)
    materials, textures, images = [], [], []
    if texture is not None:
        uv = np.stack([(v[:, 0] + 0.1) * 5, (v[:, 1] - 1.3) * 2], 1).astype(np.float32)
        attrs.TEXCOORD_0 = add(uv, "VEC2", g.FLOAT, g.ARRAY_BUFFER)
        images.append(g.Image(bufferView=view(np.frombuffer(texture, np.uint8)), mimeType="image/png"))
        textures.append(g.Texture(source=0))
        materials.append(g.Material(pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorTexture=g.TextureInfo(index=0))))
    if double_sided is not None:
        if not materials:
            materials.append(g.Material())
        materials[0].doubleSided = double_sided
    prim = g.Primitive(attributes=attrs, indices=ind, targets=tgt, material=0 if materials else None)
    mesh = g.Mesh(primitives=[prim], extras={"targetNames": list(targets)})
    node = g.Node(mesh=0, name="Avatar", scale=[-1.0, 1.0, 1.0] if mirrored else None)
    gltf = g.GLTF2(asset=g.Asset(version="2.0"), scene=0, scenes=[g.Scene(nodes=[0])],
                   nodes=[node], meshes=[mesh], accessors=accessors,
                   bufferViews=views, buffers=[g.Buffer(byteLength=len(blob))], materials=materials,
                   textures=textures, images=images)
    gltf.set_binary_blob(bytes(blob))
    return b"".join(gltf.save_to_bytes())


def png(rgb: tuple[int, int, int] = (200, 200, 200)) -> bytes:
    return _png(rgb)
