"""Find a calibration target in an image and its pose in the camera (OpenCV).

``detect(image, target, K, dist)`` returns a ``Detection``: ``T_C_M`` (the target frame M
in the camera, OpenCV's board frame), the image points used, the PnP reprojection rms,
and ``ok`` with a ``reason`` when the target is not found. An image path that cannot be
read (missing, a folder or a FIFO, empty, truncated, not an image) or an OpenCV error is a
detection that failed with its reason, never an exception: one bad file is one sample not
used. ``read_image`` reads one file that way. Targets (``Manifest.target``):

* ``aruco``: one marker of a ``cv2.aruco`` dictionary (ArUco and AprilTag families) by
  id, side ``size_m``; sub-pixel corners, ``SOLVEPNP_IPPE_SQUARE``; M at the marker's centre.
* ``charuco``: ``cv2.aruco.CharucoBoard((cols, rows), square_m, marker_m, dictionary)``;
  ``CharucoDetector`` finds the chessboard corners between the markers, then
  ``solvePnP`` (iterative, from IPPE) on at least 6 of them; M at the board's corner.
* ``chessboard``: ``findChessboardCorners`` with ``inner_corners: [cols, rows]`` and
  ``cornerSubPix``; M at the first inner corner.
"""

from __future__ import annotations

import dataclasses
import stat
from pathlib import Path

import cv2
import numpy as np

__all__ = ["Detection", "detect", "read_gray", "read_image"]

MIN_CHARUCO_CORNERS = 6
MAX_IMAGE_BYTES = 1 << 30  # an image file larger than 1 GiB is not a calibration image


@dataclasses.dataclass(frozen=True)
class Detection:
    T_C_M: np.ndarray  # (4, 4); identity if not ok
    ok: bool
    image_points: np.ndarray  # (N, 2) pixels
    object_points: np.ndarray  # (N, 3) metres, in M
    rms_px: float
    reason: str = ""


def read_image(path) -> tuple[np.ndarray | None, str]:
    """``(gray uint8 image, "")``, or ``(None, why)`` for a file that is missing, not a
    regular file (a folder; a FIFO, which would block a reader), empty, larger than
    ``MAX_IMAGE_BYTES``, or not an image OpenCV decodes (truncated, random bytes)."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as e:
        return None, f"cannot read {p} ({e.strerror or e})"
    if not stat.S_ISREG(st.st_mode):
        what = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
        return None, f"{p} is {what}, not an image"
    if st.st_size == 0:
        return None, f"{p} is empty"
    if st.st_size > MAX_IMAGE_BYTES:
        return None, f"{p} is {st.st_size} bytes, larger than {MAX_IMAGE_BYTES}"
    try:
        data = np.frombuffer(p.read_bytes(), np.uint8)
        img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    except (OSError, cv2.error) as e:
        return None, f"cannot decode {p} ({' '.join(str(e).split())[:120]})"
    if img is None:
        return None, f"{p} is not an image OpenCV can decode (truncated or another format?)"
    return img, ""


def read_gray(path) -> np.ndarray:
    """The image at ``path`` in grey levels; ``ValueError`` with the reason if unreadable."""
    img, why = read_image(path)
    if img is None:
        raise ValueError(f"image: {why}")
    return img


def _dictionary(name: str):
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _pnp(obj, img, K, dist, flag) -> tuple[np.ndarray, float]:
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=flag)
    if not ok:
        return np.eye(4), float("nan")
    if flag != cv2.SOLVEPNP_ITERATIVE:  # polish the closed form on the same points
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, -1))))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T, rms


def _fail(reason: str) -> Detection:
    return Detection(np.eye(4), False, np.zeros((0, 2)), np.zeros((0, 3)), float("nan"), reason)


def charuco_board(target: dict):
    cols, rows = (int(v) for v in target["squares"])
    return cv2.aruco.CharucoBoard(
        (cols, rows),
        float(target["square_m"]),
        float(target["marker_m"]),
        _dictionary(target["dictionary"]),
    )


def detect(image, target: dict, K, dist=None, *, max_rms_px: float = 3.0) -> Detection:
    """The target's pose in the camera from one image (a path or a uint8 array); a path
    that cannot be read, or an OpenCV error, gives a failed detection with the reason."""
    if isinstance(image, str | Path):
        img, why = read_image(image)
        if img is None:
            return _fail(why)
    else:
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim not in (2, 3):
            raise ValueError(
                f"image: a uint8 (H, W) or (H, W, 3) array, got {img.dtype} {img.shape}"
            )
    try:
        return _detect(img, target, K, dist, max_rms_px)
    except cv2.error as e:
        return _fail(f"OpenCV: {' '.join(str(e).split())[:160]}")


def _detect(img, target, K, dist, max_rms_px) -> Detection:
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    K = np.asarray(K, np.float64)
    dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64)
    kind = target["type"]
    if kind == "charuco":
        board = charuco_board(target)
        cc, ci, _, mi = cv2.aruco.CharucoDetector(board).detectBoard(img)
        n = 0 if ci is None else len(ci)
        if n < MIN_CHARUCO_CORNERS:
            return _fail(
                f"{n} ChArUco corners found ({0 if mi is None else len(mi)} markers); "
                f"need {MIN_CHARUCO_CORNERS}"
            )
        obj, pts = board.matchImagePoints(cc, ci)
        obj, pts = obj.reshape(-1, 3).astype(np.float64), pts.reshape(-1, 2).astype(np.float64)
        T, rms = _pnp(obj, pts, K, dist, cv2.SOLVEPNP_IPPE)
    elif kind == "aruco":
        d = cv2.aruco.ArucoDetector(_dictionary(target["dictionary"]))
        params = d.getDetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        d.setDetectorParameters(params)
        corners, ids, _ = d.detectMarkers(img)
        found = [] if ids is None else ids.ravel().tolist()
        if int(target["id"]) not in found:
            return _fail(f"marker id {target['id']} not found (found {found or 'none'})")
        pts = corners[found.index(int(target["id"]))].reshape(4, 2).astype(np.float64)
        h = float(target["size_m"]) / 2
        obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
        T, rms = _pnp(obj, pts, K, dist, cv2.SOLVEPNP_IPPE_SQUARE)
    elif kind == "chessboard":
        cols, rows = (int(v) for v in target["inner_corners"])
        ok, c = cv2.findChessboardCorners(img, (cols, rows))
        if not ok:
            return _fail(f"no {cols}x{rows} chessboard found")
        c = cv2.cornerSubPix(
            img, c, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
        )
        s = float(target["square_m"])
        obj = np.array([[i * s, j * s, 0] for j in range(rows) for i in range(cols)], np.float64)
        pts = c.reshape(-1, 2).astype(np.float64)
        T, rms = _pnp(obj, pts, K, dist, cv2.SOLVEPNP_IPPE)
    else:
        raise ValueError(f"target.type: {kind!r}")
    if not np.isfinite(rms):
        return _fail("PnP failed")
    if rms > max_rms_px:
        return Detection(T, False, pts, obj, rms, f"PnP rms {rms:.2f} px > {max_rms_px}")
    return Detection(T, True, pts, obj, rms)
