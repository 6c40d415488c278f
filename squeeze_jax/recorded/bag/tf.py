"""A TF tree read from a recording: chained lookups, interpolated in time, refused when stale.

``TFTree`` holds every edge of ``/tf`` and ``/tf_static`` as arrays: per ``(parent, child)``
the stamps (s) and the child's pose in the parent (``T_parent_child``: ``translation``,
``rotation`` of ``geometry_msgs/Transform``, quaternion ``[x, y, z, w]``). ``lookup(target,
source, times)`` gives ``T_target_source`` at many times at once, the way tf2's
``lookupTransform(target, source, time)`` does (a point in ``source`` mapped into
``target``), with three differences a calibration needs:

* **interpolated, never extrapolated**: between the two messages that bracket a time, the
  translation linearly and the rotation by slerp (tf2's ``interpolate``); before an edge's
  first or after its last message the lookup fails, as tf2's ``ExtrapolationException``;
* **a maximum age**: a time whose bracketing messages are farther than ``max_age`` from it
  (a gap in ``/tf``: a dropped driver, a paused publisher) fails too, where tf2 would
  interpolate across the gap and pair the image with a pose the arm may never have held
  (easy_handeye #30, #56);
* **vectorised**: one ``searchsorted`` per edge for every time; 100 k messages and 1000
  images take milliseconds (``benchmarks/bag_import.py``).

Static edges (``/tf_static``) hold at every time. A frame has one parent; frames that are
not connected raise ``TFError`` with the tree printed, so a misspelt frame is plain to see.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["TFError", "TFTree", "Lookup", "slerp"]


class TFError(ValueError):
    """A lookup the tree cannot answer (an unknown frame, frames not connected)."""


@dataclasses.dataclass(frozen=True)
class Edge:
    parent: str
    child: str
    stamps: np.ndarray  # (N,) s, sorted; empty for a static edge
    t: np.ndarray  # (N, 3) m
    q: np.ndarray  # (N, 4) [x, y, z, w], unit, signs made continuous

    @property
    def static(self) -> bool:
        return self.stamps.size == 0


@dataclasses.dataclass(frozen=True)
class Lookup:
    """``T`` (M, 4, 4) at each time, ``ok`` (M,) bool, and for a failed time ``why`` (a
    reason naming the edge; "" where ok), ``age`` (M,) the farther bracketing message's
    distance in time (s; 0 on static chains, inf where no message brackets it)."""

    T: np.ndarray
    ok: np.ndarray
    why: list
    age: np.ndarray


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = np.moveaxis(q, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """(..., 4) spherical interpolation of unit quaternions ``[x, y, z, w]`` at ``a`` in
    [0, 1] along the shorter arc (Shoemake 1985), batched."""
    d = np.sum(q0 * q1, axis=-1)
    q1 = np.where(d[..., None] < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    small = s < 1e-9
    s_safe = np.where(small, 1.0, s)
    w0 = np.where(small, 1 - a, np.sin((1 - a) * theta) / s_safe)
    w1 = np.where(small, a, np.sin(a * theta) / s_safe)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _matrix(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    T = np.zeros(t.shape[:-1] + (4, 4))
    T[..., :3, :3] = _quat_to_matrix(q)
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def _inverse(T: np.ndarray) -> np.ndarray:
    R = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = R
    out[..., :3, 3] = -(R @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


class TFTree:
    """The edges of a recording's TF, from ``add`` calls (one per ``TransformStamped``) or
    arrays (``add_edge``). ``lookup`` answers queries; ``describe`` prints the tree."""

    def __init__(self):
        self._raw: dict[tuple[str, str], list] = {}
        self._static: dict[tuple[str, str], tuple] = {}
        self._edges: dict[str, Edge] | None = None  # child -> edge, built on first lookup

    # ------------------------------------------------------------------ building
    def add(self, parent: str, child: str, stamp: float, t, q, *, static: bool = False):
        """One transform: ``child``'s pose in ``parent`` at ``stamp`` (s)."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if static:
            self._static[(parent, child)] = (np.asarray(t, float), np.asarray(q, float))
        else:
            self._raw.setdefault((parent, child), []).append((stamp, *t, *q))
        self._edges = None

    def add_edge(self, parent: str, child: str, stamps, t, q):
        """Many transforms of one edge at once (arrays (N,), (N, 3), (N, 4))."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        rows = np.concatenate(
            [np.asarray(stamps, float)[:, None], np.asarray(t, float), np.asarray(q, float)],
            axis=1,
        )
        self._raw.setdefault((parent, child), []).extend(map(tuple, rows))
        self._edges = None

    def _build(self) -> dict[str, Edge]:
        if self._edges is not None:
            return self._edges
        edges: dict[str, Edge] = {}

        def put(e: Edge):
            if e.child in edges and edges[e.child].parent != e.parent:
                raise TFError(
                    f"frame {e.child!r} has two parents in TF: {edges[e.child].parent!r} and "
                    f"{e.parent!r} (a tree allows one)"
                )
            edges[e.child] = e

        for (p, c), (t, q) in self._static.items():
            put(Edge(p, c, np.zeros(0), t[None], (q / np.linalg.norm(q))[None]))
        for (p, c), rows in self._raw.items():
            if (p, c) in self._static:
                continue  # a static edge also on /tf: the static one holds
            a = np.array(rows, float)
            a = a[np.argsort(a[:, 0], kind="stable")]
            # one message per stamp (a republished duplicate keeps the last)
            keep = np.append(a[1:, 0] != a[:-1, 0], True)
            a = a[keep]
            q = a[:, 4:8] / np.linalg.norm(a[:, 4:8], axis=1, keepdims=True)
            put(Edge(p, c, a[:, 0], a[:, 1:4], q))
        self._edges = edges
        return edges

    # ------------------------------------------------------------------ queries
    @property
    def frames(self) -> list[str]:
        e = self._build()
        return sorted(set(e) | {x.parent for x in e.values()})

    def span(self) -> tuple[float, float] | None:
        """First and last stamp of any dynamic edge (s), or None if all are static."""
        st = [e.stamps for e in self._build().values() if not e.static]
        if not st:
            return None
        return float(min(s[0] for s in st)), float(max(s[-1] for s in st))

    def describe(self) -> str:
        """The tree as indented lines, a root per line at the left, each edge with its
        message count (or ``static``)."""
        edges = self._build()
        kids: dict[str, list[str]] = {}
        for c, e in edges.items():
            kids.setdefault(e.parent, []).append(c)
        roots = sorted({e.parent for e in edges.values()} - set(edges))
        lines = []

        def walk(f, depth):
            for c in sorted(kids.get(f, [])):
                e = edges[c]
                how = "static" if e.static else f"{e.stamps.size} messages"
                lines.append(f"{'  ' * depth}{c}  ({how})")
                walk(c, depth + 1)

        for r in roots:
            lines.append(r)
            walk(r, 1)
        return "\n".join(lines) if lines else "(no transforms)"

    def _chain(self, frame: str) -> list[Edge]:
        """The edges from ``frame`` up to its root (frame's own edge first)."""
        edges = self._build()
        out, seen = [], {frame}
        while frame in edges:
            e = edges[frame]
            out.append(e)
            frame = e.parent
            if frame in seen:
                raise TFError(f"TF has a loop through {frame!r}")
            seen.add(frame)
        return out

    def path(self, target: str, source: str) -> tuple[list[Edge], list[Edge]]:
        """``(up, down)``: the edges from ``source`` up to the frames' common ancestor, and
        from ``target`` up to it. ``TFError`` if a frame is unknown or they are not
        connected, with the tree."""
        target, source = target.lstrip("/"), source.lstrip("/")
        known = set(self.frames)
        for f in (target, source):
            if f not in known:
                raise TFError(
                    f"frame {f!r} is not in TF (frames: {', '.join(sorted(known)) or 'none'})"
                    f"\nthe tree:\n{self.describe()}"
                )
        up, down = self._chain(source), self._chain(target)
        root_s = up[-1].parent if up else source
        root_t = down[-1].parent if down else target
        if root_s != root_t:

            def where(f, root):
                return f"{f!r} is a root" if f == root else f"{f!r} is under {root!r}"

            raise TFError(
                f"frames {target!r} and {source!r} are not connected in TF "
                f"({where(target, root_t)}, {where(source, root_s)})\nthe tree:\n"
                f"{self.describe()}"
            )
        # trim the common part of the two chains
        while up and down and up[-1] is down[-1]:
            up.pop(), down.pop()
        return up, down

    @staticmethod
    def _edge_at(e: Edge, times: np.ndarray, max_age: float):
        """``T_parent_child`` (M, 4, 4) at ``times``, ok (M,), age (M,), why (list)."""
        M = times.size
        if e.static:
            return (
                np.broadcast_to(_matrix(e.t[0], e.q[0]), (M, 4, 4)),
                np.ones(M, bool),
                (np.zeros(M)),
                [""] * M,
            )
        s = e.stamps
        i1 = np.searchsorted(s, times, side="left")
        exact = (i1 < s.size) & (s[np.minimum(i1, s.size - 1)] == times)
        i0 = np.where(exact, i1, i1 - 1)
        inside = (i0 >= 0) & (i1 < s.size)
        i0c, i1c = np.clip(i0, 0, s.size - 1), np.clip(i1, 0, s.size - 1)
        age = np.where(inside, np.maximum(times - s[i0c], s[i1c] - times), np.inf)
        span = s[i1c] - s[i0c]
        a = np.where(span > 0, (times - s[i0c]) / np.where(span > 0, span, 1.0), 0.0)
        t = e.t[i0c] + a[:, None] * (e.t[i1c] - e.t[i0c])
        q = slerp(e.q[i0c], e.q[i1c], a)
        ok = inside & (age <= max_age)
        why = []
        for k in range(M):
            if ok[k]:
                why.append("")
            elif not inside[k]:
                side = "before the first" if i1[k] == 0 else "after the last"
                why.append(
                    f"stale TF: the image is {side} {e.parent}->{e.child} transform "
                    f"(TF there spans {s[0]:.3f}-{s[-1]:.3f} s; no extrapolation)"
                )
            else:
                why.append(
                    f"stale TF: the nearest {e.parent}->{e.child} transforms are "
                    f"{age[k]:.3f} s from the image (max age {max_age:g} s: a gap in /tf)"
                )
        return _matrix(t, q), ok, age, why

    def lookup(self, target: str, source: str, times, *, max_age: float = 0.05) -> Lookup:
        """``T_target_source`` at each of ``times`` (s): the pose of ``source`` in
        ``target`` (tf2's ``lookupTransform(target, source, time)``), chained through every
        intermediate frame, each edge interpolated and checked (the module docstring).
        A time fails if any edge of the chain fails; ``why`` names the first such edge."""
        times = np.atleast_1d(np.asarray(times, float))
        up, down = self.path(target, source)
        M = times.size
        T_root_source = np.broadcast_to(np.eye(4), (M, 4, 4)).copy()
        T_root_target = T_root_source.copy()
        ok = np.ones(M, bool)
        age = np.zeros(M)
        why = [""] * M
        for chain, acc in ((up, "s"), (down, "t")):
            for e in chain:  # from the frame up: T_root_f = T_parent_f ... composed leftwards
                T_e, ok_e, age_e, why_e = self._edge_at(e, times, max_age)
                if acc == "s":
                    T_root_source = T_e @ T_root_source
                else:
                    T_root_target = T_e @ T_root_target
                age = np.maximum(age, age_e)
                for k in np.flatnonzero(ok & ~ok_e):
                    why[k] = why_e[k]
                ok &= ok_e
        T = _inverse(T_root_target) @ T_root_source
        return Lookup(T, ok, why, age)
