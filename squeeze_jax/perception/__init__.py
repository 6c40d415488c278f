"""Perception: camera images of the scene and the estimators that read them (host code).

The image pipeline, in the order the data flows:

* ``render``: MuJoCo's offscreen renderer of the eye-to-hand camera (RGB-D, the paper's
  image noise).
* ``aruco``: the ArUco marker pipeline (cv2.aruco + IPPE_SQUARE PnP).
* ``rollout``: episodes whose every estimate comes from a rendered image.
"""

from squeeze_jax.perception import aruco, render, rollout
from squeeze_jax.perception.aruco import (
    T_A_E,
    MarkerDetection,
    RenderedMarker,
    marker_from_image,
)
from squeeze_jax.perception.render import Frame, Renderer, RenderError, gl_backend

__all__ = [
    "Frame",
    "MarkerDetection",
    "RenderError",
    "RenderedMarker",
    "Renderer",
    "T_A_E",
    "aruco",
    "gl_backend",
    "marker_from_image",
    "render",
    "rollout",
]
