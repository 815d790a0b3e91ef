"""The caller's own avatar: a glTF 2.0 binary (GLB) with ARKit- or Oculus-named morph targets,
validated and turned into arrays the renderer draws, and the per-frame morph weights that drive it.

What is read (glTF 2.0 specification, Khronos 2017/2021): the GLB container (12-byte header, a JSON
chunk, a BIN chunk); the default scene's node tree (TRS or matrix transforms, no skinning or
animation: the mesh is drawn in its bind pose); every triangle primitive's ``POSITION``, indices,
``TEXCOORD_0``, ``COLOR_0``, its material's ``baseColorFactor`` and ``baseColorTexture`` (PNG or JPEG,
embedded in the BIN chunk or a ``data:`` URI), and its morph targets' ``POSITION`` deltas (sparse
accessors included). Target names come from ``mesh.extras.targetNames`` (the convention of Blender,
Ready Player Me and three.js). ARKit names are matched exactly or case-insensitively after any
``prefix.`` (``blendShape1.jawOpen``); Oculus visemes as ``viseme_<name>`` (``viseme_I``/``O``/``U``
are Ready Player Me's spellings of ``ih``/``oh``/``ou``).

Faults raise :class:`lipsync.errors.BadAvatar` (422) or :class:`lipsync.errors.PayloadTooLarge`
(413) naming the field (``avatar``, ``avatar/meshes``, ``avatar/morph_targets``,
``avatar/images/<i>``, ``avatar/accessors/<i>``): never a crash. Positions are converted from glTF
metres to the head frame's millimetres. Pure: numpy and Pillow, no GL.
"""

from __future__ import annotations

import base64
import io
import json
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import BadAvatar, FieldError, NotFound, PayloadTooLarge
from .rigs import ARKIT_NAMES, OCULUS_NAMES

#: Limits on what is accepted (bytes of the GLB, vertices over all primitives, morph targets).
MAX_BYTES = 32 * 1024 * 1024
MAX_VERTICES = 250_000
MAX_TARGETS = 128
MAX_TEXTURE_SIDE = 4096
#: The ARKit shapes that move the mouth (an avatar needs one of them, or an Oculus viseme).
MOUTH_ARKIT = tuple(n for n in ARKIT_NAMES if n.startswith(("jaw", "mouth")))
#: Ready Player Me's viseme spellings -> :data:`lipsync.rigs.OCULUS_NAMES`.
OCULUS_ALIASES = {"i": "ih", "o": "oh", "u": "ou", "e": "E"}

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
               5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


@dataclass
class AvatarPrimitive:
    """One drawable part: ``positions`` (N, 3) float32 mm (scene transform applied), ``triangles``
    (F, 3) int32, ``uv`` (N, 2) float32 or None, ``colors`` (N, 4) float32 (COLOR_0 times the
    base colour factor), ``texture`` (H, W, 4) uint8 or None, ``targets`` (K, N, 3) float32 deltas
    (mm) of the avatar's targets in :attr:`Avatar.target_names` order (zeros where absent)."""

    positions: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray | None
    colors: np.ndarray
    texture: np.ndarray | None
    targets: np.ndarray
    #: the material's alphaMode: OPAQUE, MASK or BLEND (hair cards, lashes)
    alpha_mode: str = "OPAQUE"
    #: the material's doubleSided (glTF's default: false, back faces culled). Positions are in world
    #: space, where glTF's front faces are always the counter-clockwise ones: its rule (clockwise in
    #: local space under a mirroring node, glTF 2.0 section 3.7.4) is that transform's effect
    double_sided: bool = False


@dataclass
class Avatar:
    """A validated avatar: ``primitives``; ``target_names`` (K,); ``arkit`` ARKit name -> target
    index; ``oculus`` Oculus viseme -> target index; ``face_box`` (2, 3) mm, min and max of the
    vertices the morph targets move (the face: used for framing and head motion); ``name``."""

    name: str
    primitives: list[AvatarPrimitive]
    target_names: list[str]
    arkit: dict[str, int] = field(default_factory=dict)
    oculus: dict[str, int] = field(default_factory=dict)
    face_box: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))

    @property
    def n_triangles(self) -> int:
        return int(sum(len(p.triangles) for p in self.primitives))

    @property
    def drives_mouth_with(self) -> str:
        """``arkit`` when an ARKit mouth shape is present, else ``oculus``."""
        return "arkit" if any(n in self.arkit for n in MOUTH_ARKIT) else "oculus"

    def summary(self) -> dict[str, Any]:
        return {"name": self.name, "triangles": self.n_triangles, "targets": len(self.target_names),
                "arkit": sorted(self.arkit), "oculus": sorted(self.oculus), "drives": self.drives_mouth_with}


