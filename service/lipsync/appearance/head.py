"""The default clone's whole head around its articulating lower face: skull, forehead, brow ridge,
eyebrows, eyes (eyeballs with iris and pupil, eyelids that close over them), ears, a hair cap, and
neck and shoulders. Generated procedurally from the clone's face mesh (no stored asset, so nothing
to license: it is a deterministic function of the mesh and the appearance model's mean texture) in
a few tens of milliseconds, when a renderer first draws the clone.

Frame: the face mesh's (:mod:`lipsync.shape.facemesh`): mm, ``x`` image right (the speaker's left),
``y`` up, ``z`` towards the camera, origin at the mouth centre.

Construction of the **shell** (skull, forehead, cheeks, back of the head and neck). The face mesh is
a disc (a mask); the shell is the rest of the head surface, a second disc whose border *is* the
mask's outer border. Seen from a head centre ``C`` with an axis ``F`` pointing at the mask, every
border vertex has a polar angle ``theta_i`` from ``F`` and an azimuth ``psi_i``; the shell's column
``i`` follows that meridian from ``theta_i`` to ``pi`` (the pole behind and above the head). Along
the column the radius is the target head surface's (a smooth union of a cranium ellipsoid, a
jaw ellipsoid and a neck cylinder, with a brow ridge, eye sockets and a hair cap added) plus the
border's own offset from it, faded out over ~20 mm: ring 0 coincides with the border, so there is
no seam. Each shell vertex also *follows* the border vertices of its column with a weight fading
from 1 (ring 0) to 0, so when the shape model moves the border (the jaw line, the larynx) the
shell moves with it and no crack opens.

Colour. Everything here is drawn unlit with baked vertex colours, like the inner mouth: a skin
albedo lit by the virtual speaker's studio lights (:data:`lipsync.appearance.speaker.STUDIO`), then
multiplied by a per-column correction that makes ring 0 equal to the face texture at the border
(sampled from the appearance model's mean texture) and fades into the median correction, so the
colour is continuous across the border whatever the clone's skin tone or lighting.

Eyes: each eyeball is a sphere whose polar rings put the pupil and iris borders on exact rings;
the eyelids are two spherical patches slightly larger than the eyeball whose edge elevation moves
with the blink closure (0 open, 1 shut: the upper edge comes down onto the lower one).

(~600 lines: the parts share the head frame's constants and the shading; split them off if they grow.)

One file (over 500 lines) because the shell, the eyes, the ears and the hair are built on one
frame and one border parametrisation: apart, each piece would re-derive them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..idle import rotations
from .speaker import AMBIENT, SKIN, STUDIO, vertex_normals

#: Head centre (mm) and the ellipsoids/cylinder of the target head surface (centre, semi-axes).
CENTER = np.array([0.0, 75.0, -88.0])
CRANIUM = (np.array([0.0, 75.0, -88.0]), np.array([77.0, 115.0, 84.5]))
JAW = (np.array([0.0, 8.0, -72.0]), np.array([82.0, 66.0, 72.0]))
NECK = (np.array([0.0, 0.0, -82.0]), np.array([54.0, 1.0, 40.0]))  # elliptic cylinder (x, z)
NECK_BOTTOM = -172.0
#: Eye centre height and half distance between the eyes (mm), eyeball and eyelid radii.
EYE_Y, EYE_X, EYE_R, LID_R = 80.0, 33.0, 12.5, 13.4
HAIR = np.array([0.20, 0.13, 0.08])
BROW = np.array([0.22, 0.15, 0.10])
SHIRT = np.array([0.17, 0.27, 0.36])
SCLERA = np.array([0.93, 0.91, 0.87])
IRIS = np.array([0.36, 0.25, 0.15])
#: Shell rings along each meridian and column refinement of the border.
RINGS, REFINE = 30, 2
#: Eyelid edge elevations (degrees) at the centre of the eye, open, and at the corners.
UPPER_OPEN, LOWER_EDGE, CORNER = 24.0, -25.0, -4.0


def _ray_ellipsoid(u: np.ndarray, centre: np.ndarray, semi: np.ndarray) -> np.ndarray:
    """Distance (N,) from :data:`CENTER` along unit rays ``u`` (N, 3) to an axis-aligned ellipsoid
    that contains it (the positive root of ``|(C + s u - c) / a|^2 = 1``)."""
    o = (CENTER - centre) / semi
    d = u / semi
    a = (d * d).sum(-1)
    b = 2 * (d @ o)
    c = float(o @ o) - 1.0
    return (-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))) / (2 * a)


def _ray_neck(u: np.ndarray) -> np.ndarray:
    """Distance (N,) along rays ``u`` (N, 3) from :data:`CENTER` to the neck cylinder, capped at
    :data:`NECK_BOTTOM`; 0 for rays that do not go down (the cylinder ends at the centre's height)."""
    centre, semi = NECK
    o = (CENTER[[0, 2]] - centre[[0, 2]]) / semi[[0, 2]]
    d = u[:, [0, 2]] / semi[[0, 2]]
    a = np.maximum((d * d).sum(-1), 1e-9)
    b = 2 * (d @ o)
    c = float(o @ o) - 1.0
    s = (-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))) / (2 * a)
    down = u[:, 1] < -1e-6
    cap = np.where(down, (NECK_BOTTOM - CENTER[1]) / np.where(down, u[:, 1], -1.0), np.inf)
    return np.where(down, np.minimum(s, cap), 0.0)


