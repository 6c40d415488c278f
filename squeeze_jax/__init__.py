"""squeeze-jax: hand-eye calibration via RL-guided pose tuning, in JAX.

A JAX implementation of "Squeezing the Last Drop of Accuracy: Hand-Eye Calibration via
Deep Reinforcement Learning-Guided Pose Tuning" (IEEE RA-L 2025). Every public function is
pure and works under ``jax.jit`` and ``jax.vmap``::

    import squeeze_jax as sj
    scene = sj.load_scene()
    T_R_E = sj.fk(scene, scene.q_home)
    T_C_R = sj.calibrate(scene.T_C_R @ T_R_E, T_R_E)
"""

from squeeze_jax import distill, perception
from squeeze_jax.calibration import handeye
from squeeze_jax.calibration.handeye import OPENCV_TSAI_PAIR_ANGLES, calibrate_multi, hand_eye
from squeeze_jax.calibration.single import calibrate
from squeeze_jax.core import se3, sharding, stats
from squeeze_jax.core.stats import add_auc, summary
from squeeze_jax.deployment import loop as deployment
from squeeze_jax.deployment.loop import deploy
from squeeze_jax.estimators import families as estimators
from squeeze_jax.evaluation import rollouts as evaluation
from squeeze_jax.geometry import solvers
from squeeze_jax.geometry.metrics import add, pose_error
from squeeze_jax.rl import sac, training
from squeeze_jax.rl.env import Env, EnvConfig, EnvState, make_env
from squeeze_jax.rl.reward import log_ratio_reward, reward
from squeeze_jax.rl.training import Policy, load_policy
from squeeze_jax.robot import camera, cell, kinematics, sampling, validity
from squeeze_jax.robot.cell import Cell, CellError, load_cell
from squeeze_jax.robot.kinematics import IKResult, fk, fk_marker, fk_mjx, ik, jacobian
from squeeze_jax.robot.sampling import PAPER_RANGES, PoseRanges, sample_initial, sample_pose6
from squeeze_jax.robot.scene import JOINT_NAMES, Q_HOME, Scene, load_scene
from squeeze_jax.robot.validity import Validity

__version__ = "0.1.0"

__all__ = [
    "camera",
    "cell",
    "deployment",
    "distill",
    "estimators",
    "evaluation",
    "handeye",
    "perception",
    "sac",
    "sharding",
    "solvers",
    "stats",
    "training",
    "kinematics",
    "sampling",
    "se3",
    "validity",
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
    "add",
    "pose_error",
    "reward",
    "log_ratio_reward",
    "calibrate",
    "calibrate_multi",
    "deploy",
    "summary",
    "add_auc",
    "hand_eye",
    "OPENCV_TSAI_PAIR_ANGLES",
    "Env",
    "EnvConfig",
    "EnvState",
    "make_env",
    "Policy",
    "load_policy",
]