def _bad(field_name: str, reason: str, detail: str | None = None) -> BadAvatar:
    return BadAvatar(detail or f"the avatar cannot be used: {reason}", [FieldError(field_name, reason)])


def _chunks(data: bytes) -> tuple[dict[str, Any], bytes]:
    if len(data) < 20 or data[:4] != b"glTF":
        head = data[:4]
        raise _bad("avatar", f"not a GLB (binary glTF 2.0): it starts with {head!r}, not b'glTF'")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise _bad("avatar/version", f"glTF version {version}; only 2 is supported")
    if length > len(data):
        raise _bad("avatar", f"truncated: the header says {length} bytes, {len(data)} came")
    off, doc, binary = 12, None, b""
    while off + 8 <= length:
        clen, ctype = struct.unpack_from("<II", data, off)
        body = data[off + 8: off + 8 + clen]
        if len(body) < clen:
            raise _bad("avatar", "truncated chunk")
        if ctype == 0x4E4F534A:  # JSON
            try:
                doc = json.loads(body.decode("utf-8"))
            except (UnicodeDecodeError, ValueError) as exc:
                raise _bad("avatar", f"its JSON chunk is not valid JSON ({exc})") from None
        elif ctype == 0x004E4942:  # BIN
            binary = bytes(body)
        off += 8 + clen + (-clen % 4)
    if not isinstance(doc, dict):
        raise _bad("avatar", "no JSON chunk")
    return doc, binary


class _Reader:
    """Accessor and image reading over one GLB's JSON and BIN chunk."""

    def __init__(self, doc: dict[str, Any], binary: bytes) -> None:
        self.doc, self.bin = doc, binary

    def _list(self, key: str) -> list[Any]:
        v = self.doc.get(key, [])
        return v if isinstance(v, list) else []

    def _view(self, index: int) -> tuple[bytes, int, int]:
        views = self._list("bufferViews")
        if not 0 <= index < len(views):
            raise _bad(f"avatar/bufferViews/{index}", "no such buffer view")
        v = views[index]
        if int(v.get("buffer", 0)) != 0:
            raise _bad(f"avatar/bufferViews/{index}", "only the GLB's own BIN chunk is read (buffer 0)")
        start, n = int(v.get("byteOffset", 0)), int(v["byteLength"])
        if start < 0 or start + n > len(self.bin):
            raise _bad(f"avatar/bufferViews/{index}", "outside the BIN chunk")
        return self.bin[start:start + n], int(v.get("byteStride", 0)), n

    def accessor(self, index: int) -> np.ndarray:
        accs = self._list("accessors")
        where = f"avatar/accessors/{index}"
        if not isinstance(index, int) or not 0 <= index < len(accs):
            raise _bad(where, "no such accessor")
        a = accs[index]
        try:
            dtype = np.dtype(_COMPONENTS[int(a["componentType"])])
            width = _WIDTH[str(a["type"])]
            count = int(a["count"])
        except (KeyError, ValueError, TypeError):
            raise _bad(where, "unknown component type or type") from None
        if count < 0 or count > 4 * MAX_VERTICES:
            raise _bad(where, f"count {count} is out of range")
        out = np.zeros((count, width), dtype)
        if "bufferView" in a:
            raw, stride, n = self._view(int(a["bufferView"]))
            off = int(a.get("byteOffset", 0))
            item = dtype.itemsize * width
            stride = stride or item
            if count and off + stride * (count - 1) + item > n:
                raise _bad(where, "reads past the end of its buffer view")
            buf = np.frombuffer(raw, np.uint8)
            if stride == item:
                out = np.frombuffer(raw, dtype, count * width, off).reshape(count, width).copy()
            else:
                rows = np.lib.stride_tricks.as_strided(buf[off:], (count, item), (stride, 1))
                out = np.ascontiguousarray(rows).view(dtype).reshape(count, width).copy()
        sparse = a.get("sparse")
        if isinstance(sparse, dict):
            try:
                k = int(sparse["count"])
                ii, vv = sparse["indices"], sparse["values"]
                raw_i, _, _ = self._view(int(ii["bufferView"]))
                idx = np.frombuffer(raw_i, _COMPONENTS[int(ii["componentType"])], k,
                                    int(ii.get("byteOffset", 0))).astype(np.int64)
                raw_v, _, _ = self._view(int(vv["bufferView"]))
                val = np.frombuffer(raw_v, dtype, k * width, int(vv.get("byteOffset", 0))).reshape(k, width)
            except (KeyError, ValueError, TypeError):
                raise _bad(where, "unreadable sparse accessor") from None
            if k and (idx.min() < 0 or idx.max() >= count):
                raise _bad(where, "sparse indices out of range")
            out[idx] = val
        if a.get("normalized") and dtype.kind in "iu":
            return out.astype(np.float32) / float(np.iinfo(dtype.type).max)  # type: ignore[type-var]
        return out

    def image(self, index: int) -> np.ndarray:
        images = self._list("images")
        where = f"avatar/images/{index}"
        if not 0 <= index < len(images):
            raise _bad(where, "no such image")
        img = images[index]
        if "bufferView" in img:
            raw, _, _ = self._view(int(img["bufferView"]))
        elif str(img.get("uri", "")).startswith("data:"):
            try:
                raw = base64.b64decode(str(img["uri"]).split(",", 1)[1])
            except (ValueError, IndexError):
                raise _bad(where, "its data URI is not base64") from None
        else:
            raise _bad(where, "an external image file: a GLB must embed its textures")
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(io.BytesIO(raw)) as im:
                if im.format not in ("PNG", "JPEG"):
                    raise _bad(where, f"a {im.format} image: the renderer reads PNG and JPEG")
                if max(im.size) > MAX_TEXTURE_SIDE:
                    raise _bad(where, f"{im.size[0]}x{im.size[1]} px is over {MAX_TEXTURE_SIDE} px")
                return np.asarray(im.convert("RGBA"), np.uint8).copy()
        except (UnidentifiedImageError, OSError, ValueError) as exc:
            raise _bad(where, f"the texture cannot be read ({type(exc).__name__})") from None


