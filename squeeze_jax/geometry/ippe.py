"""Planar pose by IPPE (Collins & Bartoli 2014): homographies, the two IPPE poses of a
plane, and ``pnp_square``, the square-marker solver (OpenCV's ``SOLVEPNP_IPPE_SQUARE``).

``planar_starts`` gives ``pnp`` its two planar starts (both branches of the planar
ambiguity) for the points' best-fit plane.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from squeeze_jax.core import se3
from squeeze_jax.core.checks import check_real, concrete_numpy
from squeeze_jax.core.linalg import as_common_dtype, safe_div, solve3_or_zero
from squeeze_jax.geometry.inputs import check_array, check_iters
from squeeze_jax.geometry.lm import lm
from squeeze_jax.geometry.points import (
    MIN_DEPTH,
    all_finite,
    normalize_pixels,
    placeholder,
    sanitize,
    sanitize_K,
    wmean,
)

__all__ = ["pnp_square", "pnp_square_unchecked", "planar_starts"]

# ``pnp_square``: 16 * area / perimeter^2 of the image quad (1 for a square seen
# face-on, ~4 cos(view angle) for a tilted one); below this the marker is edge-on
# (tilted more than ~89.7 degrees from the viewing direction).
_MIN_SQUARENESS = 2e-2
# ``pnp_square``: sin of each corner's turning angle must exceed this for the quad to be
# strictly convex (rules out collinear corners and degenerate quads).
_MIN_CORNER_SIN = 1e-6


def _translation_ls(R, P, xy, w):
    """Translation minimising the algebraic error sum w ||[I | -x_i] (R p_i + t)||^2.

    Linear given R (as in IPPE's ``computeTranslation``); xy are normalised coordinates.
    """
    q = P @ R.T
    x, y = xy[:, 0], xy[:, 1]
    W, Sx, Sy = jnp.sum(w), w @ x, w @ y
    Sxx = w @ (x * x + y * y)
    zero = jnp.zeros_like(W)
    M = jnp.stack(
        [jnp.stack([W, zero, -Sx]), jnp.stack([zero, W, -Sy]), jnp.stack([-Sx, -Sy, Sxx])]
    )
    b1 = x * q[:, 2] - q[:, 0]
    b2 = y * q[:, 2] - q[:, 1]
    rhs = jnp.stack([w @ b1, w @ b2, -(w @ (x * b1 + y * b2))])
    return solve3_or_zero(M, rhs)


# --------------------------------------------------------------------------- #
# Homographies and IPPE (Collins & Bartoli 2014).
# --------------------------------------------------------------------------- #


def _homography_dlt(X, x, w):
    """Weighted normalised DLT homography mapping plane points X (N, 2) to x (N, 2)."""
    W = jnp.sum(w)

    def normaliser(p):
        m = (w @ p) / W
        rms = jnp.sqrt((w @ jnp.sum((p - m) ** 2, -1)) / W)
        s = safe_div(jnp.sqrt(2.0), rms)
        s = jnp.where(s > 0, s, 1.0)
        return m, s

    mX, sX = normaliser(X)
    mx, sx = normaliser(x)
    Xn = (X - mX) * sX
    xn = (x - mx) * sx
    one = jnp.ones_like(Xn[:, 0])
    zero = jnp.zeros_like(one)
    X0, X1, u, v = Xn[:, 0], Xn[:, 1], xn[:, 0], xn[:, 1]
    row1 = jnp.stack([X0, X1, one, zero, zero, zero, -u * X0, -u * X1, -u], -1)
    row2 = jnp.stack([zero, zero, zero, X0, X1, one, -v * X0, -v * X1, -v], -1)
    sw = jnp.sqrt(w)[:, None]
    A = jnp.concatenate([row1 * sw, row2 * sw], axis=0)
    if A.shape[0] < 9:  # static: pad so the SVD yields the 9th right singular vector
        A = jnp.concatenate([A, jnp.zeros((9 - A.shape[0], 9), A.dtype)], axis=0)
    _, _, Vt = jnp.linalg.svd(A, full_matrices=True)
    Hn = Vt[-1].reshape(3, 3)
    z = jnp.zeros_like(sX)
    o = jnp.ones_like(sX)
    To = jnp.stack(
        [jnp.stack([sX, z, -sX * mX[0]]), jnp.stack([z, sX, -sX * mX[1]]), jnp.stack([z, z, o])]
    )
    Ti_inv = jnp.stack(
        [jnp.stack([1 / sx, z, mx[0]]), jnp.stack([z, 1 / sx, mx[1]]), jnp.stack([z, z, o])]
    )
    return Ti_inv @ Hn @ To


def _square_homography(xy, half):
    """Exact homography taking the square corners (-h, h), (h, h), (h, -h), (-h, -h)
    to the normalised image points xy (4, 2): unit-square-to-quad map (Heckbert 1989)
    composed with the square-to-unit-square map."""
    x0, x1, x2, x3 = (xy[i, 0] for i in range(4))
    y0, y1, y2, y3 = (xy[i, 1] for i in range(4))
    sx = x0 - x1 + x2 - x3
    sy = y0 - y1 + y2 - y3
    dx1, dx2, dy1, dy2 = x1 - x2, x3 - x2, y1 - y2, y3 - y2
    den = dx1 * dy2 - dx2 * dy1
    g = safe_div(sx * dy2 - dx2 * sy, den)
    h = safe_div(dx1 * sy - sx * dy1, den)
    one = jnp.ones_like(g)
    Hu = jnp.stack(
        [
            jnp.stack([x1 - x0 + g * x1, x3 - x0 + h * x3, x0]),
            jnp.stack([y1 - y0 + g * y1, y3 - y0 + h * y3, y0]),
            jnp.stack([g, h, one]),
        ]
    )
    inv2h = safe_div(one, 2 * half)
    zero = jnp.zeros_like(g)
    S = jnp.stack(
        [
            jnp.stack([inv2h, zero, 0.5 * one]),
            jnp.stack([zero, -inv2h, 0.5 * one]),
            jnp.stack([zero, zero, one]),
        ]
    )
    return Hu @ S


def _ippe_rotations(H):
    """The two IPPE rotations R_C_P for a homography H from plane (z = 0, origin at the
    point of interest) to normalised image coordinates (Collins & Bartoli 2014)."""
    H = H / jnp.where(H[2, 2] != 0, H[2, 2], 1.0)
    p, q = H[0, 2], H[1, 2]  # image of the plane origin
    j00 = H[0, 0] - H[2, 0] * p
    j01 = H[0, 1] - H[2, 1] * p
    j10 = H[1, 0] - H[2, 0] * q
    j11 = H[1, 1] - H[2, 1] * q

    # Rv: rotation taking the camera z-axis to the ray through (p, q, 1).
    n = jnp.sqrt(p * p + q * q + 1.0)
    ax, ay, az = p / n, q / n, 1.0 / n
    d = 1.0 / (1.0 + az)
    Rv = jnp.stack(
        [
            jnp.stack([1.0 - ax * ax * d, -ax * ay * d, ax]),
            jnp.stack([-ax * ay * d, 1.0 - ay * ay * d, ay]),
            jnp.stack([-ax, -ay, 1.0 - (ax * ax + ay * ay) * d]),
        ]
    )
    b00 = Rv[0, 0] - p * Rv[2, 0]
    b01 = Rv[0, 1] - p * Rv[2, 1]
    b10 = Rv[1, 0] - q * Rv[2, 0]
    b11 = Rv[1, 1] - q * Rv[2, 1]
    det = b00 * b11 - b01 * b10
    det = jnp.where(det != 0, det, 1.0)
    i00, i01, i10, i11 = b11 / det, -b01 / det, -b10 / det, b00 / det
    a00 = i00 * j00 + i01 * j10
    a01 = i00 * j01 + i01 * j11
    a10 = i10 * j00 + i11 * j10
    a11 = i10 * j01 + i11 * j11
    # Largest singular value of A.
    s00 = a00 * a00 + a01 * a01
    s01 = a00 * a10 + a01 * a11
    s11 = a10 * a10 + a11 * a11
    gamma2 = 0.5 * (s00 + s11 + jnp.sqrt((s00 - s11) ** 2 + 4.0 * s01 * s01))
    gamma = jnp.sqrt(jnp.where(gamma2 > 0, gamma2, 1.0))
    r00, r01, r10, r11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
    c0 = jnp.sqrt(jnp.maximum(1.0 - r00 * r00 - r10 * r10, 0.0))
    c1 = jnp.sqrt(jnp.maximum(1.0 - r01 * r01 - r11 * r11, 0.0))
    c1 = jnp.where(r00 * r01 + r10 * r11 > 0, -c1, c1)

    def complete(c0, c1):
        col0 = jnp.stack([r00, r10, c0])
        col1 = jnp.stack([r01, r11, c1])
        return Rv @ jnp.stack([col0, col1, jnp.cross(col0, col1)], axis=-1)

    return complete(c0, c1), complete(-c0, -c1)


def planar_starts(P, xy, w):
    """Both IPPE poses for the best-fit plane of P (exact for planar P), from its
    conditioned DLT homography. Returns (R (2, 3, 3), t (2, 3))."""
    c = wmean(P, w)
    Pc = P - c
    cov = (Pc * w[:, None]).T @ Pc
    _, V = jnp.linalg.eigh(cov)  # ascending eigenvalues
    e1, e2 = V[:, 2], V[:, 1]
    B = jnp.stack([e1, e2, jnp.cross(e1, e2)], axis=-1)  # plane frame axes in X
    H = _homography_dlt(Pc @ B[:, :2], xy, w)
    Rs = jnp.stack(_ippe_rotations(H)) @ B.T
    return Rs, jax.vmap(lambda R: _translation_ls(R, P, xy, w))(Rs)


# --------------------------------------------------------------------------- #
# Square markers.
# --------------------------------------------------------------------------- #


def _square_corners(side):
    h = 0.5 * side
    z = jnp.zeros_like(h)
    return jnp.stack(
        [jnp.stack([-h, h, z]), jnp.stack([h, h, z]), jnp.stack([h, -h, z]), jnp.stack([-h, -h, z])]
    )


def _quad_ok(uv):
    """Strictly convex, simple quad (either orientation) that is not seen edge-on."""
    e = jnp.roll(uv, -1, axis=0) - uv  # edges i -> i+1
    en = jnp.roll(e, -1, axis=0)
    cross = e[:, 0] * en[:, 1] - e[:, 1] * en[:, 0]
    lens = jnp.linalg.norm(e, axis=-1)
    sin = safe_div(cross, lens * jnp.roll(lens, -1))
    convex = jnp.all(sin > _MIN_CORNER_SIN) | jnp.all(sin < -_MIN_CORNER_SIN)
    area = 0.5 * jnp.abs(
        jnp.sum(uv[:, 0] * jnp.roll(uv[:, 1], -1) - jnp.roll(uv[:, 0], -1) * uv[:, 1])
    )
    perim = jnp.sum(lens)
    squareness = safe_div(16.0 * area, perim * perim)
    return convex & (squareness >= _MIN_SQUARENESS)


def _pnp_square_single(K, side, uv, max_rms, *, iters):
    dtype = uv.dtype
    finite = all_finite(uv, side) & (side > 0)
    K, K_ok = sanitize_K(K)
    uv = sanitize(uv)
    side = jnp.where(jnp.isfinite(side) & (side > 0), side, 1.0)
    xy = normalize_pixels(K, uv)
    P = _square_corners(side)
    w = jnp.ones((4,), dtype)

    Ra, Rb = _ippe_rotations(_square_homography(xy, 0.5 * side))
    R0 = jnp.stack([Ra, Rb])
    t0 = jnp.stack([_translation_ls(Ra, P, xy, w), _translation_ls(Rb, P, xy, w)])
    Rs, ts, costs = lm(K, P, uv, w, R0, t0, iters)
    swap = costs[1] < costs[0]
    order = jnp.where(swap, jnp.array([1, 0]), jnp.array([0, 1]))
    Ts = se3.make_unchecked(Rs[order], ts[order])
    cost = costs[order[0]]

    rms = jnp.sqrt(cost / 4.0)
    z = (P @ Ts[0, :3, :3].T + Ts[0, :3, 3])[:, 2]
    valid = (
        finite & K_ok & _quad_ok(uv) & jnp.all(z > MIN_DEPTH) & (rms <= max_rms) & all_finite(Ts)
    )
    ph = placeholder(dtype)
    return jnp.where(valid, Ts[0], ph), jnp.where(valid, Ts[1], ph), valid


@functools.partial(jax.jit, static_argnames=("iters",))
def pnp_square_unchecked(K, side, uv, max_rms_px=2.0, *, iters: int = 15):
    """Batched square-marker IPPE without input checks: (T_C_M, T_C_M_alt, valid)."""
    f = functools.partial(_pnp_square_single, iters=iters)
    max_rms_px = jnp.asarray(max_rms_px, dtype=uv.dtype)
    return jnp.vectorize(f, signature="(3,3),(),(4,2),()->(4,4),(4,4),()")(K, side, uv, max_rms_px)


def pnp_square(K, side, uv, *, iters: int = 15, max_rms_px: float = 2.0):
    """Pose of a square marker from its 4 corner pixels (IPPE, like OpenCV's
    ``SOLVEPNP_IPPE_SQUARE``). Returns ``(T_C_M, T_C_M_alt, valid)``.

    ``K`` (..., 3, 3) intrinsics, ``side`` (...,) or scalar marker side length (m),
    ``uv`` (..., 4, 2) the pixels of the corners, in OpenCV's IPPE_SQUARE order: marker
    points ``(-s/2, s/2, 0)``, ``(s/2, s/2, 0)``, ``(s/2, -s/2, 0)``, ``(-s/2, -s/2, 0)``
    (top-left, top-right, bottom-right, bottom-left seen from the front, +z towards the
    camera). Batch dims broadcast.

    Method: the exact homography of the 4 corners gives, by IPPE (Collins & Bartoli 2014),
    the two poses of the planar two-fold ambiguity; each is refined by ``iters``
    Levenberg-Marquardt steps on the pixel reprojection error (``iters=0`` returns plain
    IPPE, which matches OpenCV's ``SOLVEPNP_IPPE_SQUARE``, itself unrefined). The two
    are sorted by reprojection error, lowest first (``T_C_M``); they coincide when the
    ambiguity collapses.

    ``valid`` (...,) is False for non-finite input, ``side <= 0``, a singular ``K``,
    corners that do not form a strictly convex simple quad (collinear, out of order,
    self-intersecting; either winding is accepted), a marker seen edge-on (quad area below
    2% of a square of equal perimeter), a best pose with a corner at or behind the camera,
    or a reprojection RMS (per corner, pixels) above ``max_rms_px``. Then both poses are
    the placeholder (identity, ``t = (0, 0, 1)``); never NaN. Concrete non-finite input or
    ``side <= 0`` raise ``ValueError``.
    """
    iters = check_iters(iters)
    max_rms_px = check_real("max_rms_px", max_rms_px, positive=True, finite=False)
    K = check_array("K", K, (3, 3))
    side = check_array("side", side, ())
    a = concrete_numpy(side)
    if a is not None and np.any(a <= 0):
        raise ValueError("side: must be > 0")
    uv = check_array("uv", uv, (4, 2))
    K, side, uv = as_common_dtype(K, side, uv)
    return pnp_square_unchecked(K, side, uv, max_rms_px, iters=iters)
