"""Binary glTF 2.0 (``.glb``) export: the clone's mesh, its shape components as morph targets, the
utterance as a morph-weight animation, and the texture. three.js (``GLTFLoader``) and Blender open it.

Layout (glTF 2.0 specification, Khronos 2017/2021, sections 3.7.2.2 "Morph Targets" and 3.11
"Animations"):

* one mesh, one primitive: ``POSITION`` (the shape model's mean, metres: the model's millimetres
  / 1000), ``NORMAL``, ``TEXCOORD_0`` (``v`` flipped: glTF's UV origin is the top-left corner),
  triangle ``indices``;
* morph targets: component ``k`` of the shape model as two targets, ``<name>+`` (``basis[k]``) and
  ``<name>-`` (``-basis[k]``), so that every animated weight is >= 0 (importers such as Blender's clamp
  shape-key values to a minimum of 0 by default); target names in ``mesh.extras.targetNames``, the
  convention three.js and Blender read;
* one animation, one channel (``path = "weights"`` on the mesh node) with a ``LINEAR`` sampler whose
  input is the frame times on the audio clock (``i / frame_rate`` s) and whose output holds
  ``max(p, 0)`` and ``max(-p, 0)`` per component per frame;
* a shape model with a closure component (:mod:`lipsync.shape.model`) adds the targets
  ``closure+`` / ``closure-``, animated by the component's per-frame weight (``closure-`` stays 0);
* the texture (optional), embedded as PNG, as ``baseColorTexture`` of an unlit material
  (``KHR_materials_unlit``): the appearance model's texture is already shaded.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
import pygltflib as g
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
MM_TO_M = 1e-3


class _Blob:
    """A growing binary buffer with 4-byte-aligned buffer views."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[g.BufferView] = []

    def add(self, raw: bytes, target: int | None = None) -> int:
        while len(self.data) % 4:
            self.data.append(0)
        self.views.append(g.BufferView(buffer=0, byteOffset=len(self.data), byteLength=len(raw),
                                       target=target))
        self.data.extend(raw)
        return len(self.views) - 1


def _accessor(blob: _Blob, accessors: list[g.Accessor], arr: np.ndarray, kind: str, *,
              target: int | None = None, minmax: bool = False) -> int:
    """Store ``arr`` (float32 or unsigned int) as one accessor; returns its index."""
    if arr.dtype == np.float32:
        ctype = g.FLOAT
    elif arr.dtype == np.uint32:
        ctype = g.UNSIGNED_INT
    elif arr.dtype == np.uint16:
        ctype = g.UNSIGNED_SHORT
    else:
        raise TypeError(f"unsupported accessor dtype {arr.dtype}")
    flat = np.ascontiguousarray(arr)
    view = blob.add(flat.tobytes(), target)
    count = flat.shape[0]
    acc = g.Accessor(bufferView=view, componentType=ctype, count=count, type=kind)
    if minmax:
        two = flat.reshape(count, -1)
        acc.min = [float(v) for v in two.min(axis=0)]
        acc.max = [float(v) for v in two.max(axis=0)]
    accessors.append(acc)
    return len(accessors) - 1


def _png(texture: np.ndarray) -> bytes:
    from PIL import Image

    img = np.asarray(texture)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.dtype != np.uint8:
        raise ValueError(f"texture must be (H, W, 3|4) uint8, got {img.shape} {img.dtype}")
    out = io.BytesIO()
    Image.fromarray(img).save(out, format="PNG")
    return out.getvalue()


def morph_weights(params: FloatArray) -> FloatArray:
    """Animated weights (T, 2K) of parameters (T, K): columns ``2k`` = ``max(p_k, 0)``, ``2k+1`` =
    ``max(-p_k, 0)`` (targets ``+basis[k]`` and ``-basis[k]``); their signed sum gives ``p`` back."""
    p = np.asarray(params, dtype=np.float64)
    out = np.empty((p.shape[0], 2 * p.shape[1]))
    out[:, 0::2] = np.maximum(p, 0.0)
    out[:, 1::2] = np.maximum(-p, 0.0)
    return out


def export_glb(mean: FloatArray, basis: FloatArray, triangles: np.ndarray, uv: FloatArray | None,
               parameters: Sequence[str], params: FloatArray, frame_rate: float, *,
               texture: np.ndarray | None = None, name: str = "clone",
               normals: FloatArray | None = None) -> bytes:
    """A ``.glb`` (bytes) of a mesh ``mean`` (V, 3) mm with morph targets ``basis`` (K, V, 3) mm per
    unit parameter (``parameters``: K names), ``triangles`` (F, 3), ``uv`` (V, 2) in [0, 1] with
    ``v`` up (OpenGL), animated by ``params`` (T, K) at ``frame_rate`` fps (frame ``i`` at
    ``i / frame_rate`` s); ``texture`` (H, W, 3) uint8 optional. See the module docstring."""
    mean = np.asarray(mean, dtype=np.float64)
    basis = np.asarray(basis, dtype=np.float64)
    params = np.asarray(params, dtype=np.float64)
    V = mean.shape[0]
    K = basis.shape[0]
    if basis.shape != (K, V, 3) or len(parameters) != K:
        raise ValueError(f"basis {basis.shape} must be (K, {V}, 3) with K = {len(parameters)} names")
    if params.ndim != 2 or params.shape[1] != K or params.shape[0] < 1:
        raise ValueError(f"params must be (T >= 1, {K}), got {params.shape}")
    blob = _Blob()
    accessors: list[g.Accessor] = []

    pos = _accessor(blob, accessors, (mean * MM_TO_M).astype(np.float32), g.VEC3,
                    target=g.ARRAY_BUFFER, minmax=True)
    attrs = g.Attributes(POSITION=pos)
    if normals is None:
        from .shape.facemesh import vertex_normals

        normals = vertex_normals(mean, np.asarray(triangles))
    attrs.NORMAL = _accessor(blob, accessors, np.asarray(normals, dtype=np.float32), g.VEC3,
                             target=g.ARRAY_BUFFER)
    if uv is not None:
        tex_uv = np.asarray(uv, dtype=np.float64).copy()
        tex_uv[:, 1] = 1.0 - tex_uv[:, 1]
        attrs.TEXCOORD_0 = _accessor(blob, accessors, tex_uv.astype(np.float32), g.VEC2,
                                     target=g.ARRAY_BUFFER)
    tri = np.asarray(triangles).reshape(-1)
    idx_dtype = np.uint16 if V < 65535 else np.uint32
    indices = _accessor(blob, accessors, tri.astype(idx_dtype), g.SCALAR, target=g.ELEMENT_ARRAY_BUFFER)

    targets: list[g.Attributes] = []
    names: list[str] = []
    for k, pname in enumerate(parameters):
        for sign, suffix in ((1.0, "+"), (-1.0, "-")):
            disp = (sign * basis[k] * MM_TO_M).astype(np.float32)
            targets.append(g.Attributes(POSITION=_accessor(blob, accessors, disp, g.VEC3,
                                                           target=g.ARRAY_BUFFER, minmax=True)))
            names.append(f"{pname}{suffix}")

    primitive = g.Primitive(attributes=attrs, indices=indices, mode=g.TRIANGLES, targets=targets)
    gltf = g.GLTF2(asset=g.Asset(version="2.0", generator="lipsync export_gltf"))
    if texture is not None:
        img_view = blob.add(_png(texture))
        gltf.images = [g.Image(bufferView=img_view, mimeType="image/png", name=f"{name}-texture")]
        gltf.samplers = [g.Sampler(magFilter=g.LINEAR, minFilter=g.LINEAR_MIPMAP_LINEAR,
                                   wrapS=g.CLAMP_TO_EDGE, wrapT=g.CLAMP_TO_EDGE)]
        gltf.textures = [g.Texture(sampler=0, source=0)]
        pbr = g.PbrMetallicRoughness(baseColorTexture=g.TextureInfo(index=0), metallicFactor=0.0,
                                     roughnessFactor=1.0)
    else:
        pbr = g.PbrMetallicRoughness(baseColorFactor=[0.8, 0.62, 0.55, 1.0], metallicFactor=0.0,
                                     roughnessFactor=0.8)
    material = g.Material(name=f"{name}-skin", pbrMetallicRoughness=pbr, doubleSided=True)
    if texture is not None:
        material.extensions = {"KHR_materials_unlit": {}}
        gltf.extensionsUsed = ["KHR_materials_unlit"]
    gltf.materials = [material]
    primitive.material = 0

    T = params.shape[0]
    times = (np.arange(T, dtype=np.float64) / float(frame_rate)).astype(np.float32)
    weights = morph_weights(params).astype(np.float32)  # (T, 2K), frame-major as glTF wants
    t_acc = _accessor(blob, accessors, times, g.SCALAR, minmax=True)
    w_acc = _accessor(blob, accessors, weights.reshape(-1), g.SCALAR)
    gltf.animations = [g.Animation(
        name="utterance",
        samplers=[g.AnimationSampler(input=t_acc, output=w_acc, interpolation=g.ANIM_LINEAR)],
        channels=[g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="weights"))],
    )]
    gltf.meshes = [g.Mesh(name=name, primitives=[primitive], weights=[0.0] * len(targets),
                          extras={"targetNames": names})]
    gltf.nodes = [g.Node(name=name, mesh=0)]
    gltf.scenes = [g.Scene(nodes=[0])]
    gltf.scene = 0
    gltf.accessors = accessors
    gltf.bufferViews = blob.views
    while len(blob.data) % 4:  # the BIN chunk's length is a multiple of 4 (spec 4.4.3.3)
        blob.data.append(0)
    gltf.buffers = [g.Buffer(byteLength=len(blob.data))]
    gltf.set_binary_blob(bytes(blob.data))
    return bytes(b"".join(gltf.save_to_bytes()))


