"""A live session's folder: its identity (``session.json``), its records (``steps.jsonl``:
appended, read back and checked on resume, a torn last line set aside) and its frames.

``session.json`` holds what makes the session the one it is (the policy's weights and
config, the estimator, the scene, the seed and the starts), hashed into the session id
stamped on every record; a resume with another identity is refused. ``replay`` rebuilds
the episodes' state from the records, checking each as the loop writes it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
import numbers
import os
from pathlib import Path

import jax
import numpy as np

from squeeze_jax.core import io as sio
from squeeze_jax.core.schema import Fields, read_text
from squeeze_jax.deployment.errors import SessionError
from squeeze_jax.deployment.poses import mat, reach_problem, rigid
from squeeze_jax.recorded.session import SESSION_VERSION as READER_VERSION
from squeeze_jax.recorded.session import scene_sha256
from squeeze_jax.rl.env import NUM_ACTIONS, STOP

__all__ = [
    "END",
    "FIELDS",
    "SESSION_VERSION",
    "Episode",
    "append_record",
    "describe",
    "frame_array",
    "identity",
    "open_session",
    "read_session",
    "read_steps",
    "replay",
    "save_frame",
    "set_aside_torn",
]

# One logger for the live loop (its package), whichever of its modules warns.
log = logging.getLogger("squeeze_jax.deployment")

# One number for the folder's format, shared with the reader (``recorded.from_session``).
SESSION_VERSION = READER_VERSION
# Events that end an episode.
END = ("stop", "truncated", "aborted", "start_failed")


# --------------------------------------------------------------------------- identity


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _array_sha(a) -> str:
    a = np.ascontiguousarray(np.asarray(a))
    return _sha(f"{a.dtype.str}{a.shape}".encode() + a.tobytes())


def describe(x, depth: int = 0):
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
        return [describe(v, depth + 1) for v in x]
    if isinstance(x, dict):
        return {str(k): describe(x[k], depth + 1) for k in sorted(x, key=str)}
    cls = type(x)
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        d = {"class": f"{cls.__module__}.{cls.__qualname__}"}
        for f in dataclasses.fields(x):
            if not f.name.startswith("_"):
                d[f.name] = describe(getattr(x, f.name), depth + 1)
        return d
    if callable(x):
        fn = getattr(x, "__func__", x)  # a bound method: its function
        mod = getattr(fn, "__module__", None) or cls.__module__
        name = getattr(fn, "__qualname__", None) or cls.__qualname__
        return f"{mod}:{name}"
    return f"{cls.__module__}.{cls.__qualname__}"


def identity(policy, est_name: str, est, scene, S, spec: dict) -> dict:
    """What makes a session the session it is (``session.json``, less ``session_id``).

    The policy by the sha256 of its weights (``flax.serialization.to_bytes``) and of its
    config (the cell's path left out: the cell is the scene's hash), the estimator by its
    name and the hash of its description (class and parameters, the weights' hash for a
    network; a plain callable by its qualified name), the scene (the cell: kinematics,
    camera, intrinsics, image size), the start poses ``S`` and ``spec`` (the seed and what
    decides which moves count). Two sessions of one identity take the same steps.
    """
    from flax import serialization

    from squeeze_jax.rl.run_config import config_to_dict

    cfg = config_to_dict(policy.config)
    cfg["env"]["cell"] = None
    return {
        "version": SESSION_VERSION,
        "policy_weights_sha256": _sha(serialization.to_bytes(policy.params)),
        "policy_config_sha256": _sha(json.dumps(cfg, sort_keys=True).encode()),
        "estimator": est_name,
        "estimator_sha256": _sha(json.dumps(describe(est), sort_keys=True).encode()),
        "scene_sha256": scene_sha256(scene),
        "estimator_trained": str(policy.config.env.estimator),
        "max_steps": int(policy.config.env.max_steps),
        **spec,
        "starts": [mat(T) for T in S],
    }


def _session_id(identity: dict) -> str:
    return _sha(json.dumps(identity, sort_keys=True).encode())[:16]


def open_session(session: Path, identity: dict) -> str:
    """Create ``session.json``, or check the one there against ``identity``: its id."""
    sid = _session_id(identity)
    path = session / "session.json"
    if not path.exists():
        doc = {**identity, "session_id": sid}
        sio.write_text(path, json.dumps(doc, indent=1))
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


def append_record(path: Path, record: dict) -> None:
    """Append one record to ``steps.jsonl`` as a JSON line, durable before returning."""
    sio.append_jsonl(path, record, allow_nan=True)


def read_steps(path: Path) -> tuple[list[tuple[int, dict]], bytes]:
    """``(line number, record)`` of every complete line, and the torn tail (bytes after the
    last newline: a line a kill cut short). A line that is not a JSON object raises
    ``SessionError`` naming the file and line."""
    try:
        return sio.read_jsonl(path)
    except sio.JsonlError as e:
        raise SessionError(str(e)) from None


def read_session(session) -> list[dict]:
    """The records of ``<session>/steps.jsonl`` (a reader: nothing is changed). A last
    line without its newline (torn by a kill mid-write) is left out; a line that is not
    a JSON object raises ``SessionError`` naming the file and line."""
    path = Path(session) / "steps.jsonl"
    recs, torn = read_steps(path)
    if torn:
        log.warning("%s: leaving out a torn last line (%d bytes)", path, len(torn))
    return [r for _, r in recs]


def set_aside_torn(path: Path, torn: bytes) -> None:
    """Move a torn last line from ``steps.jsonl`` to ``steps.jsonl.torn`` (appended), so
    that the next record starts a line of its own and no byte is lost."""
    log.warning("%s: moving a torn last line (%d bytes) to %s.torn", path, len(torn), path.name)
    sio.append_bytes(path.with_name(path.name + ".torn"), torn + b"\n")
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size - len(torn))
        f.flush()
        os.fsync(f.fileno())


def _short(v, n: int = 60) -> str:
    s = repr(v)
    return s if len(s) <= n else s[: n - 3] + "..."


def frame_array(frame) -> np.ndarray | None:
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


def save_frame(session: Path, name: str, frame) -> str:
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
        sio.write_bytes(session / rel, png.tobytes())
    else:
        rel = f"frames/{name}.npy"
        buf = io.BytesIO()
        np.save(buf, rgb, allow_pickle=False)
        sio.write_bytes(session / rel, buf.getvalue())
    depth = getattr(frame, "depth", None)
    if depth is not None:
        buf = io.BytesIO()
        np.save(buf, np.asarray(depth), allow_pickle=False)
        sio.write_bytes(session / f"frames/{name}_depth.npy", buf.getvalue())
    return rel


# --------------------------------------------------------------------------- replay


@dataclasses.dataclass
class Episode:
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
FIELDS = {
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
    T = rigid(F.numbers(field, r[field], (4, 4)))
    if T is None:
        raise F.fail(field, "not a rigid transform")
    return T


def replay(lines, S, sid: str, max_steps: int, tol: tuple, path: Path) -> list[Episode]:
    """The episodes' state from the records ``lines`` ((line number, record) pairs) of
    the session ``sid`` with start poses ``S`` (K, 4, 4).

    Every record is checked as the loop writes it: an object of this session, with its
    event's fields and no other, of the episode in progress (episodes run one after the
    other), its step ``n`` following the last (a move or a refused move is step n + 1, a
    fault at n or n + 1), poses that are rigid transforms, a reached pose within the
    tolerance of the commanded one. Anything else raises ``SessionError`` naming the file
    and line: a line copied from another session, edited, or of another version."""
    eps = [Episode() for _ in S]
    cur = 0  # the episode in progress: all before it have ended
    for i, r in lines:
        F = Fields(f"{path}: line {i}", SessionError)
        ev = F.string("event", r.get("event"), choices=tuple(FIELDS), what="an event name")
        F.mapping("", r, required=_COMMON + FIELDS[ev])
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
        if "action" in FIELDS[ev]:
            a = F.integer("action", r["action"], lo=0, hi=NUM_ACTIONS - 1)
            if (a == STOP) != (ev == "stop"):
                raise F.fail("action", f"{a} in a {ev!r} record")
        if ev in ("start", "move"):
            T = _rigid_field(F, r, "T_R_E")
            T_cmd = S[e] if ev == "start" else _rigid_field(F, r, "T_R_E_cmd")
            why = reach_problem(T_cmd, T, *tol)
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
        if ev in END:
            ep.status = ev
            cur = e + 1
    return eps
