"""Typed fields for the files users write: manifests, cell files, industrial_calibration.

One place says what a field of a user's file may hold, so that every reader refuses the
same mistakes with the same words: the wrong type (``true`` is not a number, ``"5x7"`` is
not two integers), a value out of its range or in the wrong unit (lengths are metres,
angles radians, intrinsics pixels), a key nobody reads (``camera.k1`` would otherwise be
silently ignored), a key that is missing. Each check raises the reader's own error class
(``ManifestError``, ``CellError``: both ``SchemaError``, a ``ValueError``) with the file
and the field first::

    rec.yaml: camera.fx: a number > 0 (pixels), got True

``load_yaml`` reads a YAML file the safe way: no Python tags (``!!python/object``), no
file larger than ``max_bytes``, and no alias bomb (anchors and aliases are allowed, but a
document whose aliases would expand to more than ``max_nodes`` nodes, or refer to
themselves, is refused before anything is built).
"""

from __future__ import annotations

import math
import numbers
import stat
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SchemaError", "Fields", "load_yaml", "read_text", "inside", "intrinsics_problem"]

MAX_BYTES = 64 * 2**20  # a manifest or cell file larger than this is not one
MAX_NODES = 200_000  # YAML nodes after expanding every alias


class SchemaError(ValueError):
    """A user's file that cannot be used; the message starts with the file and the field."""


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)


def _is_integer(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool | np.bool_)


