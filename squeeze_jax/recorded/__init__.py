"""Recorded hand-eye data: manifests, target detection, and the calibration of a real cell.

``manifest`` is the format of a recording, read and checked; ``readers`` reads one from
disk (a manifest file, an ``industrial_calibration`` folder, easy_handeye2's samples);
``bag`` reads a ROS 1 / ROS 2 bag (TF, images, camera_info) without ROS as one;
``session`` reads a live tuning session's folder (``sj.deploy(..., session=DIR)``) as one;
``targets`` finds ArUco markers, ChArUco boards and chessboards with OpenCV; ``measure``
turns a manifest into arrays (the target found in each image, the samples not used);
``screening`` drops duplicates and groups repeated poses; ``solve`` runs one solver and
``refine`` on a recording; ``calibrate`` runs every AX=XB solver and ``refine``, drops
inconsistent samples, bootstraps intervals and recommends a solver, then (by default)
``pixels`` refines the result on every detected corner's reprojection error, with the
covariance's intervals, a bootstrap over samples and leave-one-out errors; ``gate`` refuses a
calibration no correct model would give, naming the likely mistake; ``export`` writes the
calibration's files. ``calibrate.py`` (``squeeze_jax.cli.calibrate``) is the command line
over them.
"""

from squeeze_jax.recorded.bag import BagError, BagManifest, from_bag
from squeeze_jax.recorded.calibrate import (
    Calibration,
    CalibrationError,
    ImplausibleCalibration,
    calibrate_manifest,
    calibrate_recording,
)
from squeeze_jax.recorded.gate import Gate
from squeeze_jax.recorded.manifest import Manifest, ManifestError, Sample
from squeeze_jax.recorded.measure import Measurements, measure
from squeeze_jax.recorded.pixels import PixelRefinementError, refine_recording_pixels
from squeeze_jax.recorded.readers import from_easy_handeye, from_folder, load_manifest
from squeeze_jax.recorded.screening import rotation_spread
from squeeze_jax.recorded.session import SessionManifest, from_session
from squeeze_jax.recorded.solve import residuals
from squeeze_jax.recorded.targets import Detection, detect

__all__ = [
    "PixelRefinementError",
    "refine_recording_pixels",
    "Manifest",
    "ManifestError",
    "Sample",
    "BagError",
    "BagManifest",
    "from_bag",
    "from_folder",
    "from_easy_handeye",
    "from_session",
    "SessionManifest",
    "load_manifest",
    "Detection",
    "detect",
    "Measurements",
    "measure",
    "Calibration",
    "CalibrationError",
    "ImplausibleCalibration",
    "Gate",
    "calibrate_manifest",
    "calibrate_recording",
    "residuals",
    "rotation_spread",
]
