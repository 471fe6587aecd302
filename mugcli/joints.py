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
FACE_NAMES: tuple[str, ...] = COCO17_NAMES[:5]  # nose, eyes, ears: what H36M and MPII lack
FACE_JOINTS: tuple[int, ...] = tuple(JOINT_INDEX[n] for n in FACE_NAMES)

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


# ---- Other keypoint layouts accepted as poses input -------------------------------------------------------------
# Each layout lists its joints in its own order. A joint that is the same as one of ours keeps our name
# ("left_shoulder"); any other joint gets its own name. How layout_to_19 maps them:
#   * COCO-17 joints are copied by name. The ones a layout lacks (the face of h36m17, mpii16 and mpi17: nose, eyes,
#     ears) are absent: xy 0, score 0.
#   * Pelvis and neck are ours in every layout: mid-hips and mid-shoulders with the smaller of the two scores,
#     exactly as coco17_to_19 (the network is trained on those). Only where a hip (shoulder) is missing, i.e. the
#     midpoint's score is 0, the layout's own joint stands in with its own score: pelvis <- h36m17/mpii16/mpi17
#     "pelvis", body25 "mid_hip", halpe26 "halpe_hip"; neck <- h36m17/mpii16/mpi17 "thorax", body25 "body25_neck",
#     halpe26 "halpe_neck". Thorax, not MPII's "upper_neck", since ours sits between the shoulders.
#   * H36M's "h36m_neck_nose" (near nose height) is not the nose: dropped, the face stays absent. Also dropped:
#     head_top, head, spine, upper_neck, halpe_head and the toes/heels; nothing in our 19 joints is like them.
#   * "mug19" is our own order and is passed through unchanged (its pelvis/neck are ours by definition).
#   * Joints with the same name are copied as given: the hips of H36M (~0.27 m apart) and BODY_25 sit
#     differently from COCO's, and this mapping does not correct that.
H36M17_NAMES: tuple[str, ...] = (
    "pelvis", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
    "spine", "thorax", "h36m_neck_nose", "head_top",
    "left_shoulder", "left_elbow", "left_wrist", "right_shoulder", "right_elbow", "right_wrist",
)
MPII16_NAMES: tuple[str, ...] = (
    "right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle",
    "pelvis", "thorax", "upper_neck", "head_top",
    "right_wrist", "right_elbow", "right_shoulder", "left_shoulder", "left_elbow", "left_wrist",
)
BODY25_NAMES: tuple[str, ...] = (  # OpenPose BODY_25
    "nose", "body25_neck", "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist", "mid_hip",
    "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
    "right_eye", "left_eye", "right_ear", "left_ear",
    "left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel",
)
MPI17_NAMES: tuple[str, ...] = (  # MPI-INF-3DHP / MuPoTS-3D 17 joints (its "neck" is our name "thorax")
    "head_top", "thorax", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow", "left_wrist",
    "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle", "pelvis", "spine", "head",
)
HALPE26_NAMES: tuple[str, ...] = COCO17_NAMES + (
    "halpe_head", "halpe_neck", "halpe_hip",
    "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe", "left_heel", "right_heel",
)
# LAYOUTS[name]: that format's joint names in its own order (K joints).
LAYOUTS: dict[str, tuple[str, ...]] = {
    "coco17": COCO17_NAMES,
    "mug19": JOINT_NAMES,
    "h36m17": H36M17_NAMES,
    "mpii16": MPII16_NAMES,
    "mpi17": MPI17_NAMES,
    "body25": BODY25_NAMES,
    "halpe26": HALPE26_NAMES,
}
DEFAULT_LAYOUT = "coco17"
# The layout's own joint used for our pelvis / neck where a hip / shoulder is missing.
_OWN_PELVIS: dict[str, str] = {"h36m17": "pelvis", "mpii16": "pelvis", "mpi17": "pelvis", "body25": "mid_hip",
                               "halpe26": "halpe_hip"}
_OWN_NECK: dict[str, str] = {"h36m17": "thorax", "mpii16": "thorax", "mpi17": "thorax", "body25": "body25_neck",
                             "halpe26": "halpe_neck"}
# Joint count -> layout, only where the count is unambiguous; 17 is also h36m17 and mpi17, which must be named.
_LAYOUT_BY_COUNT: dict[int, str] = {17: "coco17", 19: "mug19", 16: "mpii16", 25: "body25", 26: "halpe26"}