class Fields:
    """Checks of one file's fields; ``where`` names the file, ``error`` is the class raised.

    Every method takes the field's dotted name and its value and returns the value as the
    reader uses it (a float, an int, a numpy array, a dict) or raises ``error`` with
    ``"{where}: {field}: {what was expected}, got {value!r}"``.
    """

    def __init__(self, where: str, error: type[SchemaError] = SchemaError):
        self.where = str(where)
        self.error = error

    def fail(self, field: str, msg: str) -> SchemaError:
        """The error to raise for ``field`` (returned, so that callers ``raise`` it)."""
        return self.error(f"{self.where}: {field}: {msg}")

    # ------------------------------------------------------------------ containers

    def mapping(self, field: str, v, *, required=(), optional=(), what: str = "") -> dict:
        """A mapping with every key of ``required`` and no key outside ``required`` and
        ``optional`` (a key nobody reads is a mistake: a misspelt or unsupported field)."""
        known = tuple(required) + tuple(optional)
        if not isinstance(v, dict):
            want = what or f"a mapping with keys {list(known)}"
            raise self.fail(field, f"{want}, got {_short(v)}")
        pre = f"{field}." if field else ""
        for k in v:
            if not isinstance(k, str):
                raise self.fail(f"{pre}{k!r}", f"keys are names, got {_short(k)}")
        unknown = [k for k in v if k not in known]
        if unknown:
            raise self.fail(f"{pre}{unknown[0]}", f"unknown key (known here: {', '.join(known)})")
        for k in required:
            if k not in v:
                raise self.fail(f"{pre}{k}", f"missing (required here: {', '.join(required)})")
        return v

    def sequence(self, field: str, v, *, min_len: int = 0, what: str = "a list") -> list:
        if not isinstance(v, list | tuple):
            raise self.fail(field, f"{what}, got {_short(v)}")
        if len(v) < min_len:
            raise self.fail(field, f"{what} of at least {min_len} item(s), got {len(v)}")
        return list(v)

    # ------------------------------------------------------------------ scalars

    def number(
        self,
        field: str,
        v,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        hi_open: bool = False,
        unit: str = "",
        hint: str = "",
    ) -> float:
        """A finite real number (not a bool, not a string) in [lo, hi] (open ends if
        asked); ``unit`` is said in the message, ``hint`` added when out of range."""
        rng = _range(lo, hi, lo_open, hi_open)
        want = f"a number{rng}" + (f" ({unit})" if unit else "")
        if not _is_number(v) or not math.isfinite(float(v)):
            raise self.fail(field, f"{want}, got {_short(v)}")
        x = float(v)
        below = lo is not None and (x <= lo if lo_open else x < lo)
        above = hi is not None and (x >= hi if hi_open else x > hi)
        if below or above:
            raise self.fail(field, f"{want}, got {x!r}" + (f"; {hint}" if hint else ""))
        return x

    def integer(
        self, field: str, v, *, lo: int | None = None, hi: int | None = None, unit: str = ""
    ) -> int:
        """An integer (``5``, not ``5.0``, ``"5"`` or ``true``) in [lo, hi]."""
        want = f"an integer{_range(lo, hi, False, False)}" + (f" ({unit})" if unit else "")
        if not _is_integer(v):
            raise self.fail(field, f"{want}, got {_short(v)}")
        x = int(v)
        if (lo is not None and x < lo) or (hi is not None and x > hi):
            raise self.fail(field, f"{want}, got {x}")
        return x

    def string(self, field: str, v, *, choices=None, what: str = "a name") -> str:
        if not isinstance(v, str) or not v:
            raise self.fail(field, f"{what}, got {_short(v)}")
        if choices is not None and v not in choices:
            raise self.fail(field, f"one of {list(choices)}, got {v!r}")
        return v

    def boolean(self, field: str, v) -> bool:
        if not isinstance(v, bool | np.bool_):
            raise self.fail(field, f"true or false, got {_short(v)}")
        return bool(v)

    # ------------------------------------------------------------------ arrays

    def numbers(
        self,
        field: str,
        v,
        n: int | tuple[int, ...],
        *,
        lo: float | None = None,
        hi: float | None = None,
        what: str = "",
        integers: bool = False,
    ) -> np.ndarray:
        """A list of exactly ``n`` finite numbers (each not a bool or a string), or nested
        lists of shape ``n``, each in [lo, hi]; float64 (int64 with ``integers``)."""
        shape = (n,) if isinstance(n, int) else tuple(n)
        kind = "integers" if integers else "numbers"
        want = what or (
            f"{shape[0]} {kind}" if len(shape) == 1 else f"a {'x'.join(map(str, shape))} array"
        )
        flat = _flatten(v, shape)
        ok_type = _is_integer if integers else _is_number
        if flat is None or not all(ok_type(x) for x in flat):
            raise self.fail(field, f"{want}, got {_short(v)}")
        a = np.asarray(flat, np.int64 if integers else np.float64).reshape(shape)
        if not np.all(np.isfinite(a)):
            raise self.fail(field, f"{want}, finite, got {_short(v)}")
        if (lo is not None and np.any(a < lo)) or (hi is not None and np.any(a > hi)):
            raise self.fail(field, f"{want}{_range(lo, hi, False, False)}, got {_short(v)}")
        return a


def _range(lo, hi, lo_open, hi_open) -> str:
    if lo is None and hi is None:
        return ""
    if hi is None:
        return f" {'>' if lo_open else '>='} {lo:g}"
    if lo is None:
        return f" {'<' if hi_open else '<='} {hi:g}"
    return f" in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def _flatten(v, shape) -> list | None:
    """The leaves of nested lists of exactly ``shape``, or None."""
    if not shape:
        return None if isinstance(v, list | tuple | dict | str) else [v]
    if not isinstance(v, list | tuple) or len(v) != shape[0]:
        return None
    out: list = []
    for x in v:
        f = _flatten(x, shape[1:])
        if f is None:
            return None
        out.extend(f)
    return out


def _short(v, n: int = 80) -> str:
    s = repr(v)
    return s if len(s) <= n else s[: n - 3] + "..."


# --------------------------------------------------------------------------- intrinsics

# Principal point within this share of the width / height from the image centre. Real
# cameras are within a few per cent (the RealSense D435 colour camera at 640x480: 0.1 % and
# 1 %; the Azure Kinect at 1280x720: 0.1 % and 1 %; the shared ChArUco recording's camera at
# 1600x1200: 0.6 % and 2.3 %); 10 % leaves four times that, and refuses intrinsics kept
# for images that were since resized by 0.8 or less, or written in another order.
PRINCIPAL_POINT_TOL = 0.10
FOV_DEG = (3.0, 175.0)  # horizontal field of view of any camera a calibration uses
ASPECT = (0.5, 2.0)  # fy / fx (pixels are square to within a few per cent)


