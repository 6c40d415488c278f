"""Stand-ins for the renderer in tests of stub image estimators (no OpenGL needed)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.robot.kinematics import fk
from squeeze_jax.robot.scene import load_scene


class FakeFrame(NamedTuple):
    """A frame without pixels: the true pose T_C_E, the joints and the render seed."""

    rgb: None
    depth: None
    T_C_E: np.ndarray
    q: np.ndarray
    seed: int


class FakeRenderer:
    """``render`` returns the true pose instead of an image (for stub estimators)."""

    def __init__(self):
        scene = load_scene()
        self._fk = jax.jit(lambda q: scene.T_C_R @ fk(scene, q))

    def render(self, q, seed, color_sigma=0.0, depth_sigma_m=0.0, depth=True):
        T = np.asarray(self._fk(jnp.asarray(q, jnp.float32)), np.float64)
        return FakeFrame(None, None, T, np.asarray(q), int(seed))
