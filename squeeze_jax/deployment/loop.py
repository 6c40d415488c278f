"""The live tuning loop: a trained policy moving a real (or simulated) arm, resumable.

``sj.deploy(policy, move_to=..., capture=..., starts=..., session=DIR)`` runs one episode per
start pose on the user's cell. The user supplies three things:

* ``move_to(T_R_E) -> T_R_E_reached``: command the tool pose (4x4, metres, base frame R) and
  return the pose the robot reports having reached. Raise (any exception, ``MoveRefused``
  for a planned refusal) or return None when the move is refused or fails. With
  ``move_to_timeout_s``, ``move_to`` runs on a worker thread of its own and a call that
  does not return in time is a failed move; no other move is sent while it still runs.
* ``capture() -> frame``: one camera frame of the scene's ``image_size`` (an RGB array, or
  ``perception.render.Frame`` with depth). Raise ``TimeoutError`` (or anything) when the
  camera fails. With ``capture_timeout_s``, ``capture`` runs on a worker thread of its own
  (the same one every time) and a call that does not return in time counts as a timeout.
* ``estimator``: an image estimator, a name in ``perception.IMAGE_ESTIMATORS`` (or one
  this process registered) or any ``estimate(frame, scene) -> (T_C_E_hat, valid)``.

At each step the policy sees the observation the environment would give (``Env.observe``:
the reached pose and the estimate, paper IV-B), proposes an action, and the commanded pose
of that action (``Env.target``) is sent to ``move_to``; the episode ends when the policy
stops or after ``max_steps`` actions, as in training. The tuned poses and their estimates
give the calibration: single-pose (paper Eq. 4, their chordal mean over episodes) or AX=XB
(``sj.hand_eye``) over the tuned poses of three or more episodes.

Faults never crash the loop; each is logged and handled the way the environment treats an
infeasible move:

=====================  ===================================================================
refused / failed move  the arm is sent back to the last recorded pose; the action counts
                       and nothing else changes (``env.step``'s infeasible move). A reached
                       pose more than ``reach_tol_m`` / ``reach_tol_rad`` from the commanded
                       one (millimetres, an inverted pose, the flange for the tool) fails too
camera error, timeout  the frame is captured again, up to ``capture_retries`` times
invalid estimate       the same (an estimate the camera cannot have seen, behind it, far
                       outside its image or beyond ``MAX_RANGE_M``, is invalid); if still
                       invalid, the move is undone as a refused one
lost arm               if the arm cannot be sent back, the episode ends ("aborted") and
                       its last recorded pose is its result
=====================  ===================================================================

Two mistakes stop the session instead (``ValueError``, ``ArmBusy``; what is recorded stays
and the session resumes): a frame that is not of the scene's ``image_size`` (the
intrinsics are another camera's), and a move that timed out and is still running when the
next one must be sent (the arm's pose is unknown; a robot must not get a second motion).

The session folder holds ``session.json`` (its identity: the policy's weights and config,
the estimator, the scene, the seed and the starts, hashed into a session id),
``steps.jsonl`` (one line per event, stamped with the session id, appended and fsynced as
it happens), ``frames/`` (each accepted frame as the estimator saw it, written atomically
before the line that names it: PNG for uint8 RGB or grey, ``.npy`` otherwise) and
``result.json`` (atomically, at the end). Calling ``deploy`` again on the same folder
resumes: a session of another identity is refused (``SessionError``, naming what
differs), the records are checked (each an object of this session, with its event's
fields, in the order the loop writes them) and read back, not redone, and the run
continues from the last one. A line torn by a kill is moved to ``steps.jsonl.torn``.
The policy's sampling keys are derived from (episode, step), so a resumed session takes
the decisions an uninterrupted one takes from the same records (``docs/deploy.md``: what
that promises on a real arm and on the simulated one). ``result.json``'s ``valid`` is
False, with ``problems`` saying why, when the calibration is not plausible (no tuned
pose, the solver's flag, the camera beyond ``MAX_RANGE_M``, a tuned pose's own
calibration or AX=XB's tool offset beyond ``RESIDUAL_TOL_M`` / ``RESIDUAL_TOL_RAD``).

``SimulatedCell`` stands in for the real cell (the scene's kinematics and IK, MuJoCo's
renderer) with faults injected on chosen calls; ``sample_starts`` draws start poses from
the policy's episode box.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
import math
import numbers
import os
import queue
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core.schema import Fields, SchemaError, read_text
from squeeze_jax.rl.env import NUM_ACTIONS, STOP, EnvState, continuous_rpy, make_env
from squeeze_jax.rl.training import atomic_write_bytes

__all__ = [
    "ArmBusy",
    "DeployResult",
    "MoveRefused",
    "SessionError",
    "SimulatedCell",
    "deploy",
    "read_session",
    "sample_starts",
]

log = logging.getLogger(__name__)

SESSION_VERSION = 2
# Events that end an episode.
_END = ("stop", "truncated", "aborted", "start_failed")
# A reached pose further than this from the commanded one is a failed move (defaults of
# ``deploy``): a real arm reaches within a millimetre, the simulated cell within 0.1 mm;
# a pose in millimetres, inverted, or of the flange instead of the tool is far beyond.
REACH_TOL_M = 0.02
REACH_TOL_RAD = math.radians(2.0)
# A camera or a tool further than this from the base (or the camera from the tool) is a
# unit or frame mistake, not a cell.
MAX_RANGE_M = 10.0
# The plausibility gate on the result: every tuned pose's own calibration (Eq. 4 with the
# solved tool-to-target offset) must agree with the result within these; an estimator's
# error is a few centimetres at most, a mistake (inverted poses, another camera's
# intrinsics, the wrong cell) tens of centimetres to metres.
RESIDUAL_TOL_M = 0.25
RESIDUAL_TOL_RAD = math.radians(15.0)
_CAUSES = (
    "the usual causes: poses given inverted (T_E_R for T_R_E, T_E_C for T_C_E), a quaternion "
    "read in the wrong order (xyzw vs wxyz), intrinsics K for another resolution, or a scene "
    "(cell) that is not this cell's camera and tool"
)


class MoveRefused(RuntimeError):
    """``move_to`` refuses a pose (unreachable, unsafe): the arm did not move."""


class ArmBusy(RuntimeError):
    """A ``move_to`` that timed out is still running when the next move must be sent: the
    session stops (the arm's pose is unknown, and a robot must not get a second motion
    while one runs). What was recorded stays; ``deploy`` resumes it."""


class SessionError(SchemaError):
    """A session folder that cannot be resumed with these arguments, or whose files are
    not this session's (a ``ValueError``; the message starts with the file)."""