def _node_matrix(node: dict[str, Any]) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], np.float64).reshape(4, 4).T
    m = np.eye(4)
    x, y, z, w = (float(c) for c in node.get("rotation", (0, 0, 0, 1)))
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, :3] = m[:3, :3] * np.asarray(node.get("scale", (1, 1, 1)), np.float64)[None, :]
    m[:3, 3] = np.asarray(node.get("translation", (0, 0, 0)), np.float64)
    return m


def _mesh_nodes(doc: dict[str, Any]) -> list[tuple[int, np.ndarray]]:
    """(mesh index, world matrix (4, 4)) of every node of the default scene that has a mesh."""
    nodes = doc.get("nodes", []) if isinstance(doc.get("nodes"), list) else []
    scenes = doc.get("scenes", []) if isinstance(doc.get("scenes"), list) else []
    if scenes:
        s = scenes[int(doc.get("scene", 0)) if 0 <= int(doc.get("scene", 0)) < len(scenes) else 0]
        roots = list(s.get("nodes", []))
    else:
        roots = list(range(len(nodes)))
    out: list[tuple[int, np.ndarray]] = []
    stack = [(int(r), np.eye(4), 0) for r in roots]
    while stack:
        i, parent, depth = stack.pop()
        if not 0 <= i < len(nodes) or depth > 64:
            continue
        m = parent @ _node_matrix(nodes[i])
        if "mesh" in nodes[i]:
            out.append((int(nodes[i]["mesh"]), m))
        stack += [(int(c), m, depth + 1) for c in nodes[i].get("children", [])]
    return out


def canonical_target(name: str) -> tuple[str, str] | None:
    """(``arkit`` | ``oculus``, canonical name) of a morph target's name, or None."""
    base = name.rsplit(".", 1)[-1].strip()
    m = re.fullmatch(r"(?i)viseme_([a-z]+)", base)
    if m:
        v = m.group(1)
        v = OCULUS_ALIASES.get(v.lower(), v) if v.lower() in OCULUS_ALIASES else v
        for o in OCULUS_NAMES:
            if o.lower() == v.lower():
                return "oculus", o
        return None
    for a in ARKIT_NAMES:
        if a.lower() == base.lower():
            return "arkit", a
    return None


