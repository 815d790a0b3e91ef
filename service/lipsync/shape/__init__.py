"""Face geometry: the default face mesh (:mod:`.facemesh`) and the guided-PCA shape model
(:mod:`.model`, Bailly et al. 2009 section 3.2; Badin et al. 2002)."""

from __future__ import annotations

from typing import Any

from .facemesh import FaceMesh, build_face_mesh

__all__ = ["FaceMesh", "build_face_mesh", "ShapeModel", "DEFAULT_SPEC", "fit_guided_pca"]


def __getattr__(name: str) -> Any:
    # The model module is imported on first use so that importing the face mesh stays light.
    if name in ("ShapeModel", "DEFAULT_SPEC", "fit_guided_pca"):
        from . import model

        return getattr(model, name)
    raise AttributeError(name)
