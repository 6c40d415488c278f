"""The enclosing capsule of a mesh: how ``load_scene`` turns a mesh collision geom into a
capsule (numpy, and scipy's Qhull to drop interior vertices; no JAX).

MuJoCo collides a mesh geom by the convex hull of its vertices, so a capsule (convex) that
contains every vertex contains what MuJoCo collides, and the distance between two such
capsules is never above MuJoCo's distance between the meshes: a collision flag from the
capsules can come early, never late.

``enclosing_capsule(vertices (N, 3)) -> (a (3,), b (3,), radius)``, in the vertices' frame:

1. Keep the vertices of the convex hull (Qhull; all vertices if the mesh is flat).
2. Axis: of the three principal axes (eigenvectors of the hull vertices' covariance) the
   one with the smallest capsule volume (3, below), then refined by a pattern search over
   directions (8 around the current axis, the step halved from 0.1 to 1e-7 rad) that only
   accepts a smaller volume, so the result is never bigger than the principal axis's own
   capsule.
3. For an axis u: the axis line goes through the centre of the smallest circle enclosing
   the vertices projected on the plane normal to u (an active-set method, ``_min_circle``,
   warm-started from the previous axis's support points); each vertex i has
   an axial coordinate a_i and a distance r_i from that line. For a radius R >= max r_i
   the shortest segment whose R-neighbourhood holds vertex i must meet
   [a_i - h_i, a_i + h_i], h_i = sqrt(R^2 - r_i^2), for every i: the segment
   [lo, hi] = [min_i(a_i + h_i), max_i(a_i - h_i)] (a sphere at the midpoint if lo > hi).
   R is chosen on a grid from max r_i up to the radius of an enclosing sphere centred on the
   axis, for the smallest volume pi R^2 (hi - lo) + 4/3 pi R^3.
4. The radius is finally raised to the largest vertex-to-segment distance (floating point
   never leaves a vertex out) and containment is asserted with a margin of 1e-9.

A capsule point cloud (vertices on a capsule surface) gives back that capsule; a box gives
at most the box rule of ``scene._capsule_of_geom`` (its longest axis, radius
sqrt(h2^2 + h3^2)) or smaller (a sphere for a cube). ``tests/robot/test_mesh_geoms.py``
measures both.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["enclosing_capsule", "geom_capsule", "capsule_volume", "segment_point_distance"]

_MARGIN = 1e-9  # m: every vertex within radius + this of the segment (asserted)
_R_GRID = 48  # radii tried between the tightest and an enclosing sphere's


def capsule_volume(a, b, radius) -> float:
    """Volume of the capsule of segment [a, b] (3,) and ``radius``."""
    length = float(np.linalg.norm(np.asarray(b, float) - np.asarray(a, float)))
    return float(np.pi * radius**2 * length + 4.0 / 3.0 * np.pi * radius**3)


def segment_point_distance(a, b, points) -> np.ndarray:
    """(N,) distances of ``points`` (N, 3) from the segment [a, b] (3,)."""
    a, b, p = (np.asarray(x, np.float64) for x in (a, b, points))
    d = b - a
    dd = float(d @ d)
    t = np.zeros(len(p)) if dd == 0.0 else np.clip((p - a) @ d / dd, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * d), axis=-1)


def enclosing_capsule(vertices) -> tuple[np.ndarray, np.ndarray, float]:
    """Segment endpoints a, b (3,) float64 and radius of a capsule containing every vertex
    of ``vertices`` (N, 3), in the vertices' frame (see the module docstring). Results are
    cached by the vertices' bytes (a mesh shared by several geoms is fitted once)."""
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"vertices: need a finite (N, 3) array, got shape {v.shape}")
    a, b, r = _fit_cached(v.tobytes(), len(v))
    return a.copy(), b.copy(), r


