"""The layered inner mouth: oral cavity, upper and lower teeth and tongue behind the lip opening.

Bailly et al. (2009, section 5): "The layered mesh-based mapping is of particular importance for the
eyes and lips where different textured plans (e.g., iris, teeth, tongue) appear and disappear
according to aperture"; their lip mesh "attaches the inner lip contour to the ridge of the upper
teeth" (section 3.1, Figure 3). Here:

- the **cavity** is a bag attached to the inner lip loop (``FaceMesh.mouth_opening``): ring 0 *is* the
  loop, two wider rings recede into the mouth and a cap closes it. Loop plus bag is a closed surface,
  so every ray through the lip opening meets it: an open mouth never shows a hole;
- the **upper teeth** are fixed to the head (the maxilla does not move);
- the **lower teeth** and the **tongue** ride on the mandible: they translate with the mean
  displacement of the face vertices the mandible carries (region ``chin``), i.e. with ``jaw1`` and
  ``jaw2`` through the shape model;
- the cavity's lower half follows the mandible too, so the bag keeps widening behind the opening.

Colours are per-vertex (the renderer draws them unlit) with the depth cues baked in: darker into the
mouth, between the teeth and towards the molars. Every layer vertex that lies behind the face surface
at rest is pushed at least :data:`MARGIN` mm behind it, so no layer pokes through the skin.
Pure numpy; the arrays go into the appearance bundle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .raster import rasterize

#: Minimum distance (mm) between a layer vertex and the face surface in front of it.
MARGIN = 2.5

IVORY = np.array([0.93, 0.90, 0.82])
GUM = np.array([0.80, 0.45, 0.47])
TONGUE = np.array([0.80, 0.42, 0.44])


@dataclass
class MouthGeometry:
    """The inner-mouth layers as one vertex-coloured mesh.

    ``loop`` (L,) int64 face-vertex indices of the inner lip contour (the first L layer vertices
    copy them each frame); ``carrier`` (J,) int64 face vertices moved by the mandible and
    ``carrier_rest`` (3,) their mean neutral position; ``vertices`` (M, 3) float32 neutral layer
    positions (mm, head frame); ``colors`` (M, 4) float32 RGBA in [0, 1]; ``triangles`` (G, 3) int32;
    ``jaw_weight`` (M,) float32 in [0, 1]: how much of the mandible's displacement each vertex
    follows."""

    loop: np.ndarray
    carrier: np.ndarray
    carrier_rest: np.ndarray
    vertices: np.ndarray
    colors: np.ndarray
    triangles: np.ndarray
    jaw_weight: np.ndarray

    def jaw_displacement(self, face_vertices: np.ndarray) -> np.ndarray:
        """Mandible displacement (..., 3) of face vertices (..., V, 3): mean carrier motion."""
        return face_vertices[..., self.carrier, :].mean(axis=-2) - self.carrier_rest

    def frame_vertices(self, face_vertices: np.ndarray) -> np.ndarray:
        """Layer vertices (..., M, 3) float32 for deformed face vertices (..., V, 3)."""
        d = self.jaw_displacement(face_vertices)
        out = self.vertices + self.jaw_weight[:, None] * d[..., None, :]
        out[..., : len(self.loop), :] = face_vertices[..., self.loop, :]
        return out.astype(np.float32)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"mouth_loop": self.loop, "mouth_carrier": self.carrier,
                "mouth_carrier_rest": self.carrier_rest, "mouth_vertices": self.vertices,
                "mouth_colors": self.colors, "mouth_triangles": self.triangles,
                "mouth_jaw_weight": self.jaw_weight}

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> MouthGeometry:
        return cls(loop=a["mouth_loop"].astype(np.int64), carrier=a["mouth_carrier"].astype(np.int64),
                   carrier_rest=a["mouth_carrier_rest"].astype(np.float64),
                   vertices=a["mouth_vertices"].astype(np.float32),
                   colors=a["mouth_colors"].astype(np.float32),
                   triangles=a["mouth_triangles"].astype(np.int32),
                   jaw_weight=a["mouth_jaw_weight"].astype(np.float32))


def _grid_triangles(rows: int, cols: int, offset: int) -> np.ndarray:
    """Triangles (2 (rows-1) (cols-1), 3) of a rows x cols vertex grid numbered row-major."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (r * cols + c).ravel() + offset
    b, d = a + 1, a + cols
    e = d + 1
    return np.concatenate([np.stack([a, d, b], 1), np.stack([b, d, e], 1)]).astype(np.int32)


