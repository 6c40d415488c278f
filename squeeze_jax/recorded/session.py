"""A live tuning session's folder (``sj.deploy(..., session=DIR)``) read as a manifest.

``from_session(DIR)`` turns the session the live loop recorded into the recording
``calibrate.py`` calibrates (detection, every solver, the pixel refinement):

* **one sample per episode that ended** ``stop`` (the policy stopped) or ``truncated``
  (``max_steps`` actions): its tuned pose, i.e. the episode's last ``start`` / ``move``
  record of ``steps.jsonl``, the pose the loop's own calibration uses. The sample's robot
  pose is that record's ``T_R_E`` (the pose ``move_to`` reported having reached, not the
  commanded one) and its image the frame the record names (captured there; the loop
  writes the frame before the line that names it, so a tuned pose always has one). If
  that file is gone from ``frames/`` (deleted, a partial copy), the episode's latest
  earlier step whose frame is on disk is used instead (that pose was reached and seen
  too), and ``notes`` says so. The sample is named after its frame (``e003_n07``:
  episode 3, step 7).
* **left out, with the reason** (``SessionManifest.left_out``, ``[{"episode", "reason"}]``):
  episodes that ended ``aborted`` (the arm was lost; ``sj.deploy``'s own calibration keeps
  their last pose, this reader does not trust it) or ``start_failed``, episodes not
  finished (the session was interrupted: resume it with ``sj.deploy`` on the folder) or
  not run, and episodes with no frame on disk that the recorded pipeline reads (a frame
  saved as ``.npy``, a float / uint16 / RGBA camera, is not one).
* the setup is ``eye_to_hand``: the live loop's camera is fixed and its target rides on
  the tool.
* the intrinsics, the image size and the target come from the **cell** (the ``Scene``):
  ``session.json`` does not store them, only ``scene_sha256``, the hash of everything the
  scene holds. ``cell`` names it: a cell file (``cells/ur5e.yaml``, or a shipped cell's
  name), a ``Scene``, or None for the shipped Gen3 Lite scene (``sj.load_scene()``), the
  scene of a policy trained without a cell file. It is checked against ``scene_sha256``
  (under either kinematics backend, which changes no camera or target number), so the
  intrinsics of another cell are refused, not used. ``K`` is ``scene.K`` with no
  distortion (the scene's camera is a pinhole, as the live loop's estimators assume),
  ``resolution`` is ``scene.image_size``, and the target the ArUco marker the renderer
  draws and the detectors read (``perception.render``: DICT_4X4_50, id 1) with the side
  ``scene.marker_side`` (the Gen3 Lite cell's: 0.2 m).

A folder that is not such a session raises ``ManifestError`` naming what is missing or
wrong (no folder, no ``session.json`` / ``steps.jsonl``, a key of ``session.json``, a
record of another session). This module reads the files with ``json``, as a reader:
``recorded`` sits below ``deployment`` in the package's layers, so the session format's
two facts both sides need (``SESSION_VERSION``, ``scene_sha256``) live here and
``deployment.session`` imports them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path

import numpy as np

from squeeze_jax.core import io as sio
from squeeze_jax.core.schema import Fields, read_text
from squeeze_jax.recorded.manifest import Manifest, ManifestError, parse

__all__ = ["SESSION_VERSION", "SessionManifest", "from_session", "scene_sha256"]

log = logging.getLogger("squeeze_jax.recorded")

# The version of sj.deploy's session folder (``deployment.session`` writes it).
SESSION_VERSION = 2
_KEYS = ("version", "session_id", "scene_sha256", "starts")
_USED = ("stop", "truncated")  # episode ends whose tuned pose is a sample
_END = ("stop", "truncated", "aborted", "start_failed")
_SEEN = ("start", "move")  # the records that hold a reached pose and its frame


@dataclasses.dataclass(frozen=True)
class SessionManifest(Manifest):
    """A ``Manifest`` read from a session folder, with the episodes it left out
    (``[{"episode": e, "reason": why}]``) and ``notes`` (an episode whose tuned pose's
    frame was missing and which gives an earlier step instead)."""

    left_out: tuple = ()
    notes: tuple = ()


# --------------------------------------------------------------------------- the cell


def _array_sha(a) -> str:
    a = np.ascontiguousarray(np.asarray(a))
    return hashlib.sha256(f"{a.dtype.str}{a.shape}".encode() + a.tobytes()).hexdigest()


def scene_sha256(scene) -> str:
    """The hash ``session.json`` stores as ``scene_sha256`` (``deployment.session``): every
    field of the scene but the MuJoCo model, arrays by their dtype, shape and bytes, the
    static fields by ``repr``."""
    import jax

    h = hashlib.sha256()
    for f in dataclasses.fields(scene):
        if f.name == "mj_model":
            continue
        v = getattr(scene, f.name)
        h.update(f.name.encode())
        if isinstance(v, np.ndarray | jax.Array):
            h.update(_array_sha(v).encode())
        else:
            h.update(repr(v).encode())
    return h.hexdigest()


def _scene(cell):
    """The scene ``cell`` names (see the module docstring) and how to name it."""
    if cell is None:
        from squeeze_jax.robot.scene import load_scene

        return load_scene(), "the shipped Gen3 Lite scene (sj.load_scene())"
    if hasattr(cell, "K") and hasattr(cell, "image_size"):
        return cell, "the scene given"
    if hasattr(cell, "scene"):  # a robot.cell.Cell
        return cell.scene, "the cell given"
    from squeeze_jax.robot.cell import load_cell

    try:
        return load_cell(cell, check=False).scene, f"the cell {cell}"
    except (ValueError, OSError) as e:  # CellError is a ValueError
        raise ManifestError(f"cell: {e}") from None


def _check_scene(scene, what: str, want, where: str) -> None:
    from squeeze_jax.robot.kinematics import with_backend

    have = {scene_sha256(with_backend(scene, k)) for k in ("chain", "mjx")}
    if want not in have:
        raise ManifestError(
            f"{where}: scene_sha256: the session ran on another cell than {what} (its "
            "camera, intrinsics, target or arm differ), whose intrinsics would give a wrong "
            "calibration; name the cell it ran on: from_session(DIR, cell=FILE), "
            "calibrate.py --session DIR --cell FILE"
        )


def _target(scene) -> dict:
    import cv2

    from squeeze_jax.perception.render import ARUCO_DICT, ARUCO_ID

    name = next(
        n
        for n in sorted(dir(cv2.aruco))
        if n.startswith("DICT_") and getattr(cv2.aruco, n) == ARUCO_DICT
    )
    return {"type": "aruco", "dictionary": name, "id": ARUCO_ID, "size_m": float(scene.marker_side)}


# --------------------------------------------------------------------------- the records


def _identity(folder: Path) -> tuple[dict, Path]:
    path = folder / "session.json"
    if not path.is_file():
        have = sorted(p.name for p in folder.iterdir())[:8]
        raise ManifestError(
            f"{folder}: no session.json, so not a session folder of sj.deploy (it holds "
            f"session.json, steps.jsonl and frames/; this folder holds "
            f"{', '.join(have) or 'nothing'})"
        )
    try:
        doc = json.loads(read_text(path, error=ManifestError))
    except json.JSONDecodeError as e:
        raise ManifestError(f"{path}: not JSON ({e})") from None
    F = Fields(str(path), ManifestError)
    if not isinstance(doc, dict):
        raise ManifestError(
            f"{path}: a JSON object (a session's identity), got {type(doc).__name__}"
        )
    missing = [k for k in _KEYS if k not in doc]
    if missing:
        raise ManifestError(
            f"{path}: {', '.join(missing)}: missing (not the session.json of sj.deploy, or "
            "one written by an older version)"
        )
    if doc["version"] != SESSION_VERSION:
        raise ManifestError(
            f"{path}: version: {doc['version']!r}; this reader reads sj.deploy's session "
            f"folders of version {SESSION_VERSION}"
        )
    F.string("session_id", doc["session_id"], what="the session id")
    F.string("scene_sha256", doc["scene_sha256"], what="the scene's sha256")
    F.sequence("starts", doc["starts"], min_len=1, what="the start poses, one per episode")
    return doc, path


def _episodes(folder: Path, sid: str, n_eps: int) -> list[dict]:
    """Per episode: its end event (or None), the abort's reason, and its seen steps
    ``(n, T_R_E, frame, T_C_E_hat or None)`` in order."""
    steps = folder / "steps.jsonl"
    if not steps.is_file():
        raise ManifestError(
            f"{folder}: no steps.jsonl (the session's records): the session never started, "
            "or this is not a session folder"
        )
    try:
        lines, torn = sio.read_jsonl(steps)
    except sio.JsonlError as e:
        raise ManifestError(str(e)) from None
    if torn:
        log.warning("%s: leaving out a torn last line (%d bytes)", steps, len(torn))
    eps = [{"end": None, "reason": "", "seen": []} for _ in range(n_eps)]
    for i, r in lines:
        F = Fields(f"{steps}: line {i}", ManifestError)
        _require(F, r, _COMMON)
        if r["session"] != sid:
            raise F.fail(
                "session",
                f"{str(r['session'])[:20]!r} is another session's record (this one is {sid!r}, "
                "session.json's): a line copied from another session's folder?",
            )
        e = F.integer("episode", r["episode"], lo=0, hi=n_eps - 1)
        ev = F.string("event", r["event"], what="an event name")
        n = F.integer("n", r["n"], lo=0)
        if ev in _SEEN:
            _require(F, r, ("T_R_E", "frame"))
            T = F.numbers("T_R_E", r["T_R_E"], (4, 4), what="a 4x4 tool pose")
            R = T[:3, :3]
            if (
                np.abs(R.T @ R - np.eye(3)).max() > 1e-5
                or np.linalg.det(R) <= 0
                or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9
            ):
                raise F.fail("T_R_E", "not a rigid transform")
            frame = F.string("frame", r["frame"], what="a frame's file name")
            est = r.get("T_C_E_hat")
            if est is not None:
                est = F.numbers("T_C_E_hat", est, (4, 4), what="the loop's 4x4 estimate")
            eps[e]["seen"].append((n, T, frame, est))
        elif ev in _END:
            eps[e]["end"] = ev
            eps[e]["reason"] = str(r.get("reason", ""))
    return eps


_COMMON = ("session", "episode", "event", "n")


def _require(F: Fields, r: dict, keys) -> None:
    for k in keys:
        if k not in r:
            raise F.fail(k, f"missing (a record of sj.deploy holds {', '.join(keys)})")


def _frame(folder: Path, rel: str) -> str | None:
    """Why the frame ``rel`` cannot be a sample's image, or None if it can."""
    from squeeze_jax.core.schema import inside

    try:
        p = inside(folder, rel, str(folder), "frame", ManifestError)
    except ManifestError as e:
        return str(e)
    if p.suffix == ".npy":
        return (
            f"{rel} is an .npy array (a float, uint16 or RGBA camera's frame), not an image "
            "file the detection reads"
        )
    if not p.is_file():
        return f"{rel} is not on disk"
    return None


