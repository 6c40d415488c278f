"""The robot: the scene compiled from an MJCF, the user's cell file, kinematics (FK, IK,
Jacobians), the camera's projection, validity (limits, collisions, view) and pose sampling.

Layer 1, on ``core`` only. The ``validity`` function stays ``robot.validity.validity``: the
name ``robot.validity`` is the module.
"""

from squeeze_jax.robot.camera import in_image, project
from squeeze_jax.robot.cell import (
    Cell,
    CellError,
    cell_from_dict,
    check_cell,
    load_cell,
    shipped_cells,
)
from squeeze_jax.robot.kinematics import (
    IKResult,
    check_q,
    fk,
    fk_marker,
    fk_mjx,
    ik,
    jacobian,
    joint_frames,
    with_backend,
    within_limits,
)
from squeeze_jax.robot.sampling import (
    PAPER_RANGES,
    InitialPoses,
    PoseRanges,
    sample_initial,
    sample_pose6,
)
from squeeze_jax.robot.scene import JOINT_NAMES, Q_HOME, Scene, default_scene_path, load_scene
from squeeze_jax.robot.validity import (
    Validity,
    in_view,
    min_distance,
    pair_distances,
    segment_distance,
)

__all__ = [
    # scene
    "JOINT_NAMES",
    "Q_HOME",
    "Scene",
    "default_scene_path",
    "load_scene",
    # cell
    "Cell",
    "CellError",
    "cell_from_dict",
    "check_cell",
    "load_cell",
    "shipped_cells",
    # kinematics
    "IKResult",
    "check_q",
    "fk",
    "fk_marker",
    "fk_mjx",
    "ik",
    "jacobian",
    "joint_frames",
    "with_backend",
    "within_limits",
    # camera
    "in_image",
    "project",
    # validity
    "Validity",
    "in_view",
    "min_distance",
    "pair_distances",
    "segment_distance",
    # sampling
    "PAPER_RANGES",
    "InitialPoses",
    "PoseRanges",
    "sample_initial",
    "sample_pose6",
]
