"""The paper's numbers and the report's names: the methods an evaluation runs and their
labels, the paper's estimator for each family, and the paper's simulation results
(Tables I-IV) that the reports print beside ours.
"""

from __future__ import annotations

__all__ = ["METHODS", "LABELS", "PAPER_NAMES", "PAPER"]

METHODS = (
    "initial",
    "agent",
    "agent_sampled",
    "random",
    "oracle",
    "oracle_hand_eye",
    "model_based",
)
LABELS = {
    "initial": "initial pose",
    "agent": "agent (argmax)",
    "agent_sampled": "agent (sampled)",
    "random": "random policy",
    "oracle": "greedy GT oracle (ADD)",
    "oracle_hand_eye": "greedy GT oracle (hand-eye εt)",
    "model_based": "model-based (PnP covariance)",
}
PAPER_NAMES = {
    "depth": "DenseFusion",
    "keypoint": "DOPE",
    "zero_shot": "FoundationPose",
    "marker": "ArUco marker",
}

# The paper's simulation results (DESIGN §8; paper Tables I-IV), cm and degrees.
# Table I: {family: {method: {target: (et_mean, et_median, er_mean, er_median)}}}.
PAPER = {
    "table1": {
        "depth": {
            "initial": {
                "hand_eye": (2.057, 0.653, 4.563, 0.935),
                "end_effector": (0.312, 0.083, 4.562, 0.920),
            },
            "agent": {
                "hand_eye": (0.687, 0.612, 1.127, 0.860),
                "end_effector": (0.087, 0.065, 1.127, 0.860),
            },
        },
        "keypoint": {
            "initial": {
                "hand_eye": (7.528, 2.751, 11.087, 5.743),
                "end_effector": (5.325, 1.256, 11.086, 5.730),
            },
            "agent": {
                "hand_eye": (3.225, 2.129, 7.137, 4.729),
                "end_effector": (1.479, 1.158, 7.137, 4.729),
            },
        },
        "zero_shot": {
            "initial": {
                "hand_eye": (2.328, 2.264, 4.604, 4.715),
                "end_effector": (0.423, 0.416, 4.604, 4.715),
            },
            "agent": {
                "hand_eye": (1.822, 1.797, 3.226, 2.844),
                "end_effector": (0.237, 0.188, 3.227, 2.844),
            },
        },
        "marker": {
            "initial": {"end_effector": (0.702, 0.689, 0.998, 0.892)},
            "agent": {"end_effector": (0.664, 0.665, 0.956, 0.827)},
        },
    },  # fmt: skip
    "table2": {"depth": (91.77, 96.96), "keypoint": (66.12, 68.54), "zero_shot": (92.74, 94.70)},
    "table3": {
        "depth": ((0.587, 0.789), (0.528, 0.710)),
        "keypoint": ((1.115, 3.067), (0.892, 2.027)),
        "zero_shot": ((1.958, 3.815), (1.228, 1.625)),
    },
    # Table IV: mean εt cm, mean εr ° of the AX=XB calibration from 20 viewpoints.
    "table4": {
        "tsai": ((2.100, 0.962), (1.162, 0.497)),
        "park": ((2.039, 1.071), (1.136, 0.535)),
        "horaud": ((2.040, 1.074), (1.135, 0.537)),
        "daniilidis": ((1.729, 0.922), (1.053, 0.466)),
    },
}