def intrinsics_problem(fx, fy, cx, cy, width, height) -> str | None:
    """Why pinhole intrinsics (pixels, OpenCV's convention: pixel centres at integers) are
    implausible for a ``width`` x ``height`` image, or None when they are plausible.

    The principal point must lie inside the image and within ``PRINCIPAL_POINT_TOL`` of
    its centre; ``fy / fx`` in ``ASPECT``; the horizontal field of view in ``FOV_DEG``.
    The message names the likely cause: images resized after the intrinsics were measured
    (with the scale that would fit them), intrinsics given as ``[cx, cy, fx, fy]``, or a
    resolution given as ``[height, width]``.

    >>> intrinsics_problem(614.0, 614.0, 320.4, 244.8, 640, 480) is None
    True
    >>> print(intrinsics_problem(1352.0, 1356.1, 789.7, 627.3, 800, 600))  # doctest: +ELLIPSIS
    the principal point (789.7, 627.3) is outside the 800x600 image; ...
    """
    W, H = float(width), float(height)
    vals = [float(v) for v in (fx, fy, cx, cy)]
    if not (W > 0 and H > 0 and all(math.isfinite(v) for v in vals) and vals[0] > 0):
        return f"need finite intrinsics with fx > 0 and a positive size, got {vals}, {W}x{H}"
    fx, fy, cx, cy = vals
    mx, my = (W - 1) / 2, (H - 1) / 2
    off_x, off_y = abs(cx - mx) / W, abs(cy - my) / H
    causes = []
    # Resized images: the intrinsics fit an image k times this one (cx ~ k mx, cy ~ k my).
    k = (cx + cy + 1) / (mx + my + 1)
    kW, kH = k * W, k * H
    if (
        abs(k - 1) > 0.05
        and abs((cx + 0.5) / kW - 0.5) < 0.05
        and abs((cy + 0.5) / kH - 0.5) < 0.05
    ):
        causes.append(
            f"they fit a {kW:.0f}x{kH:.0f} image (about): were the images resized? "
            f"Then scale fx, fy, cx, cy by {1 / k:.4g}"
        )
    if abs(fx - mx) / W < PRINCIPAL_POINT_TOL and abs(fy - my) / H < PRINCIPAL_POINT_TOL:
        causes.append("fx, fy look like the image centre: given as [cx, cy, fx, fy]?")
    if (
        abs(cx - (H - 1) / 2) / H < PRINCIPAL_POINT_TOL
        and abs(cy - (W - 1) / 2) / W < PRINCIPAL_POINT_TOL
    ):
        causes.append(f"they fit a {H:.0f}x{W:.0f} image: resolution written [height, width]?")
    hint = ("; " + "; ".join(causes)) if causes else ""
    if not (0 <= cx <= W - 1 and 0 <= cy <= H - 1):
        return (
            f"the principal point ({cx:.1f}, {cy:.1f}) is outside the {W:.0f}x{H:.0f} image{hint}"
        )
    if off_x > PRINCIPAL_POINT_TOL or off_y > PRINCIPAL_POINT_TOL:
        return (
            f"the principal point ({cx:.1f}, {cy:.1f}) is {100 * off_x:.0f} % / "
            f"{100 * off_y:.0f} % of the {W:.0f}x{H:.0f} image from its centre (real cameras: "
            f"a few %, accepted: {100 * PRINCIPAL_POINT_TOL:.0f} %){hint}"
        )
    if not (ASPECT[0] <= fy / fx <= ASPECT[1]):
        return f"fy / fx = {fy / fx:.3g}, outside {list(ASPECT)}{hint}"
    fov = math.degrees(2 * math.atan(W / (2 * fx)))
    if not (FOV_DEG[0] <= fov <= FOV_DEG[1]):
        return (
            f"fx = {fx:.1f} px gives a {fov:.1f} deg horizontal field of view on a "
            f"{W:.0f} px wide image, outside {list(FOV_DEG)} deg{hint}"
        )
    return None