def geom_capsule(m, g: int) -> tuple[np.ndarray, np.ndarray, float, str]:
    """The enclosing capsule of mesh geom ``g`` of a compiled ``MjModel``, in the geom's
    frame (``m.geom_pos/geom_quat`` in its body), and a name for it: the geom's, else its
    mesh's, else the geom's index. MuJoCo stores the compiled vertices
    ``m.mesh_vert[m.mesh_vertadr[id]:][:m.mesh_vertnum[id]]`` centred and aligned in the
    geom's frame (it folds the mesh's own offset, ``mesh_pos/quat``, into the geom's pose;
    tests/robot/test_mesh_geoms.py checks it against ``mj_geomDistance``)."""
    mesh = int(m.geom_dataid[g])
    adr, num = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
    a, b, r = enclosing_capsule(m.mesh_vert[adr : adr + num])
    return a, b, r, m.geom(g).name or m.mesh(mesh).name or str(g)


@functools.lru_cache(maxsize=256)
def _fit_cached(raw: bytes, n: int):
    v = np.frombuffer(raw, dtype=np.float64).reshape(n, 3)
    hull = _hull_vertices(v)
    u0 = min(_principal_axes(hull), key=lambda u: _capsule_on_axis(hull, u)[3])
    a, b, r, *_ = _capsule_on_axis(hull, _refine_axis(hull, u0))
    r = max(r, float(segment_point_distance(a, b, v).max()))
    worst = float((segment_point_distance(a, b, v) - r).max())
    if worst > _MARGIN:  # cannot happen (r was just raised); kept under python -O too
        raise AssertionError(f"enclosing_capsule: a vertex is {worst:.3g} m outside")
    return a, b, r


def _hull_vertices(v: np.ndarray) -> np.ndarray:
    """The vertices of the convex hull (all of them where Qhull cannot build one)."""
    if len(v) < 5:
        return v
    try:
        from scipy.spatial import ConvexHull

        return v[ConvexHull(v).vertices]
    except Exception:  # flat or degenerate point sets (QhullError)
        return v


def _principal_axes(v: np.ndarray) -> list[np.ndarray]:
    """The eigenvectors of the points' covariance, largest eigenvalue first."""
    c = v - v.mean(0)
    w, e = np.linalg.eigh(c.T @ c)
    return [e[:, i] for i in np.argsort(w)[::-1]]


