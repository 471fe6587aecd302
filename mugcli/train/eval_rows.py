"""Array helpers of `mug eval`'s rows (train/evaluate.py): reprojection error, the people cut by the image's bottom
border, face removal, the Human3.6M 2D mapped to our joints two ways, a cropped camera. Free functions on arrays.

Reprojection error: each person's camera-space joints (the regressor on the output mesh plus the root, what
result.json holds) projected with the image's camera, against the 2D input on the joints given as present
(score >= MIN_JOINT_SCORE); per person the mean distance in % of its 2D height, the extent in y of its TRUE 2D
joints (synthetic: the 19 exact projections, inside the image or not; Human3.6M: the ground-truth 2D of our joints
it has), so that a noisy or cut input does not change the yardstick.
"""
from __future__ import annotations

import numpy as np

from ..camera import Camera, project_points
from ..constants import MIN_JOINT_SCORE
from ..joints import FACE_JOINTS, JOINT_INDEX, layout_to_19

# Human3.6M 17-joint order of the real3d file -> our joint names (None: not compared / not given). Its
# "neck/nose" joint stands in for our nose here (the direct route); the h36m17 layout drops it (joints.py).
H36M_TO_OURS = ["pelvis", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle", None,
                "neck", "nose", None, "left_shoulder", "left_elbow", "left_wrist", "right_shoulder", "right_elbow",
                "right_wrist"]
