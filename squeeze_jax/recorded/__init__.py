"""Recorded hand-eye data: manifests, target detection, and the calibration of a real cell.

``manifest`` reads and checks a recording; ``targets`` finds ArUco markers, ChArUco
boards and chessboards with OpenCV; ``calibrate`` runs every AX=XB solver and ``refine``,
drops inconsistent samples, bootstraps intervals and recommends a solver. ``calibrate.py``
is the command line over them.
"""

from squeeze_jax.recorded.manifest import (
    Manifest,
    ManifestError,
    Sample,
    from_easy_handeye,
    from_folder,
    load_manifest,
)
from squeeze_jax.recorded.targets import Detection, detect

__all__ = [
    "Manifest",
    "ManifestError",
    "Sample",
    "from_folder",
    "from_easy_handeye",
    "load_manifest",
    "Detection",
    "detect",
]
