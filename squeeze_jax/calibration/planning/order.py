"""A visiting order for planned poses that keeps the joint-space path short.

The cost of a move is its largest joint change (rad): a robot that moves its joints
together takes about that long. From the home configuration the order is the nearest
neighbour's, then improved by 2-opt (reverse any segment that shortens the open path)
until no reversal helps. A plan has 5-20 poses, so this is exact enough and instant.
"""

from __future__ import annotations

import numpy as np

__all__ = ["path_length", "visiting_order"]


def _cost(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    return np.max(np.abs(q_a - q_b), axis=-1)


def path_length(q: np.ndarray, q_start: np.ndarray) -> float:
    """The open path's length (rad, sum of the largest joint change of each move) from
    ``q_start`` (n_joints,) through the rows of ``q`` (n, n_joints) in order."""
    pts = np.concatenate([np.asarray(q_start, float)[None], np.asarray(q, float)])
    return float(np.sum(_cost(pts[1:], pts[:-1])))


def visiting_order(q, q_start) -> np.ndarray:
    """(n,) int: an order of the rows of ``q`` (n, n_joints) from ``q_start`` with a short
    path (nearest neighbour, then 2-opt)."""
    q = np.asarray(q, float)
    pts = np.concatenate([np.asarray(q_start, float)[None], q])
    D = _cost(pts[:, None, :], pts[None, :, :])
    n = len(q)
    left = set(range(1, n + 1))
    tour = [0]
    while left:
        nxt = min(left, key=lambda j: (D[tour[-1], j], j))
        tour.append(nxt)
        left.remove(nxt)
    improved = True
    while improved:
        improved = False
        for i in range(1, n):  # reverse tour[i..j]; tour[0] (the start) stays
            for j in range(i + 1, n + 1):
                a, b = tour[i - 1], tour[i]
                c = tour[j]
                d = tour[j + 1] if j + 1 <= n else None
                before = D[a, b] + (D[c, d] if d is not None else 0.0)
                after = D[a, c] + (D[b, d] if d is not None else 0.0)
                if after < before - 1e-12:
                    tour[i : j + 1] = tour[i : j + 1][::-1]
                    improved = True
    return np.asarray(tour[1:], int) - 1
