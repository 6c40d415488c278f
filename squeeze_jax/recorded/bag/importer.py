"""``from_bag``: a ROS bag read as a calibration recording (a ``Manifest``).

For each image on ``image_topic``, in the order of its header stamp:

1. the tool pose ``T_R_E`` (``base_frame`` -> ``tool_frame``) at the image's stamp, chained
   through the TF tree and interpolated (``bag.tf``); an image whose bracketing transforms
   are farther than ``max_age`` from its stamp, or outside TF's span, is left out as
   **stale TF**;
2. the tool's speed over ``window`` around the stamp (``bag.motion``); above ``max_speed``
   / ``max_angular_speed`` the image is left out as **moving**;
3. consecutive still images form a still period, and one sample is taken per period: the
   image nearest the period's middle, or the next nearest if it is **blurred** (its
   Laplacian variance below ``blur_ratio`` x the median over the images decoded: the
   three nearest the middle of each period);
   the period's other images are left out as **same still period** as that sample.

The target is then found in each sample by ``measure`` as for any recording (a sample
without it is a sample not used, **no target**). Intrinsics come from ``camera_info``
(default: the image topic's sibling ``.../camera_info``) unless ``camera`` gives them.
Header stamps are used, not the bag's receive times (a driver's queue delays the latter);
a topic whose header stamps are all zero falls back to receive times, with a note.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from squeeze_jax.core.schema import Fields
from squeeze_jax.recorded.bag.images import ImageEncodingError, sharpness
from squeeze_jax.recorded.bag.motion import (
    MAX_ANGULAR_SPEED,
    MAX_SPEED,
    WINDOW_S,
    by_middle,
    still_periods,
    tool_motion,
)
from squeeze_jax.recorded.bag.reader import Bag, BagError
from squeeze_jax.recorded.bag.tf import TFError
from squeeze_jax.recorded.manifest import (
    SETUPS,
    Manifest,
    ManifestError,
    Sample,
    check_distances,
    parse_camera,
    parse_target,
)

__all__ = ["BLUR_RATIO", "MAX_AGE_S", "BagManifest", "from_bag"]

MAX_AGE_S = 0.05
BLUR_RATIO = 0.3
_TRY = 3  # images per still period decoded to find a sharp one


@dataclasses.dataclass(frozen=True)
class BagManifest(Manifest):
    """A ``Manifest`` read from a bag, with every image left out (``left_out``: ``[{"image":
    name, "stamp": s, "reason": why}]``), ``notes``, and per sample its ``stamps`` (s)."""

    left_out: tuple = ()
    notes: tuple = ()
    stamps: tuple = ()


def _sibling_info(image_topic: str) -> str:
    head = image_topic.rsplit("/", 1)[0] if "/" in image_topic.strip("/") else ""
    return f"{head}/camera_info"


def from_bag(
    path,
    *,
    base_frame: str,
    tool_frame: str,
    image_topic: str,
    target: dict,
    camera_info_topic: str | None = None,
    camera: dict | None = None,
    setup: str = "eye_to_hand",
    max_age: float = MAX_AGE_S,
    window: float = WINDOW_S,
    max_speed: float = MAX_SPEED,
    max_angular_speed: float = MAX_ANGULAR_SPEED,
    blur_ratio: float = BLUR_RATIO,
    progress: bool = False,
) -> BagManifest:
    """Read the bag at ``path`` (a ROS 1 ``.bag`` or a ROS 2 bag folder, sqlite3 or MCAP)
    as a recording (the module docstring says how the samples are chosen).

    ``target``: a manifest's target mapping (``{type: charuco, dictionary: ..., squares:
    [cols, rows], square_m: ..., marker_m: ...}``, see ``recorded.manifest``); ``camera``:
    a manifest's camera mapping, else the intrinsics of ``camera_info_topic``. Speeds in
    m/s and rad/s, times in s. Raises ``BagError`` (a ``ManifestError``) naming what is
    missing: a topic (with the topics there), frames not connected in TF (with the tree),
    no still period, an image encoding it cannot read.

    Example::

        m = sj.recorded.from_bag("cal.mcap.d", base_frame="base_link", tool_frame="tool0",
                                 image_topic="/camera/color/image_raw",
                                 target={"type": "aruco", "dictionary": "DICT_4X4_50",
                                         "id": 1, "size_m": 0.1})
        cal, _ = sj.recorded.calibrate_manifest(m)
    """
    where = str(path)
    if setup not in SETUPS:
        raise BagError(f"{where}: setup {setup!r}: one of {SETUPS}")
    for name, v in (
        ("max_age", max_age),
        ("window", window),
        ("max_speed", max_speed),
        ("max_angular_speed", max_angular_speed),
    ):
        if not (np.isfinite(v) and v > 0):
            raise BagError(f"{where}: {name} must be a positive number, got {v!r}")
    if not 0 < blur_ratio < 1:
        raise BagError(f"{where}: blur_ratio must lie in (0, 1), got {blur_ratio!r}")
    tgt = parse_target(target, where=f"{where}: target")
    with Bag(path) as bag:
        stamps, received = bag.image_stamps(image_topic)
        if camera is not None:
            K, dist, size = parse_camera(camera, where=f"{where}: camera")
        else:
            info = bag.camera_info(camera_info_topic or _sibling_info(image_topic))
            K, dist, size = info.K, info.dist, info.size
        if stamps.size == 0:
            raise BagError(f"{where}: topic {image_topic!r} holds no images")
        tf = bag.read_tf(progress=progress)
        try:
            tf.path(base_frame, tool_frame)
        except TFError as e:
            raise BagError(f"{where}: {e}") from None
        notes = []
        if not np.any(stamps):
            stamps = received
            notes.append(
                f"{image_topic}: every header stamp is zero; the bag's receive times are used "
                "(they lag the exposure by the driver's queue)"
            )
        order = np.argsort(stamps, kind="stable")
        st = stamps[order]
        names = [f"{int(k):05d}" for k in order]  # the image's index in its topic
        lk = tf.lookup(base_frame, tool_frame, st, max_age=max_age)
        mo = tool_motion(tf, base_frame, tool_frame, st, window=window, max_age=max_age)
        reason = [""] * st.size
        for m in range(st.size):
            if not lk.ok[m]:
                reason[m] = lk.why[m]
            elif not mo.known[m]:
                reason[m] = mo.why[m]
            elif mo.speed[m] > max_speed or mo.angular_speed[m] > max_angular_speed:
                reason[m] = (
                    f"moving: the tool moves at {1e3 * mo.speed[m]:.1f} mm/s and "
                    f"{np.degrees(mo.angular_speed[m]):.2f} deg/s within +-{window / 2:g} s "
                    f"(still: below {1e3 * max_speed:g} mm/s and "
                    f"{np.degrees(max_angular_speed):g} deg/s)"
                )
        still = np.array([r == "" for r in reason])
        if not still.any():
            raise BagError(_no_still(where, reason, mo, max_speed, max_angular_speed))
        period = still_periods(st, lk.T, still)
        cands = by_middle(st, period)
        want = {int(order[i]): i for c in cands for i in c[:_TRY]}
        imgs = {}
        try:
            for k, img in bag.images(image_topic, want):
                imgs[want[k]] = img
        except ImageEncodingError as e:
            raise BagError(f"{where}: {image_topic}: {e}") from None
    sharp = {i: sharpness(img) for i, img in imgs.items()}
    ref = float(np.median(list(sharp.values())))
    samples, sample_stamps = [], []
    for c in cands:
        pick = next((i for i in c[:_TRY] if sharp[i] >= blur_ratio * ref), None)
        for i in c[:_TRY]:
            if i != pick and sharp[i] < blur_ratio * ref:
                reason[i] = (
                    f"blurred: sharpness {sharp[i]:.1f} (variance of the Laplacian) below "
                    f"{blur_ratio:g} x the median {ref:.1f} of the still periods' images"
                )
        if pick is None:
            for i in c[_TRY:]:
                reason[i] = f"still period of blurred images {names[c[0]]}.."
            continue
        for i in c:
            if i != pick and not reason[i]:
                reason[i] = f"same still period as sample {names[pick]} (one sample per period)"
        samples.append(Sample(lk.T[pick], None, None, names[pick], pixels=imgs[pick]))
        sample_stamps.append(float(st[pick]))
    if not samples:
        raise BagError(f"{where}: every still period's images are blurred")
    keep = np.argsort(sample_stamps)
    samples = [samples[i] for i in keep]
    T = np.array([s.T_R_E for s in samples])
    check_distances(Fields(where, ManifestError), "tf", T, f"{base_frame}", range(len(T)))
    left = tuple(
        {"image": names[m], "stamp": float(st[m]), "reason": reason[m]}
        for m in range(st.size)
        if reason[m]
    )
    return BagManifest(
        setup,
        np.asarray(K, float),
        np.asarray(dist, float),
        tgt,
        tuple(samples),
        where,
        size,
        left_out=left,
        notes=tuple(notes),
        stamps=tuple(sorted(sample_stamps)),
    )


def _no_still(where, reason, mo, max_speed, max_angular_speed) -> str:
    stale = sum(r.startswith("stale") for r in reason)
    moving = sum(r.startswith("moving") for r in reason)
    msg = (
        f"{where}: no still period: of {len(reason)} images, {moving} were taken while the "
        f"tool moved and {stale} had stale TF"
    )
    v = mo.speed[np.isfinite(mo.speed)]
    if v.size:
        w = mo.angular_speed[np.isfinite(mo.angular_speed)]
        msg += (
            f"; the slowest tool speed at an image was {1e3 * v.min():.1f} mm/s and "
            f"{np.degrees(w.min()):.2f} deg/s (still: below {1e3 * max_speed:g} mm/s and "
            f"{np.degrees(max_angular_speed):g} deg/s; raise --max-speed if the arm "
            "really holds still)"
        )
    else:
        msg += "; check the frames and --max-age"
    return msg