# --------------------------------------------------------------------------- the reader


def from_session(session, *, cell=None, estimates: str = "images") -> SessionManifest:
    """The recording of the live session in the folder ``session`` (``sj.deploy``'s
    ``session=``): one sample per finished episode at its tuned pose, the intrinsics and
    the ArUco target of ``cell`` (checked against the session's ``scene_sha256``); see the
    module docstring for what is taken, what is left out (``left_out``) and why.

    ``estimates="loop"``: each sample gives, instead of its frame, the live loop's own
    estimate there (``steps.jsonl``'s ``T_C_E_hat``, the tool frame as the loop's
    estimator saw it) as ``camera_target``: the inputs ``sj.deploy``'s calibration had, so
    a closed form on them (``calibrate_manifest``'s ``methods[m]["T_fixed"]``) is
    ``DeployResult.T_C_R``'s (inverted) where no episode aborted (``sj.deploy`` keeps an
    aborted episode's last pose; this reader leaves it out). AX=XB's second unknown is then
    the offset from the tool to the estimator's tool frame (the identity for an unbiased
    estimator), and no frame needs to be on disk."""
    if estimates not in ("images", "loop"):
        raise ValueError(f"estimates: 'images' or 'loop', got {estimates!r}")
    folder = Path(session)
    if not folder.is_dir():
        what = "a file, not a folder" if folder.exists() else "no such folder"
        raise ManifestError(f"{folder}: {what} (a session folder of sj.deploy)")
    doc, where = _identity(folder)
    scene, what = _scene(cell)
    _check_scene(scene, what, doc["scene_sha256"], str(where))
    eps = _episodes(folder, doc["session_id"], len(doc["starts"]))
    samples, left_out, notes = [], [], []
    for e, ep in enumerate(eps):
        end = ep["end"]
        why = None
        if end == "aborted":
            why = f"aborted ({ep['reason'] or 'the arm was lost'}): its last pose is not used"
        elif end == "start_failed":
            why = "start_failed: the start pose could not be reached or seen"
        elif end is None:
            why = (
                "not finished: the session stopped during it (resume it with sj.deploy on "
                "this folder)"
                if ep["seen"]
                else "not run (the session stopped before it)"
            )
        if why is None and estimates == "loop":
            if not ep["seen"] or ep["seen"][-1][3] is None:
                why = f"{end}, but its tuned pose has no estimate (T_C_E_hat) in steps.jsonl"
            else:
                _, T, rel, est = ep["seen"][-1]
                samples.append(
                    {
                        "robot": {"matrix": T.tolist()},
                        "camera_target": {"matrix": est.tolist()},
                        "name": Path(rel).stem,
                    }
                )
        elif why is None:
            tried = []
            for n, T, rel, _ in reversed(ep["seen"]):
                bad = _frame(folder, rel)
                if bad is None:
                    if tried:
                        notes.append(
                            f"episode {e}: the tuned pose's frame {tried[0]}; used step {n}'s "
                            f"frame {rel} and pose instead"
                        )
                    samples.append(
                        {"robot": {"matrix": T.tolist()}, "image": rel, "name": Path(rel).stem}
                    )
                    break
                tried.append(bad)
            else:
                more = f" (nor are the {len(tried) - 1} earlier steps' frames)" if tried[1:] else ""
                why = f"{end}, but no usable frame: {tried[0] if tried else 'no step seen'}{more}"
        if why is not None:
            left_out.append({"episode": e, "reason": why})
    for x in left_out:
        log.info("%s: episode %d left out: %s", folder, x["episode"], x["reason"])
    for x in notes:
        log.warning("%s: %s", folder, x)
    if not samples:
        reasons = "; ".join(f"episode {x['episode']}: {x['reason']}" for x in left_out)
        raise ManifestError(f"{folder}: no episode gives a sample ({reasons})")
    K = np.asarray(scene.K, np.float64)
    W, H = (int(v) for v in scene.image_size)
    if estimates == "loop":
        data = {"setup": "eye_to_hand", "samples": samples}
        m = parse(data, base_dir=folder, where=str(folder))
        fields = {f.name: getattr(m, f.name) for f in dataclasses.fields(Manifest)}
        return SessionManifest(**fields, left_out=tuple(left_out), notes=tuple(notes))
    data = {
        "setup": "eye_to_hand",
        "camera": {
            "fx": float(K[0, 0]),
            "fy": float(K[1, 1]),
            "cx": float(K[0, 2]),
            "cy": float(K[1, 2]),
            "resolution": [W, H],
        },
        "target": _target(scene),
        "samples": samples,
    }
    m = parse(data, base_dir=folder, where=str(folder))
    fields = {f.name: getattr(m, f.name) for f in dataclasses.fields(Manifest)}
    return SessionManifest(**fields, left_out=tuple(left_out), notes=tuple(notes))