@dataclasses.dataclass(frozen=True)
class DeployResult:
    """What a session produced (also written to ``<session>/result.json``).

    ``episodes``: per episode, ``status`` ("stop", "truncated", "aborted", "start_failed"),
    ``n`` actions taken, ``faults`` handled, the start and tuned poses. ``T_R_E`` / ``T_C_E``
    (K, 4, 4): the tuned poses and their estimates, of the K episodes that have one.
    ``T_C_R``: the calibration by ``method`` ("single": chordal mean of the single-pose
    calibrations, Eq. 4; or an AX=XB solver). ``valid`` False if it could not be computed
    or is not plausible; ``problems`` says why (the camera further than ``MAX_RANGE_M``
    from the base, a tuned pose whose own calibration disagrees with the result by more
    than ``RESIDUAL_TOL_M`` / ``RESIDUAL_TOL_RAD``, ...). ``T_C_R_initial``: the same
    calibration from the start poses' estimates, for comparison. ``session_id``: the id
    stamped on every record.
    """

    session: Path
    episodes: list
    T_R_E: np.ndarray
    T_C_E: np.ndarray
    T_C_R: np.ndarray
    T_C_R_initial: np.ndarray
    method: str
    valid: bool
    problems: tuple = ()
    session_id: str = ""


# --------------------------------------------------------------------------- identity


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _array_sha(a) -> str:
    a = np.ascontiguousarray(np.asarray(a))
    return _sha(f"{a.dtype.str}{a.shape}".encode() + a.tobytes())


def _describe(x, depth: int = 0):
    """A JSON-able description of ``x`` that is the same in every process: scalars as
    they are, arrays by their hash, dataclasses by their class and public fields,
    callables by their qualified name (never by ``repr``, which holds memory addresses)."""
    if depth > 8:
        return type(x).__qualname__
    if x is None or isinstance(x, bool | str):
        return x
    if isinstance(x, numbers.Integral):
        return int(x)
    if isinstance(x, numbers.Real):
        return float(x)
    if isinstance(x, np.ndarray | jax.Array | np.generic):
        return "sha256:" + _array_sha(x)
    if isinstance(x, list | tuple):
        return [_describe(v, depth + 1) for v in x]
    if isinstance(x, dict):
        return {str(k): _describe(x[k], depth + 1) for k in sorted(x, key=str)}
    cls = type(x)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        d = {"class": f"{cls.__module__}.{cls.__qualname__}"}
        for f in dataclasses.fields(x):
            if not f.name.startswith("_"):
                d[f.name] = _describe(getattr(x, f.name), depth + 1)
        return d
    if callable(x):
        fn = getattr(x, "__func__", x)  # a bound method: its function
        mod = getattr(fn, "__module__", None) or cls.__module__
        name = getattr(fn, "__qualname__", None) or cls.__qualname__
        return f"{mod}:{name}"
    return f"{cls.__module__}.{cls.__qualname__}"


def _scene_sha(scene) -> str:
    """The hash of everything the scene holds (arrays and static fields; not the MuJoCo
    model object, whose effect is in the arrays)."""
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


def _identity(policy, est_name: str, est, scene, S, spec: dict) -> dict:
    """What makes a session the session it is (``session.json``, less ``session_id``).

    The policy by the sha256 of its weights (``flax.serialization.to_bytes``) and of its
    config (the cell's path left out: the cell is the scene's hash), the estimator by its
    name and the hash of its description (class and parameters, the weights' hash for a
    network; a plain callable by its qualified name), the scene (the cell: kinematics,
    camera, intrinsics, image size), the start poses ``S`` and ``spec`` (the seed and what
    decides which moves count). Two sessions of one identity take the same steps.
    """
    from flax import serialization

    from squeeze_jax.rl.training import config_to_dict

    cfg = config_to_dict(policy.config)
    cfg["env"]["cell"] = None
    return {
        "version": SESSION_VERSION,
        "policy_weights_sha256": _sha(serialization.to_bytes(policy.params)),
        "policy_config_sha256": _sha(json.dumps(cfg, sort_keys=True).encode()),
        "estimator": est_name,
        "estimator_sha256": _sha(json.dumps(_describe(est), sort_keys=True).encode()),
        "scene_sha256": _scene_sha(scene),
        "estimator_trained": str(policy.config.env.estimator),
        "max_steps": int(policy.config.env.max_steps),
        **spec,
        "starts": [_mat(T) for T in S],
    }


def _session_id(identity: dict) -> str:
    return _sha(json.dumps(identity, sort_keys=True).encode())[:16]