FACE = FACE_JOINTS  # nose, eyes, ears
KNEES = (JOINT_INDEX["left_knee"], JOINT_INDEX["right_knee"])
ANKLES = (JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"])
HIPS = (JOINT_INDEX["left_hip"], JOINT_INDEX["right_hip"])
# legs_cut values: 0 legs in the image, 1 "cut at the knees" (both ankles below the bottom border, a knee in it),
# 2 "cut at the waist" (both knees and both ankles below it)
CUT_NONE, CUT_KNEES, CUT_WAIST = 0, 1, 2


def height_px(xy_px: np.ndarray) -> np.ndarray:
    """(N, J, 2) pixels -> (N,) the extent of each person's joints in y, pixels (NaN joints ignored)."""
    y = np.asarray(xy_px, np.float64)[..., 1]
    return np.nanmax(y, axis=1) - np.nanmin(y, axis=1)


def reprojection_error_pct(joints_cam_m: np.ndarray, camera: Camera, xy_px: np.ndarray, score: np.ndarray,
                           height: np.ndarray) -> np.ndarray:
    """Per person, the mean distance between the projected joints and the 2D joints, % of the person's height.
    joints_cam_m: (N, J, 3) m, camera frame; xy_px: (N, J, 2) pixels; score: (N, J), joints below MIN_JOINT_SCORE
    left out; height: (N,) pixels. Returns (N,) float64, NaN for a person with no joint left."""
    d = np.linalg.norm(project_points(joints_cam_m, camera) - np.asarray(xy_px, np.float64), axis=-1)  # (N, J) px
    used = np.asarray(score) >= MIN_JOINT_SCORE
    n = used.sum(1)
    mean_px = np.where(n > 0, np.where(used, d, 0.0).sum(1) / np.maximum(n, 1), np.nan)
    return 100.0 * mean_px / np.asarray(height, np.float64)


def mean_median(values) -> dict:
    """{"mean", "median"} of the finite values (NaN when none)."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"mean": float("nan"), "median": float("nan")}
    return {"mean": float(v.mean()), "median": float(np.median(v))}


def drop_face(score: np.ndarray) -> np.ndarray:
    """(N, J) scores -> a copy with the 5 face joints (nose, eyes, ears) at 0, the others untouched."""
    out = np.array(score, copy=True)
    out[:, list(FACE)] = 0
    return out


def legs_cut(xy_true: np.ndarray, camera: Camera) -> np.ndarray:
    """(N, J, 2) true 2D joints, pixels -> (N,) int: CUT_WAIST where both knees and both ankles lie below the image's
    bottom border (y >= height), CUT_KNEES where both ankles do but a knee does not, else CUT_NONE."""
    below = np.asarray(xy_true)[..., 1] >= camera.height  # (N, J)
    ankles, knees = below[:, list(ANKLES)].all(1), below[:, list(KNEES)].all(1)
    return np.where(ankles & knees, CUT_WAIST, np.where(ankles, CUT_KNEES, CUT_NONE))


def crop_bottom(camera: Camera, xy_px: np.ndarray, score: np.ndarray, height: int) -> tuple[Camera, np.ndarray]:
    """The image cut at row `height` (its bottom part removed; K unchanged): (cropped camera, (N, J) scores with
    the joints at y >= height set to 0)."""
    cam = Camera(camera.fx, camera.fy, camera.cx, camera.cy, camera.width, int(height), camera.source)
    return cam, np.where(np.asarray(xy_px)[..., 1] >= height, 0.0, score).astype(np.float32)


def cut_rows(xy_px: np.ndarray, score: np.ndarray) -> dict:
    """(1, J, 2) pixels, (1, J) scores of a whole person -> {"cut_knees": the image row halfway between the lowest
    other joint and the higher ankle, "cut_waist": the same for knees and ankles together}, pixels rounded down;
    a cut only where those legs joints are all below every other given joint (not for a person sitting on the floor)."""
    y = np.asarray(xy_px)[0, :, 1]
    given = np.asarray(score)[0] >= MIN_JOINT_SCORE
    out = {}
    for key, legs in (("cut_knees", ANKLES), ("cut_waist", KNEES + ANKLES)):
        leg = np.zeros(len(y), bool)
        leg[list(legs)] = True
        top, rest = y[leg].min(), y[given & ~leg].max()
        if top > rest:
            out[key] = int(0.5 * (top + rest))
    return out


def h36m_direct_19(part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Human3.6M 2D (17, >= 2) pixels -> our (1, 19, 2) float32, (1, 19) float32 by H36M_TO_OURS (the route `mug eval`
    has always used): pelvis and neck are the mid-hips and mid-shoulders, the H36M neck/nose joint is our nose,
    eyes and ears absent (score 0)."""
    xy = np.zeros((1, 19, 2), np.float32)
    score = np.zeros((1, 19), np.float32)
    for i, n in enumerate(H36M_TO_OURS):
        if n is not None and n not in ("pelvis", "neck"):
            xy[0, JOINT_INDEX[n]] = part[i, :2]
            score[0, JOINT_INDEX[n]] = 1.0
    for mid, (a, b) in {"pelvis": ("left_hip", "right_hip"), "neck": ("left_shoulder", "right_shoulder")}.items():
        xy[0, JOINT_INDEX[mid]] = 0.5 * (xy[0, JOINT_INDEX[a]] + xy[0, JOINT_INDEX[b]])
        score[0, JOINT_INDEX[mid]] = 1.0
    return xy, score


def h36m_layout_19(part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Human3.6M 2D (17, >= 2) pixels -> our 19 joints through joints.layout_to_19 "h36m17" (all 17 scored 1): the face
    is absent, the H36M neck/nose joint dropped."""
    p = np.asarray(part, np.float32)[None, :, :2]
    return layout_to_19(p, np.ones(p.shape[:2], np.float32), "h36m17")


def remove_face(scene, assets, scene_cfg, whole_pose: str):
    """A held-out data.Scene with its 5 face joints' scores at 0, the graph rebuilt as data.make_scene builds it
    (same xy, present joints, epsilon, inter-human mode); people left with fewer than MIN_PRESENT_JOINTS present
    are dropped as the pipeline drops them. None when nobody is left."""
    from dataclasses import replace

    from ..graph.features import CENTRE_CHANNEL, EXACT_CHANNEL, MIN_PRESENT_JOINTS, build_scene_graph

    g = scene.graph
    kind = g.joint_features[:, 0, [CENTRE_CHANNEL, EXACT_CHANNEL]] > 0.5  # (i), (j) as the scene had them
    score = drop_face(g.present.astype(np.float32))
    keep = (score >= MIN_JOINT_SCORE).sum(1) >= MIN_PRESENT_JOINTS
    if not keep.any():
        return None
    graph = build_scene_graph(g.xy_px[keep], score[keep], scene.camera.width, scene.camera.height, assets,
                              scene_cfg.epsilon_px, scene_cfg.inter, whole_pose, camera=scene.camera,
                              centre=kind[keep, 0], exact=kind[keep, 1])
    full = None if scene.vertices_full is None else scene.vertices_full[keep]
    return replace(scene, graph=graph, vertices=scene.vertices[keep], joints=scene.joints[keep],
                   root_cam=scene.root_cam[keep], depth_measure=scene.depth_measure[keep],
                   xy_true=scene.xy_true[keep], vertices_full=full)