def load_avatar(data: bytes, name: str = "avatar", *, max_bytes: int = MAX_BYTES) -> Avatar:
    """Validate and read a GLB (bytes); see the module docstring for what is read and refused."""
    if len(data) > max_bytes:
        raise PayloadTooLarge(f"the avatar is {len(data)} bytes, over the {max_bytes}-byte limit",
                              [FieldError("avatar", f"{len(data)} bytes > {max_bytes}")])
    doc, binary = _chunks(data)
    rd = _Reader(doc, binary)
    meshes = doc.get("meshes", []) if isinstance(doc.get("meshes"), list) else []
    placed = _mesh_nodes(doc)
    if not meshes or not placed:
        raise _bad("avatar/meshes", "no mesh in the default scene")
    names: list[str] = []
    raw: list[tuple[dict[str, Any], np.ndarray, list[str]]] = []
    for mi, world in placed:
        if not 0 <= mi < len(meshes):
            raise _bad(f"avatar/meshes/{mi}", "a node refers to a missing mesh")
        mesh = meshes[mi]
        extras = mesh.get("extras") if isinstance(mesh.get("extras"), dict) else {}
        tnames = [str(t) for t in (extras or {}).get("targetNames", [])]
        for prim in mesh.get("primitives", []):
            if int(prim.get("mode", 4)) != 4 or "POSITION" not in prim.get("attributes", {}):
                continue
            pn = tnames or [f"target_{k}" for k in range(len(prim.get("targets", [])))]
            raw.append((prim, world, pn))
            names += [n for n in pn if n not in names]
    if not raw:
        raise _bad("avatar/meshes", "no triangle primitive with positions")
    if len(names) > MAX_TARGETS:
        raise _bad("avatar/morph_targets", f"{len(names)} morph targets, over {MAX_TARGETS}")
    prims: list[AvatarPrimitive] = []
    materials = doc.get("materials", []) if isinstance(doc.get("materials"), list) else []
    textures = doc.get("textures", []) if isinstance(doc.get("textures"), list) else []
    images: dict[int, np.ndarray] = {}
    total = 0
    for prim, world, pn in raw:
        pos = rd.accessor(int(prim["attributes"]["POSITION"])).astype(np.float64)[:, :3]
        total += len(pos)
        if total > MAX_VERTICES:
            raise PayloadTooLarge(f"the avatar has over {MAX_VERTICES} vertices",
                                  [FieldError("avatar/meshes", f"more than {MAX_VERTICES} vertices")])
        n = len(pos)
        if "indices" in prim:
            idx = rd.accessor(int(prim["indices"])).astype(np.int64).ravel()
        else:
            idx = np.arange(n)
        if len(idx) % 3 or (len(idx) and (idx.min() < 0 or idx.max() >= n)):
            raise _bad("avatar/meshes", "triangle indices out of range")
        lin, tr = world[:3, :3], world[:3, 3]
        positions = (pos @ lin.T + tr) * 1000.0
        targets = np.zeros((len(names), n, 3), np.float32)
        for k, t in enumerate(prim.get("targets", [])):
            if "POSITION" in t and k < len(pn):
                d = rd.accessor(int(t["POSITION"])).astype(np.float64)[:, :3]
                if len(d) != n:
                    raise _bad("avatar/morph_targets",
                               f"target {pn[k]!r} has {len(d)} deltas for {n} vertices")
                targets[names.index(pn[k])] = (d @ lin.T) * 1000.0
        attrs = prim["attributes"]
        uv = None
        if "TEXCOORD_0" in attrs:
            uv = rd.accessor(int(attrs["TEXCOORD_0"])).astype(np.float32)[:, :2]
        colors = np.ones((n, 4), np.float32)
        if "COLOR_0" in attrs:
            c = rd.accessor(int(attrs["COLOR_0"])).astype(np.float32)
            colors[:, : c.shape[1]] = c[:, :4]
        texture = None
        alpha_mode = "OPAQUE"
        double_sided = False
        mat_i = prim.get("material")
        if isinstance(mat_i, int) and 0 <= mat_i < len(materials):
            double_sided = bool(materials[mat_i].get("doubleSided", False))
            alpha_mode = str(materials[mat_i].get("alphaMode", "OPAQUE")).upper()
            alpha_mode = alpha_mode if alpha_mode in ("OPAQUE", "MASK", "BLEND") else "OPAQUE"
            pbr = materials[mat_i].get("pbrMetallicRoughness", {})
            colors *= np.asarray(pbr.get("baseColorFactor", (1, 1, 1, 1)), np.float32)[None]
            tex = pbr.get("baseColorTexture")
            if isinstance(tex, dict) and uv is not None:
                ti = int(tex.get("index", -1))
                if not 0 <= ti < len(textures) or "source" not in textures[ti]:
                    raise _bad(f"avatar/textures/{ti}", "no such texture or it has no image source")
                src = int(textures[ti]["source"])
                if src not in images:
                    images[src] = rd.image(src)
                texture = images[src]
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(targets))):
            raise _bad("avatar/meshes", "positions or morph deltas are not finite")
        prims.append(AvatarPrimitive(positions=positions.astype(np.float32),
                                     triangles=idx.reshape(-1, 3).astype(np.int32), uv=uv,
                                     colors=np.clip(colors, 0, 1), texture=texture, targets=targets,
                                     alpha_mode=alpha_mode, double_sided=double_sided))
    arkit: dict[str, int] = {}
    oculus: dict[str, int] = {}
    for k, nm in enumerate(names):
        canon = canonical_target(nm)
        if canon is not None:
            (arkit if canon[0] == "arkit" else oculus).setdefault(canon[1], k)
    if not any(n in arkit for n in MOUTH_ARKIT) and not oculus:
        found = ", ".join(names[:20]) or "none"
        raise _bad("avatar/morph_targets",
                   f"no usable morph targets: missing every ARKit mouth shape "
                   f"({', '.join(MOUTH_ARKIT[:6])}, ...) and every Oculus viseme "
                   f"(viseme_{', viseme_'.join(OCULUS_NAMES[:5])}, ...); found: {found}")
    moved = [p.positions[np.abs(p.targets).max(axis=(0, 2)) > 1e-3] for p in prims if len(p.targets)]
    pts = np.concatenate(moved) if moved and sum(len(m) for m in moved) else np.concatenate(
        [p.positions for p in prims])
    return Avatar(name=name, primitives=prims, target_names=names, arkit=arkit, oculus=oculus,
                  face_box=np.stack([pts.min(0), pts.max(0)]).astype(np.float64))


