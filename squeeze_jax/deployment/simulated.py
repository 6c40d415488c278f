"""A simulated cell standing in for the real one in ``deploy``: the scene's IK for
``move_to``, MuJoCo's renderer for ``capture``, faults injected on chosen calls."""

from __future__ import annotations

import hashlib
import io
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import io as sio
from squeeze_jax.deployment.errors import MoveRefused

__all__ = ["SimulatedCell"]


class SimulatedCell:
    """A simulated cell standing in for the real one: ``move_to`` and ``capture``.

    ``move_to`` solves the scene's IK from the current joints (warm start) and refuses
    (``MoveRefused``) a pose it cannot reach or whose configuration is invalid (limits,
    collision, out of view); it returns the forward kinematics of the joints reached.
    ``capture`` renders the scene camera with MuJoCo (``perception.render.Renderer``) and the
    paper's image noise, seeded by the commanded pose (a static scene: the same pose gives
    the same frame, as a resumed session needs).

    ``faults`` injects failures on chosen calls (0-based, counted per method):
    ``{"refuse": {i}, "fail": {i}, "none": {i}}`` for ``move_to`` (a refusal, a controller
    error, a return of None) and ``{"timeout": {i}, "hang": {i}, "blank": {i}}`` for
    ``capture`` (a ``TimeoutError``, a call that blocks ``hang_s`` seconds, a black frame).
    ``T_C_R`` is the true calibration, for checking a result.

    ``joints_file``: where the arm's joints persist (``.npy``, written atomically after
    every move and read by a new ``SimulatedCell``), as a real arm stays where it is when
    the process that drives it dies. Without it a new cell starts at home, and a resumed
    session's IK starts from there (``docs/deploy.md``: what that changes).
    """

    def __init__(
        self,
        scene,
        *,
        faults: dict | None = None,
        hang_s: float = 1.0,
        ik_iters: int = 30,
        joints_file=None,
    ):
        from squeeze_jax.perception.render import Renderer
        from squeeze_jax.robot import kinematics, validity

        self.scene = scene
        self.faults = {k: set(v) for k, v in (faults or {}).items()}
        unknown = set(self.faults) - {"refuse", "fail", "none", "timeout", "hang", "blank"}
        if unknown:
            raise ValueError(f"faults: unknown kinds {sorted(unknown)}")
        self.hang_s = float(hang_s)
        self.q = np.asarray(scene.q_home)
        self.joints_file = None if joints_file is None else Path(joints_file)
        if self.joints_file is not None and self.joints_file.exists():
            q = np.load(self.joints_file, allow_pickle=False)
            if q.shape != self.q.shape or not np.all(np.isfinite(q)):
                raise ValueError(
                    f"joints_file: {self.joints_file} holds {q.shape} joints, "
                    f"the scene has {self.q.shape}"
                )
            self.q = q.astype(self.q.dtype)
        self.moves = 0
        self.captures = 0
        self._seed = 0
        self.T_C_R = np.asarray(scene.T_C_R, np.float64)
        # built by the first capture in each thread that captures (an OpenGL context
        # belongs to its thread)
        self._renderer, self._thread = None, None
        self._Renderer = Renderer
        self.injected: list[tuple[str, int]] = []  # (kind, call) of every fault injected

        def reach(q, T):
            res = kinematics.ik_unchecked(scene, q, T, ik_iters)
            ok = res.ok & validity.validity_unchecked(scene, res.q, 0.0, 10.0).valid
            return res.q, ok, kinematics.fk_unchecked(scene, res.q)

        self._reach = jax.jit(reach)

    def move_to(self, T_R_E):
        i = self.moves
        self.moves += 1
        f = self.faults
        for kind in ("refuse", "fail", "none"):
            if i in f.get(kind, ()):
                self.injected.append((kind, i))
        if i in f.get("refuse", ()):
            raise MoveRefused("injected: the controller refused the move")
        if i in f.get("fail", ()):
            raise RuntimeError("injected: the controller lost the connection")
        if i in f.get("none", ()):
            return None
        dtype = self.scene.q_low.dtype
        q, ok, T = self._reach(jnp.asarray(self.q, dtype), jnp.asarray(T_R_E, dtype))
        if not bool(ok):
            raise MoveRefused("unreachable: IK did not converge or the pose is invalid")
        self.q = np.asarray(q)
        if self.joints_file is not None:
            buf = io.BytesIO()
            np.save(buf, self.q, allow_pickle=False)
            sio.write_bytes(self.joints_file, buf.getvalue())
        digest = hashlib.sha256(np.round(np.asarray(T_R_E, np.float64), 9).tobytes()).digest()
        self._seed = int.from_bytes(digest[:8], "little")
        return np.asarray(T, np.float64)

    def capture(self):
        i = self.captures
        self.captures += 1
        f = self.faults
        for kind in ("timeout", "hang", "blank"):
            if i in f.get(kind, ()):
                self.injected.append((kind, i))
        if i in f.get("timeout", ()):
            raise TimeoutError("injected: the camera timed out")
        if i in f.get("hang", ()):
            time.sleep(self.hang_s)
        if self._renderer is None or self._thread != threading.get_ident():
            self._renderer = self._Renderer(self.scene, marker=True)
            self._thread = threading.get_ident()
        frame = self._renderer.render(self.q, self._seed, depth=False)
        if i in f.get("blank", ()):
            return np.zeros_like(frame.rgb)
        return frame.rgb

    def close(self):
        if self._renderer is not None:
            try:
                self._renderer.close()
            except Exception:  # noqa: BLE001 - its context lives in another thread
                pass
            self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
