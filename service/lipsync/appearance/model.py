"""Shape-free textures and their visibility-weighted linear regression on articulatory parameters.

Bailly et al. (2009), section 5: target images (one per allophone) are warped to the neutral shape
("shape-free images", Cootes, Edwards & Taylor 2001 [32]); then "a linear regression of the RGB
values of all visible pixels of our shape-free images by the values of articulatory parameters";
"all pixels belonging to a triangle of the facial mesh that is not visible or does not face the
camera are discarded". The model is, per texel ``x`` and channel,

    T(x; p) = M(x) + sum_k (p_k - c_k) C_k(x)                                   (section 5)

fitted by weighted least squares, texel by texel:
``argmin_beta sum_n w_n(x) (y_n(x) - [1, p_n - c] beta)^2 + lambda * n(x) * sum_k s_k^2 beta_k^2``
with ``w_n(x)`` in {0, 1} the visibility of the texel's triangle in image ``n``, ``c`` the training
mean of the parameters and ``s_k`` their standard deviations (a light ridge, so texels seen in few
images stay stable).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .camera import Camera
from .mouth import MouthGeometry
from .raster import Raster, bilinear, rasterize, signed_areas

#: Triangles seen at a grazing angle (cosine below this) are discarded as well: their texels are
#: smeared over too few image pixels.
MIN_COSINE = 0.2
#: Fraction of a triangle's footprint that must win the z-buffer for it to count as fully visible.
MIN_VISIBLE = 0.9
RIDGE = 1e-3


class ShapeFree:
    """The piecewise-affine warp from an image of the deformed mesh to the shape-free texture.

    Each texel of the ``size`` x ``size`` texture belongs to one mesh triangle of the uv layout and
    has fixed barycentric coordinates in it (texel row 0 is ``v = 1``, the image convention pyrender
    uploads); the affine map of that triangle sends it to the image (Cootes et al. 2001, piecewise
    affine warping). ``uv`` (V, 2) in [0, 1] with ``v`` up; ``triangles`` (F, 3)."""

    def __init__(self, uv: np.ndarray, triangles: np.ndarray, size: int) -> None:
        self.size = int(size)
        self.triangles = np.asarray(triangles, np.int64)
        px = np.stack([uv[:, 0] * size, (1.0 - uv[:, 1]) * size], axis=1)
        self.atlas: Raster = rasterize(px, self.triangles, (size, size))
        self.mask = self.atlas.mask
        self._tri = self.atlas.tri[self.mask]
        self._bary = self.atlas.bary[self.mask].astype(np.float64)

    def warp(self, image: np.ndarray, image_points: np.ndarray) -> np.ndarray:
        """Shape-free texture (S, S, 3) float32 from ``image`` (H, W, 3) in which the mesh vertices
        lie at ``image_points`` (V, 2) (pixels, x right, y down). Texels outside the layout are 0."""
        corners = image_points[self.triangles[self._tri]]  # (P, 3, 2)
        src = np.einsum("pk,pkd->pd", self._bary, corners)
        out = np.zeros((self.size, self.size, image.shape[2]), np.float32)
        out[self.mask] = bilinear(image, src[:, 0], src[:, 1])
        return out

    def texel_weights(self, triangle_weights: np.ndarray) -> np.ndarray:
        """(S, S) float32 texel weights from per-triangle weights (F,)."""
        out = np.zeros((self.size, self.size), np.float32)
        out[self.mask] = triangle_weights[self._tri]
        return out


def triangle_visibility(vertices: np.ndarray, triangles: np.ndarray, camera: Camera,
                        raster: Raster | None = None) -> tuple[np.ndarray, Raster]:
    """Per-triangle weights (F,) in {0, 1} for an image of ``vertices`` (V, 3) taken by ``camera``:
    1 when the triangle faces the camera (cosine >= :data:`MIN_COSINE`) and at least
    :data:`MIN_VISIBLE` of its footprint wins the z-buffer (section 5, Figure 10: triangles "not fully
    visible from the front camera are not considered"). Also returns the z-buffer raster."""
    px, depth = camera.project(vertices)
    if raster is None:
        raster = rasterize(px, triangles, (camera.size, camera.size), depth=depth)
    v0, v1, v2 = (vertices[triangles[:, k]] for k in range(3))
    n = np.cross(v1 - v0, v2 - v0)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    cos = np.einsum("fd,fd->f", n, camera.view_dirs((v0 + v1 + v2) / 3.0))
    # On a y-down image, triangles counter-clockwise from the front have negative signed area.
    facing = (signed_areas(px, triangles) < 0) & (cos >= MIN_COSINE)
    full = np.where(raster.covered > 0, raster.won >= MIN_VISIBLE * raster.covered, True)
    return (facing & full).astype(np.float32), raster


class RegressionAccumulator:
    """Streaming normal equations of the weighted per-texel regression (module docstring).

    ``add(texture (S, S, 3), weight (S, S), params (K,))`` one training image at a time (so the N
    shape-free images are never all in memory); ``solve(center (K,), scale (K,))`` gives
    ``(mean (S, S, 3), coefficients (K, S, S, 3), seen (S, S))``."""

    def __init__(self, size: int, k: int) -> None:
        self.size, self.k = size, k
        p = size * size
        self._a = np.zeros((p, (k + 1) * (k + 2) // 2), np.float64)
        self._b = np.zeros((p, k + 1, 3), np.float64)
        self._iu = np.triu_indices(k + 1)
        self._params: list[np.ndarray] = []
        self.center: np.ndarray | None = None

    def set_center(self, center: np.ndarray) -> None:
        """Centre the regressors (must be called before the first ``add``)."""
        self.center = np.asarray(center, np.float64)

    def add(self, texture: np.ndarray, weight: np.ndarray, params: np.ndarray) -> None:
        if self.center is None:
            raise ValueError("set_center() first")
        x = np.concatenate([[1.0], np.asarray(params, np.float64) - self.center])
        w = weight.reshape(-1).astype(np.float64)
        # Dense updates over every texel (zero weight adds nothing) beat fancy indexing here.
        self._a += w[:, None] * np.outer(x, x)[self._iu][None, :]
        wy = texture.reshape(-1, 3).astype(np.float64) * w[:, None]
        self._b += x[None, :, None] * wy[:, None, :]

    def solve(self, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k1 = self.k + 1
        a = np.zeros((self._a.shape[0], k1, k1))
        a[:, self._iu[0], self._iu[1]] = self._a
        a[:, self._iu[1], self._iu[0]] = self._a
        n = a[:, 0, 0]
        seen = n > 0
        enough = n >= 2 * k1
        ridge = np.zeros(k1)
        ridge[1:] = RIDGE * np.asarray(scale, np.float64) ** 2
        coef = np.zeros((self._a.shape[0], k1, 3))
        sel = np.flatnonzero(enough)
        if len(sel):
            aa = a[sel] + n[sel, None, None] * np.diag(ridge)[None]
            coef[sel] = np.linalg.solve(aa, self._b[sel])
        few = np.flatnonzero(seen & ~enough)
        coef[few, 0] = self._b[few, 0] / n[few, None]
        s = self.size
        mean = coef[:, 0].reshape(s, s, 3)
        slopes = np.moveaxis(coef[:, 1:], 1, 0).reshape(self.k, s, s, 3)
        return mean.astype(np.float32), slopes.astype(np.float32), seen.reshape(s, s)


def coarsen(coefficients: np.ndarray, step: int) -> np.ndarray:
    """Block means (K, S/step, S/step, 3) of per-texel coefficients (K, S, S, 3)."""
    if step == 1:
        return coefficients
    k, s, _, c = coefficients.shape
    return coefficients.reshape(k, s // step, step, s // step, step, c).mean(axis=(2, 4)).astype(np.float32)


def fill_unseen(mean: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Copy the nearest seen texel into unseen ones (mean (S, S, 3), seen (S, S)), so that texture
    filtering near the layout's borders never blends in black."""
    from scipy import ndimage  # only where clones are built: a second to import
    if seen.all() or not seen.any():
        return mean
    _, (ii, jj) = ndimage.distance_transform_edt(~seen, return_indices=True)
    return mean[ii, jj]


def psnr(reference: np.ndarray, estimate: np.ndarray, weight: np.ndarray) -> float:
    """Weighted PSNR (dB, peak 255) between textures (..., S, S, 3) over weights (..., S, S)."""
    err = (reference.astype(np.float64) - estimate.astype(np.float64)) ** 2
    w = np.broadcast_to(weight[..., None], err.shape)
    mse = float((err * w).sum() / max(w.sum(), 1e-12))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


@dataclass
class AppearanceModel:
    """Texture model ``T(p) = mean + sum_k (p_k - center_k) coefficients_k`` (module docstring).

    ``parameters`` (K names); ``mean`` (S, S, 3) float32 in [0, 255]; ``coefficients``
    (K, S/step, S/step, 3) float32 (levels per parameter unit) on a grid of ``step`` x ``step``
    texel blocks (``step`` = 1: per texel; 2: the articulation-driven change, smooth shading, is
    held at half the resolution of the mean, which keeps the skin detail: 4x less data to read per
    frame); ``center`` (K,) and ``scale`` (K,) the training mean and standard deviation of the
    parameters; ``mouth`` the layered inner mouth; ``report`` figures (PSNR...). Texel row 0 is
    ``v = 1`` of the shape model's uv. In the bundle the mean is uint8 and the coefficients int8 with
    one scale per parameter (the quantisation error is in the report)."""

    parameters: list[str]
    mean: np.ndarray
    coefficients: np.ndarray
    center: np.ndarray
    scale: np.ndarray
    mouth: MouthGeometry
    report: dict[str, Any] = field(default_factory=dict)
    step: int = 1
    _patch: tuple[int, int, int, int] | None = field(default=None, init=False, repr=False)
    _patch_mean: np.ndarray | None = field(default=None, init=False, repr=False)
    _patch_coef: np.ndarray | None = field(default=None, init=False, repr=False)
    _patch_work: np.ndarray | None = field(default=None, init=False, repr=False)

    @property
    def size(self) -> int:
        return int(self.mean.shape[0])

    def _up(self, grid: np.ndarray) -> np.ndarray:
        """Coefficient-grid array (..., S/step, S/step[, C]) -> texels (nearest, block copies)."""
        if self.step == 1:
            return grid
        axis = -3 if grid.ndim >= 3 and grid.shape[-1] == 3 else -2
        return np.repeat(np.repeat(grid, self.step, axis=axis), self.step, axis=axis + 1)

    def reach(self) -> np.ndarray:
        """(S, S) float32: the largest colour change (levels, any channel) each texel can show within
        three standard deviations of every parameter: ``3 sum_k s_k max_c |C_k(x, c)|``."""
        peak = np.abs(self.coefficients).max(axis=-1)
        return self._up(3.0 * np.tensordot(np.abs(self.scale), peak, axes=1))

    def prune(self, threshold: float, sigma: float = 2.0) -> None:
        """Zero, parameter by parameter, the coefficients whose reach ``3 s_k max_c |C_k|``
        averaged over a Gaussian of ``sigma`` texels is below ``threshold`` levels: there the
        regression fits sensor noise (spatially incoherent, so the average removes it) rather than
        that parameter's articulation (coherent). A hard-threshold shrinkage; it also leaves each
        parameter a compact support (the lips parameters around the lips, lar1 on the neck...).
        Supports smaller than ``(S/32)^2`` texels are dropped too: they are specks at the borders
        of visibility, seen in few images. Measured on the virtual speaker, the held-out PSNR is
        the same as with one threshold on the summed reach (+0.1 dB), for half the active texels."""
        from scipy import ndimage  # only where clones are built: a second to import
        min_area = max(4, (self.size // (32 * self.step)) ** 2)
        for k in range(len(self.parameters)):
            reach = 3.0 * abs(float(self.scale[k])) * np.abs(self.coefficients[k]).max(axis=-1)
            keep = ndimage.gaussian_filter(reach, sigma) >= threshold
            labels, n = ndimage.label(keep)
            if n:
                sizes = np.bincount(labels.ravel(), minlength=n + 1)
                keep &= sizes[labels] >= min_area
            self.coefficients[k][~keep] = 0.0
        self._patch = self._patch_mean = self._patch_coef = self._patch_work = None

    def texture_float(self, params: np.ndarray) -> np.ndarray:
        """(S, S, 3) float32 texture for ``params`` (K,), unclipped."""
        d = np.asarray(params, np.float32) - self.center.astype(np.float32)
        return self.mean + self._up(np.tensordot(d, self.coefficients, axes=1))

    def texture(self, params: np.ndarray) -> np.ndarray:
        """(S, S, 3) uint8 texture for ``params`` (K,)."""
        return np.clip(self.texture_float(params) + 0.5, 0, 255).astype(np.uint8)

    def static_texture(self, alpha: bool = False) -> np.ndarray:
        """(S, S, 3) uint8 (or (S, S, 4) with an opaque ``alpha``): the texture at the training mean."""
        rgb = np.clip(self.mean + 0.5, 0, 255).astype(np.uint8)
        if not alpha:
            return rgb
        return np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=-1)

    def patch_box(self) -> tuple[int, int, int, int]:
        """(row0, row1, col0, col1): the smallest box holding every texel with a non-zero
        coefficient; outside it the texture is :meth:`static_texture` whatever the parameters. Lets
        the renderer update only that part."""
        if self._patch is None:
            active = np.any(self.coefficients != 0, axis=(0, 3))
            rows = np.flatnonzero(active.any(axis=1))
            cols = np.flatnonzero(active.any(axis=0))
            st = self.step
            if len(rows) == 0:
                self._patch = (0, 0, 0, 0)
            else:  # whole coefficient blocks, in texels
                self._patch = (int(rows[0]) * st, (int(rows[-1]) + 1) * st,
                               int(cols[0]) * st, (int(cols[-1]) + 1) * st)
        return self._patch

    def texture_patch(self, params: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(r1-r0, c1-c0, 3) uint8: the texture inside :meth:`patch_box` for ``params`` (K,).
        One BLAS matrix-vector product over the box. (Per-parameter row bands with ``saxpy`` were
        tried: no faster, since jaw1 and jaw2 span most of the box and an axpy moves 3x the data a
        product does.) ``out`` may be any (h, w, 3) uint8 view (e.g. the flipped RGB channels of an
        RGBA upload buffer): the cast writes straight into it."""
        r0, r1, c0, c1 = self.patch_box()
        h, w, st = r1 - r0, c1 - c0, self.step
        if self._patch_coef is None:
            self._patch_mean = np.ascontiguousarray(self.mean[r0:r1, c0:c1], np.float32) + 0.5
            grid = self.coefficients[:, r0 // st:r1 // st, c0 // st:c1 // st]
            self._patch_coef = np.ascontiguousarray(grid, np.float32).reshape(len(self.parameters), -1)
            self._patch_work = np.empty((h, w, 3), np.float32)
        assert self._patch_mean is not None and self._patch_work is not None
        d = np.asarray(params, np.float32) - self.center.astype(np.float32)
        delta = d @ self._patch_coef
        work = self._patch_work
        if st == 1:
            np.add(delta.reshape(h, w, 3), self._patch_mean, out=work)
        else:
            # Widen each block row to full width (a small array), then add it to its st texel rows:
            # broadcasting over whole rows keeps numpy's inner loop long (a 5-D broadcast with
            # 2-wide inner axes measured slower than no blocks at all).
            wide = np.repeat(delta.reshape(h // st, w // st, 3), st, axis=1)
            np.add(self._patch_mean.reshape(h // st, st, w * 3), wide.reshape(h // st, 1, w * 3),
                   out=work.reshape(h // st, st, w * 3))
        np.clip(work, 0, 255, out=work)
        if out is None:
            out = np.empty((h, w, 3), np.uint8)
        np.copyto(out, work, casting="unsafe")
        return out

    def reduced(self, level: int) -> AppearanceModel:
        """The same model at 1/2**level of the texture resolution (box means of 2**level texels
        squared; what a mip level holds). The renderer draws a face with about one texel per screen
        pixel (:func:`texture_level`): a finer texture only costs per-frame work and aliases."""
        f = 2 ** int(level)
        if f == 1:
            return self
        if self.size % f or self.size // f < 16:
            raise ValueError(f"a {self.size}-texel texture has no level {level}")
        s = self.size // f
        mean = self.mean.reshape(s, f, s, f, 3).mean(axis=(1, 3)).astype(np.float32)
        if self.step % f == 0:
            coef, step = self.coefficients, self.step // f
        else:  # the grid is finer than the new texels: average it down to one value per texel
            coef, step = coarsen(self.coefficients, f // self.step), 1
        return AppearanceModel(parameters=list(self.parameters), mean=mean, coefficients=coef,
                               center=self.center, scale=self.scale, mouth=self.mouth,
                               report=self.report, step=step)

    # -- bundle ---------------------------------------------------------------------------------
    def to_bundle(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(manifest section, arrays) for :mod:`lipsync.bundle` (see :mod:`lipsync.clone`)."""
        peak = np.abs(self.coefficients).reshape(len(self.parameters), -1).max(axis=1)
        qscale = np.where(peak > 0, peak / 127.0, 1.0).astype(np.float32)
        q = np.clip(np.round(self.coefficients / qscale[:, None, None, None]), -127, 127).astype(np.int8)
        arrays: dict[str, np.ndarray] = {
            "mean": np.clip(np.round(self.mean), 0, 255).astype(np.uint8),
            "coefficients": q,
            "coefficient_scale": qscale,
            "center": self.center.astype(np.float32),
            "scale": self.scale.astype(np.float32),
            **self.mouth.arrays(),
        }
        section = {"parameters": list(self.parameters), "texture_size": self.size,
                   "coefficient_step": self.step,
                   "storage": "mean uint8; coefficients int8 x coefficient_scale (K,)",
                   "report": self.report}
        return section, arrays

    @classmethod
    def from_bundle(cls, section: dict[str, Any], arrays: dict[str, np.ndarray]) -> AppearanceModel:
        params = [str(p) for p in section["parameters"]]
        q = arrays["coefficients"]
        k = len(params)
        step = int(section.get("coefficient_step", 1))
        if q.ndim != 4 or q.shape[0] != k or q.shape[-1] != 3:
            raise ValueError(f"appearance coefficients have shape {q.shape}, "
                             f"expected ({k}, S/step, S/step, 3)")
        m = arrays["mean"].shape
        if step < 1 or len(m) != 3 or (m[0], m[1]) != (q.shape[1] * step, q.shape[2] * step):
            raise ValueError(f"appearance mean {m} does not match coefficients {q.shape} at step {step}")
        coef = q.astype(np.float32) * arrays["coefficient_scale"].astype(np.float32)[:, None, None, None]
        return cls(parameters=params, mean=arrays["mean"].astype(np.float32), coefficients=coef,
                   center=arrays["center"].astype(np.float32), scale=arrays["scale"].astype(np.float32),
                   mouth=MouthGeometry.from_arrays(arrays), report=dict(section.get("report", {})), step=step)


def fit_appearance(parameters: Sequence[str], samples: Sequence[tuple[np.ndarray, np.ndarray]],
                   params: np.ndarray, mouth: MouthGeometry) -> AppearanceModel:
    """Fit the model from shape-free ``samples`` [(texture (S, S, 3), weight (S, S))] and their
    parameters (N, K). For a streaming fit use :class:`RegressionAccumulator` directly."""
    params = np.asarray(params, np.float64)
    size = samples[0][0].shape[0]
    acc = RegressionAccumulator(size, params.shape[1])
    acc.set_center(params.mean(axis=0))
    for (tex, w), p in zip(samples, params, strict=True):
        acc.add(tex, w, p)
    scale = params.std(axis=0) + 1e-9
    mean, coef, seen = acc.solve(scale)
    assert acc.center is not None
    return AppearanceModel(parameters=list(parameters), mean=fill_unseen(mean, seen), coefficients=coef,
                           center=acc.center.astype(np.float32), scale=scale.astype(np.float32), mouth=mouth)


def texture_level(vertices: np.ndarray, triangles: np.ndarray, uv: np.ndarray, texture_size: int,
                  camera: Camera, max_level: int = 2) -> int:
    """The texture resolution level (0 = full, 1 = half...) at which the face drawn by ``camera``
    has about one texel per screen pixel or more: ``floor(log2(texels / pixels) / 2)`` over the
    mesh ``vertices`` (V, 3) mm, ``triangles`` (F, 3) and ``uv`` (V, 2), capped at ``max_level``
    (and at 16-texel textures). The default head at 512 px shows 4.2 texels a pixel (level 1); the
    ``face`` framing at 512 px 1.7 (level 0)."""
    px, _ = camera.project(np.asarray(vertices, np.float64))
    tri = np.asarray(triangles, np.int64)

    def area(q: np.ndarray) -> float:
        a, b = q[tri[:, 1]] - q[tri[:, 0]], q[tri[:, 2]] - q[tri[:, 0]]
        return float(0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum())

    pixels, texels = area(px), area(np.asarray(uv, np.float64) * texture_size)
    if pixels <= 0 or texels <= 0:
        return 0
    level = int(np.floor(np.log2(texels / pixels) / 2.0))
    while level > 0 and (texture_size % 2 ** level or texture_size // 2 ** level < 16):
        level -= 1
    return max(0, min(level, max_level))