def export_clone_glb(clone: object, params: FloatArray, frame_rate: float) -> bytes:
    """:func:`export_glb` of a loaded :class:`lipsync.clone.Clone` (it needs a ``shape`` component;
    the appearance model's texture at the neutral parameters is embedded when it has one)."""
    shape = getattr(clone, "shape", None)
    if shape is None:
        from .errors import FieldError, InvalidInput

        raise InvalidInput("this speaker's clone has no shape model to export",
                           [FieldError("speaker", "clone without a shape component")])
    appearance = getattr(clone, "appearance", None)
    texture = None
    if appearance is not None:
        # The texture at the training mean: glTF has no per-frame textures (the mouth's appearance
        # changes are baked at rest).
        static = getattr(appearance, "static_texture", None)
        texture = static() if callable(static) else appearance.texture(np.zeros(len(shape.parameters)))
    basis, names, weights = shape.basis, list(shape.parameters), np.asarray(params, dtype=np.float64)
    closure = getattr(shape, "closure", None)
    if closure is not None and weights.ndim == 2 and weights.shape[1] == len(names):
        # the shape model's closure component (lips that never cross) is one more morph target,
        # ``closure+``, weighted per frame by its non-linear weight (lipsync.shape.model)
        linear = shape.mean[None] + np.einsum("tk,kvd->tvd", weights, shape.basis)
        basis = np.concatenate([basis, np.asarray(closure)[None]])
        names.append("closure")
        weights = np.column_stack([weights, shape.closure_weights(linear)])
    return export_glb(shape.mean, basis, shape.triangles, getattr(shape, "uv", None),
                      names, weights, frame_rate, texture=texture,
                      name=str(getattr(clone, "name", "clone")))
