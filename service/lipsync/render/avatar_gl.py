"""GL side of the caller's avatar (:mod:`lipsync.avatar`): its primitives as pyrender objects, the
per-frame morph + head pose + lighting on the CPU, and automatic framing on its face.

Drawn like the default head, unlit (``RenderFlags.FLAT``), so a frame costs one draw per primitive:
the studio lighting of the virtual speaker is computed per vertex (at rest, and for each morph
target at full weight, blended with the same weights as the shapes; it turns with the head) and
goes in ``COLOR_0``, which pyrender's flat shader multiplies with the base-colour texture.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..appearance.camera import Camera
from ..appearance.speaker import AMBIENT, STUDIO
from ..avatar import Avatar
from ..idle import apply_pose, pose_weight

#: Visible height (in face heights) and target offset (face heights below the face centre) per framing.
AVATAR_FRAMINGS: dict[str, tuple[float, float]] = {
    "face": (1.5, 0.0), "head": (2.3, -0.15), "head_and_shoulders": (3.6, 0.6)}
_LIGHTS = np.array([np.asarray(li.direction) / np.linalg.norm(li.direction) for li in STUDIO])
_GAINS = np.array([li.intensity for li in STUDIO])


def avatar_camera(avatar: Avatar, framing: str, size: int) -> Camera:
    """A camera on +z looking at the avatar's face (the box its morph targets move), with the
    same field of view as the default head's cameras (distance = 2.2 x visible height)."""
    lo, hi = avatar.face_box
    height = max(float(hi[1] - lo[1]), 1.0)
    scale, down = AVATAR_FRAMINGS.get(framing, AVATAR_FRAMINGS["head"])
    visible = scale * max(height, 0.8 * float(hi[0] - lo[0]))
    cx, cy = float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2 - down * height
    dist = 2.22 * visible
    yfov = 2.0 * math.atan((visible / 2.0) / dist)
    return Camera(eye=(cx, cy, float(hi[2]) + dist), yfov=yfov, size=size, znear=dist * 0.2, zfar=dist * 4)


def _normals(v: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (N, 3) of v (N, 3): per-face cross products summed with
    bincount (several times faster than np.add.at on 20k triangles)."""
    fn = np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]])
    n = len(v)
    out = np.empty((n, 3), np.float32)
    flat = tris.ravel()
    for d in range(3):
        out[:, d] = np.bincount(flat, np.repeat(fn[:, d], 3), minlength=n)
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    return out


def light(normals: np.ndarray) -> np.ndarray:
    """Studio lighting factor (N,) of unit normals (N, 3): ambient + sum of Lambert terms."""
    return np.asarray(AMBIENT + np.clip(normals @ _LIGHTS.T, 0, None) @ _GAINS, np.float32)


class AvatarScene:
    """GL-side state for one avatar: a pyrender mesh of its primitives and their buffers."""

    def __init__(self, pr: Any, avatar: Avatar) -> None:
        from OpenGL import GL as gl

        self.avatar = avatar
        self.prims: list[Any] = []
        # Two sets of vertex data: the next frame's is computed (on the filler thread) into one while
        # the other is uploaded and drawn.
        self.data: list[list[np.ndarray]] = [[], []]
        self.has_uv: list[bool] = []
        lo, hi = avatar.face_box
        height = max(float(hi[1] - lo[1]), 1.0)
        # Head motion: pivot in the neck below the face; the neck bends over 0.6 face heights.
        self.pivot = np.array([(lo[0] + hi[0]) / 2, lo[1] - 0.35 * height,
                               (lo[2] + hi[2]) / 2 - 0.3 * height])
        self.span = (float(lo[1] - 0.9 * height), float(lo[1] - 0.2 * height))
        self.weights = [pose_weight(p.positions[:, 1], *self.span).astype(np.float32)
                        for p in avatar.primitives]
        # Lighting is blended like the shapes: rest lighting (N,) plus, per target, the change
        # (K, N) its full weight makes (one tensordot per frame instead of normals of the morphed
        # mesh, which cost ~6x the rest of a frame on 20k triangles).
        self.light0: list[np.ndarray] = []
        self.dlight: list[np.ndarray] = []
        for p in avatar.primitives:
            l0 = light(_normals(p.positions, p.triangles))
            moved = np.abs(p.targets).reshape(len(p.targets), -1).max(axis=1) > 0 if len(p.targets) else []
            dl = np.zeros((len(p.targets), len(p.positions)), np.float32)
            for k in np.flatnonzero(moved):
                dl[k] = light(_normals(p.positions + p.targets[k], p.triangles)) - l0
            self.light0.append(l0)
            self.dlight.append(dl)
        for p in avatar.primitives:
            sampler = pr.Sampler(magFilter=gl.GL_LINEAR, minFilter=gl.GL_LINEAR)
            # pyrender's flat shader has no alpha cutoff: MASK is drawn blended as BLEND is. Back
            # faces are culled unless the material is double-sided (glTF's default: culled), which
            # halves llvmpipe's raster work on a closed mesh.
            mat = pr.MetallicRoughnessMaterial(
                baseColorFactor=(1.0, 1.0, 1.0, 1.0), doubleSided=p.double_sided,
                alphaMode="OPAQUE" if p.alpha_mode == "OPAQUE" else "BLEND",
                baseColorTexture=None if p.texture is None else pr.Texture(
                    source=p.texture, source_channels="RGBA", sampler=sampler))
            col = p.colors.copy()
            col[:, :3] *= self.light0[len(self.prims)][:, None]
            uv = p.uv if p.texture is not None else None
            prim = pr.Primitive(positions=p.positions, texcoord_0=uv, color_0=col, indices=p.triangles,
                                material=mat)
            self.prims.append(prim)
            parts = [p.positions] + ([uv] if uv is not None else []) + [col]
            for slot in self.data:
                slot.append(np.ascontiguousarray(np.hstack(parts), np.float32))
            self.has_uv.append(uv is not None)
        self.mesh = pr.Mesh(self.prims)
        self.node: Any = None

    def frame(self, weights: np.ndarray, rot: np.ndarray | None, slot: int = 0) -> list[np.ndarray]:
        """Vertex data of every primitive for morph ``weights`` (K,) and head rotation (3, 3),
        written into data set ``slot`` (0 or 1); no GL, so it may run beside the GL thread."""
        out = []
        active = np.flatnonzero(weights > 1e-4)
        for i, p in enumerate(self.avatar.primitives):
            v = p.positions
            if len(active):
                v = v + np.tensordot(weights[active].astype(np.float32), p.targets[active], axes=1)
            if rot is not None:
                v = apply_pose(v[None], rot[None], self.pivot, self.weights[i])[0].astype(np.float32)
            lit = self.light0[i]
            if len(active):
                lit = lit + np.tensordot(weights[active].astype(np.float32), self.dlight[i][active], axes=1)
            d = self.data[slot][i]
            d[:, :3] = v
            d[:, -4:-1] = p.colors[:, :3] * np.clip(lit, 0.0, 2.0)[:, None]
            out.append(d)
        return out

    def upload(self, data: list[np.ndarray]) -> None:
        from OpenGL import GL as gl

        for prim, d in zip(self.prims, data, strict=True):
            gl.glBindBuffer(gl.GL_ARRAY_BUFFER, prim._buffers[0])
            gl.glBufferSubData(gl.GL_ARRAY_BUFFER, 0, d.nbytes, d)
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, 0)
