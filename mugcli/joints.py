"""The 19 joints every stage uses: COCO-17, then pelvis (the root), then neck.

Shape letters used in docstrings across the package:
    N people, J = 19 joints, Vc = 431 coarse vertices, V = 13,718 full vertices,
    Fc / F coarse / full triangles, B batch (training only), P people in a training batch.

Pelvis is the midpoint of the hips and neck the midpoint of the shoulders, as in the MUG paper
(supplementary, "node feature dimension") and Pose2Mesh. Nothing else in the package defines joints.
"""
from __future__ import annotations

import numpy as np

COCO17_NAMES: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
JOINT_NAMES: tuple[str, ...] = COCO17_NAMES + ("pelvis", "neck")
NUM_JOINTS = len(JOINT_NAMES)  # J = 19
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}
ROOT = JOINT_INDEX["pelvis"]
NECK = JOINT_INDEX["neck"]

_PARENT_NAMES = {
    "pelvis": None, "neck": "pelvis", "nose": "neck",
    "left_eye": "nose", "right_eye": "nose", "left_ear": "left_eye", "right_ear": "right_eye",
    "left_shoulder": "neck", "right_shoulder": "neck",
    "left_elbow": "left_shoulder", "right_elbow": "right_shoulder",
    "left_wrist": "left_elbow", "right_wrist": "right_elbow",
    "left_hip": "pelvis", "right_hip": "pelvis",
    "left_knee": "left_hip", "right_knee": "right_hip",
    "left_ankle": "left_knee", "right_ankle": "right_knee",
}
# PARENTS[j]: index of joint j's parent in the kinematic tree, -1 for the root.
PARENTS: tuple[int, ...] = tuple(
    -1 if _PARENT_NAMES[n] is None else JOINT_INDEX[_PARENT_NAMES[n]] for n in JOINT_NAMES
)
# Intra-human joint-joint edges: the tree, plus shoulder-shoulder and hip-hip (Pose2Mesh's COCO skeleton).
SKELETON_EDGES: tuple[tuple[int, int], ...] = tuple(
    (p, j) for j, p in enumerate(PARENTS) if p >= 0
) + ((JOINT_INDEX["left_shoulder"], JOINT_INDEX["right_shoulder"]),
     (JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"]))


def _flip_index() -> tuple[int, ...]:
    out = []
    for name in JOINT_NAMES:
        if name.startswith("left_"):
            out.append(JOINT_INDEX["right_" + name[5:]])
        elif name.startswith("right_"):
            out.append(JOINT_INDEX["left_" + name[6:]])
        else:
            out.append(JOINT_INDEX[name])
    return tuple(out)


# FLIP_INDEX[j]: the joint that j becomes in a mirrored image (left <-> right).
FLIP_INDEX: tuple[int, ...] = _flip_index()
FLIP_PAIRS: tuple[tuple[int, int], ...] = tuple((i, j) for i, j in enumerate(FLIP_INDEX) if i < j)

# Limb joints compared after mid-hip alignment on real benchmarks: shoulders, elbows, wrists, hips, knees, ankles.
LIMB_NAMES: tuple[str, ...] = JOINT_NAMES[JOINT_INDEX["left_shoulder"]:JOINT_INDEX["right_ankle"] + 1]


def coco17_to_19(xy: np.ndarray, score: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Add pelvis and neck to COCO-17 joints.

    xy: (N, 17, 2) float, pixels; score: (N, 17) 0..1. Returns (N, 19, 2) and (N, 19);
    each added joint's score is the smaller of its two parents' (a midpoint is only as good as both ends).
    """
    lh, rh = JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"]
    ls, rs = JOINT_INDEX["left_shoulder"], JOINT_INDEX["right_shoulder"]
    pelvis = 0.5 * (xy[:, lh] + xy[:, rh])
    neck = 0.5 * (xy[:, ls] + xy[:, rs])
    xy19 = np.concatenate([xy, pelvis[:, None], neck[:, None]], axis=1)
    s19 = np.concatenate(
        [score, np.minimum(score[:, lh], score[:, rh])[:, None], np.minimum(score[:, ls], score[:, rs])[:, None]],
        axis=1,
    )
    return xy19.astype(np.float32), s19.astype(np.float32)
