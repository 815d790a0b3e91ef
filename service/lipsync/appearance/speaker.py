"""The default clone's virtual speaker: procedural skin, studio lighting, training images.

The real recipe (Bailly et al. 2009, section 5) photographs a speaker and keeps one target image
per allophone. The default clone has no photographs, so we make them: a procedural skin albedo in
the mesh's uv layout (skin tone with low-frequency blotches and redness, fine pores, darker lips
with a soft vermilion border), drawn on the deformed detailed geometry under fixed studio lighting
(a key and a fill light, Lambertian diffuse plus a Blinn-Phong highlight on the moist lips, and an
ambient-occlusion term darkening the lip opening) by the numpy rasteriser through the same camera
the renderer uses. Each image is then warped to the shape-free texture and regressed exactly like
photographs would be (:mod:`lipsync.appearance.model`). What the regression learns is how shading
changes with articulation (the lips turning towards or away from the lights, the skin stretching
below the lower lip...).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .camera import Camera, framing_camera
from .model import (
    AppearanceModel,
    RegressionAccumulator,
    ShapeFree,
    coarsen,
    fill_unseen,
    psnr,
    triangle_visibility,
)
from .mouth import build_mouth
from .raster import bilinear, rasterize

SKIN = np.array([0.86, 0.66, 0.55])
LIP = np.array([0.72, 0.38, 0.40])
BACKGROUND = np.array([0.35, 0.38, 0.42])


@dataclass(frozen=True)
class Light:
    direction: tuple[float, float, float]  # towards the light, head frame
    intensity: float


STUDIO = (Light((-0.45, 0.55, 0.70), 0.72), Light((0.6, 0.05, 0.8), 0.28))
AMBIENT = 0.24


def _smooth_noise(shape: tuple[int, int], sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-std Gaussian-filtered white noise (H, W)."""
    from scipy import ndimage  # only where clones are built: a second to import
    n = ndimage.gaussian_filter(rng.standard_normal(shape), sigma, mode="wrap")
    return (n - n.mean()) / (n.std() + 1e-12)


def skin_albedo(uv: np.ndarray, triangles: np.ndarray, lips: np.ndarray, size: int,
                seed: int = 0) -> np.ndarray:
    """Procedural albedo (S, S, 3) float32 in [0, 1] over the uv layout (uv (V, 2), v up;
    triangles (F, 3)); ``lips`` (V,) bool marks vermilion vertices."""
    from scipy import ndimage  # only where clones are built: a second to import
    rng = np.random.default_rng(seed)
    shape = (size, size)
    low = _smooth_noise(shape, size / 14.0, rng)
    mid = _smooth_noise(shape, size / 60.0, rng)
    pores = _smooth_noise(shape, 0.6, rng)
    ras = rasterize(np.stack([uv[:, 0] * size, (1 - uv[:, 1]) * size], 1), triangles, shape)
    lipw = ras.interpolate(lips.astype(np.float64)[:, None], triangles)[..., 0]
    lipw = ndimage.gaussian_filter(lipw, size / 400.0)
    lipw = np.clip((lipw - 0.35) / 0.4, 0, 1)
    # Redness: blotchy, a little stronger on the cheeks (far from the uv centre horizontally).
    u = (np.arange(size) + 0.5) / size
    cheek = np.exp(-((np.abs(u - 0.5) - 0.3) / 0.12) ** 2)[None, :]
    redness = 0.02 * low + 0.04 * cheek
    skin = SKIN[None, None] * (1 + 0.025 * mid[..., None] + 0.02 * pores[..., None])
    skin = skin + redness[..., None] * np.array([1.0, -0.4, -0.4])
    lip = LIP[None, None] * (1 + 0.05 * mid[..., None] + 0.015 * pores[..., None])
    alb = skin * (1 - lipw[..., None]) + lip * lipw[..., None]
    return np.clip(alb, 0, 1).astype(np.float32)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) of vertices (V, 3), triangles (F, 3)."""
    v0, v1, v2 = (vertices[triangles[:, k]] for k in range(3))
    fn = np.cross(v1 - v0, v2 - v0)
    vn = np.zeros_like(vertices, dtype=np.float64)
    for k in range(3):
        np.add.at(vn, triangles[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=-1, keepdims=True), 1e-12)


@dataclass
class VirtualSpeaker:
    """Everything needed to photograph the virtual speaker: neutral mesh (V, 3), triangles (F, 3),
    uv (V, 2), albedo (S, S, 3), per-vertex ambient occlusion ``ao`` (V,) and lip mask (V,)."""

    triangles: np.ndarray
    uv: np.ndarray
    albedo: np.ndarray
    ao: np.ndarray
    lips: np.ndarray

    def photograph(self, vertices: np.ndarray, camera: Camera, noise: float = 1.0,
                   rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Studio image of the deformed mesh ``vertices`` (V, 3): (image (H, W, 3) float32 in
        [0, 255], image points (V, 2), triangle weights (F,)). ``noise`` is the std (levels) of the
        sensor noise added."""
        tri_w, ras = triangle_visibility(vertices, self.triangles, camera)
        px, _ = camera.project(vertices)
        normals = vertex_normals(vertices, self.triangles)
        attrs = np.concatenate([normals, self.uv, self.ao[:, None], self.lips[:, None].astype(np.float64),
                                vertices], axis=1)
        pix = ras.interpolate(attrs, self.triangles)
        m = ras.mask
        n = pix[m, 0:3]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        uv = pix[m, 3:5]
        ao, lipw, pos = pix[m, 5], pix[m, 6], pix[m, 7:10]
        s = self.albedo.shape[0]
        alb = bilinear(self.albedo, uv[:, 0] * s, (1 - uv[:, 1]) * s)
        view = camera.view_dirs(pos)
        diffuse = np.full(len(n), AMBIENT)
        spec = np.zeros(len(n))
        for light in STUDIO:
            ld = np.asarray(light.direction, np.float64)
            ld /= np.linalg.norm(ld)
            diffuse += light.intensity * np.clip(n @ ld, 0, None)
            half = view + ld
            half /= np.linalg.norm(half, axis=1, keepdims=True)
            spec += light.intensity * np.clip(np.einsum("nd,nd->n", n, half), 0, None) ** 40
        col = alb * (diffuse * ao)[:, None] + (0.08 + 0.25 * lipw)[:, None] * spec[:, None]
        img = np.empty((camera.size, camera.size, 3), np.float32)
        img[:] = BACKGROUND * 255
        img[m] = np.clip(col, 0, 1) * 255
        if noise:
            rng = rng or np.random.default_rng(0)
            img += rng.normal(0, noise, img.shape).astype(np.float32)
        return np.clip(img, 0, 255), px, tri_w


