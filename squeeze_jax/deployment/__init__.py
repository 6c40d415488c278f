"""The live loop: a trained policy tuning poses on a real (or simulated) cell, resumable.

``deploy`` (``deployment.loop``) runs the session; ``read_session`` reads its records back
(``deployment.session``); ``SimulatedCell`` (``deployment.simulated``) stands in for a real
cell; ``sample_starts`` draws start poses from the policy's episode box.
"""

from squeeze_jax.deployment.errors import ArmBusy, MoveRefused, SessionError
from squeeze_jax.deployment.loop import deploy, sample_starts
from squeeze_jax.deployment.poses import MAX_RANGE_M, REACH_TOL_M, REACH_TOL_RAD
from squeeze_jax.deployment.result import RESIDUAL_TOL_M, RESIDUAL_TOL_RAD, DeployResult
from squeeze_jax.deployment.session import SESSION_VERSION, read_session
from squeeze_jax.deployment.simulated import SimulatedCell

__all__ = [
    "MAX_RANGE_M",
    "REACH_TOL_M",
    "REACH_TOL_RAD",
    "RESIDUAL_TOL_M",
    "RESIDUAL_TOL_RAD",
    "SESSION_VERSION",
    "ArmBusy",
    "DeployResult",
    "MoveRefused",
    "SessionError",
    "SimulatedCell",
    "deploy",
    "read_session",
    "sample_starts",
]
