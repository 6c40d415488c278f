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

The pieces live beside this module: ``deployment.session`` (the session folder: identity,
records, frames, resume checks), ``deployment.worker`` (the timed calls on their worker
threads), ``deployment.poses`` (pose checks), ``deployment.result`` (the calibration, its
plausibility gate, ``result.json``), ``deployment.simulated`` (``SimulatedCell``) and
``deployment.errors``.
"""

from __future__ import annotations

import logging
import math
import numbers
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.deployment.errors import ArmBusy
from squeeze_jax.deployment.poses import (
    REACH_TOL_M,
    REACH_TOL_RAD,
    check_starts,
    estimate_problem,
    mat,
    reach_problem,
    rigid,
)
from squeeze_jax.deployment.result import DeployResult, write_result
from squeeze_jax.deployment.session import (
    Episode,
    append_record,
    describe,
    frame_array,
    identity,
    open_session,
    read_steps,
    replay,
    save_frame,
    set_aside_torn,
)
from squeeze_jax.deployment.worker import Worker
from squeeze_jax.rl.env import STOP, EnvState, continuous_rpy, make_env

__all__ = ["deploy", "sample_starts"]

log = logging.getLogger("squeeze_jax.deployment")


def _fault(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}"


# --------------------------------------------------------------------------- arguments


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


def _check_arguments(
    *,
    calibration,
    method,
    move_to,
    capture,
    capture_retries,
    seed,
    capture_timeout_s,
    move_to_timeout_s,
    reach_tol_m,
    reach_tol_rad,
):
    """``deploy``'s arguments checked, in this order, before anything is read or written:
    ``(capture_timeout_s, move_to_timeout_s, (reach_tol_m, reach_tol_rad))`` as floats."""
    from squeeze_jax.calibration import HAND_EYE_METHODS

    if calibration not in ("auto", "single", "axxb"):
        raise ValueError(f"calibration: 'auto', 'single' or 'axxb', got {calibration!r}")
    if method not in HAND_EYE_METHODS:
        raise ValueError(f"method: one of {HAND_EYE_METHODS}, got {method!r}")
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
    return capture_timeout_s, move_to_timeout_s, tol


# --------------------------------------------------------------------------- the loop


class _Run:
    """One call of ``deploy`` after its session is opened: the episodes still to run, each
    step recorded as it happens (the state ``deploy`` shares between its steps)."""

    def __init__(
        self,
        policy,
        env,
        est,
        session: Path,
        sid: str,
        eps,
        S,
        tol,
        capture_retries: int,
        seed: int,
        deterministic: bool,
        camera: Worker,
        mover: Worker,
    ):
        self.scene = scene = env.scene
        self.est, self.session, self.sid, self.eps, self.S = est, session, sid, eps, S
        self.tol, self.capture_retries = tol, capture_retries
        self.steps = session / "steps.jsonl"
        self.max_steps = policy.config.env.max_steps
        self.W, self.H = (int(v) for v in scene.image_size)
        self.K_cam = np.asarray(scene.K, np.float64)
        self.dtype = scene.q_low.dtype
        self.ref_R = np.asarray(policy.config.env.obs_ref_rpy_R)
        self.base_key = jax.random.PRNGKey(seed)
        self.act = jax.jit(lambda obs, k: policy.act(obs, k, deterministic))
        self.target = jax.jit(env.target)
        self.observe = jax.jit(env.observe)
        self.camera, self.mover = camera, mover

    def state_of(self, ep: Episode) -> EnvState:
        f = lambda x: jnp.asarray(x, self.dtype)  # noqa: E731
        return EnvState(
            self.scene.q_home,
            f(ep.pose6_cmd),
            f(ep.T_R_E),
            f(ep.T_C_E),
            jnp.array(True),
            f(0.0),
            f(0.0),
            jnp.array(ep.n, jnp.int32),
            jnp.array(True),
        )

    def record(self, e, event, **kw):
        rec = {"session": self.sid, "episode": e, "event": event, "time": time.time(), **kw}
        append_record(self.steps, rec)

    def fault(self, ep, e, n, what, err):
        ep.faults += 1
        log.warning("episode %d step %d: %s: %s", e, n, what, err)
        self.record(e, "fault", n=n, what=what, error=err)

    def reach(self, T_cmd):
        """``move_to(T_cmd)``: ``(reached pose, None)`` or ``(None, why)``."""
        try:
            reached = self.mover(np.array(T_cmd, np.float64))
        except ArmBusy:
            raise
        except Exception as err:  # noqa: BLE001 - any controller error is a failed move
            return None, _fault(err)
        T = rigid(reached) if reached is not None else None
        if T is None:
            return None, f"move_to returned {'None' if reached is None else 'no pose'}"
        why = reach_problem(T_cmd, T, *self.tol)
        return (T, None) if why is None else (None, f"move_to: {why}")

    def go(self, ep, e, n, T_cmd, what):
        """``move_to(T_cmd)``: the reached pose, or None after logging the fault."""
        try:
            T, why = self.reach(T_cmd)
        except ArmBusy as err:
            self.fault(ep, e, n, what, _fault(err))
            raise
        if T is None:
            self.fault(ep, e, n, what, why)
        return T

    def look(self, ep, e, n):
        """Capture and estimate, retrying: ``(T_C_E_hat, frame path)`` or None."""
        W, H, scene = self.W, self.H, self.scene
        for _ in range(self.capture_retries + 1):
            try:
                frame = self.camera()
            except Exception as err:  # noqa: BLE001 - a camera error is retried
                self.fault(ep, e, n, "capture", _fault(err))
                continue
            img = frame_array(frame)
            if img is None:
                self.fault(
                    ep, e, n, "capture", f"capture returned no image ({type(frame).__name__})"
                )
                continue
            if img.shape[:2] != (H, W):
                raise ValueError(
                    f"capture: a {img.shape[1]}x{img.shape[0]} frame, but the scene's camera "
                    f"is {W}x{H} (its intrinsics K are for that size): give frames of the "
                    "camera the cell describes, or a cell (scene) for this resolution"
                )
            try:
                d = self.est.detect(frame, scene)
                T, ok, why = rigid(d.T_C_E), bool(d.valid), d.reason
            except Exception as err:  # noqa: BLE001 - an estimator error is an invalid estimate
                T, ok, why = None, False, _fault(err)
            if ok and T is not None:
                why = estimate_problem(T, self.K_cam, W, H)
                ok = why is None
            if ok and T is not None:
                return T, save_frame(self.session, f"e{e:03d}_n{n:02d}", frame)
            self.fault(ep, e, n, "estimate", f"invalid estimate ({why or 'not a rigid transform'})")
        return None

    def start(self, ep, e) -> None:
        """Go to episode ``e``'s start pose and look (``start``, or ``start_failed``)."""
        T = self.go(ep, e, 0, self.S[e], "move (to the start)")
        seen = self.look(ep, e, 0) if T is not None else None
        if seen is None:
            self.record(e, "start_failed", n=0)
            ep.status = "start_failed"
            return
        p6 = np.concatenate([T[:3, 3], np.asarray(continuous_rpy(T[:3, :3], self.ref_R))])
        self.record(
            e,
            "start",
            n=0,
            T_R_E=mat(T),
            pose6_cmd=p6.tolist(),
            T_C_E_hat=mat(seen[0]),
            frame=seen[1],
        )
        ep.T_R_E, ep.pose6_cmd, ep.T_C_E, ep.frame = T, p6, seen[0], seen[1]
        ep.start_T_R_E, ep.start_T_C_E = T, seen[0]

    def step(self, ep, e) -> None:
        """One step of episode ``e``: the policy's action, the move, the look (or the
        undo), recorded; ``ep.status`` set when the episode ends."""
        if ep.n >= self.max_steps:  # also after a kill between the last move and this line
            self.record(e, "truncated", n=ep.n)
            ep.status = "truncated"
            return
        n = ep.n
        k = jax.random.fold_in(jax.random.fold_in(self.base_key, e), n)
        st = self.state_of(ep)
        a = int(self.act(self.observe(st), k))
        if a == STOP:
            self.record(e, "stop", n=n + 1, action=a)
            ep.status, ep.n = "stop", n + 1
            return
        p6, T_cmd = (np.asarray(x, np.float64) for x in self.target(st, a))
        T = self.go(ep, e, n + 1, T_cmd, "move")
        seen = self.look(ep, e, n + 1) if T is not None else None
        if seen is None:  # undo: back to the recorded pose; the action counts
            back = self.go(ep, e, n + 1, ep.T_R_E, "move (back to the last pose)")
            if back is None:
                self.record(
                    e,
                    "aborted",
                    n=n + 1,
                    action=a,
                    reason="the arm could not be sent back to its last recorded pose",
                )
                ep.status, ep.n = "aborted", n + 1
                return
            self.record(e, "refused", n=n + 1, action=a, T_R_E_cmd=mat(T_cmd))
            ep.n = n + 1
        else:
            self.record(
                e,
                "move",
                n=n + 1,
                action=a,
                T_R_E_cmd=mat(T_cmd),
                T_R_E=mat(T),
                pose6_cmd=p6.tolist(),
                T_C_E_hat=mat(seen[0]),
                frame=seen[1],
            )
            ep.T_R_E, ep.pose6_cmd, ep.T_C_E, ep.frame = T, p6, seen[0], seen[1]
            ep.n = n + 1

    def episode(self, e) -> None:
        """Run episode ``e`` from its recorded state to its end."""
        ep = self.eps[e]
        if ep.T_R_E is None:  # not started: go to the start pose and look
            self.start(ep, e)
        while ep.status is None:
            self.step(ep, e)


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

    ``policy``: ``sj.load_policy(DIR)``. ``starts`` (K, 4, 4): one start pose per episode, or
    a calibration plan (``sj.plan_poses``'s ``Plan``, or the folder ``calibrate.py plan``
    wrote): its poses in visiting order.
    ``session``: the folder (created; resumed if it holds a session of the same identity,
    ``session.json``). ``scene``: the cell's scene for the estimator (default: the
    policy's cell); frames must be of its ``image_size``. ``calibration``: "single",
    "axxb" (``method`` of ``sj.hand_eye``) or "auto" (AX=XB from three tuned poses on, else
    single). ``capture_timeout_s`` / ``move_to_timeout_s``: seconds (None: called on this
    thread, no timeout). ``reach_tol_m`` / ``reach_tol_rad``: how far (metres, radians) a
    reached pose may be from the commanded one before the move counts as failed.
    """
    from tqdm.auto import tqdm

    from squeeze_jax.perception.image_estimators import CallableEstimator, image_estimator

    capture_timeout_s, move_to_timeout_s, tol = _check_arguments(
        calibration=calibration,
        method=method,
        move_to=move_to,
        capture=capture,
        capture_retries=capture_retries,
        seed=seed,
        capture_timeout_s=capture_timeout_s,
        move_to_timeout_s=move_to_timeout_s,
        reach_tol_m=reach_tol_m,
        reach_tol_rad=reach_tol_rad,
    )
    S = check_starts(starts)
    env = make_env(policy.config.env, scene)
    scene = env.scene
    est = image_estimator(estimator) if isinstance(estimator, str) else estimator
    if not hasattr(est, "detect"):
        est = CallableEstimator(est)

    # ---- the session: opened (or checked against its identity) and read back.
    session = Path(session)
    (session / "frames").mkdir(parents=True, exist_ok=True)
    if isinstance(estimator, str):
        est_name = estimator
    else:
        est_name = str(getattr(est, "name", "") or describe(estimator))
    spec = {
        "seed": int(seed),
        "deterministic": bool(deterministic),
        "capture_retries": int(capture_retries),
        "reach_tol_m": tol[0],
        "reach_tol_rad": tol[1],
    }
    sid = open_session(session, identity(policy, est_name, est, scene, S, spec))
    steps = session / "steps.jsonl"
    lines, torn = read_steps(steps)
    eps = replay(lines, S, sid, policy.config.env.max_steps, tol, steps)
    if torn:
        set_aside_torn(steps, torn)

    # ---- the episodes still to run.
    camera = Worker(capture, capture_timeout_s, "the camera")
    mover = Worker(move_to, move_to_timeout_s, "move_to", busy=ArmBusy)
    run = _Run(
        policy,
        env,
        est,
        session,
        sid,
        eps,
        S,
        tol,
        capture_retries,
        seed,
        deterministic,
        camera,
        mover,
    )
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
            run.episode(e)
            bar.update()
            bar.set_postfix(faults=sum(x.faults for x in eps))
    finally:
        bar.close()
        camera.close()
        mover.close()
    return write_result(session, eps, calibration, method, sid)


# --------------------------------------------------------------------------- helpers


def sample_starts(policy, key, k: int, scene=None) -> np.ndarray:
    """``k`` start poses T_R_E (k, 4, 4) from the policy's episode box (``env.reset``)."""
    env = make_env(policy.config.env, scene)
    keys = jax.random.split(jax.random.PRNGKey(key) if isinstance(key, int) else key, k)
    states, _ = jax.jit(jax.vmap(env.reset))(keys)
    if not bool(np.all(np.asarray(states.reset_ok))):
        raise RuntimeError("sample_starts: the episode box gave no valid pose for some keys")
    return np.asarray(states.T_R_E, np.float64)
