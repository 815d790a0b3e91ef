"""The studio camera shared by the appearance model's training images and the GL renderer.

A pinhole camera on the +z axis of the head frame (``x`` image right, ``y`` up, ``z`` towards the
camera, millimetres; see :mod:`lipsync.shape.facemesh`) looking along -z. Projection of a point
``X`` (standard pinhole model, Hartley & Zisserman 2004, eq. 6.1): ``u = W/2 + f (X - e_x)/(e_z - Z)``,
``v = H/2 - f (Y - e_y)/(e_z - Z)`` with ``f = (H/2) / tan(yfov/2)``; ``u`` to the right and ``v``
down, in pixels. The same pose and field of view go to pyrender's ``PerspectiveCamera``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: framing name -> (target x, target y, visible height at z = 0 in mm).
FRAMINGS: dict[str, tuple[float, float, float]] = {
    # Nose to larynx: the articulating lower face fills the frame.
    "face": (0.0, -30.0, 230.0),
    # The whole head, chin to crown, and the top of the neck.
    "head": (0.0, 28.0, 360.0),
    # Head, neck and shoulders.
    "head_and_shoulders": (0.0, -45.0, 540.0),
}

#: Camera distance from the mouth (mm): a portrait tele lens, so perspective is mild.
DISTANCE = 800.0


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: ``eye`` (3,) mm, looking along -z; ``yfov`` radians; square ``size`` px."""

    eye: tuple[float, float, float]
    yfov: float
    size: int
    znear: float = 100.0
    zfar: float = 3000.0

    @property
    def focal(self) -> float:
        return (self.size / 2.0) / math.tan(self.yfov / 2.0)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (..., 3) mm -> (pixels (..., 2) with x right / y down, depth (...,) mm)."""
        p = np.asarray(points, dtype=np.float64)
        ex, ey, ez = self.eye
        depth = ez - p[..., 2]
        f = self.focal / depth
        u = self.size / 2.0 + f * (p[..., 0] - ex)
        v = self.size / 2.0 - f * (p[..., 1] - ey)
        return np.stack([u, v], axis=-1), depth

    def pose(self) -> np.ndarray:
        """(4, 4) camera-to-world matrix (OpenGL convention: the camera looks along its -z)."""
        m = np.eye(4)
        m[:3, 3] = self.eye
        return m

    def view_dirs(self, points: np.ndarray) -> np.ndarray:
        """Unit vectors (..., 3) from ``points`` (..., 3) towards the eye."""
        d = np.asarray(self.eye, np.float64) - np.asarray(points, np.float64)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def framing_camera(framing: str, size: int) -> Camera:
    """The camera for a named framing (:data:`FRAMINGS`) and square image ``size`` px."""
    tx, ty, height = FRAMINGS[framing]
    yfov = 2.0 * math.atan((height / 2.0) / DISTANCE)
    return Camera(eye=(tx, ty, DISTANCE), yfov=yfov, size=int(size))