def _smoothstep(x: np.ndarray, a: float, b: float) -> np.ndarray:
    t = np.clip((x - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def hair_mask(p: np.ndarray) -> np.ndarray:
    """Hair coverage (N,) in [0, 1] of head-surface points ``p`` (N, 3): above a hairline at the
    top of the forehead (y ~ 150 mm), lower at the temples, down to the nape at the back."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    front = 150.0 - 32.0 * (np.clip(np.abs(x), 0, 80) / 70.0) ** 2
    back = 8.0
    s = _smoothstep(z, -135.0, -70.0)  # 1 at the front, 0 behind the ears
    line = s * front + (1 - s) * back
    return _smoothstep(y - line, -3.0, 5.0)


def head_radius(u: np.ndarray) -> np.ndarray:
    """Radius (N,) of the target head surface along unit rays ``u`` (N, 3) from :data:`CENTER`:
    a smooth union (p-norm, p = 10) of the cranium, jaw and neck, plus eye sockets, a brow ridge,
    a nose bridge and the hair cap (all mm, outwards)."""
    parts = np.stack([_ray_ellipsoid(u, *CRANIUM), _ray_ellipsoid(u, *JAW), _ray_neck(u)])
    r = (np.maximum(parts, 1e-6) ** 10).sum(0) ** 0.1
    p = CENTER + r[:, None] * u
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    front = _smoothstep(z, -55.0, -25.0)
    sockets = sum(np.exp(-((x - sx) ** 2 + ((y - EYE_Y) * 1.25) ** 2) / 15.0**2) for sx in (-EYE_X, EYE_X))
    brow = np.exp(-((y - 99.0) / 7.0) ** 2) * np.exp(-((np.abs(x) - 30.0) / 24.0) ** 2)
    bridge = np.exp(-(x / 8.0) ** 2 - ((y - 72.0) / 12.0) ** 2)
    return r + front * (-7.5 * sockets + 3.0 * brow + 6.0 * bridge) + 7.0 * hair_mask(p)


def border_loop(triangles: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """The mask's outer border (B,) int64: the longest closed chain of edges used by one triangle
    only (the inner lip contour is the other chain), ordered counter-clockwise seen from the front."""
    t = np.asarray(triangles, np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    key = np.sort(e, axis=1)
    uniq, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    # Directed boundary edges keep the triangles' (counter-clockwise) orientation.
    bd = e[cnt[inv.ravel()] == 1]
    nxt = {int(a): int(b) for a, b in bd}
    loops: list[list[int]] = []
    seen: set[int] = set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(loop)
    if not loops:
        raise ValueError("the face mesh has no border")
    def length(lp: list[int]) -> float:
        return float(np.linalg.norm(np.diff(vertices[lp + lp[:1]], axis=0), axis=1).sum())

    best = max(loops, key=length)
    return np.asarray(best, np.int64)


@dataclass
class WholeHead:
    """Static head parts as one vertex-coloured mesh, and how each frame moves them.

    ``face_triangles`` (F', 3) int32: the face mask's triangles to draw (its outer band trimmed);
    ``vertices`` (H, 3) float32 rest positions (mm), ``colors`` (H, 4) float32 RGBA, ``triangles``
    (G, 3) int32; ``border`` (B,) face-vertex indices of the mask's border; ``follow`` (H, 2)
    indices into ``border`` and ``follow_w`` (H, 2) weights: a vertex moves by
    ``sum_j w_j * (face[border[follow_j]] - rest)``; ``eyes`` (2, 3) eyeball centres;
    ``eyeball`` slices (start, stop) per eye; ``lids`` (start, stop) of the eyelid vertices and
    ``lid_uv`` (L, 3): (eye index, azimuth lambda rad, position s in [0, 1] from the edge) and
    ``lid_upper`` (L,) bool; ``torso`` (start, stop) of the vertices that do not turn with the head."""

    face_triangles: np.ndarray
    vertices: np.ndarray
    colors: np.ndarray
    triangles: np.ndarray
    border: np.ndarray
    border_rest: np.ndarray
    follow: np.ndarray
    follow_w: np.ndarray
    eyes: np.ndarray
    eyeball: tuple[tuple[int, int], tuple[int, int]]
    lids: tuple[int, int]
    lid_uv: np.ndarray
    lid_upper: np.ndarray
    torso: tuple[int, int]

    def __post_init__(self) -> None:
        self._following = np.flatnonzero(self.follow_w.sum(axis=1) > 1e-4)

    def front_triangles(self, eyes: np.ndarray, min_cosine: float = -0.25) -> np.ndarray:
        """The triangles (G', 3) a camera at any of the points ``eyes`` (C, 3) mm can see the front
        of, with the head turned by the idle motion (a few degrees): those whose outward normal
        makes a cosine above ``min_cosine`` with the direction to some eye, plus every triangle of
        the eyeballs and lids (they turn far more). The back of the skull, a third of the mesh,
        faces away from every frontal camera; a renderer that culls back faces would discard it
        after paying for its vertices anyway."""
        v, t = self.vertices.astype(np.float64), self.triangles
        n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        centre = v[t].mean(axis=1)
        keep = np.zeros(len(t), bool)
        for eye in np.atleast_2d(np.asarray(eyes, np.float64)):
            d = eye - centre
            keep |= np.einsum("fd,fd->f", n, d) > min_cosine * np.linalg.norm(d, axis=1)
        moving = np.zeros(len(v), bool)
        for a, b in (*self.eyeball, self.lids):
            moving[a:b] = True
        keep |= moving[t].any(axis=1)
        return t[keep]

    def frame_vertices(self, face: np.ndarray, blink: np.ndarray | None = None,
                       gaze: np.ndarray | None = None) -> np.ndarray:
        """Vertices (T, H, 3) float32 for deformed faces (T, V, 3), blink closure (T,) or (T, 2)
        (left, right eye) in [0, 1] and gaze (T, 2) (yaw, pitch in radians)."""
        face = np.asarray(face, np.float64)
        t_n = len(face)
        d = face[:, self.border] - self.border_rest  # (T, B, 3)
        out = np.repeat(self.vertices[None], t_n, axis=0)
        # Only the vertices that follow the border at all (a band of the shell next to it).
        act = self._following
        f, fw = self.follow[act], self.follow_w[act]
        out[:, act] += (d[:, f[:, 0]] * fw[None, :, 0, None] + d[:, f[:, 1]] * fw[None, :, 1, None])
        if gaze is not None:
            g = np.asarray(gaze, np.float64)
            rot = rotations(np.column_stack([g[:, 0], g[:, 1], np.zeros(t_n)]))
            for e, (a, b) in enumerate(self.eyeball):
                local = self.vertices[a:b] - self.eyes[e]
                out[:, a:b] = np.einsum("tij,nj->tni", rot, local) + self.eyes[e]
        closure = np.zeros((t_n, 2)) if blink is None else np.asarray(blink, np.float64).reshape(t_n, -1)
        closure = np.broadcast_to(closure, (t_n, 2)) if closure.shape[1] == 1 else closure
        a, b = self.lids
        out[:, a:b] = lid_positions(self.lid_uv, self.lid_upper, self.eyes, closure)
        return out


def lid_positions(lid_uv: np.ndarray, upper: np.ndarray, eyes: np.ndarray, closure: np.ndarray) -> np.ndarray:
    """Eyelid vertices (T, L, 3) for closures (T, 2) in [0, 1]: each lid vertex sits on a sphere of
    radius :data:`LID_R` about its eye at azimuth lambda and an elevation between the lid's edge
    (moving with the closure for the upper lid) and its far end (+-80 degrees)."""
    eye = lid_uv[:, 0].astype(np.int64)
    lam, s = lid_uv[:, 1], lid_uv[:, 2]
    taper = np.clip(np.abs(lam) / np.radians(80.0), 0, 1) ** 2
    lower_edge = np.radians(LOWER_EDGE * (1 - taper) + CORNER * taper)
    upper_open = np.radians(UPPER_OPEN * (1 - taper) + CORNER * taper + 1.0)
    c = closure[:, eye]  # (T, L)
    shut = lower_edge + np.radians(1.5)
    edge = np.where(upper, upper_open + c * (shut - upper_open), lower_edge)
    far = np.where(upper, np.radians(80.0), np.radians(-80.0))
    el = edge + s * (far - edge)
    p = LID_R * np.stack([np.sin(lam) * np.cos(el), np.sin(el), np.cos(lam) * np.cos(el)], -1)
    return p + eyes[eye]


def _shade(normals: np.ndarray, albedo: np.ndarray, spec: float = 0.0) -> np.ndarray:
    """Studio-lit colours (N, 3) in [0, 1]: albedo (N, 3) or (3,) x (ambient + Lambert), plus a
    view-independent highlight ``spec`` (the camera is far, on +z)."""
    diffuse = np.full(len(normals), AMBIENT)
    hl = np.zeros(len(normals))
    for light in STUDIO:
        ld = np.asarray(light.direction, np.float64)
        ld /= np.linalg.norm(ld)
        diffuse += light.intensity * np.clip(normals @ ld, 0, None)
        half = ld + np.array([0.0, 0.0, 1.0])
        half /= np.linalg.norm(half)
        hl += light.intensity * np.clip(normals @ half, 0, None) ** 30
    return np.clip(albedo * diffuse[:, None] + spec * hl[:, None], 0, 1)


def _grid_triangles(rows: int, cols: int, offset: int, closed: bool) -> np.ndarray:
    """Triangles of a rows x cols vertex grid (row-major from ``offset``); columns wrap if closed."""
    tris = []
    cmax = cols if closed else cols - 1
    for r in range(rows - 1):
        for c in range(cmax):
            a, b = offset + r * cols + c, offset + r * cols + (c + 1) % cols
            d, e = a + cols, b + cols
            tris += [(a, d, e), (a, e, b)]
    return np.asarray(tris, np.int64).reshape(-1, 3)


def _orient(tris: np.ndarray, v: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Flip triangles whose normal points towards ``centre`` (3,) so every part faces outwards."""
    n = np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]])
    out = ((v[tris].mean(1) - centre) * n).sum(-1) < 0
    tris = tris.copy()
    tris[out] = tris[out][:, [0, 2, 1]]
    return tris


def _shell(mask: np.ndarray, border: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                          np.ndarray]:
    """(vertices (H, 3), triangles (G, 3), follow (H, 2), follow_w (H, 2), feature weight (H,)) of
    the shell (module docstring) around the mask's border vertices ``mask[border]``."""
    b = mask[border]
    n_b = len(b)
    f = b.mean(0) - CENTER
    f /= np.linalg.norm(f)
    e1 = np.array([1.0, 0.0, 0.0]) - f[0] * f
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(f, e1)
    # Refined columns: REFINE per border edge, interpolating the border between its vertices.
    m = REFINE
    frac = np.tile(np.arange(m) / m, n_b)
    i0 = np.repeat(np.arange(n_b), m)
    i1 = (i0 + 1) % n_b
    pts = b[i0] * (1 - frac[:, None]) + b[i1] * frac[:, None]
    rel = pts - CENTER
    dist = np.linalg.norm(rel, axis=1)
    u0 = rel / dist[:, None]
    theta0 = np.arccos(np.clip(u0 @ f, -1, 1))
    psi = np.arctan2(u0 @ e2, u0 @ e1)
    offset = dist - head_radius(u0)
    k = np.arange(1, RINGS)
    t = (k / RINGS) ** 1.3
    theta = theta0[None] + (np.pi - theta0[None]) * t[:, None]  # (R-1, n)
    dirs = (np.cos(theta)[..., None] * f + np.sin(theta)[..., None]
            * (np.cos(psi)[None, :, None] * e1 + np.sin(psi)[None, :, None] * e2))
    delta = theta - theta0[None]
    fade = np.exp(-(delta / 0.22) ** 2)
    radius = head_radius(dirs.reshape(-1, 3)).reshape(delta.shape) + offset[None] * fade
    rings = CENTER + radius[..., None] * dirs
    pole_dir = -f
    pole = CENTER + head_radius(pole_dir[None])[0] * pole_dir
    n = len(pts)
    verts = np.concatenate([b, rings.reshape(-1, 3), pole[None]])
    # Ring 0 (the border itself, B vertices) to ring 1 (n = m B refined columns): for each border
    # edge (i, i+1), a fan over its m + 1 refined neighbours.
    tris: list[tuple[int, int, int]] = []
    r1 = n_b
    for i in range(n_b):
        a, c = i, (i + 1) % n_b
        cols = [r1 + (i * m + s) % n for s in range(m + 1)]
        half = m // 2
        for s in range(m):
            tris.append((a if s < half else c, cols[s], cols[s + 1]))
        tris.append((a, cols[half], c))
    grid = _grid_triangles(RINGS - 1, n, r1, closed=True)
    pole_i = len(verts) - 1
    last = r1 + (RINGS - 2) * n
    cap = [(last + j, last + (j + 1) % n, pole_i) for j in range(n)]
    triangles = np.concatenate([np.asarray(tris), grid, np.asarray(cap)])
    follow = np.zeros((len(verts), 2), np.int64)
    follow_w = np.zeros((len(verts), 2), np.float64)
    follow[:n_b, 0] = np.arange(n_b)
    follow_w[:n_b, 0] = 1.0
    fw = np.concatenate([fade.ravel(), [0.0]])
    col0 = np.concatenate([np.tile(i0, RINGS - 1), [0]])
    col1 = np.concatenate([np.tile(i1, RINGS - 1), [0]])
    fr = np.concatenate([np.tile(frac, RINGS - 1), [0.0]])
    follow[n_b:, 0], follow[n_b:, 1] = col0, col1
    fw = np.where(fw > 1e-3, fw, 0.0)
    follow_w[n_b:, 0], follow_w[n_b:, 1] = fw * (1 - fr), fw * fr
    feature = np.concatenate([np.zeros(n_b), (1 - fade).ravel(), [1.0]])
    return verts, _orient(triangles, verts, CENTER), follow, follow_w, feature


def _sphere(n_lon: int, polar_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere about +z: vertices (R * n_lon + 1, 3) on rings at polar angles (R,) deg (the
    first > 0; the +z pole is the last vertex) and outward triangles."""
    th = np.radians(polar_deg)
    lon = np.arange(n_lon) * 2 * np.pi / n_lon
    v = np.stack([np.sin(th)[:, None] * np.cos(lon), np.sin(th)[:, None] * np.sin(lon),
                  np.cos(th)[:, None] * np.ones_like(lon)], -1).reshape(-1, 3)
    v = np.concatenate([v, [[0.0, 0.0, 1.0]]])
    tris = _grid_triangles(len(th), n_lon, 0, closed=True)
    pole = len(v) - 1
    tris = np.concatenate([tris, [(j, (j + 1) % n_lon, pole) for j in range(n_lon)]])
    return v, _orient(tris, v, np.zeros(3))


def _eyeball(centre: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One eyeball looking along +z: (vertices, triangles, colours (N, 3)): pupil within 13 deg,
    iris to 28 deg with a darker limbal ring, sclera beyond."""
    polar = np.array([176, 150, 120, 95, 75, 60, 46, 36, 30, 28.5, 27.5, 25, 20, 14, 13, 8, 4.0])
    v, tris = _sphere(24, polar)
    th = np.degrees(np.arccos(np.clip(v[:, 2], -1, 1)))
    iris = IRIS * (0.75 + 0.35 * (th[:, None] / 28.0) * (th[:, None] < 26))
    col = np.where((th <= 13.5)[:, None], np.array([0.04, 0.03, 0.03]),
                   np.where((th <= 28.0)[:, None], iris, SCLERA))
    col = np.where(((th > 26) & (th <= 28))[:, None], IRIS * 0.55, col)
    shade = 0.78 + 0.22 * np.clip(v @ np.array([-0.4, 0.5, 0.77]), 0, 1)
    return centre + EYE_R * v, tris, col * shade[:, None]


def _lid_grid(eye: int, upper: bool) -> tuple[np.ndarray, np.ndarray]:
    """(lid_uv (L, 3), triangles (G, 3) local to the lid) of one eyelid patch: 17 azimuths x 6 steps."""
    lam = np.radians(np.linspace(-80, 80, 17))
    s = np.array([0.0, 0.04, 0.12, 0.3, 0.6, 1.0])
    uv = np.stack(np.broadcast_arrays(float(eye), lam[None, :], s[:, None]), -1).reshape(-1, 3)
    return uv, _grid_triangles(len(s), len(lam), 0, closed=False)


def _ears(side: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One ear on side ``side`` (+1 image right): a flattened ellipsoid tilted back, with a darker
    concha on its outer face. (vertices, triangles, albedo (N, 3))."""
    v, tris = _sphere(20, np.linspace(170, 12, 12))
    v = v[:, [2, 0, 1]]  # pole along +x
    local = v * np.array([6.0, 31.0, 17.0])
    tilt = np.radians(-14.0)
    ry = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    local = local @ ry.T
    # Flare: the ear's front edge stands away from the head.
    flare = np.radians(22.0)
    rz = np.array([[np.cos(flare), 0, np.sin(flare)], [0, 1, 0], [-np.sin(flare), 0, np.cos(flare)]])
    local = local @ rz.T
    local[:, 0] *= side
    centre = np.array([side * 79.0, 56.0, -84.0])
    outer = v[:, 0] > 0.55
    alb = np.where(outer[:, None], SKIN * 0.72, SKIN * 0.98)
    return centre + local, _orient(tris, centre + local, centre), alb


def _torso() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neck and shoulders: lofted elliptic cross-sections from the base of the neck (y = -132) down to
    the chest (y = -430); skin above a collar line, a shirt below. (vertices, triangles, albedo)."""
    # (height, half width, half depth) of the profile: neck, the slope of the shoulders, chest.
    prof = np.array([(-132, 55.5, 41.5), (-148, 57.0, 43.0), (-158, 68.0, 50.0), (-166, 100.0, 66.0),
                     (-176, 140.0, 82.0), (-192, 168.0, 90.0), (-225, 179.0, 95.0), (-430, 182.0, 96.0)])
    ys = np.concatenate([np.linspace(-132, -196, 17), np.linspace(-210, -430, 4)])
    rx = np.interp(-ys, -prof[:, 0], prof[:, 1])
    rz = np.interp(-ys, -prof[:, 0], prof[:, 2])
    cz = -82.0 - 10.0 * _smoothstep(ys, -150.0, -200.0)
    n = 56
    a = np.arange(n) * 2 * np.pi / n
    x = rx[:, None] * np.sign(np.cos(a)) * np.abs(np.cos(a)) ** 0.8
    z = cz[:, None] + rz[:, None] * np.sin(a)
    v = np.stack([x, np.repeat(ys[:, None], n, 1), z], -1).reshape(-1, 3)
    tris = _grid_triangles(len(ys), n, 0, closed=True)
    axis = np.stack([np.zeros(len(v)), v[:, 1], np.repeat(cz, n)], -1)
    n_out = np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]])
    flip = ((v[tris].mean(1) - axis[tris[:, 0]]) * n_out).sum(-1) < 0
    tris[flip] = tris[flip][:, [0, 2, 1]]
    collar = -160.0 - 16.0 * np.exp(-(v[:, 0] / 26.0) ** 2)
    cloth = _smoothstep(collar - v[:, 1], -2.0, 2.0)
    alb = SKIN * (1 - cloth[:, None]) + SHIRT * cloth[:, None]
    return v, tris, alb