def _teeth_band(half_width: float, z_front: float, recede: float, y_rows: np.ndarray,
                gum_from: float, upper: bool) -> tuple[np.ndarray, np.ndarray]:
    """An arch of teeth: vertices (R*C, 3) and RGB colours (R*C, 3) over rows ``y_rows`` (R,)."""
    s = np.linspace(-1.0, 1.0, 49)
    x = half_width * s
    z = z_front - recede * s**2
    yy, xx = np.meshgrid(y_rows, x, indexing="ij")
    zz = np.broadcast_to(z, xx.shape)
    verts = np.stack([xx, yy, zz], axis=-1).reshape(-1, 3)
    # Tooth boundaries (mm from the midline, along x): incisors, laterals, canines, premolars.
    bounds = np.array([0.0, 8.0, 14.0, 19.0])
    dist = np.min(np.abs(np.abs(xx)[..., None] - bounds), axis=-1)
    gap = 1.0 - 0.45 * np.exp(-((dist / 0.6) ** 2))
    side = 1.0 - 0.55 * (xx / half_width) ** 2  # molars recede into the dark
    is_gum = (yy > gum_from) if upper else (yy < gum_from)
    base = np.where(is_gum[..., None], GUM, IVORY)
    col = base * (np.where(is_gum, 1.0, gap) * side)[..., None]
    return verts, col.reshape(-1, 3)