def _open_session(session: Path, identity: dict) -> str:
    """Create ``session.json``, or check the one there against ``identity``: its id."""
    sid = _session_id(identity)
    path = session / "session.json"
    if not path.exists():
        doc = {**identity, "session_id": sid}
        atomic_write_bytes(path, json.dumps(doc, indent=1).encode())
        return sid
    try:
        old = json.loads(read_text(path, error=SessionError))
    except json.JSONDecodeError as e:
        raise SessionError(
            f"{path}: not JSON ({e}); the file is damaged: start a new session folder"
        ) from None
    if not isinstance(old, dict):
        raise SessionError(f"{path}: a JSON object, got {type(old).__name__}")
    if old.get("version") != SESSION_VERSION or "session_id" not in old:
        raise SessionError(
            f"{path}: written by an older version of sj.deploy (version "
            f"{old.get('version')!r}, no session id); it cannot be resumed: start a new "
            "session folder"
        )
    diff = [k for k in identity if old.get(k) != identity[k]]
    if diff:
        raise SessionError(
            f"{path}: this session was started with another {', '.join(diff)}; resume it "
            "with the same policy, estimator, scene, seed and starts, or use a new folder"
        )
    if old["session_id"] != sid:
        raise SessionError(f"{path}: session_id {old['session_id']!r} is not its contents' {sid}")
    return sid


# --------------------------------------------------------------------------- session files


def _append(path: Path, record: dict) -> None:
    """Append one JSON line and make it durable before returning."""
    line = (json.dumps(record, allow_nan=True) + "\n").encode()
    with open(path, "ab") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def _lines(path: Path) -> tuple[list[tuple[int, dict]], bytes]:
    """``(line number, record)`` of every complete line, and the torn tail (bytes after the
    last newline: a line a kill cut short). A line that is not a JSON object raises."""
    if not path.exists():
        return [], b""
    raw = path.read_bytes()
    end = raw.rfind(b"\n") + 1
    out = []
    for i, line in enumerate(raw[:end].split(b"\n")[:-1]):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise SessionError(f"{path}: line {i + 1}: not JSON ({e})") from None
        if not isinstance(r, dict):
            raise SessionError(f"{path}: line {i + 1}: a JSON object, got {_short(r)}")
        out.append((i + 1, r))
    return out, raw[end:]


def read_session(session) -> list[dict]:
    """The records of ``<session>/steps.jsonl`` (a reader: nothing is changed). A last
    line without its newline (torn by a kill mid-write) is left out; a line that is not
    a JSON object raises ``SessionError`` naming the file and line."""
    path = Path(session) / "steps.jsonl"
    recs, torn = _lines(path)
    if torn:
        log.warning("%s: leaving out a torn last line (%d bytes)", path, len(torn))
    return [r for _, r in recs]


def _set_aside_torn(path: Path, torn: bytes) -> None:
    """Move a torn last line from ``steps.jsonl`` to ``steps.jsonl.torn`` (appended), so
    that the next record starts a line of its own and no byte is lost."""
    log.warning("%s: moving a torn last line (%d bytes) to %s.torn", path, len(torn), path.name)
    _append_bytes(path.with_name(path.name + ".torn"), torn + b"\n")
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size - len(torn))
        f.flush()
        os.fsync(f.fileno())


def _append_bytes(path: Path, data: bytes) -> None:
    with open(path, "ab") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _short(v, n: int = 60) -> str:
    s = repr(v)
    return s if len(s) <= n else s[: n - 3] + "..."


def _frame_array(frame) -> np.ndarray | None:
    """The frame's image as an array: (H, W) or (H, W, C) numbers; None if it is not one."""
    try:
        a = np.asarray(getattr(frame, "rgb", frame))
    except Exception:  # noqa: BLE001 - whatever capture returned, it is not an image
        return None
    if a.ndim not in (2, 3) or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        return None
    if a.ndim == 3 and a.shape[2] not in (1, 3, 4):
        return None
    return a


def _save_frame(session: Path, name: str, frame) -> str:
    """Write the frame as the estimator saw it, losslessly and atomically; its path.

    A uint8 RGB (H, W, 3) or grey (H, W) image is a PNG (lossless); any other image (float,
    uint16, RGBA) an ``.npy`` of the array as it is. A depth image (``frame.depth``) is
    ``NAME_depth.npy`` in its own dtype."""
    import cv2

    rgb = np.asarray(getattr(frame, "rgb", frame))
    if rgb.dtype == np.uint8 and (rgb.ndim == 2 or (rgb.ndim == 3 and rgb.shape[2] == 3)):
        ok, png = cv2.imencode(".png", rgb[..., ::-1] if rgb.ndim == 3 else rgb)
        if not ok:
            raise ValueError("frame: could not be encoded as PNG")
        rel = f"frames/{name}.png"
        atomic_write_bytes(session / rel, png.tobytes())
    else:
        rel = f"frames/{name}.npy"
        buf = io.BytesIO()
        np.save(buf, rgb, allow_pickle=False)
        atomic_write_bytes(session / rel, buf.getvalue())
    depth = getattr(frame, "depth", None)
    if depth is not None:
        buf = io.BytesIO()
        np.save(buf, np.asarray(depth), allow_pickle=False)
        atomic_write_bytes(session / f"frames/{name}_depth.npy", buf.getvalue())
    return rel


def _mat(T) -> list:
    return np.asarray(T, np.float64).tolist()


# --------------------------------------------------------------------------- calls that fail


