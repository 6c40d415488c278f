"""A cell the project does not ship, for the image-path tests: the UR5e's arm
(``cells/ur5e.yaml``'s MJCF and boxes) seen from the side by an 800x600 camera
(fx = fy = 560, principal point at the centre), with a 12 cm marker."""

from __future__ import annotations

from pathlib import Path

import yaml

_ROOT = Path(__file__).resolve().parents[2]
SIDE_CELL_NAME = "ur5e_side_800"
SIDE_CELL_SIZE = (800, 600)  # (W, H)


def write_side_cell(folder: Path) -> Path:
    """Write the side cell's YAML into ``folder`` (``side.yaml``) and return its path."""
    spec = yaml.safe_load((_ROOT / "cells" / "ur5e.yaml").read_text())
    spec["name"] = SIDE_CELL_NAME
    spec["mjcf"] = str(_ROOT / "assets" / "ur5e_scene.xml")
    # From the side, looking at (0.45, 0, 0.22) (the episode box's centre): R = Rz Ry Rx.
    spec["camera"]["pose"] = [1.35, 0.35, 0.62, -1.963504572284604, 0.0, 1.9416876156075589]
    spec["camera"]["intrinsics"] = [560.0, 560.0, 399.5, 299.5]
    spec["camera"]["resolution"] = list(SIDE_CELL_SIZE)
    spec["target"]["size"] = 0.12
    path = Path(folder) / "side.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path