def _brows() -> tuple[np.ndarray, np.ndarray]:
    """Two eyebrow ribbons 1.2 mm above the head surface: (vertices, triangles)."""
    vs: list[np.ndarray] = []
    ts: list[np.ndarray] = []
    for side in (-1.0, 1.0):
        s = np.linspace(0, 1, 14)
        x = side * (15.0 + 36.0 * s)
        y = 97.0 + 7.0 * np.sin(np.pi * (0.15 + 0.75 * s)) - 2.0 * s
        half = 3.4 * (1 - 0.55 * s)
        pts = []
        for dy in (-1.0, 1.0):
            p = np.stack([x, y + dy * half, np.zeros_like(x)], -1)
            pts.append(p)
        p = np.concatenate(pts)
        u = p - CENTER
        u[:, 2] = 80.0  # aim through the front of the head
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        # Refine: the true ray to (x, y) on the surface, by fixed-point on the direction.
        for _ in range(3):
            q = CENTER + head_radius(u)[:, None] * u
            target = np.stack([p[:, 0], p[:, 1], q[:, 2]], -1)
            u = (target - CENTER) / np.linalg.norm(target - CENTER, axis=1, keepdims=True)
        q = CENTER + (head_radius(u) + 1.2)[:, None] * u
        off = int(np.sum([len(v) for v in vs]))
        vs.append(q)
        ts.append(_grid_triangles(2, len(s), off, closed=False))
    v = np.concatenate(vs)
    return v, _orient(np.concatenate(ts), v, CENTER)


