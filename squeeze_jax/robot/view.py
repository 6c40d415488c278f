"""The hash of what a scene's camera sees: ``view_sha256``.

It covers what the rendered image and a detector depend on: the kinematic chain, the tool
and marker frames, the camera's pose, intrinsics and resolution, the marker's side and the
MJCF's visible geometry (geom, body and material arrays of its MjModel). It leaves out what
no image shows (joint limits, home, collision capsules, the ADD points, the kinematics
backend), so ``cells/gen3_lite.yaml``, which compiles to exactly ``sj.load_scene()``, has the
shipped scene's hash. Two scenes with one hash give the same images at the same joints: a
distilled surrogate (``distill.cell``) and a keypoint dataset (``perception.dataset``) made
in one are valid in the other.
"""

from __future__ import annotations

import hashlib
import threading

import numpy as np

__all__ = ["MODEL_FIELDS", "VIEW_FIELDS", "view_sha256"]

# The Scene fields and MjModel arrays the hash covers (see the module docstring).
VIEW_FIELDS = (
    "T_parent",
    "joint_axis",
    "T_6_E",
    "T_6_M",
    "T_C_R",
    "K",
    "image_size",
    "marker_side",
    "joint_types",
)
MODEL_FIELDS = (
    "body_parentid",
    "body_pos",
    "body_quat",
    "geom_type",
    "geom_bodyid",
    "geom_group",
    "geom_size",
    "geom_pos",
    "geom_quat",
    "geom_rgba",
    "geom_matid",
    "geom_dataid",
    "mat_rgba",
    "mesh_vert",
)

_LOCK = threading.Lock()
_HASHES: dict[int, tuple[object, str]] = {}  # id(scene) -> (scene, hash); holds the scene
_HASHES_MAX = 16


def _array_bytes(v) -> bytes:
    a = np.asarray(v)
    if np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float32)  # a float64 scene hashes as the float32 one it rounds to
    elif np.issubdtype(a.dtype, np.integer) or a.dtype == bool:
        a = a.astype(np.int64)
    a = np.ascontiguousarray(a)
    return f"{a.dtype.str}{a.shape}".encode() + a.tobytes()


def view_sha256(scene) -> str:
    """The hash of what the camera sees in ``scene`` and what its detector reads
    (``VIEW_FIELDS`` of the scene, ``MODEL_FIELDS`` of its MjModel)."""
    with _LOCK:
        hit = _HASHES.get(id(scene))
        if hit is not None and hit[0] is scene:
            return hit[1]
    h = hashlib.sha256()
    for name in VIEW_FIELDS:
        v = getattr(scene, name)
        h.update(name.encode() + b"=")
        if isinstance(v, tuple | str | int | float):
            h.update(repr(tuple(v) if isinstance(v, tuple) else v).encode())
        else:
            h.update(_array_bytes(v))
    m = getattr(scene, "mj_model", None)
    if m is not None:
        for name in MODEL_FIELDS:
            h.update(name.encode() + b"=")
            h.update(_array_bytes(getattr(m, name)))
    out = h.hexdigest()
    with _LOCK:
        while len(_HASHES) >= _HASHES_MAX:
            _HASHES.pop(next(iter(_HASHES)))
        _HASHES[id(scene)] = (scene, out)
    return out