# --------------------------------------------------------------------------- files


def inside(base: Path, rel, where: str, field: str, error=SchemaError) -> Path:
    """``base / rel`` for a relative path that stays inside ``base`` (no ``..`` out of it,
    no absolute path): a file may name only files beside it."""
    if not isinstance(rel, str) or not rel:
        raise error(f"{where}: {field}: a relative file path, got {_short(rel)}")
    p = Path(rel)
    base_r = Path(base).resolve()
    full = (Path(base) / p).resolve()
    if p.is_absolute() or not full.is_relative_to(base_r):
        raise error(f"{where}: {field}: {rel!r} points outside {base}; give a path inside it")
    return Path(base) / p


def read_text(path, where: str | None = None, error=SchemaError, max_bytes: int = MAX_BYTES):
    """The text of a regular file, refused (``error``, naming the file) if it is missing,
    not a regular file (a folder, a FIFO: reading one would block), larger than
    ``max_bytes``, or not UTF-8."""
    p = Path(path)
    where = str(p) if where is None else where
    try:
        st = p.stat()
    except OSError as e:
        raise error(f"{where}: cannot read ({e.strerror or e})") from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{where}: not a regular file")
    if st.st_size > max_bytes:
        raise error(f"{where}: {st.st_size} bytes; larger than {max_bytes} (not such a file)")
    try:
        return p.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{where}: not UTF-8 text ({e})") from None
    except OSError as e:
        raise error(f"{where}: cannot read ({e.strerror or e})") from None


def load_yaml(
    path, *, where: str | None = None, error=SchemaError, max_nodes: int = MAX_NODES
) -> Any:
    """Parse a YAML file with PyYAML's safe loader, refusing (``error``, naming the file)
    what ``read_text`` refuses, invalid YAML, Python tags, and documents whose aliases
    expand to more than ``max_nodes`` nodes or to themselves."""
    import yaml

    where = str(path) if where is None else where
    text = read_text(path, where, error)
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_expansion(node, max_nodes, where, error)
        return loader.construct_document(node)
    except yaml.constructor.ConstructorError as e:
        raise error(f"{where}: a tag this reader does not build ({_yaml_msg(e)})") from None
    except yaml.YAMLError as e:
        raise error(f"{where}: not valid YAML ({_yaml_msg(e)})") from None
    finally:
        loader.dispose()


def _yaml_msg(e) -> str:
    return " ".join(str(e).split())


def _check_expansion(root, max_nodes: int, where: str, error) -> None:
    """Count the nodes of ``root`` with every alias expanded, without expanding any:
    a node's expanded size is 1 + its children's, memoised by node (aliases share
    nodes). Refuses a count above ``max_nodes`` and a node that contains itself."""
    import yaml

    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        i = id(node)
        if done:
            on_path.discard(i)
            if isinstance(node, yaml.MappingNode):
                kids = [x for kv in node.value for x in kv]
            else:
                kids = node.value
            size[i] = 1 + sum(size[id(k)] for k in kids)
            if size[i] > max_nodes:
                raise error(
                    f"{where}: its aliases expand to more than {max_nodes} YAML nodes; "
                    "not a manifest or cell file (a YAML alias bomb?)"
                )
            continue
        if i in size:
            continue
        if i in on_path:
            raise error(f"{where}: a YAML alias refers to a node that contains it")
        if isinstance(node, yaml.ScalarNode):
            size[i] = 1
            continue
        on_path.add(i)
        stack.append((node, True))
        kids = (
            [x for kv in node.value for x in kv]
            if isinstance(node, yaml.MappingNode)
            else node.value
        )
        for k in kids:
            if id(k) not in size:
                stack.append((k, False))