class _Worker:
    """Calls ``fn`` on one worker thread of its own, with a timeout.

    One thread for the whole session, because camera drivers, robot connections and OpenGL
    contexts belong to the thread that opened them; a daemon thread, so a call that never
    returns cannot keep the process alive. A call that times out raises ``TimeoutError``
    and keeps the thread busy: the next call first waits (up to the timeout) for it to
    finish, so two calls never run at once, and raises ``busy(message)`` if it does not."""

    def __init__(self, fn, timeout_s, name: str, busy=TimeoutError):
        self.fn, self.timeout_s, self.name, self.busy = fn, timeout_s, name, busy
        self._jobs: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._busy: threading.Event | None = None

    def _work(self):
        while (job := self._jobs.get()) is not None:
            done, box, args = job
            try:
                box["value"] = self.fn(*args)
            except BaseException as e:  # noqa: BLE001 - re-raised on the caller's thread
                box["error"] = e
            done.set()

    def __call__(self, *args):
        if not self.timeout_s:
            return self.fn(*args)
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name=self.name, daemon=True)
            self._thread.start()
        if self._busy is not None:
            if not self._busy.wait(self.timeout_s):
                raise self.busy(
                    f"{self.name} is still busy with a call that timed out "
                    f"({self.timeout_s} s, then {self.timeout_s} s more)"
                )
            self._busy = None
        done, box = threading.Event(), {}
        self._jobs.put((done, box, args))
        if not done.wait(self.timeout_s):
            self._busy = done
            raise TimeoutError(f"{self.name}: no reply within {self.timeout_s} s")
        if "error" in box:
            raise box["error"]
        return box["value"]

    def close(self):
        if self._thread is not None:
            self._jobs.put(None)


def _rigid(T) -> np.ndarray | None:
    """``T`` as a float64 4x4 rigid transform, or None."""
    try:
        T = np.asarray(T, np.float64)
    except (TypeError, ValueError):
        return None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return None
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) <= 0:
        return None
    if np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
        return None
    return T


def _angle(R) -> float:
    """The rotation angle of ``R`` (3, 3), radians."""
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))


def _pose_gap(T_a, T_b) -> tuple[float, float]:
    """Distance (m) and rotation angle (rad) between two poses (4, 4)."""
    return (
        float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])),
        _angle(T_a[:3, :3].T @ T_b[:3, :3]),
    )


def _reach_problem(T_cmd, T, tol_m: float, tol_rad: float) -> str | None:
    """Why the reached pose ``T`` is not the commanded ``T_cmd`` (both T_R_E, 4x4, metres),
    with the likely mistake; None when they agree within ``tol_m`` and ``tol_rad``."""
    dt, dr = _pose_gap(T_cmd, T)
    if dt <= tol_m and dr <= tol_rad:
        return None
    msg = (
        f"the reached pose is {100 * dt:.1f} cm / {math.degrees(dr):.1f} deg from the "
        f"commanded one (tolerance {100 * tol_m:g} cm / {math.degrees(tol_rad):g} deg)"
    )
    ratio = np.linalg.norm(T[:3, 3]) / max(np.linalg.norm(T_cmd[:3, 3]), 1e-9)
    if 300 < ratio < 3000:
        return msg + ": millimetres? move_to must return the pose in metres"
    if _reach_problem(T_cmd, np.linalg.inv(T), tol_m, tol_rad) is None:
        return msg + ": inverted (T_E_R)? move_to must return T_R_E, the tool in the base"
    return msg + ": the flange's pose for the tool's, another base frame, or a lost arm?"


def _estimate_problem(T_C_E, K, W: int, H: int) -> str | None:
    """Why an estimate T_C_E (4, 4) cannot be of a tool the camera sees (intrinsics ``K``,
    a ``W`` x ``H`` image), or None: the tool within ``MAX_RANGE_M``, in front of the
    camera, its origin projecting within half an image of the frame (the tool frame's
    origin may lie off the target, but not far off the image that shows the target)."""
    t = T_C_E[:3, 3]
    dist = float(np.linalg.norm(t))
    if dist > MAX_RANGE_M:
        return f"the tool {dist:.1f} m from the camera: millimetres?"
    if t[2] <= 0.01:
        return (
            f"the tool {100 * t[2]:.1f} cm along the optical axis, not in front of the camera:"
            " an inverted pose (T_E_C for T_C_E)?"
        )
    u, v = (K @ t)[:2] / t[2]
    if not (-W / 2 <= u <= 1.5 * W and -H / 2 <= v <= 1.5 * H):
        return (
            f"the tool projects to ({u:.0f}, {v:.0f}) px, far outside the {W}x{H} image: "
            "an inverted pose, or intrinsics K for another resolution?"
        )
    return None