# ---- Each layout's own joints (issue 28) ------------------------------------------------------------------------
# Mocap-style layouts mark skeleton JOINT CENTRES (hips and shoulders inside the body, the markerless or marker
# capture's skeleton); COCO, Halpe and BODY_25 mark SURFACE keypoints (what an annotator clicks on a photo). The
# same name ("left_hip") is a different point in the two kinds: COCO's hips on the skin, H36M's / MPI's inside the
# pelvis. The network is told which kind it is given (graph/features.py feature (i)), and writes 3D joints in the
# input's own layout (result.json "joints_3d_layout"): centre layouts from the body's rig joint centres
# (CENTRE_NAMES, regressed from the mesh: body.load_joint_centres), surface layouts from our 19 joints and
# SURFACE_EXTRA_NAMES.
CENTRE_LAYOUTS: tuple[str, ...] = ("h36m17", "mpii16", "mpi17")
# Rows of the joint-centre regressor (models/joint_centres.npz, tools/build_body_assets.py --joint-centres): every
# joint name of the centre layouts, each a point of Anny's rig (the tool says which bone heads).
CENTRE_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "spine", "thorax", "upper_neck", "h36m_neck_nose", "head", "head_top",
)
# Surface joints of body25 / halpe26 that are not among our 19 (rows of the same file's surface regressor); a layout
# joint that is one of ours under another name is ours: SURFACE_ALIASES.
SURFACE_EXTRA_NAMES: tuple[str, ...] = ("left_big_toe", "left_small_toe", "left_heel", "right_big_toe",
                                        "right_small_toe", "right_heel", "halpe_head")
SURFACE_ALIASES: dict[str, str] = {"mid_hip": "pelvis", "halpe_hip": "pelvis", "body25_neck": "neck",
                                   "halpe_neck": "neck"}
# The limb joints of a centre person given to the network in our 19 slots (the face is absent in these layouts)
CENTRE_LIMB_NAMES: tuple[str, ...] = tuple(n for n in COCO17_NAMES[5:])


def is_centre_layout(layout: str | None) -> bool:
    """Whether a layout's joints are joint centres (CENTRE_LAYOUTS) rather than surface keypoints."""
    return layout in CENTRE_LAYOUTS


def _coco_sources(names: tuple[str, ...]) -> tuple[int, ...]:
    """For each COCO-17 joint, its index in `names`, or -1 where the layout lacks it."""
    return tuple(names.index(n) if n in names else -1 for n in COCO17_NAMES)


# _COCO_SOURCES[layout][c]: index in that layout of COCO-17 joint c, -1 if absent.
_COCO_SOURCES: dict[str, tuple[int, ...]] = {name: _coco_sources(names) for name, names in LAYOUTS.items()}


def layout_for_count(k: int) -> str | None:
    """The layout with k joints where only one default fits (17 -> "coco17", never "h36m17"), else None."""
    return _LAYOUT_BY_COUNT.get(k)


def layout_to_19(xy: np.ndarray, score: np.ndarray, layout: str) -> tuple[np.ndarray, np.ndarray]:
    """Map keypoints of a named layout (a key of LAYOUTS) to our 19 joints; see the comment above LAYOUTS.

    xy: (N, K, 2) float, pixels; score: (N, K) 0..1; both in LAYOUTS[layout] order, K = len(LAYOUTS[layout]).
    Returns xy19 (N, 19, 2) float32 pixels and score19 (N, 19) float32; a joint the layout lacks has xy 0, score 0.
    Raises ValueError for an unknown layout (the message lists the known ones) or shapes that do not fit it.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"unknown keypoint layout {layout!r}; known: {', '.join(LAYOUTS)}")
    names = LAYOUTS[layout]
    xy, score = np.asarray(xy), np.asarray(score)
    k = len(names)
    if xy.ndim != 3 or xy.shape[1:] != (k, 2) or score.shape != xy.shape[:2]:
        raise ValueError(
            f"layout {layout!r} has {k} joints: want xy (N, {k}, 2) and score (N, {k}), "
            f"got {xy.shape} and {score.shape}"
        )
    if layout == "mug19":
        return xy.astype(np.float32), score.astype(np.float32)
    src = np.asarray(_COCO_SOURCES[layout])
    has = src >= 0
    xy17 = np.zeros((len(xy), len(COCO17_NAMES), 2), np.float32)
    s17 = np.zeros((len(xy), len(COCO17_NAMES)), np.float32)
    xy17[:, has], s17[:, has] = xy[:, src[has]], score[:, src[has]]
    xy19, s19 = coco17_to_19(xy17, s17)
    for joint, own in ((ROOT, _OWN_PELVIS.get(layout)), (NECK, _OWN_NECK.get(layout))):
        if own is None:
            continue
        missing = s19[:, joint] <= 0.0
        xy19[missing, joint] = xy[missing, names.index(own)]
        s19[missing, joint] = score[missing, names.index(own)]
    return xy19, s19