def _surface_z(x: float, y: float) -> float:
    """z (mm) of the target head surface at the front, at image position (x, y), without the sockets."""
    u = np.array([[x, y, 0.0]]) - CENTER
    for _ in range(4):
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        q = CENTER + head_radius(u)[:, None] * u
        u = np.array([[x, y, q[0, 2]]]) - CENTER
    return float(q[0, 2])


def texture_colours(texture: np.ndarray, uv: np.ndarray, radius: int = 2) -> np.ndarray:
    """Mean colours (N, 3) in [0, 1] of an (S, S, >=3) uint8 texture around texel coordinates of
    ``uv`` (N, 2) (``v`` up, so texel row = (1 - v) S), over a (2 radius + 1)^2 window."""
    s = texture.shape[0]
    rows = np.clip(((1 - uv[:, 1]) * s).astype(int), 0, s - 1)
    cols = np.clip((uv[:, 0] * s).astype(int), 0, s - 1)
    acc = np.zeros((len(uv), 3))
    cnt = 0
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            acc += texture[np.clip(rows + dr, 0, s - 1), np.clip(cols + dc, 0, s - 1), :3]
            cnt += 1
    return acc / cnt / 255.0


def trim_border(triangles: np.ndarray, vertices: np.ndarray, layers: int) -> np.ndarray:
    """The mask's triangles (G, 3) without ``layers`` layers along its outer border: a photographed
    (or virtually photographed) face texture is unreliable at its silhouette, where it blends into
    the background and where texels were never seen; the shell takes the band over instead."""
    t = np.asarray(triangles, np.int64)
    for _ in range(layers):
        on = np.zeros(int(t.max()) + 1, bool)
        on[border_loop(t, vertices)] = True
        t = t[~on[t].any(axis=1)]
    return t