def _mesh_info(shape_model: Any, mesh: Any) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray,
                                                   np.ndarray, np.ndarray]:
    """(regions, inner-lip loop (L,), neutral (V, 3), triangles (F, 3), uv (V, 2)) of a shape
    model; regions and loop come from ``mesh``, else the shape model, else :func:`build_face_mesh`."""
    neutral = np.asarray(shape_model.reconstruct(np.zeros((1, len(shape_model.parameters))))[0], np.float64)
    source = mesh
    has_regions = bool(getattr(shape_model, "regions", None))
    if source is None and has_regions and len(getattr(shape_model, "mouth_opening", [])):
        source = shape_model
    if source is None:
        source = getattr(shape_model, "mesh", None)
    if source is None:
        from ..shape.facemesh import build_face_mesh

        source = build_face_mesh()
        if len(source.vertices) != len(neutral):
            raise ValueError(f"the face mesh has {len(source.vertices)} vertices, "
                             f"the shape model {len(neutral)}")
    tris = np.asarray(shape_model.triangles, np.int64)
    uv = np.asarray(shape_model.uv, np.float64)
    return dict(source.regions), np.asarray(source.mouth_opening, np.int64), neutral, tris, uv


def ambient_occlusion(n_vertices: int, triangles: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """Per-vertex occlusion factor (V,): 0.62 on the inner lip loop, 0.85 one edge away, 1 else
    (the lip opening is a concavity that the studio lights reach less)."""
    ao = np.ones(n_vertices)
    near = np.zeros(n_vertices, bool)
    on = np.zeros(n_vertices, bool)
    on[loop] = True
    touches = on[triangles].any(axis=1)
    near[triangles[touches].ravel()] = True
    ao[near] = 0.85
    ao[on] = 0.62
    return ao


def build_default_appearance(shape_model: Any, params_samples: np.ndarray, *, mesh: Any = None,
                             texture_size: int = 512, image_size: int = 512, holdout: float = 0.15,
                             prune: float = 1.5, max_images: int = 96, coefficient_step: int = 2,
                             seed: int = 0) -> AppearanceModel:
    """The default clone's appearance model from the virtual speaker.

    ``shape_model``: :class:`lipsync.shape.ShapeModel` (``parameters``, ``reconstruct(params (T, K))
    -> (T, V, 3)``, ``triangles``, ``uv``); ``params_samples`` (N, K): one parameter vector per
    allophone (from the corpus) or sampled. A fraction ``holdout`` of them (every k-th) is held out
    and its texture PSNR reported in ``model.report``. The coefficients are kept on blocks of
    ``coefficient_step`` texels (block means of the per-texel fit; the mean stays per texel).
    At most ``max_images`` samples, evenly
    spaced, are photographed (seven unknowns per texel need far fewer than one image per phone
    occurrence; each 512 px image costs ~0.5 s here). Coefficients whose effect stays under
    ``prune`` levels are zeroed (:meth:`AppearanceModel.prune`). ``mesh`` (a :class:`FaceMesh` with
    ``regions`` and ``mouth_opening``) defaults to the shape model's or :func:`build_face_mesh`."""
    params = np.atleast_2d(np.asarray(params_samples, np.float64))
    if len(params) > max_images:
        params = params[np.linspace(0, len(params) - 1, max_images).round().astype(int)]
    n, k = params.shape
    if k != len(shape_model.parameters):
        raise ValueError(f"params_samples has {k} columns, "
                         f"the shape model {len(shape_model.parameters)} parameters")
    if n < 2 * (k + 1):
        raise ValueError(f"need at least {2 * (k + 1)} parameter samples, got {n}")
    regions, loop, neutral, tris, uv = _mesh_info(shape_model, mesh)
    v = len(neutral)
    if len(loop) < 3:
        raise ValueError("the shape model has no inner-lip loop (mouth_opening)")
    lips = np.zeros(v, bool)
    lips[np.asarray(regions.get("lips", []), np.int64)] = True
    carrier = np.asarray(regions.get("chin", regions.get("jaw", [])), np.int64)
    if len(carrier) == 0:
        raise ValueError("the shape model has no 'chin' or 'jaw' region to carry the lower teeth")
    speaker = VirtualSpeaker(triangles=tris, uv=uv, albedo=skin_albedo(uv, tris, lips, texture_size, seed),
                             ao=ambient_occlusion(v, tris, loop), lips=lips)
    camera = framing_camera("face", image_size)
    warp = ShapeFree(uv, tris, texture_size)
    step = max(2, int(round(1.0 / holdout))) if holdout > 0 else n + 1
    test = np.zeros(n, bool)
    test[step - 1::step] = True
    train = ~test
    rng = np.random.default_rng(seed + 1)
    acc = RegressionAccumulator(texture_size, k)
    acc.set_center(params[train].mean(axis=0))
    chunk = 16
    held: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    train_samples: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for start in range(0, n, chunk):
        verts = np.asarray(shape_model.reconstruct(params[start:start + chunk]), np.float64)
        for j, vert in enumerate(verts):
            i = start + j
            img, px, tri_w = speaker.photograph(vert, camera, rng=rng)
            tex = warp.warp(img, px)
            w = warp.texel_weights(tri_w)
            if test[i]:
                held.append((tex, w, params[i]))
            else:
                acc.add(tex, w, params[i])
                if len(train_samples) < 8:
                    train_samples.append((tex, w, params[i]))
    scale = params[train].std(axis=0) + 1e-9
    mean, coef, seen = acc.solve(scale)
    assert acc.center is not None
    mouth = build_mouth(neutral, tris, loop, carrier)
    if texture_size % coefficient_step:
        raise ValueError(f"texture_size {texture_size} is not a multiple of "
                         f"coefficient_step {coefficient_step}")
    model = AppearanceModel(parameters=list(shape_model.parameters), mean=fill_unseen(mean, seen),
                            coefficients=coarsen(coef, coefficient_step),
                            center=acc.center.astype(np.float32),
                            scale=scale.astype(np.float32), mouth=mouth, step=coefficient_step)
    model.prune(prune)
    r0, r1, c0, c1 = model.patch_box()
    report: dict[str, Any] = {"source": "virtual speaker (procedural skin, studio lighting)",
                              "images": int(train.sum()), "held_out": int(test.sum()),
                              "texture_size": texture_size, "image_size": image_size,
                              "sensor_noise_levels": 1.0, "prune_levels": prune,
                              "coefficient_step": coefficient_step,
                              "dynamic_fraction": round(float((model.reach() > 0).mean()), 3),
                              "dynamic_box": [r0, r1, c0, c1]}
    # Quantised as in the bundle, so the figures are those of the stored model.
    q = AppearanceModel.from_bundle(*model.to_bundle())
    for name, group in (("held_out", held), ("train", train_samples)):
        if not group:
            continue
        ref = np.stack([g[0] for g in group])
        wts = np.stack([g[1] for g in group])
        est = np.stack([q.texture(g[2]).astype(np.float32) for g in group])
        base = np.broadcast_to(q.static_texture().astype(np.float32), ref.shape)
        report[f"psnr_{name}_db"] = round(float(psnr(ref, est, wts)), 2)
        report[f"psnr_{name}_mean_only_db"] = round(float(psnr(ref, base, wts)), 2)
        # The same over the texels that articulation changes (the lower face): the regression's
        # real job, where the mean texture is a poor guess.
        dyn = wts * (q.reach() > 0)
        report[f"psnr_{name}_dynamic_db"] = round(float(psnr(ref, est, dyn)), 2)
        report[f"psnr_{name}_dynamic_mean_only_db"] = round(float(psnr(ref, base, dyn)), 2)
    model.report = report
    return model