def _fault(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


# --------------------------------------------------------------------------- the loop


@dataclasses.dataclass
class _Episode:
    """The host-side state of one episode, rebuilt from its records on resume."""

    T_R_E: np.ndarray | None = None
    pose6_cmd: np.ndarray | None = None
    T_C_E: np.ndarray | None = None
    start_T_R_E: np.ndarray | None = None
    start_T_C_E: np.ndarray | None = None
    n: int = 0
    status: str | None = None
    faults: int = 0
    frame: str | None = None


# The fields of each event's record (besides session, episode, event, time, n).
_FIELDS = {
    "start": ("T_R_E", "pose6_cmd", "T_C_E_hat", "frame"),
    "move": ("action", "T_R_E_cmd", "T_R_E", "pose6_cmd", "T_C_E_hat", "frame"),
    "refused": ("action", "T_R_E_cmd"),
    "fault": ("what", "error"),
    "stop": ("action",),
    "truncated": (),
    "aborted": ("action", "reason"),
    "start_failed": (),
}
_COMMON = ("session", "episode", "event", "time", "n")


def _rigid_field(F: Fields, r: dict, field: str) -> np.ndarray:
    """Record ``r``'s ``field`` as a rigid transform (4, 4), or ``F``'s error."""
    T = _rigid(F.numbers(field, r[field], (4, 4)))
    if T is None:
        raise F.fail(field, "not a rigid transform")
    return T


def _replay(lines, S, sid: str, max_steps: int, tol: tuple, path: Path):
    """The episodes' state from the records ``lines`` ((line number, record) pairs) of
    the session ``sid`` with start poses ``S`` (K, 4, 4).

    Every record is checked as the loop writes it: an object of this session, with its
    event's fields and no other, of the episode in progress (episodes run one after the
    other), its step ``n`` following the last (a move or a refused move is step n + 1, a
    fault at n or n + 1), poses that are rigid transforms, a reached pose within the
    tolerance of the commanded one. Anything else raises ``SessionError`` naming the file
    and line: a line copied from another session, edited, or of another version."""
    eps = [_Episode() for _ in S]
    cur = 0  # the episode in progress: all before it have ended
    for i, r in lines:
        F = Fields(f"{path}: line {i}", SessionError)
        ev = F.string("event", r.get("event"), choices=tuple(_FIELDS), what="an event name")
        F.mapping("", r, required=_COMMON + _FIELDS[ev])
        if r["session"] != sid:
            raise F.fail(
                "session",
                f"{_short(r['session'])} is another session's record (this one is {sid!r})",
            )
        F.number("time", r["time"])
        e = F.integer("episode", r["episode"], lo=0, hi=len(S) - 1)
        n = F.integer("n", r["n"], lo=0, hi=max_steps)
        ep = eps[e]
        if e != cur:
            raise F.fail("episode", f"{e} where episode {cur} is the one in progress")
        started = ep.T_R_E is not None
        if ev == "fault":
            ok_n = (n == 0) if not started else n in (ep.n, ep.n + 1)
            F.string("what", r["what"])
        elif ev in ("start", "start_failed"):
            ok_n = n == 0 and not started
        elif not started:
            raise F.fail("event", f"{ev!r} before the episode's start")
        elif ev == "truncated":
            ok_n = n == ep.n == max_steps
        else:
            ok_n = n == ep.n + 1
        if not ok_n:
            raise F.fail("n", f"{n} does not follow step {ep.n} of episode {e} ({ev!r})")
        if "action" in _FIELDS[ev]:
            a = F.integer("action", r["action"], lo=0, hi=NUM_ACTIONS - 1)
            if (a == STOP) != (ev == "stop"):
                raise F.fail("action", f"{a} in a {ev!r} record")
        if ev in ("start", "move"):
            T = _rigid_field(F, r, "T_R_E")
            T_cmd = S[e] if ev == "start" else _rigid_field(F, r, "T_R_E_cmd")
            why = _reach_problem(T_cmd, T, *tol)
            if why is not None:
                raise F.fail("T_R_E", why)
            T_C_E = _rigid_field(F, r, "T_C_E_hat")
            p6 = F.numbers("pose6_cmd", r["pose6_cmd"], 6)
            ep.T_R_E, ep.pose6_cmd, ep.T_C_E = T, p6, T_C_E
            ep.frame = F.string("frame", r["frame"], what="a file name")
            if ev == "start":
                ep.start_T_R_E, ep.start_T_C_E = T, T_C_E
        if ev == "refused":
            _rigid_field(F, r, "T_R_E_cmd")
        if ev in ("move", "refused", "stop", "aborted"):
            ep.n = n
        if ev == "fault":
            ep.faults += 1
        if ev in _END:
            ep.status = ev
            cur = e + 1
    return eps


def _check_starts(starts) -> np.ndarray:
    try:
        S = np.asarray(starts, np.float64)
    except (TypeError, ValueError):
        raise ValueError("starts: a sequence of 4x4 tool poses T_R_E") from None
    if S.ndim == 2:
        S = S[None]
    if S.ndim != 3 or S.shape[1:] != (4, 4) or len(S) == 0:
        raise ValueError(f"starts: shape (K, 4, 4) of tool poses T_R_E, got {S.shape}")
    for i, T in enumerate(S):
        if _rigid(T) is None:
            raise ValueError(f"starts[{i}]: not a finite rigid transform")
        if np.linalg.norm(T[:3, 3]) > 5.0:
            raise ValueError(f"starts[{i}]: {np.linalg.norm(T[:3, 3]):.1f} from the base: metres?")
    return S


def _check_timeout(name: str, v) -> float | None:
    if v is None:
        return None
    if not isinstance(v, numbers.Real) or isinstance(v, bool) or not (0 < float(v) < math.inf):
        raise ValueError(f"{name}: a number of seconds > 0, or None, got {v!r}")
    return float(v)


def _check_tol(name: str, v, hi: float) -> float:
    if not isinstance(v, numbers.Real) or isinstance(v, bool) or not (0 < float(v) <= hi):
        raise ValueError(f"{name}: a number in (0, {hi:g}], got {v!r}")
    return float(v)


def deploy(
    policy,
    *,
    move_to: Callable,
    capture: Callable,
    starts: Sequence,
    session,
    estimator: Any = "marker",
    scene=None,
    seed: int = 0,
    deterministic: bool = True,
    calibration: str = "auto",
    method: str = "park",
    capture_timeout_s: float | None = 10.0,
    capture_retries: int = 2,
    move_to_timeout_s: float | None = 60.0,
    reach_tol_m: float = REACH_TOL_M,
    reach_tol_rad: float = REACH_TOL_RAD,
    progress: bool = True,
) -> DeployResult:
    """Run (or resume) a tuning session on a cell; see the module docstring.

    ``policy``: ``sj.load_policy(DIR)``. ``starts`` (K, 4, 4): one start pose per episode.
    ``session``: the folder (created; resumed if it holds a session of the same identity,
    ``session.json``). ``scene``: the cell's scene for the estimator (default: the
    policy's cell); frames must be of its ``image_size``. ``calibration``: "single",
    "axxb" (``method`` of ``sj.hand_eye``) or "auto" (AX=XB from three tuned poses on, else
    single). ``capture_timeout_s`` / ``move_to_timeout_s``: seconds (None: called on this
    thread, no timeout). ``reach_tol_m`` / ``reach_tol_rad``: how far (metres, radians) a
    reached pose may be from the commanded one before the move counts as failed.
    """
    from tqdm.auto import tqdm

    from squeeze_jax.calibration import handeye
    from squeeze_jax.perception.image_estimators import CallableEstimator, image_estimator

    if calibration not in ("auto", "single", "axxb"):
        raise ValueError(f"calibration: 'auto', 'single' or 'axxb', got {calibration!r}")
    if method not in handeye.HAND_EYE_METHODS:
        raise ValueError(f"method: one of {handeye.HAND_EYE_METHODS}, got {method!r}")
    for name, fn in (("move_to", move_to), ("capture", capture)):
        if not callable(fn):
            raise ValueError(f"{name}: a callable, got {type(fn).__name__}")
    if not (isinstance(capture_retries, int) and capture_retries >= 0):
        raise ValueError(f"capture_retries: an integer >= 0, got {capture_retries!r}")
    if not isinstance(seed, numbers.Integral) or isinstance(seed, bool):
        raise ValueError(f"seed: an integer, got {seed!r}")
    capture_timeout_s = _check_timeout("capture_timeout_s", capture_timeout_s)
    move_to_timeout_s = _check_timeout("move_to_timeout_s", move_to_timeout_s)
    tol = (
        _check_tol("reach_tol_m", reach_tol_m, 1.0),
        _check_tol("reach_tol_rad", reach_tol_rad, math.pi),
    )
    S = _check_starts(starts)
    env = make_env(policy.config.env, scene)
    scene = env.scene
    est = image_estimator(estimator) if isinstance(estimator, str) else estimator
    if not hasattr(est, "detect"):
        est = CallableEstimator(est)
    W, H = (int(v) for v in scene.image_size)
    K_cam = np.asarray(scene.K, np.float64)

    session = Path(session)
    (session / "frames").mkdir(parents=True, exist_ok=True)
    if isinstance(estimator, str):
        est_name = estimator
    else:
        est_name = str(getattr(est, "name", "") or _describe(estimator))
    spec = {
        "seed": int(seed),
        "deterministic": bool(deterministic),
        "capture_retries": int(capture_retries),
        "reach_tol_m": tol[0],
        "reach_tol_rad": tol[1],
    }
    identity = _identity(policy, est_name, est, scene, S, spec)
    sid = _open_session(session, identity)
    steps = session / "steps.jsonl"
    lines, torn = _lines(steps)
    max_steps = policy.config.env.max_steps
    eps = _replay(lines, S, sid, max_steps, tol, steps)
    if torn:
        _set_aside_torn(steps, torn)

    dtype = scene.q_low.dtype
    ref_R = np.asarray(policy.config.env.obs_ref_rpy_R)
    base_key = jax.random.PRNGKey(seed)
    act = jax.jit(lambda obs, k: policy.act(obs, k, deterministic))
    target = jax.jit(env.target)
    observe = jax.jit(env.observe)

    def state_of(ep: _Episode) -> EnvState:
        f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        return EnvState(
            scene.q_home,
            f(ep.pose6_cmd),
            f(ep.T_R_E),
            f(ep.T_C_E),
            jnp.array(True),
            f(0.0),
            f(0.0),
            jnp.array(ep.n, jnp.int32),
            jnp.array(True),
        )

    def record(e, event, **kw):
        _append(steps, {"session": sid, "episode": e, "event": event, "time": time.time(), **kw})

    def fault(ep, e, n, what, err):
        ep.faults += 1
        log.warning("episode %d step %d: %s: %s", e, n, what, err)
        record(e, "fault", n=n, what=what, error=err)

    def reach(T_cmd):
        """``move_to(T_cmd)``: ``(reached pose, None)`` or ``(None, why)``."""
        try:
            reached = mover(np.array(T_cmd, np.float64))
        except ArmBusy:
            raise
        except Exception as err:  # noqa: BLE001 - any controller error is a failed move
            return None, _fault(err)
        T = _rigid(reached) if reached is not None else None
        if T is None:
            return None, f"move_to returned {'None' if reached is None else 'no pose'}"
        why = _reach_problem(T_cmd, T, *tol)
        return (T, None) if why is None else (None, f"move_to: {why}")

    def go(ep, e, n, T_cmd, what):
        """``move_to(T_cmd)``: the reached pose, or None after logging the fault."""
        try:
            T, why = reach(T_cmd)
        except ArmBusy as err:
            fault(ep, e, n, what, _fault(err))
            raise
        if T is None:
            fault(ep, e, n, what, why)
        return T

    def look(ep, e, n):
        """Capture and estimate, retrying: ``(T_C_E_hat, frame path)`` or None."""
        for _ in range(capture_retries + 1):
            try:
                frame = camera()
            except Exception as err:  # noqa: BLE001 - a camera error is retried
                fault(ep, e, n, "capture", _fault(err))
                continue
            img = _frame_array(frame)
            if img is None:
                fault(ep, e, n, "capture", f"capture returned no image ({type(frame).__name__})")
                continue
            if img.shape[:2] != (H, W):
                raise ValueError(
                    f"capture: a {img.shape[1]}x{img.shape[0]} frame, but the scene's camera "
                    f"is {W}x{H} (its intrinsics K are for that size): give frames of the "
                    "camera the cell describes, or a cell (scene) for this resolution"
                )
            try:
                d = est.detect(frame, scene)
                T, ok, why = _rigid(d.T_C_E), bool(d.valid), d.reason
            except Exception as err:  # noqa: BLE001 - an estimator error is an invalid estimate
                T, ok, why = None, False, _fault(err)
            if ok and T is not None:
                why = _estimate_problem(T, K_cam, W, H)
                ok = why is None
            if ok and T is not None:
                return T, _save_frame(session, f"e{e:03d}_n{n:02d}", frame)
            fault(ep, e, n, "estimate", f"invalid estimate ({why or 'not a rigid transform'})")
        return None

    def episode(e):
        """Run episode ``e`` from its recorded state to its end."""
        ep = eps[e]
        if ep.T_R_E is None:  # not started: go to the start pose and look
            T = go(ep, e, 0, S[e], "move (to the start)")
            seen = look(ep, e, 0) if T is not None else None
            if seen is None:
                record(e, "start_failed", n=0)
                ep.status = "start_failed"
                return
            p6 = np.concatenate([T[:3, 3], np.asarray(continuous_rpy(T[:3, :3], ref_R))])
            record(
                e,
                "start",
                n=0,
                T_R_E=_mat(T),
                pose6_cmd=p6.tolist(),
                T_C_E_hat=_mat(seen[0]),
                frame=seen[1],
            )
            ep.T_R_E, ep.pose6_cmd, ep.T_C_E, ep.frame = T, p6, seen[0], seen[1]
            ep.start_T_R_E, ep.start_T_C_E = T, seen[0]
        while ep.status is None:
            if ep.n >= max_steps:  # also after a kill between the last move and this line
                record(e, "truncated", n=ep.n)
                ep.status = "truncated"
                break
            n = ep.n
            k = jax.random.fold_in(jax.random.fold_in(base_key, e), n)
            st = state_of(ep)
            a = int(act(observe(st), k))
            if a == STOP:
                record(e, "stop", n=n + 1, action=a)
                ep.status, ep.n = "stop", n + 1
                break
            p6, T_cmd = (np.asarray(x, np.float64) for x in target(st, a))
            T = go(ep, e, n + 1, T_cmd, "move")
            seen = look(ep, e, n + 1) if T is not None else None
            if seen is None:  # undo: back to the recorded pose; the action counts
                back = go(ep, e, n + 1, ep.T_R_E, "move (back to the last pose)")
                if back is None:
                    record(
                        e,
                        "aborted",
                        n=n + 1,
                        action=a,
                        reason="the arm could not be sent back to its last recorded pose",
                    )
                    ep.status, ep.n = "aborted", n + 1
                    break
                record(e, "refused", n=n + 1, action=a, T_R_E_cmd=_mat(T_cmd))
                ep.n = n + 1
            else:
                record(
                    e,
                    "move",
                    n=n + 1,
                    action=a,
                    T_R_E_cmd=_mat(T_cmd),
                    T_R_E=_mat(T),
                    pose6_cmd=p6.tolist(),
                    T_C_E_hat=_mat(seen[0]),
                    frame=seen[1],
                )
                ep.T_R_E, ep.pose6_cmd, ep.T_C_E, ep.frame = T, p6, seen[0], seen[1]
                ep.n = n + 1

    camera = _Worker(capture, capture_timeout_s, "the camera")
    mover = _Worker(move_to, move_to_timeout_s, "move_to", busy=ArmBusy)
    todo = [e for e in range(len(S)) if eps[e].status is None]
    bar = tqdm(
        total=len(S),
        initial=len(S) - len(todo),
        desc="deploy",
        unit="episode",
        disable=not progress,
    )
    try:
        for e in todo:
            episode(e)
            bar.update()
            bar.set_postfix(faults=sum(x.faults for x in eps))
    finally:
        bar.close()
        camera.close()
        mover.close()
    return _result(session, eps, calibration, method, sid)


def _calibrate(T_R_E, T_C_E, calibration, method):
    """``(T_C_R, T_E_X, method used, ok)``: ``T_E_X`` the solved offset from the tool to the
    estimated tool frame (AX=XB's second unknown; the identity for Eq. 4)."""
    from squeeze_jax.calibration import handeye

    K = len(T_R_E)
    if K == 0:
        return np.eye(4), np.eye(4), "none", False
    if calibration == "axxb" or (calibration == "auto" and K >= 3):
        if K < 3:
            return np.eye(4), np.eye(4), method, False
        T_C_R, T_E_X, ok = handeye.hand_eye(T_R_E, T_C_E, method=method)
        return np.asarray(T_C_R, np.float64), np.asarray(T_E_X, np.float64), method, bool(ok)
    T_C_R, ok = handeye.calibrate_multi(T_C_E, T_R_E, method="chordal")
    return np.asarray(T_C_R, np.float64), np.eye(4), "single", bool(ok)


def _residuals(T_R_E, T_C_E, T_C_R, T_E_X) -> np.ndarray:
    """(K, 2): how far each pose's own calibration ``T_C_E_k inv(T_R_E_k T_E_X)`` puts the
    camera from the result's (metres, in the base frame) and its rotation angle (rad)."""
    T_R_C = np.linalg.inv(T_C_R)
    out = []
    for A, B in zip(T_R_E, T_C_E):
        T_R_C_k = A @ T_E_X @ np.linalg.inv(B)
        out.append(_pose_gap(T_R_C, T_R_C_k))
    return np.asarray(out, np.float64).reshape(-1, 2)


def _plausibility(T_C_R, T_E_X, residuals, ok: bool, K: int) -> list[str]:
    """Why the calibration ``T_C_R`` (with AX=XB's tool offset ``T_E_X``; the identity for
    Eq. 4) cannot be trusted, given each pose's ``residuals`` (K, 2); empty: it can."""
    if K == 0:
        return ["no episode gave a tuned pose (every start failed)"]
    if not ok:
        return ["the solver flagged the calibration invalid (too few or degenerate poses)"]
    problems = []
    dist = float(np.linalg.norm(np.linalg.inv(T_C_R)[:3, 3]))
    if not np.isfinite(dist) or dist > MAX_RANGE_M:
        problems.append(
            f"the camera is {dist:.1f} m from the base (more than {MAX_RANGE_M:g} m): "
            f"millimetres somewhere? {_CAUSES}"
        )
    dt, dr = _pose_gap(np.eye(4), T_E_X)
    if dt > RESIDUAL_TOL_M or dr > RESIDUAL_TOL_RAD:
        problems.append(
            f"AX=XB puts what the estimator estimates {100 * dt:.1f} cm / "
            f"{math.degrees(dr):.1f} deg from the tool frame (accepted: {100 * RESIDUAL_TOL_M:g}"
            f" cm / {math.degrees(RESIDUAL_TOL_RAD):g} deg): the estimates are not of the tool "
            f"frame (is the cell's target mounting right?); {_CAUSES}"
        )
    if len(residuals):
        k = int(np.argmax(residuals[:, 0] / RESIDUAL_TOL_M + residuals[:, 1] / RESIDUAL_TOL_RAD))
        dt, dr = residuals[k]
        if dt > RESIDUAL_TOL_M or dr > RESIDUAL_TOL_RAD:
            problems.append(
                f"tuned pose {k}'s own calibration is {100 * dt:.1f} cm / "
                f"{math.degrees(dr):.1f} deg from the result (accepted: "
                f"{100 * RESIDUAL_TOL_M:g} cm / {math.degrees(RESIDUAL_TOL_RAD):g} deg); {_CAUSES}"
            )
    return problems


def _result(session: Path, eps, calibration, method, sid: str = "") -> DeployResult:
    done = [e for e, ep in enumerate(eps) if ep.status != "start_failed" and ep.T_R_E is not None]
    T_R_E = np.array([eps[e].T_R_E for e in done]).reshape(-1, 4, 4)
    T_C_E = np.array([eps[e].T_C_E for e in done]).reshape(-1, 4, 4)
    T0_R_E = np.array([eps[e].start_T_R_E for e in done]).reshape(-1, 4, 4)
    T0_C_E = np.array([eps[e].start_T_C_E for e in done]).reshape(-1, 4, 4)
    T_C_R, T_E_X, used, ok = _calibrate(T_R_E, T_C_E, calibration, method)
    T_C_R0, _, _, _ = _calibrate(T0_R_E, T0_C_E, calibration, method)
    res_k = _residuals(T_R_E, T_C_E, T_C_R, T_E_X) if ok else np.zeros((0, 2))
    problems = _plausibility(T_C_R, T_E_X, res_k, ok, len(done))
    valid = ok and not problems
    if problems:
        log.warning("%s: the calibration is not valid: %s", session, "; ".join(problems))
    episodes = [
        {
            "episode": e,
            "status": ep.status,
            "n": ep.n,
            "faults": ep.faults,
            "start_T_R_E": None if ep.start_T_R_E is None else _mat(ep.start_T_R_E),
            "T_R_E": None if ep.T_R_E is None else _mat(ep.T_R_E),
            "T_C_E_hat": None if ep.T_C_E is None else _mat(ep.T_C_E),
            "frame": ep.frame,
        }
        for e, ep in enumerate(eps)
    ]
    res = DeployResult(
        session, episodes, T_R_E, T_C_E, T_C_R, T_C_R0, used, valid, tuple(problems), sid
    )
    doc = {
        "session_id": sid,
        "method": used,
        "valid": valid,
        "problems": problems,
        "T_C_R": _mat(T_C_R),
        "T_R_C": _mat(np.linalg.inv(T_C_R)),
        "T_C_R_initial": _mat(T_C_R0),
        # per tuned pose (the episodes in ``episodes`` that have one, in order): its own
        # calibration's distance (m) and angle (rad) from the result
        "residuals": res_k.tolist(),
        "episodes": episodes,
    }
    atomic_write_bytes(session / "result.json", json.dumps(doc, indent=1).encode())
    return res


# --------------------------------------------------------------------------- helpers


def sample_starts(policy, key, k: int, scene=None) -> np.ndarray:
    """``k`` start poses T_R_E (k, 4, 4) from the policy's episode box (``env.reset``)."""
    env = make_env(policy.config.env, scene)
    keys = jax.random.split(jax.random.PRNGKey(key) if isinstance(key, int) else key, k)
    states, _ = jax.jit(jax.vmap(env.reset))(keys)
    if not bool(np.all(np.asarray(states.reset_ok))):
        raise RuntimeError("sample_starts: the episode box gave no valid pose for some keys")
    return np.asarray(states.T_R_E, np.float64)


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
            atomic_write_bytes(self.joints_file, buf.getvalue())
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
