"""The fleshpoint rig of the virtual speaker (recipe v2): every vertex of the default face mesh from
the visible channels of :mod:`.articulation` (jaw, aperture, spread, labiodental, protrusion, in mm)
and VTL's larynx height, in the mesh frame (mm; ``x`` right in the image, ``y`` up, ``z`` to the
camera; :mod:`lipsync.shape.facemesh`).

*Control* fleshpoints move by an explicit kinematic model, relative to the neutral mesh, whose
posture is declared: inner-lip gap :attr:`FleshpointRig.aperture_neutral` (measured on the mesh,
3.4 mm) with the teeth :data:`JAW_NEUTRAL_MM` apart.

- **Jaw** (chin and jaw-line vertices): a rigid rotation about the condyle axis :data:`CONDYLE`
  by ``(jaw - JAW_NEUTRAL_MM) / lever`` rad, ``lever`` the horizontal distance from the condyle to
  the lower incisors, so that the lower incisors drop by ``jaw - JAW_NEUTRAL_MM`` mm.
- **Lips** (inner and outer contour rings): the lower lip rides on the mandible (its midline drops
  like the incisors, scaled by its lever, and moves back with the rotation); what the jaw leaves of
  the aperture is the lips' own opening, 40 % by the upper lip and 60 % by the lower (the lower lip
  contributes most of a bilabial closure, Loefqvist & Gracco 1997). Movements taper from the
  midline to the corners (``sqrt(1 - (x / half)^2)``), which take 0.15 of the upper and 0.4 of the
  lower lip's vertical movement. Both lips move forward by the protrusion. Mouth width changes by
  :data:`WIDTH_PER_SPREAD` x spread - :data:`WIDTH_PER_PROTRUSION` x protrusion -
  :data:`WIDTH_PER_APERTURE` x (aperture - neutral), spread over the rings in proportion to ``x``.
  A labiodental draws the lower lip's inner midline onto the upper incisors' edge (the point the
  appearance model's teeth put there, ``reference["incisor"]``) and raises the upper lip 1 mm.
- **Closure** (the one non-linearity): the channels carry a *virtual* aperture that goes negative
  in a bilabial (compression, the lips' movement towards a target beyond contact, Loefqvist &
  Gracco 1997). The rig's virtual markers let the lips cross by that amount; the physical markers
  add ``w`` times the closure shape (:meth:`closure_basis`: upper inner contour up, lower down,
  0.5 mm each per unit, tapered) with ``w`` the least that keeps every inner-contour pair apart:
  the shape model's closure component does the same (:mod:`lipsync.shape.model`).
- **Larynx** skin: vertical translation by :data:`LARYNX_GAIN` x ``dHY``.
- **Anchors** (nose, upper face, the outline above the jaw, the base of the neck) stay put.

Every other vertex follows by a thin-plate-spline interpolation of the control displacements,
precomputed as a linear operator ``W`` (V, N): ``markers = neutral + W @ displacements``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Condyle axis of the mandible (parallel to x) in the face-mesh frame, mm: behind and above the mouth.
CONDYLE = np.array([0.0, 20.0, -100.0])
#: Fraction of the hyoid's vertical travel (VTL's HY) seen on the skin over the larynx.
LARYNX_GAIN = 0.5
#: Declared jaw opening of the neutral mesh (mm between the incisal edges).
JAW_NEUTRAL_MM = 2.0
#: Mouth-width change (mm, corner to corner) per unit of spread, per mm of protrusion (rounding
#: narrows the mouth) and per mm of aperture (opening draws the corners in a little).
WIDTH_PER_SPREAD = 8.0
WIDTH_PER_PROTRUSION = 1.8
WIDTH_PER_APERTURE = 0.2
#: Share of the lips' own opening taken by the upper lip.
UPPER_SHARE = 0.4
#: Upper-lip raise (mm) at full labiodental activation.
LABIODENTAL_UPPER_RAISE = 1.0
#: Where the lower lip's inner midline meets the upper incisors' edge: just below and in front (mm).
LABIODENTAL_CONTACT = np.array([0.0, -0.1, 0.1])


class FleshpointRig:
    """See the module docstring. ``reference``: ``HY`` (VTL's mean larynx height, cm) and
    ``incisor`` (3,) the upper incisors' edge on the midline, mm (mesh frame)."""

    def __init__(self, reference: dict[str, Any], mesh: Any = None) -> None:
        from scipy.interpolate import RBFInterpolator

        from ..shape.facemesh import N_ANGLES, build_face_mesh, jaw_line_y

        self.mesh = mesh if mesh is not None else build_face_mesh()
        self.ref = reference
        v = self.mesh.vertices
        reg = self.mesh.regions
        n_ang = N_ANGLES
        self.n_angles = n_ang
        self.inner = np.arange(0, n_ang)
        self.outer = np.arange(3 * n_ang, 4 * n_ang)
        self.jaw = np.union1d(reg["chin"], reg["jaw_line"])
        self.larynx = reg["larynx"]
        last_ring = np.arange(len(v) - n_ang, len(v))
        x, y = v[:, 0], v[:, 1]
        anchor_mask = np.zeros(len(v), bool)
        anchor_mask[reg["nose"]] = True
        anchor_mask[reg["upper_face"]] = True
        anchor_mask[last_ring[(y[last_ring] > jaw_line_y(x[last_ring]) + 8) | (y[last_ring] < -112)]] = True
        anchor_mask[self.jaw] = False
        anchor_mask[self.larynx] = False
        self.anchors = np.flatnonzero(anchor_mask)
        self.control = np.concatenate([self.inner, self.outer, self.jaw, self.larynx, self.anchors])
        if len(np.unique(self.control)) != len(self.control):
            raise AssertionError("control fleshpoint groups overlap")
        interp = RBFInterpolator(v[self.control], np.eye(len(self.control)), kernel="thin_plate_spline")
        self.W = interp(v)  # (V, N)
        self.W[self.control] = np.eye(len(self.control))
        inner = v[self.inner]
        self.mid_up, self.mid_lo = n_ang // 4, 3 * n_ang // 4
        self.aperture_neutral = float(inner[self.mid_up, 1] - inner[self.mid_lo, 1])
        # Lower incisors: a few mm behind the inner lip contour (as the appearance model puts them).
        z_inc = float(np.median(inner[:, 2])) - 4.0
        self.lever = z_inc - CONDYLE[2]
        self.lip_lever = (inner[self.mid_lo, 2] - CONDYLE[2]) / self.lever
        up = np.arange(1, n_ang // 2)
        self.pairs = np.stack([up, n_ang - up], axis=1)  # (C, 2) inner-ring upper/lower, same x

    # -- geometry helpers

    def _taper(self, ring: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(taper (L,), upper mask, lower mask, x / half (L,)) of a contour ring."""
        x = self.mesh.vertices[ring, 0]
        half = np.abs(x).max()
        k = np.arange(len(ring))
        upper = (k > 0) & (k < len(ring) // 2)
        lower = k > len(ring) // 2
        xn = np.clip(np.abs(x) / half, 0, 1)
        return np.sqrt(1.0 - xn**2), upper, lower, x / half

    def _midlines(self, ch: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
        """(dy_u, dy_l, dz_u, dz_l) (T,) midline displacements of the lips before the labiodental."""
        jaw = ch["jaw"] - JAW_NEUTRAL_MM
        alpha = jaw / self.lever
        jaw_dy = -jaw * self.lip_lever
        own = ch["aperture"] - self.aperture_neutral + jaw_dy  # the lips' own opening (T,)
        dy_u = UPPER_SHARE * own + LABIODENTAL_UPPER_RAISE * ch["labiodental"]
        dy_l = jaw_dy - (1.0 - UPPER_SHARE) * own
        p = ch["protrusion"]
        lo_mid = self.mesh.vertices[self.inner[self.mid_lo]]
        return dy_u, dy_l, p, 0.9 * p + alpha * (lo_mid[1] - CONDYLE[1])

    def lower_midline(self, ch: dict[str, np.ndarray]) -> np.ndarray:
        """(T, 2) height and depth (y, z) of the lower lip's inner midline before the labiodental."""
        _, dy_l, _, dz_l = self._midlines(ch)
        lo_mid = self.mesh.vertices[self.inner[self.mid_lo]]
        return np.stack([lo_mid[1] + dy_l, lo_mid[2] + dz_l], axis=1)

    def _lip_ring(self, ring: np.ndarray, ch: dict[str, np.ndarray], inner: bool) -> np.ndarray:
        """Virtual displacements (T, L, 3) of one lip contour ring (no closure clamp)."""
        taper, upper, lower, xs = self._taper(ring)
        f = ch["labiodental"]
        p = ch["protrusion"]
        dy_u, dy_l, dz_u, dz_l = self._midlines(ch)
        # labiodental: the lower inner midline onto the incisors' edge (the outer contour follows),
        # from where the lips usually are in a labiodental (``labiodental_from``, y z): a fixed
        # direction times the activation, which a linear shape model represents; else from the
        # lip's current position (exact contact, not linear)
        target = np.asarray(self.ref["incisor"], dtype=np.float64) + LABIODENTAL_CONTACT
        if "labiodental_from" in self.ref:
            start = np.asarray(self.ref["labiodental_from"], dtype=np.float64)
            cy, cz = f * (target[1] - start[0]), f * (target[2] - start[1])
        else:
            cur = self.lower_midline(ch)
            cy, cz = f * (target[1] - cur[:, 0]), f * (target[2] - cur[:, 1])
        gy, gz = (1.0, 1.0) if inner else (0.7, 0.4)
        dy_l = dy_l + gy * cy
        dz_l = dz_l + gz * cz
        corner = 0.15 * dy_u + 0.4 * dy_l
        mid = np.where(upper[None, :], dy_u[:, None],
                       np.where(lower[None, :], dy_l[:, None], corner[:, None]))
        dy = corner[:, None] + (mid - corner[:, None]) * taper[None, :]
        zc = 0.5 * (dz_u + dz_l)
        zmid = np.where(upper[None, :], dz_u[:, None], np.where(lower[None, :], dz_l[:, None], zc[:, None]))
        dz = zmid * (0.3 + 0.7 * taper[None, :])
        width = (WIDTH_PER_SPREAD * ch["spread"] - WIDTH_PER_PROTRUSION * np.maximum(p, 0.0)
                 - WIDTH_PER_APERTURE * (ch["aperture"] - self.aperture_neutral))
        dx = 0.5 * width[:, None] * xs[None, :]
        return np.stack([dx, dy, dz], axis=2)

    def _jaw(self, ch: dict[str, np.ndarray]) -> np.ndarray:
        """Displacements (T, J, 3) of the jaw vertices: rotation about the condyle."""
        p = self.mesh.vertices[self.jaw] - CONDYLE
        alpha = (ch["jaw"] - JAW_NEUTRAL_MM) / self.lever  # (T,), > 0 opens
        c, s = np.cos(alpha)[:, None], np.sin(alpha)[:, None]
        # Rotation about the x axis: opening moves points in front of the condyle down and back.
        y = p[None, :, 1] * c - p[None, :, 2] * s
        z = p[None, :, 1] * s + p[None, :, 2] * c
        d = np.zeros((len(alpha), len(self.jaw), 3))
        d[:, :, 1] = y - p[None, :, 1]
        d[:, :, 2] = z - p[None, :, 2]
        return d

    def closure_control(self) -> np.ndarray:
        """Control displacements (N, 3) of one unit of the closure shape: the inner contour's upper
        half up and lower half down by 0.5 mm x taper (1 mm more gap on the midline)."""
        taper, upper, lower, _ = self._taper(self.inner)
        c = np.zeros((len(self.control), 3))
        c[: len(self.inner), 1] = np.where(upper, 0.5 * taper, np.where(lower, -0.5 * taper, 0.0))
        return c

    def closure_basis(self) -> np.ndarray:
        """The closure shape on every vertex (V, 3) mm per unit."""
        return self.W @ self.closure_control()

    def closure_weights(self, d: np.ndarray) -> np.ndarray:
        """Least closure weight (T,) >= 0 that keeps every inner-contour pair apart, for control
        displacements ``d`` (T, N, 3) (the inner ring comes first)."""
        v = self.mesh.vertices[self.inner]
        up, lo = self.pairs[:, 0], self.pairs[:, 1]
        gap = (v[up, 1] + d[:, up, 1]) - (v[lo, 1] + d[:, lo, 1])
        c = self.closure_control()
        per = c[up, 1] - c[lo, 1]
        return np.maximum(0.0, np.max(-gap / per[None, :], axis=1))

    def displacements(self, ch: dict[str, np.ndarray], hy: np.ndarray, physical: bool = True) -> np.ndarray:
        """Control displacements (T, N, 3), in the order of ``self.control``; ``physical`` adds the
        closure that keeps the lips from crossing (else the virtual, crossing lips)."""
        t = len(ch["jaw"])
        lar = np.zeros((t, len(self.larynx), 3))
        lar[:, :, 1] = LARYNX_GAIN * 10.0 * (np.asarray(hy) - self.ref["HY"])[:, None]
        anchors = np.zeros((t, len(self.anchors), 3))
        d = np.concatenate(
            [self._lip_ring(self.inner, ch, True), self._lip_ring(self.outer, ch, False), self._jaw(ch), lar,
             anchors],
            axis=1,
        )
        if physical:
            d = d + self.closure_weights(d)[:, None, None] * self.closure_control()[None]
        return d

    def markers(self, ch: dict[str, np.ndarray], hy: np.ndarray, physical: bool = True) -> np.ndarray:
        """Fleshpoint positions (T, V, 3) in mm."""
        d = self.displacements(ch, hy, physical)
        return self.mesh.vertices[None] + np.matmul(self.W[None], d)  # (V, N) @ (T, N, 3): BLAS


def upper_incisor_edge(mouth: Any) -> np.ndarray:
    """The upper incisors' edge on the midline (3,) mm of an appearance model's inner mouth
    (:class:`lipsync.appearance.mouth.MouthGeometry`): the lowest head-fixed layer vertex (jaw
    weight 0, not on the lip loop) within 1.5 mm of the midline."""
    v = np.asarray(mouth.vertices, dtype=np.float64)
    w = np.asarray(mouth.jaw_weight)
    idx = np.arange(len(v))
    sel = (w == 0) & (idx >= len(mouth.loop)) & (np.abs(v[:, 0]) < 1.5)
    cand = idx[sel]
    return v[cand[np.argmin(v[cand, 1])]]


def lower_incisor_edge(mouth: Any) -> np.ndarray:
    """The lower incisors' edge on the midline (3,) at the neutral: the highest layer vertex that
    follows the mandible fully (jaw weight 1) within 1.5 mm of the midline."""
    v = np.asarray(mouth.vertices, dtype=np.float64)
    w = np.asarray(mouth.jaw_weight)
    idx = np.arange(len(v))
    cand = idx[(w == 1) & (idx >= len(mouth.loop)) & (np.abs(v[:, 0]) < 1.5)]
    return v[cand[np.argmax(v[cand, 1])]]
