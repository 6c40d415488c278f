"""A user's own image estimator, for ``distill.py`` / ``eval.py --image-estimator``.

``estimate(frame, scene) -> (T_C_E_hat, valid)``: the ArUco plate found by OpenCV with its
default detector settings (no sub-pixel corner refinement, unlike the registered
``marker`` estimator), then ``cv2.solvePnP`` with IPPE_SQUARE, then the nominal plate
mounting to the end-effector. Use it as ``examples.plain_aruco:estimate``::

    python distill.py --image-estimator examples.plain_aruco:estimate --family marker \
        --out runs/plain_aruco
    python train.py --estimator distilled --estimator-path runs/plain_aruco \
        --out runs/plain_aruco/agent
    python eval.py --model runs/plain_aruco/agent --render \
        --image-estimator examples.plain_aruco:estimate

The last command names the estimator again: a name read from the surrogate's files is
never imported (docs/distill.md), only one given on the command line (or registered in
Python with ``sj.perception.register_image_estimator``). Nothing here is special to the
project: any importable function with this signature works.
"""

from __future__ import annotations

import cv2
import numpy as np

from squeeze_jax.perception.aruco import T_A_E

SIDE_M = 0.2  # the printed marker's side (gen3_lite reference)
_DETECTOR = cv2.aruco.ArucoDetector(
    cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), cv2.aruco.DetectorParameters()
)
_h = SIDE_M / 2
_CORNERS_A = np.array([[-_h, _h, 0], [_h, _h, 0], [_h, -_h, 0], [-_h, -_h, 0]], np.float64)


def estimate(frame, scene):
    gray = cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2GRAY)
    corners, ids, _ = _DETECTOR.detectMarkers(gray)
    if ids is None or 1 not in ids.ravel():
        return np.eye(4), False
    uv = np.asarray(corners[list(ids.ravel()).index(1)], np.float64).reshape(4, 2)
    K = np.asarray(scene.K, np.float64)
    ok, rvec, tvec = cv2.solvePnP(_CORNERS_A, uv, K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        return np.eye(4), False
    T_C_A = np.eye(4)
    T_C_A[:3, :3] = cv2.Rodrigues(rvec)[0]
    T_C_A[:3, 3] = tvec.ravel()
    return T_C_A @ T_A_E(scene), True


# How to render for it: the plate must be drawn; no depth image is needed.
estimate.needs_marker = True
estimate.needs_depth = False
