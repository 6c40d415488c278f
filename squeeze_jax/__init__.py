"""squeeze-jax: hand-eye calibration via RL-guided pose tuning, in JAX.

A JAX implementation of "Squeezing the Last Drop of Accuracy: Hand-Eye Calibration via
Deep Reinforcement Learning-Guided Pose Tuning" (IEEE RA-L 2025). Every public function is
pure and works under ``jax.jit`` and ``jax.vmap``::

    import squeeze_jax as sj
    scene = sj.load_scene()
    T_R_E = sj.fk(scene, scene.q_home)
    T_C_R = sj.calibrate(scene.T_C_R @ T_R_E, T_R_E)

The package is a stack of layers, one folder each, every one importing only the ones
below it (docs/architecture.md): ``core`` → ``robot`` → ``geometry`` → ``estimators`` →
``perception`` → ``rl`` → ``distill`` → ``calibration`` → ``evaluation`` → ``recorded`` →
``deployment`` → ``cli``. Importing the package imports every layer, so every estimator
and image estimator registers its name. This facade names what a user reaches for.
"""

# The layers (importing them registers every built-in estimator name).
from squeeze_jax import core, robot, geometry, estimators, perception, rl, distill  # isort: skip
from squeeze_jax import calibration, evaluation, recorded, deployment  # isort: skip

# Modules a user reaches as ``sj.<module>`` (se3, stats, sac, sharding, camera, cell,
# kinematics, sampling, validity), and the functions and types of each layer.
from squeeze_jax.calibration import OPENCV_TSAI_PAIR_ANGLES, calibrate_multi, hand_eye
from squeeze_jax.calibration.planning import Plan, PlanError, plan_poses
from squeeze_jax.calibration.single import calibrate
from squeeze_jax.core import se3, stats
from squeeze_jax.core.stats import add_auc, summary
from squeeze_jax.core.version import __version__ as __version__
from squeeze_jax.deployment import deploy
from squeeze_jax.geometry.metrics import add, pose_error
from squeeze_jax.rl import sac, sharding
from squeeze_jax.rl.env import Env, EnvConfig, EnvState, make_env
from squeeze_jax.rl.policy import Policy, load_policy
from squeeze_jax.rl.reward import log_ratio_reward, reward
from squeeze_jax.robot import camera, cell, kinematics, sampling, validity
from squeeze_jax.robot.cell import Cell, CellError, load_cell
from squeeze_jax.robot.kinematics import IKResult, fk, fk_marker, fk_mjx, ik, jacobian
from squeeze_jax.robot.sampling import PAPER_RANGES, PoseRanges, sample_initial, sample_pose6
from squeeze_jax.robot.scene import JOINT_NAMES, Q_HOME, Scene, load_scene
from squeeze_jax.robot.validity import Validity

__all__ = [
    # layers
    "core",
    "robot",
    "geometry",
    "estimators",
    "perception",
    "rl",
    "distill",
    "calibration",
    "evaluation",
    "recorded",
    "deployment",
    # modules
    "se3",
    "stats",
    "sac",
    "sharding",
    "camera",
    "cell",
    "kinematics",
    "sampling",
    "validity",
    # robot
    "Scene",
    "load_scene",
    "load_cell",
    "Cell",
    "CellError",
    "JOINT_NAMES",
    "Q_HOME",
    "fk",
    "fk_marker",
    "fk_mjx",
    "ik",
    "IKResult",
    "jacobian",
    "Validity",
    "PoseRanges",
    "PAPER_RANGES",
    "sample_pose6",
    "sample_initial",
    # metrics, reward, statistics
    "add",
    "pose_error",
    "reward",
    "log_ratio_reward",
    "summary",
    "add_auc",
    # calibration
    "calibrate",
    "calibrate_multi",
    "hand_eye",
    "OPENCV_TSAI_PAIR_ANGLES",
    "plan_poses",
    "Plan",
    "PlanError",
    # the environment and agents
    "Env",
    "EnvConfig",
    "EnvState",
    "make_env",
    "Policy",
    "load_policy",
    "deploy",
]
