"""ROS bags in, without ROS: a bag's images and TF read as a calibration recording.

``reader`` opens ROS 1 and ROS 2 (sqlite3, MCAP) bags with the ``rosbags`` library;
``tf`` chains and interpolates the TF tree and refuses stale transforms; ``motion`` finds
where the arm was still; ``images`` decodes image messages; ``importer.from_bag`` puts
them together into a ``Manifest`` whose every left-out image has its reason.
"""

from squeeze_jax.recorded.bag.images import ENCODINGS, ImageEncodingError
from squeeze_jax.recorded.bag.importer import BLUR_RATIO, MAX_AGE_S, BagManifest, from_bag
from squeeze_jax.recorded.bag.motion import MAX_ANGULAR_SPEED, MAX_SPEED, WINDOW_S
from squeeze_jax.recorded.bag.reader import Bag, BagError
from squeeze_jax.recorded.bag.tf import TFError, TFTree

__all__ = [
    "BLUR_RATIO",
    "ENCODINGS",
    "MAX_AGE_S",
    "MAX_ANGULAR_SPEED",
    "MAX_SPEED",
    "WINDOW_S",
    "Bag",
    "BagError",
    "BagManifest",
    "ImageEncodingError",
    "TFError",
    "TFTree",
    "from_bag",
]
