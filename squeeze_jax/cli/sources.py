"""The recording ``calibrate.py`` is given, read: ``--manifest`` (a manifest, an
``industrial_calibration`` folder, easy_handeye2's ``.samples``), ``--session`` (a
``sj.deploy`` folder) or ``--bag`` (a ROS bag), each through its ``squeeze_jax.recorded``
reader, with what each leaves out printed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["deploy_closed_form", "read_recording", "yaml_mapping"]


def read_recording(args):
    """The ``Manifest`` the parsed arguments name (``ManifestError`` if it cannot be read);
    a session's or a bag's left-out episodes / images and notes are printed."""
    from squeeze_jax.recorded import (
        from_bag,
        from_easy_handeye,
        from_session,
        load_manifest,
    )

    if args.bag is not None:
        return _read_bag(args, from_bag)
    if args.session is not None:
        m = from_session(
            args.session,
            cell=args.cell,
            estimates="loop" if args.session_estimates else "images",
        )
        print(f"session {args.session}: {len(m.samples)} tuned poses")
        for x in m.left_out:
            print(f"  left out: episode {x['episode']}: {x['reason']}")
        for x in m.notes:
            print(f"  note: {x}")
        return m
    if args.manifest.suffix == ".samples":
        return from_easy_handeye(args.manifest, setup=args.setup)
    return load_manifest(args.manifest)


def deploy_closed_form(session: Path, cal, fixed: str) -> dict | None:
    """With ``--session-estimates``: the closed form of the method ``sj.deploy`` used
    (``result.json``'s, else its default park) on the loop's estimates, i.e. what
    ``DeployResult.T_C_R`` holds; printed, and returned for calibration.json."""
    import json

    from squeeze_jax.recorded.export import transform_dict

    method, res = "park", session / "result.json"
    if res.is_file():
        try:
            method = str(json.loads(res.read_text()).get("method", "park"))
        except (OSError, ValueError):
            pass
    v = cal.methods.get(method)
    if v is None:
        print(f"sj.deploy used {method!r} (not an AX=XB solver): no closed form to restate")
        return None
    print(
        f"sj.deploy's calibration ({method} on the loop's estimates, DeployResult.T_C_R "
        f"inverted): {fixed} t = {np.array2string(v['T_fixed'][:3, 3], precision=4)} m"
    )
    return {"method": method, "T_fixed": transform_dict(v["T_fixed"])}


def yaml_mapping(value: str, what: str):
    """A YAML file's mapping, or inline YAML's (``--target``, ``--camera``)."""
    import yaml

    from squeeze_jax.core.schema import load_yaml
    from squeeze_jax.recorded import ManifestError

    p = Path(value)
    if p.is_file():
        data = load_yaml(p, error=ManifestError)
    else:
        try:
            data = yaml.safe_load(value)
        except yaml.YAMLError as e:
            raise ManifestError(f"{what}: neither a file nor valid YAML ({e})") from None
    if not isinstance(data, dict):
        raise ManifestError(f"{what}: a YAML mapping (or a file holding one), got {value!r}")
    return data


def _read_bag(args, from_bag):
    """``from_bag`` with the command line's options, and its left-out images printed,
    grouped by reason."""
    m = from_bag(
        args.bag,
        base_frame=args.base_frame,
        tool_frame=args.tool_frame,
        image_topic=args.image_topic,
        camera_info_topic=args.camera_info_topic,
        target=yaml_mapping(args.target, "--target"),
        camera=None if args.camera is None else yaml_mapping(args.camera, "--camera"),
        setup=args.setup or "eye_to_hand",
        max_age=args.max_age,
        window=args.still_window,
        max_speed=1e-3 * args.max_speed,
        max_angular_speed=float(np.deg2rad(args.max_angular_speed)),
        progress=True,
    )
    n = len(m.samples) + len(m.left_out)
    print(f"bag {args.bag}: {n} images on {args.image_topic}, {len(m.samples)} samples")
    groups: dict[str, list] = {}
    for x in m.left_out:
        key = x["reason"].split(":")[0] if ":" in x["reason"] else x["reason"].split(" as ")[0]
        groups.setdefault(key, []).append(x)
    for key, xs in groups.items():
        print(f"  left out, {key}: {len(xs)} images")
        for x in xs[:3]:
            print(f"    image {x['image']} at {x['stamp']:.3f} s: {x['reason']}")
        if len(xs) > 3:
            print("    ... (all in calibration.json, bag.images_left_out)")
    for x in m.notes:
        print(f"  note: {x}")
    return m