def build_mouth(neutral: np.ndarray, triangles: np.ndarray, loop: np.ndarray,
                carrier: np.ndarray) -> MouthGeometry:
    """Build the layers for a neutral face (vertices (V, 3) mm, triangles (F, 3)), its ordered
    inner-lip loop (L,) and the mandible's carrier vertices (J,). See the module docstring."""
    loop = np.asarray(loop, np.int64)
    carrier = np.asarray(carrier, np.int64)
    lv = neutral[loop]
    centre = lv.mean(axis=0)
    half_w = float(np.max(np.abs(lv[:, 0] - centre[0])))
    z_lip = float(np.median(lv[:, 2]))
    zf = z_lip - 4.0  # incisors a few mm behind the inner lip contour
    cx, cy = float(centre[0]), float(centre[1])
    parts_v: list[np.ndarray] = []
    parts_c: list[np.ndarray] = []
    parts_w: list[np.ndarray] = []
    parts_t: list[np.ndarray] = []
    n = 0

    def add(v: np.ndarray, c: np.ndarray, w: np.ndarray, t: np.ndarray) -> None:
        nonlocal n
        parts_v.append(v)
        parts_c.append(c)
        parts_w.append(w)
        parts_t.append(t + n)
        n += len(v)

    # Cavity: loop (ring 0) -> ring 1 -> ring 2 -> cap, matched by angle about the loop centre.
    ang = np.arctan2(lv[:, 1] - cy, lv[:, 0] - cx)
    L = len(loop)
    rings = [lv]
    for hw, hh, dy, dz in ((1.05 * half_w, 16.0, -4.0, -6.0), (1.15 * half_w, 24.0, -8.0, -30.0)):
        rings.append(np.stack([cx + hw * np.cos(ang), cy + dy + hh * np.sin(ang),
                               np.full(L, zf + dz)], axis=1))
    cap = np.array([[cx, cy - 8.0, zf - 45.0]])
    cv = np.concatenate(rings + [cap])
    shade = np.concatenate([np.full(L, 0.55), np.full(L, 0.28), np.full(L, 0.12), [0.05]])
    cc = np.array([0.62, 0.22, 0.24]) * shade[:, None]
    cw = np.concatenate([np.zeros(L), np.clip(0.5 - (rings[1][:, 1] - cy) / 12.0, 0, 1),
                         np.clip(0.5 - (rings[2][:, 1] - cy) / 16.0, 0, 1), [0.5]])
    ct = []
    for r in range(2):
        for a in range(L):
            p, q = r * L + a, r * L + (a + 1) % L
            ct += [(p, p + L, q), (q, p + L, q + L)]
    for a in range(L):
        ct.append((2 * L + a, 3 * L, 2 * L + (a + 1) % L))
    add(cv, cc, cw, np.asarray(ct, np.int64))

    # Upper teeth (fixed to the head): incisal edge just below the mouth centre line.
    y_up = cy + np.array([-0.8, 0.0, 2.0, 5.0, 8.0, 10.0, 13.0])
    tv, tc = _teeth_band(0.92 * half_w, zf, 17.0, y_up, cy + 9.0, upper=True)
    add(tv, tc, np.zeros(len(tv)), _grid_triangles(len(y_up), 49, 0))
    # Lower teeth (on the mandible): behind the upper ones (overjet) with a little overbite.
    y_lo = cy + np.array([-14.0, -11.0, -9.0, -6.0, -3.0, -0.5, 0.6])
    lv2, lc = _teeth_band(0.85 * half_w, zf - 2.5, 16.0, y_lo, cy - 10.0, upper=False)
    add(lv2, lc, np.ones(len(lv2)), _grid_triangles(len(y_lo), 49, 0))
    # Tongue: a dome on the floor of the mouth behind the lower teeth.
    a_, b_ = np.meshgrid(np.linspace(-1, 1, 15), np.linspace(-1, 1, 15), indexing="ij")
    r_ = np.maximum(np.hypot(a_, b_), 1.0)
    a_, b_ = a_ / r_, b_ / r_
    height = np.sqrt(np.clip(1.0 - a_**2 - b_**2, 0.0, 1.0))
    gv = np.stack([cx + 0.8 * half_w * a_, cy - 9.0 + 6.5 * height, zf - 20.0 + 14.0 * b_], -1).reshape(-1, 3)
    gshade = (0.45 + 0.4 * (b_ + 1) / 2 + 0.15 * height).reshape(-1)
    gc = TONGUE * gshade[:, None]
    add(gv, gc, np.ones(len(gv)), _grid_triangles(15, 15, 0))

    verts = np.concatenate(parts_v)
    cols = np.concatenate(parts_c)
    weights = np.concatenate(parts_w)
    tris = np.concatenate(parts_t).astype(np.int32)
    verts[L:] = _behind_face(verts[L:], neutral, triangles)
    colors = np.concatenate([np.clip(cols, 0, 1), np.ones((len(cols), 1))], axis=1)
    return MouthGeometry(loop=loop, carrier=carrier, carrier_rest=neutral[carrier].mean(axis=0),
                         vertices=verts.astype(np.float32), colors=colors.astype(np.float32),
                         triangles=tris, jaw_weight=weights.astype(np.float32))


def _behind_face(points: np.ndarray, face: np.ndarray, triangles: np.ndarray, res: float = 0.5) -> np.ndarray:
    """Push ``points`` (N, 3) to at least :data:`MARGIN` mm behind the face surface (V, 3)/(F, 3)
    seen along -z (an orthographic z-buffer at ``res`` mm)."""
    lo = face[:, :2].min(axis=0) - 1.0
    hi = face[:, :2].max(axis=0) + 1.0
    shape = (int(np.ceil((hi[1] - lo[1]) / res)), int(np.ceil((hi[0] - lo[0]) / res)))
    px = np.stack([(face[:, 0] - lo[0]) / res, (hi[1] - face[:, 1]) / res], axis=1)
    ras = rasterize(px, triangles, shape, depth=-face[:, 2])
    zmap = ras.interpolate(face[:, 2:3], triangles)[..., 0]
    j = np.clip(((points[:, 0] - lo[0]) / res).astype(np.int64), 0, shape[1] - 1)
    i = np.clip(((hi[1] - points[:, 1]) / res).astype(np.int64), 0, shape[0] - 1)
    covered = ras.tri[i, j] >= 0
    out = points.copy()
    limit = zmap[i, j] - MARGIN
    out[:, 2] = np.where(covered, np.minimum(points[:, 2], limit), points[:, 2])
    return out
