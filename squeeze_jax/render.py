"""``squeeze_jax.render``: the earlier home of the image pipeline, kept as an alias.

The code lives in ``squeeze_jax.perception`` (``render``: the renderer; ``aruco``: the
ArUco pipeline; ``rollout``: rendered episodes). Every name that was here still is.
"""

from squeeze_jax.perception.aruco import *  # noqa: F403
from squeeze_jax.perception.aruco import __all__ as _aruco_all
from squeeze_jax.perception.aruco import _pose_errors  # noqa: F401
from squeeze_jax.perception.render import *  # noqa: F403
from squeeze_jax.perception.render import __all__ as _render_all
from squeeze_jax.perception.render import _rng  # noqa: F401
from squeeze_jax.perception.rollout import rollout  # noqa: F401

__all__ = [*_render_all, *_aruco_all, "rollout"]