def _basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing ``u`` to an orthonormal basis."""
    t = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = np.cross(u, t)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def _refine_axis(v: np.ndarray, u: np.ndarray, step: float = 0.1, tol: float = 1e-7):
    """Pattern search on the unit sphere for the axis of the smallest capsule volume: 8
    directions around the current axis at angle ``step``, the first better one taken, the
    step halved when none is better."""
    *_, best, hint = _capsule_on_axis(v, u)
    angles = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    for _ in range(1000):
        if step < tol:
            break
        e1, e2 = _basis(u)
        for th in angles:
            w = u + np.tan(step) * (np.cos(th) * e1 + np.sin(th) * e2)
            w /= np.linalg.norm(w)
            *_, vol, sup = _capsule_on_axis(v, w, hint)
            if vol < best * (1 - 1e-13):
                best, u, hint = vol, w, sup
                break
        else:
            step /= 2
    return u


def _capsule_on_axis(v: np.ndarray, u: np.ndarray, hint=()):
    """The smallest-volume capsule along direction ``u`` (see the module docstring, 3):
    endpoints a, b (3,), radius, volume, and the indices of the points the axis circle
    rests on (``hint`` for the next, nearby axis)."""
    e1, e2 = _basis(u)
    p2 = np.stack([v @ e1, v @ e2], -1)
    c2, _, support = _min_circle(p2, hint)
    ax = v @ u
    r = np.linalg.norm(p2 - c2, axis=-1)
    r_min = float(r.max())
    mid = 0.5 * (ax.min() + ax.max())
    r_sphere = float(np.sqrt(r**2 + (ax - mid) ** 2).max())  # a sphere on the axis holds all
    R = r_min + (r_sphere - r_min) * np.linspace(0.0, 1.0, _R_GRID)[:, None] ** 2
    h = np.sqrt(np.maximum(R**2 - r[None] ** 2, 0.0))
    hi, lo = (ax - h).max(-1), (ax + h).min(-1)
    R = R[:, 0]
    vol = np.pi * R**2 * np.maximum(hi - lo, 0.0) + 4.0 / 3.0 * np.pi * R**3
    k = int(np.argmin(vol))
    s_lo, s_hi = (lo[k], hi[k]) if lo[k] <= hi[k] else ((lo[k] + hi[k]) / 2,) * 2
    base = c2[0] * e1 + c2[1] * e2
    return base + s_lo * u, base + s_hi * u, float(R[k]), float(vol[k]), support


def _min_circle(p: np.ndarray, first=()) -> tuple[np.ndarray, float, tuple[int, ...]]:
    """Smallest circle enclosing the 2-D points ``p`` (N, 2): centre (2,), radius and the
    indices of the (up to 3) points it rests on.

    An active-set method: the smallest circle of a support set (<= 3 points, by trying
    every pair and triple), then the point farthest from its centre joins the set if it
    lies outside, and the set is cut back to the new circle's support; the radius grows at
    each step, so this ends, at the smallest circle of all the points. ``first`` (the
    support of a nearby problem) starts the set, else the two points farthest apart along
    x. The radius returned is the largest distance from the centre, so every point is
    inside whatever the rounding."""
    n = len(p)
    eps = 1e-12 * max(float(np.abs(p).max()), 1e-300)
    sup = [int(i) for i in dict.fromkeys(first) if 0 <= int(i) < n]
    if not sup:
        sup = list(dict.fromkeys([int(np.argmin(p[:, 0])), int(np.argmax(p[:, 0]))]))
    c, r, sup = _small_circle(p, sup, eps)
    for _ in range(10 * n + 10):
        d = np.linalg.norm(p - c, axis=-1)
        f = int(np.argmax(d))
        if d[f] <= r + eps or f in sup:
            break
        c, r, sup = _small_circle(p, [*sup, f], eps)
    return c, float(np.linalg.norm(p - c, axis=-1).max()), tuple(sup)


def _small_circle(p, idx, eps):
    """Smallest circle of the <= 4 points ``p[idx]``: centre, radius, its support."""
    if len(idx) == 1:
        return p[idx[0]].copy(), 0.0, list(idx)
    best = None
    m = len(idx)
    cands = [(idx[a], idx[b]) for a in range(m) for b in range(a + 1, m)]
    cands += [
        (idx[a], idx[b], idx[c]) for a in range(m) for b in range(a + 1, m) for c in range(b + 1, m)
    ]
    for cand in cands:
        if len(cand) == 2:
            c = (p[cand[0]] + p[cand[1]]) / 2
            r = float(np.linalg.norm(p[cand[0]] - p[cand[1]])) / 2
        else:
            c, r = _circle3(*(p[i] for i in cand))
        if best is not None and r >= best[1]:
            continue
        if all(np.linalg.norm(p[i] - c) <= r + eps for i in idx):
            best = (c, r, list(cand))
    if best is None:  # rounding: fall back on a circle that holds them all
        c = p[idx].mean(0)
        best = (c, float(np.linalg.norm(p[idx] - c, axis=-1).max()), list(idx))
    return best


def _circle3(a, b, c) -> tuple[np.ndarray, float]:
    """Circumcircle of three points (the widest pair's circle if they are collinear)."""
    bx, by = b - a
    cx, cy = c - a
    d = 2.0 * (bx * cy - by * cx)
    if abs(d) < 1e-18:
        pairs = [(a, b), (a, c), (b, c)]
        p, q = max(pairs, key=lambda pq: np.linalg.norm(pq[0] - pq[1]))
        return (p + q) / 2, float(np.linalg.norm(p - q)) / 2
    ux = (cy * (bx * bx + by * by) - by * (cx * cx + cy * cy)) / d
    uy = (bx * (cx * cx + cy * cy) - cx * (bx * bx + by * by)) / d
    centre = a + np.array([ux, uy])
    return centre, float(np.hypot(ux, uy))
