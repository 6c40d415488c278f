"""Is the arm still when an image is taken? The tool's speed around each stamp, and the
still periods a recording's samples are taken from (one per period).

A calibration sample pairs an image with the tool pose at its stamp. While the arm moves,
any offset between the camera's clock and the robot's (a few ms to tens of ms without
hardware sync) shifts the pose the image is paired with by ``speed x offset``, and the
image blurs. So a sample is taken only where the tool is still over a window around the
stamp (``window`` s): the tool's pose is looked up at ``GRID`` evenly spaced times across
the window and the largest speed between neighbours, linear (m/s) and angular (rad/s),
must be below ``max_speed`` / ``max_angular_speed``. The defaults (5 mm/s, 0.5 deg/s) keep
the pairing error of a 20 ms clock offset below 0.1 mm and 0.01 deg.

Still images form one *still period* while the tool stays within ``PERIOD_TOL_M`` /
``PERIOD_TOL_RAD`` of the period's first image (``still_periods``); a sample is the image
nearest the period's middle in time (``by_middle``: the farthest from the motion on either
side).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from squeeze_jax.recorded.bag.tf import TFTree

__all__ = [
    "GRID",
    "MAX_ANGULAR_SPEED",
    "MAX_SPEED",
    "PERIOD_TOL_M",
    "PERIOD_TOL_RAD",
    "WINDOW_S",
    "Motion",
    "by_middle",
    "still_periods",
    "tool_motion",
]

WINDOW_S = 0.5
MAX_SPEED = 0.005  # m/s
MAX_ANGULAR_SPEED = float(np.deg2rad(0.5))  # rad/s
GRID = 11  # lookups across the window
PERIOD_TOL_M = 1e-3
PERIOD_TOL_RAD = float(np.deg2rad(0.1))


@dataclasses.dataclass(frozen=True)
class Motion:
    """Per image: ``speed`` (M,) m/s and ``angular_speed`` (M,) rad/s, the largest over the
    window; ``known`` (M,) whether every lookup in the window succeeded (else the speeds
    are NaN and ``why`` says which edge was stale)."""

    speed: np.ndarray
    angular_speed: np.ndarray
    known: np.ndarray
    why: list


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    c = (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0) / 2.0  # trace(Ra^T Rb)
    return np.arccos(np.clip(c, -1.0, 1.0))


def tool_motion(
    tf: TFTree, base: str, tool: str, stamps, *, window: float = WINDOW_S, max_age: float = 0.05
) -> Motion:
    """The tool's largest linear and angular speed in ``base`` over ``stamps +- window/2``
    (``GRID`` lookups each, all at once)."""
    stamps = np.asarray(stamps, float)
    offs = np.linspace(-window / 2, window / 2, GRID)
    times = (stamps[:, None] + offs[None]).ravel()
    lk = tf.lookup(base, tool, times, max_age=max_age)
    M = stamps.size
    T = lk.T.reshape(M, GRID, 4, 4)
    ok = lk.ok.reshape(M, GRID).all(axis=1)
    dt = offs[1] - offs[0]
    v = np.linalg.norm(np.diff(T[:, :, :3, 3], axis=1), axis=-1).max(axis=1) / dt
    w = _angle(T[:, :-1, :3, :3], T[:, 1:, :3, :3]).max(axis=1) / dt
    why = []
    for m in range(M):
        if ok[m]:
            why.append("")
        else:
            k = int(np.flatnonzero(~lk.ok.reshape(M, GRID)[m])[0])
            why.append(
                f"{lk.why[m * GRID + k]} (within the +-{window / 2:g} s window the motion "
                "check needs)"
            )
    return Motion(np.where(ok, v, np.nan), np.where(ok, w, np.nan), ok, why)


def still_periods(stamps, T_R_E, still) -> np.ndarray:
    """(M,) int: each still image's period index (-1 where not still).

    ``stamps`` (M,) sorted, ``T_R_E`` (M, 4, 4) the tool poses there, ``still`` (M,) bool.
    A period runs over consecutive still images whose pose stays within the tolerances of
    the period's first image; an image that is not still ends it."""
    stamps = np.asarray(stamps, float)
    period = np.full(stamps.size, -1)
    p, first = -1, None
    for m in range(stamps.size):
        if not still[m]:
            first = None
            continue
        if first is not None:
            dt = np.linalg.norm(T_R_E[m, :3, 3] - T_R_E[first, :3, 3])
            dr = _angle(T_R_E[m, :3, :3], T_R_E[first, :3, :3])
            if dt > PERIOD_TOL_M or dr > PERIOD_TOL_RAD:
                first = None
        if first is None:
            p, first = p + 1, m
        period[m] = p
    return period


def by_middle(stamps, period) -> list[np.ndarray]:
    """Per period, its images' indices, nearest the period's middle in time first (the
    image a sample is taken from, and the next ones to try if it is blurred)."""
    stamps = np.asarray(stamps, float)
    out = []
    for k in range(int(period.max(initial=-1)) + 1):
        idx = np.flatnonzero(period == k)
        mid = 0.5 * (stamps[idx[0]] + stamps[idx[-1]])
        out.append(idx[np.argsort(np.abs(stamps[idx] - mid), kind="stable")])
    return out
