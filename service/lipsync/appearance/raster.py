"""A small vectorised triangle rasteriser in numpy (no GL): pixel -> (triangle, barycentric) maps.

Used three ways by the appearance model: (1) the texture atlas map (which triangle and where each
texel of the shape-free image lies, from the mesh's ``uv``), (2) the z-buffer of a training image
(which triangle is seen at each pixel, for the visibility weights of section 5 of Bailly et al. 2009:
"all pixels belonging to a triangle of the facial mesh that is not visible or does not face the
camera are discarded"), and (3) the software rendering of the virtual speaker's training images.

Pixel ``(i, j)`` (row, column) has its centre at ``(x, y) = (j + 0.5, i + 0.5)`` in the point
coordinates passed in (x to the right, y down). Barycentric coordinates are the usual edge-function
ratios (e.g. Pineda 1988, "A parallel algorithm for polygon rasterization").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Raster:
    """Result of :func:`rasterize` for an ``(H, W)`` grid: ``tri`` (H, W) int32 triangle index or
    -1 where empty; ``bary`` (H, W, 3) float32 barycentric weights of the triangle's three vertices;
    ``covered`` (F,) int64: how many pixel centres each triangle covers before depth testing (its
    projected footprint), ``won`` (F,) int64: how many it keeps after depth testing."""

    tri: np.ndarray
    bary: np.ndarray
    covered: np.ndarray
    won: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels covered by some triangle."""
        return self.tri >= 0

    def interpolate(self, values: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """Per-pixel interpolation of per-vertex ``values`` (V, C) -> (H, W, C) (0 where empty)."""
        m = self.tri >= 0
        corners = values[triangles[self.tri[m]]]  # (P, 3, C)
        out = np.zeros(self.tri.shape + values.shape[1:], np.result_type(values.dtype, np.float32))
        out[m] = np.einsum("pk,pkc->pc", self.bary[m], corners)
        return out


def signed_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Signed areas (F,) of triangles (F, 3) over 2-D ``points`` (V, 2): positive when the vertices
    run counter-clockwise in a y-up frame (clockwise on a y-down image)."""
    p0, p1, p2 = (points[triangles[:, k]] for k in range(3))
    a, b = p1 - p0, p2 - p0
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


def _next_pow2(n: np.ndarray) -> np.ndarray:
    return (2 ** np.ceil(np.log2(np.maximum(n, 1)))).astype(np.int64)


def rasterize(points: np.ndarray, triangles: np.ndarray, shape: tuple[int, int],
              depth: np.ndarray | None = None, cull: np.ndarray | None = None) -> Raster:
    """Rasterise triangles (F, 3) over ``points`` (V, 2) (pixel units, x right, y down) into a
    grid ``shape`` = (H, W). With ``depth`` (V,) the nearest fragment (smallest depth) wins each
    pixel; without it an arbitrary covering triangle does (fine for non-overlapping layouts such as a
    uv atlas). ``cull`` (F,) bool drops triangles. Returns a :class:`Raster`."""
    h, w = int(shape[0]), int(shape[1])
    pts = np.asarray(points, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    nf = len(tris)
    covered = np.zeros(nf, np.int64)
    p0, p1, p2 = (pts[tris[:, k]] for k in range(3))
    area2 = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    lo = np.minimum(np.minimum(p0, p1), p2)
    hi = np.maximum(np.maximum(p0, p1), p2)
    # Pixel centres j + 0.5 inside [lo, hi].
    j0 = np.clip(np.ceil(lo[:, 0] - 0.5), 0, w).astype(np.int64)
    j1 = np.clip(np.floor(hi[:, 0] - 0.5), -1, w - 1).astype(np.int64)
    i0 = np.clip(np.ceil(lo[:, 1] - 0.5), 0, h).astype(np.int64)
    i1 = np.clip(np.floor(hi[:, 1] - 0.5), -1, h - 1).astype(np.int64)
    bw, bh = j1 - j0 + 1, i1 - i0 + 1
    keep = (np.abs(area2) > 1e-12) & (bw > 0) & (bh > 0)
    if cull is not None:
        keep &= ~np.asarray(cull, bool)
    pix_all: list[np.ndarray] = []
    tri_all: list[np.ndarray] = []
    bary_all: list[np.ndarray] = []
    dep_all: list[np.ndarray] = []
    # Group triangles by power-of-two bounding-box size so each group is one dense array operation.
    gw, gh = _next_pow2(bw), _next_pow2(bh)
    for sw, sh in {(int(a), int(b)) for a, b in zip(gw[keep], gh[keep], strict=True)}:
        sel = np.flatnonzero(keep & (gw == sw) & (gh == sh))
        # Chunk so that one chunk holds at most ~4M candidate pixels.
        step = max(1, (1 << 22) // (sw * sh))
        for c in range(0, len(sel), step):
            f = sel[c:c + step]
            jj = j0[f, None, None] + np.arange(sw)[None, None, :]
            ii = i0[f, None, None] + np.arange(sh)[None, :, None]
            x = jj + 0.5
            y = ii + 0.5
            a0, a1, a2 = p0[f], p1[f], p2[f]
            inv = 1.0 / area2[f]
            # Edge functions: weight of vertex k is the area opposite it.
            l0 = ((a1[:, 0, None, None] - x) * (a2[:, 1, None, None] - y)
                  - (a1[:, 1, None, None] - y) * (a2[:, 0, None, None] - x)) * inv[:, None, None]
            l1 = ((a2[:, 0, None, None] - x) * (a0[:, 1, None, None] - y)
                  - (a2[:, 1, None, None] - y) * (a0[:, 0, None, None] - x)) * inv[:, None, None]
            l2 = 1.0 - l0 - l1
            eps = -1e-9
            inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
            inside &= (jj <= j1[f, None, None]) & (ii <= i1[f, None, None])
            fi, yi, xi = np.nonzero(inside)
            if not len(fi):
                continue
            tri_ids = f[fi]
            covered += np.bincount(tri_ids, minlength=nf)
            pix_all.append(ii[fi, yi, 0] * w + jj[fi, 0, xi])
            tri_all.append(tri_ids)
            b = np.stack([l0[fi, yi, xi], l1[fi, yi, xi], l2[fi, yi, xi]], axis=1)
            bary_all.append(b)
            if depth is not None:
                dv = np.asarray(depth, np.float64)[tris[tri_ids]]
                dep_all.append(np.einsum("nk,nk->n", b, dv))
    tri_map = np.full(h * w, -1, np.int32)
    bary_map = np.zeros((h * w, 3), np.float32)
    won = np.zeros(nf, np.int64)
    if pix_all:
        pix = np.concatenate(pix_all)
        tid = np.concatenate(tri_all)
        bar = np.concatenate(bary_all)
        if depth is not None:
            dep = np.concatenate(dep_all)
            order = np.lexsort((dep, pix))
        else:
            order = np.argsort(pix, kind="stable")
        pix, tid, bar = pix[order], tid[order], bar[order]
        first = np.ones(len(pix), bool)
        first[1:] = pix[1:] != pix[:-1]
        tri_map[pix[first]] = tid[first]
        bary_map[pix[first]] = bar[first]
        won = np.bincount(tid[first], minlength=nf)
    return Raster(tri=tri_map.reshape(h, w), bary=bary_map.reshape(h, w, 3), covered=covered, won=won)


def bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Sample ``image`` (H, W, C) at pixel coordinates ``x``, ``y`` (same shape S, pixel centres at
    +0.5) with bilinear interpolation and edge clamping -> (S..., C) float32."""
    h, w = image.shape[:2]
    xf = np.clip(np.asarray(x, np.float64) - 0.5, 0, w - 1)
    yf = np.clip(np.asarray(y, np.float64) - 0.5, 0, h - 1)
    x0 = np.minimum(np.floor(xf).astype(np.int64), w - 2 if w > 1 else 0)
    y0 = np.minimum(np.floor(yf).astype(np.int64), h - 2 if h > 1 else 0)
    fx = (xf - x0)[..., None].astype(np.float32)
    fy = (yf - y0)[..., None].astype(np.float32)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    img = image.astype(np.float32, copy=False)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy
