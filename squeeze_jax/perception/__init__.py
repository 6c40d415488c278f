"""Perception: camera images of the scene and the estimators that read them (host code).

The image pipeline, in the order the data flows:

* ``render``: MuJoCo's offscreen renderer of the eye-to-hand camera (RGB-D, the paper's
  image noise).
* ``dataset``: domain-randomised rendered frames with keypoint labels, in npz shards
  (``make_dataset.py``).
* ``network``: the two-stage keypoint network (flax); ``keypoint_training`` trains it
  (``train_keypoints.py``).
* ``keypoints``: image -> keypoints -> PnP: the learned estimator (DOPE analogue).
* ``rgbd``: ICP refinement of a pose on the depth image (small_gicp; DenseFusion analogue).
* ``aruco``: the ArUco marker pipeline (cv2.aruco + IPPE_SQUARE PnP).
* ``image_estimators``: the image estimators by name (``image_estimator(NAME)``, the
  registry of names: ``register_image_estimator``, ``resolve``, ``import_image_estimator``)
  and ``RenderedEstimator``, which renders at ``q`` and then estimates.
* ``callback``: the same inside ``jit`` (``jax.pure_callback``), for training in the loop
  on rendered images (``estimators.make("rendered", image_estimator=NAME)``; importing
  it registers the name "rendered").

Episodes whose every estimate comes from a rendered image are evaluation's
(``squeeze_jax.evaluation.rendered``), as is the rendered-versus-surrogate study
(``squeeze_jax.evaluation.surrogate_study``).
"""

from squeeze_jax.perception import (
    aruco,
    callback,
    dataset,
    image_estimators,
    keypoints,
    network,
    preprocess,
    render,
    rgbd,
)
from squeeze_jax.perception.aruco import T_A_E, MarkerDetection, RenderedMarker, marker_from_image
from squeeze_jax.perception.image_estimators import (
    IMAGE_ESTIMATORS,
    RenderedEstimator,
    image_estimator,
    register_image_estimator,
)
from squeeze_jax.perception.keypoints import KeypointEstimator
from squeeze_jax.perception.render import Frame, ImageDetection, Renderer, RenderError, gl_backend

__all__ = [
    "IMAGE_ESTIMATORS",
    "Frame",
    "ImageDetection",
    "KeypointEstimator",
    "MarkerDetection",
    "RenderError",
    "RenderedEstimator",
    "RenderedMarker",
    "Renderer",
    "T_A_E",
    "aruco",
    "callback",
    "dataset",
    "gl_backend",
    "register_image_estimator",
    "image_estimator",
    "image_estimators",
    "keypoints",
    "marker_from_image",
    "network",
    "preprocess",
    "render",
    "rgbd",
]