def build_whole_head(face_vertices: np.ndarray, triangles: np.ndarray, uv: np.ndarray,
                     texture: np.ndarray | None = None, trim: int = 2) -> WholeHead:
    """The whole head around a neutral face mask (vertices (V, 3) mm, triangles (F, 3), uv (V, 2));
    ``texture`` (S, S, 3|4) uint8, the appearance model's mean texture, sets the colour at the border
    (default: the virtual speaker's skin lit by the studio lights). Deterministic; ~30 ms."""
    mask = np.asarray(face_vertices, np.float64)
    face_triangles = trim_border(triangles, mask, trim)
    border = border_loop(face_triangles, mask)
    shell_v, shell_t, follow, follow_w, feature = _shell(mask, border)
    shell_alb = np.where(hair_mask(shell_v)[:, None] > 0.5, HAIR, SKIN)
    hm = hair_mask(shell_v)[:, None] * feature[:, None]
    shell_alb = SKIN * (1 - hm) + HAIR * hm
    shell_col = _shade(vertex_normals(shell_v, shell_t), shell_alb, spec=0.04)
    # Colour continuity at the border: per-column correction from the face texture at ring 0.
    if texture is not None:
        target = texture_colours(np.asarray(texture), np.asarray(uv, np.float64)[border], radius=3)
        ratio = target / np.maximum(shell_col[: len(border)], 1e-3)
        ratio = np.clip(ratio, 0.3, 3.0)
        median = np.median(ratio, axis=0)
        w = follow_w.sum(1)[:, None]
        col_ratio = (ratio[follow[:, 0]] * follow_w[:, :1] + ratio[follow[:, 1]] * follow_w[:, 1:2])
        corr = np.where(w > 1e-9, col_ratio / np.maximum(w, 1e-9), median)
        corr = w * corr + (1 - w) * median
        # Hair keeps its own colour: only the skin is matched to the face.
        skin_part = 1 - hm
        shell_col = np.clip(shell_col * (skin_part * corr + (1 - skin_part) * 1.0), 0, 1)
        skin_gain = median
    else:
        skin_gain = np.ones(3)
    parts_v, parts_t, parts_c = [shell_v], [shell_t], [shell_col]
    n_follow = [len(shell_v)]

    def add(v: np.ndarray, t: np.ndarray, c: np.ndarray) -> tuple[int, int]:
        start = sum(len(p) for p in parts_v)
        parts_v.append(v)
        parts_t.append(t + start)
        parts_c.append(np.clip(c, 0, 1))
        return start, start + len(v)

    for side in (-1.0, 1.0):
        ev, et, ea = _ears(side)
        add(ev, et, _shade(vertex_normals(ev, et), ea) * skin_gain)
    bv, bt = _brows()
    add(bv, bt, np.tile(BROW, (len(bv), 1)))
    eyes = []
    balls = []
    for side in (-1.0, 1.0):
        x = side * EYE_X
        z = _surface_z(x, EYE_Y) - EYE_R + 4.0
        c = np.array([x, EYE_Y, z])
        eyes.append(c)
        v, t, col = _eyeball(c)
        balls.append(add(v, t, col))
    eyes_a = np.asarray(eyes)
    lid_uvs: list[np.ndarray] = []
    lid_up: list[np.ndarray] = []
    lid_tris: list[np.ndarray] = []
    for e in range(2):
        for upper in (True, False):
            uvl, tl = _lid_grid(e, upper)
            off = int(np.sum([len(x) for x in lid_uvs]))
            lid_uvs.append(uvl)
            lid_up.append(np.full(len(uvl), upper))
            lid_tris.append(tl + off)
    lid_uv = np.concatenate(lid_uvs)
    lid_upper = np.concatenate(lid_up)
    lid_v = lid_positions(lid_uv, lid_upper, eyes_a, np.zeros((1, 2)))[0]
    lt = np.concatenate(lid_tris)
    lt = np.concatenate([_orient(lt[lid_uv[lt[:, 0], 0] == e], lid_v, eyes_a[e]) for e in range(2)])
    lid_col = _shade(vertex_normals(lid_v, lt), SKIN) * skin_gain * 0.97
    # The lid edge is darker (lashes, the lid margin's shadow).
    lid_col[lid_uv[:, 2] < 0.05] *= np.where(lid_upper[lid_uv[:, 2] < 0.05, None], 0.35, 0.7)
    lids = add(lid_v, lt, lid_col)
    tv, tt, ta = _torso()
    tcol = _shade(vertex_normals(tv, tt), ta)
    is_skin = ta[:, 2] < 0.5
    tcol[is_skin] *= skin_gain
    torso = add(tv, tt, tcol)
    verts = np.concatenate(parts_v)
    n_total = len(verts)
    fol = np.zeros((n_total, 2), np.int64)
    fw = np.zeros((n_total, 2), np.float64)
    fol[: n_follow[0]], fw[: n_follow[0]] = follow, follow_w
    colors = np.concatenate([np.concatenate(parts_c), np.ones((n_total, 1))], axis=1)
    return WholeHead(face_triangles=face_triangles.astype(np.int32),
                     vertices=verts.astype(np.float32), colors=colors.astype(np.float32),
                     triangles=np.concatenate(parts_t).astype(np.int32), border=border,
                     border_rest=mask[border], follow=fol, follow_w=fw.astype(np.float32), eyes=eyes_a,
                     eyeball=(balls[0], balls[1]), lids=lids, lid_uv=lid_uv, lid_upper=lid_upper,
                     torso=torso)


_CACHE: dict[tuple[int, int], tuple[object, object, WholeHead]] = {}
_CACHE_SIZE = 8


def head_for(clone: object) -> WholeHead:
    """The whole head of ``clone`` (its shape model's neutral mesh and its appearance model's mean
    texture), built on first use and cached for the :data:`_CACHE_SIZE` most recent clones."""
    shape = clone.shape  # type: ignore[attr-defined]
    app = clone.appearance  # type: ignore[attr-defined]
    key = (id(shape), id(app))
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is shape and hit[1] is app:
        return hit[2]
    k = len(shape.parameters)
    neutral = np.asarray(shape.reconstruct(np.zeros((1, k)))[0], np.float64)
    try:
        head = build_whole_head(neutral, np.asarray(shape.triangles), np.asarray(shape.uv, np.float64),
                                app.static_texture())
    except (ValueError, IndexError) as exc:
        from ..errors import FieldError, InvalidInput

        why = f"the mesh has no usable outer border ({exc})"
        raise InvalidInput("no whole head can be built around this clone's face mesh",
                           [FieldError("clone/shape", why)]) from exc
    while len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = (shape, app, head)
    return head