def avatar_weights(avatar: Avatar, arkit: np.ndarray | None, oculus: np.ndarray | None,
                   blink: np.ndarray | None = None, gaze: np.ndarray | None = None) -> np.ndarray:
    """Morph weights (T, K) in [0, 1] for :attr:`Avatar.target_names`: the mouth from ``arkit``
    (T, 52, :data:`ARKIT_NAMES` order) if the avatar has an ARKit mouth shape, else from ``oculus``
    (T, 15); ``blink`` (T, 2) (left, right) raises ``eyeBlinkLeft/Right``; ``gaze`` (T, 2) (yaw,
    pitch rad) drives ``eyeLook*`` (full weight at 25 degrees)."""
    t_n = len(arkit) if arkit is not None else len(oculus) if oculus is not None else len(blink or [])
    w = np.zeros((t_n, len(avatar.target_names)))
    if avatar.drives_mouth_with == "arkit" and arkit is not None:
        for name, k in avatar.arkit.items():
            w[:, k] = arkit[:, ARKIT_NAMES.index(name)]
    elif oculus is not None:
        for name, k in avatar.oculus.items():
            w[:, k] = oculus[:, OCULUS_NAMES.index(name)]
    if blink is not None:
        for side, name in enumerate(("eyeBlinkLeft", "eyeBlinkRight")):
            if name in avatar.arkit:
                k = avatar.arkit[name]
                w[:, k] = np.maximum(w[:, k], blink[:, side])
    if gaze is not None:
        full = np.radians(25.0)
        yaw, pitch = gaze[:, 0] / full, gaze[:, 1] / full
        looks = {"eyeLookOutLeft": yaw, "eyeLookInRight": yaw, "eyeLookInLeft": -yaw,
                 "eyeLookOutRight": -yaw, "eyeLookUpLeft": pitch, "eyeLookUpRight": pitch,
                 "eyeLookDownLeft": -pitch, "eyeLookDownRight": -pitch}
        for name, v in looks.items():
            if name in avatar.arkit:
                w[:, avatar.arkit[name]] = np.maximum(w[:, avatar.arkit[name]], v)
    return np.clip(w, 0.0, 1.0)


def avatar_ids(directory: str | Path | None) -> list[str]:
    """The ids (file stems) of the ``.glb`` files in ``directory`` (sorted; [] if None or missing)."""
    if directory is None or not Path(directory).is_dir():
        return []
    return sorted(p.stem for p in Path(directory).glob("*.glb") if p.is_file() and not p.name.startswith("."))


def read_avatar_file(directory: str | Path | None, avatar_id: str, *, max_bytes: int = MAX_BYTES) -> Avatar:
    """The server-side avatar ``avatar_id`` from ``directory`` (see :func:`avatar_ids`), validated."""
    ids = avatar_ids(directory)
    if avatar_id not in ids:
        raise NotFound(f"no avatar {avatar_id!r}", [FieldError("avatar", f"unknown avatar; known: {ids}")])
    data = (Path(str(directory)) / f"{avatar_id}.glb").read_bytes()
    return load_avatar(data, avatar_id, max_bytes=max_bytes)


def describe(avatars: Sequence[Avatar]) -> list[dict[str, Any]]:
    """A JSON-able listing of avatars (:meth:`Avatar.summary` each)."""
    return [a.summary() for a in avatars]
