"""The live tuning loop: a trained policy moving a real (or simulated) arm, resumable.

``sj.deploy(policy, move_to=..., capture=..., starts=..., session=DIR)`` runs one episode per
start pose on the user's cell. The user supplies three things:

* ``move_to(T_R_E) -> T_R_E_reached``: command the tool pose (4x4, metres, base frame R) and
  return the pose the robot reports having reached. Raise (any exception, ``MoveRefused``
  for a planned refusal) or return None when the move is refused or fails.
* ``capture() -> frame``: one camera frame (an RGB array, or ``perception.render.Frame``
  with depth). Raise ``TimeoutError`` (or anything) when the camera fails. With
  ``capture_timeout_s``, ``capture`` runs on a worker thread of its own (the same one every
  time) and a call that does not return in time counts as a timeout too.
* ``estimator``: an image estimator, a name in ``perception.IMAGE_ESTIMATORS`` or any
  ``estimate(frame, scene) -> (T_C_E_hat, valid)``.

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
                       and nothing else changes (``env.step``'s infeasible move)
camera error, timeout  the frame is captured again, up to ``capture_retries`` times
invalid estimate       the same; if still invalid, the move is undone as a refused one
lost arm               if the arm cannot be sent back, the episode ends ("aborted") and
                       its last recorded pose is its result
=====================  ===================================================================

The session folder holds ``session.json`` (what was asked), ``steps.jsonl`` (one line per
event, appended and fsynced as it happens), ``frames/`` (each accepted frame, written
atomically before the line that names it) and ``result.json`` (atomically, at the end).
Calling ``deploy`` again on the same folder resumes: recorded steps are read back, not
redone, and the run continues from the last one; a line torn by a kill is dropped. The
policy's sampling keys are derived from (episode, step), so a resumed session takes the
same decisions as one that was never interrupted.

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

from squeeze_jax.env import STOP, EnvState, continuous_rpy, make_env
from squeeze_jax.training import atomic_write_bytes

__all__ = [
    "DeployResult",
    "MoveRefused",
    "SessionError",
    "SimulatedCell",
    "deploy",
    "read_session",
    "sample_starts",
]

log = logging.getLogger(__name__)

SESSION_VERSION = 1
# Events that end an episode.
_END = ("stop", "truncated", "aborted", "start_failed")


class MoveRefused(RuntimeError):
    """``move_to`` refuses a pose (unreachable, unsafe): the arm did not move."""


class SessionError(ValueError):
    """A session folder that cannot be resumed with these arguments."""


@dataclasses.dataclass(frozen=True)
class DeployResult:
    """What a session produced (also written to ``<session>/result.json``).

    ``episodes``: per episode, ``status`` ("stop", "truncated", "aborted", "start_failed"),
    ``n`` actions taken, ``faults`` handled, the start and tuned poses. ``T_R_E`` / ``T_C_E``
    (K, 4, 4): the tuned poses and their estimates, of the K episodes that have one.
    ``T_C_R``: the calibration by ``method`` ("single": chordal mean of the single-pose
    calibrations, Eq. 4; or an AX=XB solver), ``valid`` False if it could not be computed.
    ``T_C_R_initial``: the same calibration from the start poses' estimates, for comparison.
    """

    session: Path
    episodes: list
    T_R_E: np.ndarray
    T_C_E: np.ndarray
    T_C_R: np.ndarray
    T_C_R_initial: np.ndarray
    method: str
    valid: bool


# --------------------------------------------------------------------------- session files


def _append(path: Path, record: dict) -> None:
    """Append one JSON line and make it durable before returning."""
    line = (json.dumps(record, allow_nan=True) + "\n").encode()
    with open(path, "ab") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def read_session(session) -> list[dict]:
    """The records of ``<session>/steps.jsonl``. A last line without its newline (torn by a
    kill mid-write) is dropped from the file; a malformed line elsewhere raises."""
    path = Path(session) / "steps.jsonl"
    if not path.exists():
        return []
    raw = path.read_bytes()
    end = raw.rfind(b"\n") + 1
    if end < len(raw):
        log.warning("%s: dropping a torn last line (%d bytes)", path, len(raw) - end)
        with open(path, "r+b") as f:
            f.truncate(end)
            f.flush()
            os.fsync(f.fileno())
    out = []
    for i, line in enumerate(raw[:end].splitlines()):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError as e:
            raise SessionError(f"{path}: line {i + 1} is not JSON ({e})") from e
    return out


def _save_frame(session: Path, name: str, frame) -> str:
    """Write the frame (PNG of the RGB, .npy of the depth if any) atomically; its path."""
    import cv2

    rgb = np.asarray(getattr(frame, "rgb", frame))
    ok, png = cv2.imencode(".png", rgb[..., ::-1] if rgb.ndim == 3 else rgb)
    if not ok:
        raise ValueError("frame: could not be encoded as PNG")
    rel = f"frames/{name}.png"
    atomic_write_bytes(session / rel, png.tobytes())
    depth = getattr(frame, "depth", None)
    if depth is not None:
        buf = io.BytesIO()
        np.save(buf, np.asarray(depth, np.float32))
        atomic_write_bytes(session / f"frames/{name}_depth.npy", buf.getvalue())
    return rel


def _mat(T) -> list:
    return np.asarray(T, np.float64).tolist()


# --------------------------------------------------------------------------- calls that fail


class _Camera:
    """Calls ``capture`` on one worker thread of its own, with a timeout.

    One thread for the whole session, because camera drivers and OpenGL contexts belong to
    the thread that opened them; a daemon thread, so a camera that never returns cannot
    keep the process alive. A call that times out keeps the thread busy; the next call
    first waits (up to the timeout) for it to finish."""

    def __init__(self, capture, timeout_s):
        self.capture, self.timeout_s = capture, timeout_s
        self._jobs: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._busy: threading.Event | None = None

    def _work(self):
        while (job := self._jobs.get()) is not None:
            done, box = job
            try:
                box["value"] = self.capture()
            except BaseException as e:  # noqa: BLE001 - re-raised on the caller's thread
                box["error"] = e
            done.set()

    def __call__(self):
        if not self.timeout_s:
            return self.capture()
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="camera", daemon=True)
            self._thread.start()
        if self._busy is not None:
            if not self._busy.wait(self.timeout_s):
                raise TimeoutError(
                    f"the camera is still busy with a call that timed out ({self.timeout_s} s)"
                )
            self._busy = None
        done, box = threading.Event(), {}
        self._jobs.put((done, box))
        if not done.wait(self.timeout_s):
            self._busy = done
            raise TimeoutError(f"no frame within {self.timeout_s} s")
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


def _replay(records, episodes: int) -> list[_Episode]:
    eps = [_Episode() for _ in range(episodes)]
    for r in records:
        e = r.get("episode")
        if not isinstance(e, int) or not 0 <= e < episodes:
            continue
        ep = eps[e]
        ev = r["event"]
        if ev in ("start", "move"):
            ep.T_R_E = np.array(r["T_R_E"], np.float64)
            ep.pose6_cmd = np.array(r["pose6_cmd"], np.float64)
            ep.T_C_E = np.array(r["T_C_E_hat"], np.float64)
            ep.frame = r.get("frame")
            if ev == "start":
                ep.start_T_R_E, ep.start_T_C_E = ep.T_R_E, ep.T_C_E
        if ev in ("move", "refused"):
            ep.n = int(r["n"])
        if ev == "fault":
            ep.faults += 1
        if ev in _END:
            ep.status = ev
            ep.n = int(r.get("n", ep.n))
    return eps


def _session_spec(policy, starts, seed, deterministic, capture_retries) -> dict:
    cfg = policy.config.env
    return {
        "version": SESSION_VERSION,
        "estimator_trained": str(cfg.estimator),
        "cell": cfg.cell,
        "max_steps": cfg.max_steps,
        "seed": int(seed),
        "deterministic": bool(deterministic),
        "capture_retries": int(capture_retries),
        "starts": [_mat(T) for T in starts],
    }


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
    progress: bool = True,
) -> DeployResult:
    """Run (or resume) a tuning session on a cell; see the module docstring.

    ``policy``: ``sj.load_policy(DIR)``. ``starts`` (K, 4, 4): one start pose per episode.
    ``session``: the folder (created; resumed if it holds a session with the same
    arguments). ``scene``: the cell's scene for the estimator (default: the policy's cell).
    ``calibration``: "single", "axxb" (``method`` of ``sj.hand_eye``) or "auto" (AX=XB from
    three tuned poses on, else single).
    """
    from tqdm.auto import tqdm

    from squeeze_jax import handeye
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
    S = _check_starts(starts)
    env = make_env(policy.config.env, scene)
    scene = env.scene
    est = image_estimator(estimator) if isinstance(estimator, str) else estimator
    if not hasattr(est, "detect"):
        est = CallableEstimator(est)

    session = Path(session)
    (session / "frames").mkdir(parents=True, exist_ok=True)
    spec = _session_spec(policy, S, seed, deterministic, capture_retries)
    spec_path = session / "session.json"
    if spec_path.exists():
        old = json.loads(spec_path.read_text())
        diff = [k for k in spec if old.get(k) != spec[k]]
        if diff:
            raise SessionError(
                f"{session}: this session was started with other {', '.join(diff)}; "
                "resume it with the same arguments or use a new folder"
            )
    else:
        atomic_write_bytes(spec_path, json.dumps(spec, indent=1).encode())
    steps = session / "steps.jsonl"
    eps = _replay(read_session(session), len(S))

    dtype = scene.q_low.dtype
    ref_R = np.asarray(policy.config.env.obs_ref_rpy_R)
    base_key = jax.random.PRNGKey(seed)
    act = jax.jit(lambda obs, k: policy.act(obs, k, deterministic))
    target = jax.jit(env.target)
    observe = jax.jit(env.observe)
    max_steps = policy.config.env.max_steps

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
        _append(steps, {"episode": e, "event": event, "time": time.time(), **kw})

    def fault(ep, e, n, what, err):
        ep.faults += 1
        log.warning("episode %d step %d: %s: %s", e, n, what, err)
        record(e, "fault", n=n, what=what, error=err)

    def go(ep, e, n, T_cmd, what):
        """``move_to(T_cmd)``: the reached pose, or None after logging the fault."""
        try:
            reached = move_to(np.array(T_cmd, np.float64))
        except Exception as err:  # noqa: BLE001 - any controller error is a failed move
            fault(ep, e, n, what, _fault(err))
            return None
        T = _rigid(reached) if reached is not None else None
        if T is None:
            fault(ep, e, n, what, f"move_to returned {'None' if reached is None else 'no pose'}")
        return T

    def look(ep, e, n):
        """Capture and estimate, retrying: ``(T_C_E_hat, frame path)`` or None."""
        for _ in range(capture_retries + 1):
            try:
                frame = camera()
            except Exception as err:  # noqa: BLE001 - a camera error is retried
                fault(ep, e, n, "capture", _fault(err))
                continue
            try:
                d = est.detect(frame, scene)
                T, ok, why = _rigid(d.T_C_E), bool(d.valid), d.reason
            except Exception as err:  # noqa: BLE001 - an estimator error is an invalid estimate
                T, ok, why = None, False, _fault(err)
            if ok and T is not None:
                return T, _save_frame(session, f"e{e:03d}_n{n:02d}", frame)
            fault(ep, e, n, "estimate", f"invalid estimate ({why or 'not a rigid transform'})")
        return None

    camera = _Camera(capture, capture_timeout_s)
    todo = [e for e in range(len(S)) if eps[e].status is None]
    bar = tqdm(
        total=len(S),
        initial=len(S) - len(todo),
        desc="deploy",
        unit="episode",
        disable=not progress,
    )
    for e in todo:
        ep = eps[e]
        if ep.T_R_E is None:  # not started: go to the start pose and look
            T = go(ep, e, 0, S[e], "move (to the start)")
            seen = look(ep, e, 0) if T is not None else None
            if seen is None:
                record(e, "start_failed", n=0)
                ep.status = "start_failed"
                bar.update()
                continue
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
            if ep.n >= max_steps:
                record(e, "truncated", n=ep.n)
                ep.status = "truncated"
        bar.update()
        bar.set_postfix(faults=sum(x.faults for x in eps))
    bar.close()
    camera.close()
    return _result(session, eps, calibration, method)


def _calibrate(T_R_E, T_C_E, calibration, method):
    from squeeze_jax import handeye

    K = len(T_R_E)
    if K == 0:
        return np.eye(4), "none", False
    if calibration == "axxb" or (calibration == "auto" and K >= 3):
        if K < 3:
            return np.eye(4), method, False
        T_C_R, _, ok = handeye.hand_eye(T_R_E, T_C_E, method=method)
        return np.asarray(T_C_R, np.float64), method, bool(ok)
    T_C_R, ok = handeye.calibrate_multi(T_C_E, T_R_E, method="chordal")
    return np.asarray(T_C_R, np.float64), "single", bool(ok)


def _result(session: Path, eps, calibration, method) -> DeployResult:
    done = [e for e, ep in enumerate(eps) if ep.status != "start_failed" and ep.T_R_E is not None]
    T_R_E = np.array([eps[e].T_R_E for e in done]).reshape(-1, 4, 4)
    T_C_E = np.array([eps[e].T_C_E for e in done]).reshape(-1, 4, 4)
    T0_R_E = np.array([eps[e].start_T_R_E for e in done]).reshape(-1, 4, 4)
    T0_C_E = np.array([eps[e].start_T_C_E for e in done]).reshape(-1, 4, 4)
    T_C_R, used, ok = _calibrate(T_R_E, T_C_E, calibration, method)
    T_C_R0, _, _ = _calibrate(T0_R_E, T0_C_E, calibration, method)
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
    res = DeployResult(session, episodes, T_R_E, T_C_E, T_C_R, T_C_R0, used, ok)
    doc = {
        "method": used,
        "valid": ok,
        "T_C_R": _mat(T_C_R),
        "T_R_C": _mat(np.linalg.inv(T_C_R)),
        "T_C_R_initial": _mat(T_C_R0),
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
    """

    def __init__(
        self, scene, *, faults: dict | None = None, hang_s: float = 1.0, ik_iters: int = 30
    ):
        from squeeze_jax import kinematics, validity
        from squeeze_jax.perception.render import Renderer

        self.scene = scene
        self.faults = {k: set(v) for k, v in (faults or {}).items()}
        unknown = set(self.faults) - {"refuse", "fail", "none", "timeout", "hang", "blank"}
        if unknown:
            raise ValueError(f"faults: unknown kinds {sorted(unknown)}")
        self.hang_s = float(hang_s)
        self.q = np.asarray(scene.q_home)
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
            res = kinematics._ik(scene, q, T, ik_iters)
            ok = res.ok & validity._validity(scene, res.q, 0.0, 10.0).valid
            return res.q, ok, kinematics._fk(scene, res.q)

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
