"""Appearance model (Bailly et al. 2009, section 5): shape-free textures regressed on the articulatory
parameters with visibility weights, the layered inner mouth, and the default clone's virtual speaker.

Pure numpy/scipy: no GL here (the renderer is :mod:`lipsync.render`).
"""

from .camera import FRAMINGS, Camera, framing_camera
from .model import (
    AppearanceModel,
    RegressionAccumulator,
    ShapeFree,
    fit_appearance,
    psnr,
    triangle_visibility,
)
from .mouth import MouthGeometry, build_mouth
from .speaker import VirtualSpeaker, build_default_appearance, skin_albedo

__all__ = [
    "FRAMINGS", "AppearanceModel", "Camera", "MouthGeometry", "RegressionAccumulator", "ShapeFree",
    "VirtualSpeaker", "build_default_appearance", "build_mouth", "fit_appearance", "framing_camera",
    "psnr", "skin_albedo", "triangle_visibility",
]
