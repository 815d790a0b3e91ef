"""The default face mesh: a procedural lower face (cheeks, nose, lips, chin, jaw line, neck/larynx).

Coordinates are millimetres in a head frame: ``x`` to the speaker's left as seen by the camera (i.e.
image right), ``y`` up, ``z`` towards the camera (the face looks along ``+z``; the camera looks along
``-z``). The origin is the centre of the mouth opening at rest.

Construction. The mesh is a ring mesh around the mouth: ring 0 is the inner lip contour (the border of
the mouth opening, which holds no triangle), rings 1-2 lie on the vermilion, ring 3 is the outer lip
contour (vermilion border) and rings 4.. spread out to the face outline. Every ring has the same
number of points, taken at the same parameter ``phi`` (angle about the mouth centre), so neighbouring
rings form quads that are split into two triangles. Because the mesh is a height field over its
front projection (``z = depth(x, y)``), counter-clockwise triangles in the ``(x, y)`` plane are
counter-clockwise seen from the camera; :func:`build_face_mesh` checks that every triangle has a
positive projected area. The fine detail of the lip region follows the paper's shape model, which
includes "a detailed geometry of the lip region" with the inner lip contour as a free border
(Bailly et al. 2009, section 3.1, Figure 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Points per ring (angle samples about the mouth centre).
N_ANGLES = 60
#: Rings between the outer lip contour and the face outline.
N_SKIN_RINGS = 10
#: Half-width of the mouth at the inner and outer corners (mm).
INNER_HALF_WIDTH = 22.0
OUTER_HALF_WIDTH = 25.0


@dataclass
class FaceMesh:
    """A neutral face. ``vertices`` (V, 3) float64 mm; ``triangles`` (F, 3) int32, counter-clockwise
    seen from the front; ``uv`` (V, 2) in [0, 1] (front projection, ``v`` = 0 at the bottom, OpenGL
    convention); ``regions`` name -> sorted int64 vertex indices; ``mouth_opening`` (L,) int64: the
    inner lip contour as an ordered closed loop (counter-clockwise seen from the front, starting at
    the right-hand image corner), the border of the hole behind which a renderer draws the mouth."""

    vertices: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    regions: dict[str, np.ndarray] = field(default_factory=dict)
    mouth_opening: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    def vertex_normals(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """Area-weighted unit vertex normals (V, 3) of ``vertices`` (V, 3) (default: the neutral)."""
        return vertex_normals(self.vertices if vertices is None else vertices, self.triangles)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals (V, 3) of a mesh (vertices (V, 3), triangles (F, 3)): the sum of the adjacent
    faces' cross products (area-weighted), normalised."""
    v0, v1, v2 = (vertices[triangles[:, k]] for k in range(3))
    fn = np.cross(v1 - v0, v2 - v0)
    vn = np.zeros_like(vertices, dtype=np.float64)
    for k in range(3):
        np.add.at(vn, triangles[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.maximum(norm, 1e-12)


def projected_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Signed areas (F,) of the triangles projected on the (x, y) plane; positive = counter-clockwise
    seen from +z (the camera)."""
    p0, p1, p2 = (vertices[triangles[:, k], :2] for k in range(3))
    a = p1 - p0
    b = p2 - p0
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


# --- 2D layout ---------------------------------------------------------------------------------------

def _lip_contour(phi: np.ndarray, half_width: float, up: float, down: float, bow: float) -> np.ndarray:
    """Points (N, 2) of a closed lip contour at angles ``phi`` (N,): corners at (+-half_width, 0),
    upper height ``up`` and lower depth ``down`` at the midline; ``bow`` (mm) is the depth of the
    Cupid's-bow notch of the upper contour (0 for the inner contour)."""
    c, s = np.cos(phi), np.sin(phi)
    x = half_width * c
    xn = x / half_width
    # A lip contour is blunt near the midline and tapers into the corner: |sin|**0.8 does that.
    mag = np.abs(s) ** 0.8
    upper = up * mag * (1.0 + 0.08 * (1 - xn**2))
    if bow:
        # Cupid's bow: two peaks at |x| ~ 7 mm around a notch on the midline.
        upper = upper + bow * (0.6 * np.exp(-((np.abs(x) - 7.0) / 4.0) ** 2) - np.exp(-(x / 3.0) ** 2))
    lower = -down * mag * (1.0 + 0.05 * (1 - xn**2))
    y = np.where(s >= 0, upper, lower)
    return np.stack([x, y], axis=1)


def _outline(phi: np.ndarray) -> np.ndarray:
    """The face outline (N, 2): a superellipse from under the eyes (y = +62) to the base of the neck
    (y = -125), x = +-80 at the cheeks, narrowing to the neck (+-52) below the jaw."""
    c, s = np.cos(phi), np.sin(phi)
    n = 2.6
    x = 80.0 * np.sign(c) * np.abs(c) ** (2 / n)
    yext = np.where(s >= 0, 62.0, 125.0)
    y = yext * np.sign(s) * np.abs(s) ** (2 / n)
    # The neck is narrower than the face: shrink x smoothly below the jaw line.
    narrow = 1.0 - 0.35 / (1.0 + np.exp((y + 70.0) / 8.0))
    return np.stack([x * narrow, y], axis=1)


def jaw_line_y(x: np.ndarray) -> np.ndarray:
    """Height (mm) of the lower border of the mandible seen from the front, for image abscissa x:
    the chin at (0, -55), rising to the angle of the jaw near (+-72, -18)."""
    return -55.0 + 37.0 * (np.clip(np.abs(x), 0, 80) / 72.0) ** 2


# --- depth -------------------------------------------------------------------------------------------

def _bump(x: np.ndarray, y: np.ndarray, cx: float, cy: float, sx: float, sy: float) -> np.ndarray:
    return np.exp(-(((x - cx) / sx) ** 2) - ((y - cy) / sy) ** 2)


def _depth(x: np.ndarray, y: np.ndarray, lip_weight: np.ndarray) -> np.ndarray:
    """z (mm) of the neutral face at (x, y) (arrays of one shape): an ellipsoidal head, a nose,
    protruding lips (``lip_weight`` in [0, 1], 1 on the vermilion), chin, and a neck set back
    under the jaw with a larynx prominence."""
    r = 92.0
    head = r * (np.sqrt(np.clip(1.0 - (x / r) ** 2, 0.02, None)) - 1.0)
    # Vertical curvature: the face recedes slowly above the nose and towards the chin.
    face = head - 0.0022 * (y - 5.0) ** 2
    # Lips: 9 mm of vermilion protrusion, tapering into the skin; the upper lip a little ahead.
    lips = lip_weight * (8.0 + 1.5 * (y > 0)) * (1.0 - (np.clip(np.abs(x), 0, 30) / 34.0) ** 2)
    # Philtrum/upper-lip skin and the mentolabial sulcus/chin relief.
    upper_skin = 4.5 * _bump(x, y, 0, 14, 22, 9)
    sulcus = -2.0 * _bump(x, y, 0, -20, 16, 4)
    chin = 5.0 * _bump(x, y, 0, -38, 20, 11)
    # Nose: a ridge from the bridge down to the tip, alae on each side, subnasal undercut.
    tip = 24.0 * _bump(x, y, 0, 34, 9.0, 9.0)
    ridge = 15.0 * _bump(x, y, 0, 52, 6.5, 14.0)
    alae = 9.0 * (_bump(x, y, -13, 27, 6.0, 5.5) + _bump(x, y, 13, 27, 6.0, 5.5))
    nose = np.maximum(tip + ridge, 0) + alae
    # Cheeks: a soft fullness lateral to the nasolabial folds.
    cheeks = 4.0 * (_bump(x, y, -45, 18, 18, 18) + _bump(x, y, 45, 18, 18, 18))
    z = face + lips + upper_skin + sulcus + chin + nose + cheeks
    # Under the jaw line the surface turns back to the neck: a smooth step of ~45 mm, strongest at
    # the chin and smaller laterally where the jaw is already far back.
    below = 1.0 / (1.0 + np.exp((y - (jaw_line_y(x) - 6.0)) / 3.5))
    neck_depth = -40.0 * (1.0 - 0.5 * (np.clip(np.abs(x), 0, 80) / 80.0) ** 2)
    larynx = 7.0 * _bump(x, y, 0, -92, 9, 12)
    neck = 52.0 * (np.sqrt(np.clip(1.0 - (x / 55.0) ** 2, 0.02, None)) - 1.0) + neck_depth + larynx
    return (1 - below) * z + below * neck


# --- assembly ----------------------------------------------------------------------------------------

def build_face_mesh(n_angles: int = N_ANGLES, n_skin_rings: int = N_SKIN_RINGS) -> FaceMesh:
    """The default neutral face mesh (deterministic): ``n_angles * (4 + n_skin_rings)`` vertices
    (840 by default). Returns a :class:`FaceMesh`; see the module docstring for the frame."""
    if n_angles < 16 or n_angles % 4:
        raise ValueError("n_angles must be a multiple of 4, at least 16")
    # Angles: the corners (0 and pi) and the midline (pi/2, 3pi/2) are samples, so that the corner
    # vertices and the midline vertices exist on every ring.
    phi = np.arange(n_angles) * (2 * np.pi / n_angles)
    inner = _lip_contour(phi, INNER_HALF_WIDTH, up=1.6, down=1.6, bow=0.0)
    outer = _lip_contour(phi, OUTER_HALF_WIDTH, up=10.0, down=11.0, bow=1.6)
    rings_2d = [inner]
    for t in (1 / 3, 2 / 3):
        # Vermilion rings: the lip surface bulges, so put them nearer the inner contour.
        rings_2d.append(inner + (t**0.8) * (outer - inner))
    rings_2d.append(outer)
    edge = _outline(phi)
    for k in range(1, n_skin_rings + 1):
        t = (k / n_skin_rings) ** 1.35  # denser near the lips, where the skin deforms most
        rings_2d.append(outer + t * (edge - outer))
    n_rings = len(rings_2d)
    xy = np.concatenate(rings_2d, axis=0)
    ring_of = np.repeat(np.arange(n_rings), n_angles)
    ang_of = np.tile(np.arange(n_angles), n_rings)
    lip_weight = np.select([ring_of <= 3, ring_of == 4, ring_of == 5], [1.0, 0.35, 0.08], 0.0)
    z = _depth(xy[:, 0], xy[:, 1], lip_weight)
    vertices = np.column_stack([xy, z]).astype(np.float64)

    def vid(r: int, a: int) -> int:
        return r * n_angles + (a % n_angles)

    tris: list[tuple[int, int, int]] = []
    for r in range(n_rings - 1):
        for a in range(n_angles):
            # Quad (r, a) (r, a+1) (r+1, a+1) (r+1, a): phi increases counter-clockwise and r outward,
            # so (r,a) -> (r+1,a) -> (r+1,a+1) is counter-clockwise.
            p, q, s, t_ = vid(r, a), vid(r, a + 1), vid(r + 1, a + 1), vid(r + 1, a)
            # Split along the shorter diagonal for better-shaped triangles.
            if np.linalg.norm(xy[p] - xy[s]) <= np.linalg.norm(xy[q] - xy[t_]):
                tris += [(p, t_, s), (p, s, q)]
            else:
                tris += [(p, t_, q), (q, t_, s)]
    triangles = np.asarray(tris, dtype=np.int32)
    area = projected_areas(vertices, triangles)
    if not np.all(area > 0):
        raise AssertionError(f"{int(np.sum(area <= 0))} triangles are not counter-clockwise")

    lo = vertices[:, :2].min(axis=0)
    span = float((vertices[:, :2].max(axis=0) - lo).max())
    # One scale for u and v keeps the texture undistorted; centre the shorter axis.
    uv = (vertices[:, :2] - lo) / span
    uv += (1.0 - uv.max(axis=0)) / 2.0
    uv = np.clip(uv, 0.0, 1.0)

    regions = _regions(vertices, ring_of, ang_of, n_angles)
    mouth_opening = np.array([vid(0, a) for a in range(n_angles)], dtype=np.int64)
    return FaceMesh(vertices=vertices, triangles=triangles, uv=uv, regions=regions,
                    mouth_opening=mouth_opening)


def _regions(v: np.ndarray, ring: np.ndarray, ang: np.ndarray, n_angles: int) -> dict[str, np.ndarray]:
    """Named vertex subsets (sorted int64 indices) used by the renderer, the recording recipe and the
    guided PCA's marker subsets."""
    x, y = v[:, 0], v[:, 1]
    corner = (ang == 0) | (ang == n_angles // 2)
    upper = (ang > 0) & (ang < n_angles // 2)
    lower = ang > n_angles // 2
    lip = ring <= 3
    skin = ~lip
    jl = jaw_line_y(x)
    sel: dict[str, np.ndarray] = {
        "upper_lip_outer": (ring == 3) & upper,
        "upper_lip_inner": (ring == 0) & upper,
        "lower_lip_outer": (ring == 3) & lower,
        "lower_lip_inner": (ring == 0) & lower,
        "lip_corners": lip & corner,
        "upper_lip": lip & upper,
        "lower_lip": lip & lower,
        "lips": lip,
        # Chin: the skin of the mandible's front below the lower lip and above the jaw border.
        "chin": skin & (np.abs(x) < 26) & (y < -16) & (y > jl - 4),
        "jaw_line": skin & (np.abs(y - jl) < 5.5) & (np.abs(x) < 76),
        # Everything carried by the mandible (lower lip excluded): lower-face skin above the border.
        "jaw": skin & (y < -4 - 0.25 * np.abs(x)) & (y > jl - 4),
        "cheeks": skin & (np.abs(x) > 30) & (y > -20) & (y < 40),
        "nose": skin & (np.abs(x) < 20) & (y > 17),
        "neck": skin & (y < jl - 8),
        "larynx": skin & (np.abs(x) < 18) & (y < -75) & (y > -112),
        "upper_face": skin & (y > 40),
        "skin": skin,
    }
    return {k: np.flatnonzero(m).astype(np.int64) for k, m in sel.items()}
