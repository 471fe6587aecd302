"""Node features of the multi-human graph (paper eq. 1-2) and the SceneGraph value.

Per joint node (d = 2 + 2J + 2 + 3*11 + 1 + 2 + 3 + 4 + 1 + 1 = 87):
  (a) the joint in the 1000-px frame: the image's long edge resized to 1000 px and the image centred
      in a 1000 x 1000 square, then mapped linearly to [-1, 1] (x / 500 - 1), so features stay O(1);
  (b) the person's whole pose (2J values): standardised as in (c) ("standardised", our default), or in the
      1000-px frame as in (a) (the paper's "frame"). Measured: with the frame form a small network learns
      almost no pose in 300 steps (PA-MPVPE 170 mm, as the rest template), with the standardised form 141 mm,
      depth alike; a far person's pose shape is a tiny, offset cluster in frame coordinates. The network file
      records which form it was trained with (runtime.py).
  (c) the joint of the person's standardised pose: minus the pose mean, divided by its standard
      deviation (one scalar for both axes, so the pose keeps its aspect);
  (d) the joint in the 11 template bodies (root-relative metres, camera axes);
  (e) 1 if the joint is present, 0 if absent (filled, below). Ours, not the paper's: a filled joint sits on
      its ancestor, which the network cannot tell from a folded limb; the person lifter (model.py) reads it.
  (f) the joint seen by a virtual camera turned to look down the person's root ray (ray_rotations): its
      normalised image coordinates there (x / z, y / z of the joint's ray in the virtual camera's axes). The
      camera's intrinsics undo the perspective of where the person stands in the image: a person at the image
      edge is seen as from straight ahead. Ours, for the "ray" person lifter (model.py);
  (g) that root ray's direction in camera axes (unit vector; the same for all joints of a person): where the
      person is, and what model.py needs to turn the ray lifter's output back to camera axes.
  (h) how near the joint is to the image's four borders (border_features): n = exp(-d / s) for its distance d
      (pixels, 0 outside the image) to the left, right, top and bottom edge, s the person's 2D spread of (c), given
      as (n_left - n_right, n_left + n_right, n_top, n_bottom), so that the mirror image only flips the first sign.
      Ours, for the "ray_border" lifter: a person cut by the image's edge has joints the image does not show, and
      only (h) tells the lifter where the image ends, i.e. which poses would have shown them (measured on `mug
      eval`'s clean held-out scenes with run 9: 41 % of the people miss a joint, 31 % both ankles; their visible
      joints are as good as whole people's, PA-MPJPE 24-26 mm, their missing ones are 107 mm off).
  (i) which kind of joints the 2D marks (the same for all joints of a person): 1 for the joint centres of the
      mocap-style layouts (joints.CENTRE_LAYOUTS: h36m17, mpii16, mpi17; hips and shoulders inside the body), 0 for
      surface keypoints (COCO and the others). Ours, for the "ray_border_centre" lifter (issue 28): the same name
      is another point of the body in the two kinds (H36M's hips ~0.27 m apart, COCO's ~0.20 m and lower).
  (j) whether the 2D positions are exact (the same for all joints of a person): 1 for ground truth, annotations or
      projected mocap (`mug infer --poses FILE --exact-2d`, `mug eval`'s real rows from ground-truth 2D), 0 for a 2D
      detector's (photos; the default). Ours, for the "ray_border_centre_exact" lifter (issue 28): trained on scenes
      with and without simulated detector errors, a network not told which hedges exact 2D toward the errors it
      expects (docs/training.md "Run 20").
Per mesh node: (a), (c), (e)-(j) of its nearest joint, (b), and the vertex in the 11 templates.
LIFTER_CHANNELS[form] are the channels the person lifter of that input form takes per joint (PERSON_CHANNELS
for "frame": (a), (c) and (e); "ray": (f), (g) and (e); "ray_border": those and (h); "ray_border_centre": those and
(i); "ray_border_centre_exact": those and (j)). Networks trained before (i) or (j) existed take the first 85 or 86
channels (runtime.py); training widens older ones.

Missing joints: a joint whose confidence is below MIN_JOINT_SCORE is "absent". Its position is filled
with that of its nearest present ancestor in the kinematic tree (joints.PARENTS), or with the mean of the
person's present joints if no ancestor is present. Training applies the same rule to simulated misses,
so the network sees filled joints as it will at run time. Absent joints make no epsilon edges.
A person needs at least MIN_PRESENT_JOINTS present joints; the pipeline drops others before this stage.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..body import BodyAssets
from ..camera import Camera, make_camera
from ..constants import EPSILON_PX, FRAME_PX, MIN_JOINT_SCORE, NUM_TEMPLATES
from ..joints import NUM_JOINTS, PARENTS, ROOT
from . import edges

MIN_PRESENT_JOINTS = 4
PRESENT_CHANNEL = 2 + 2 * NUM_JOINTS + 2 + 3 * NUM_TEMPLATES  # (e)
BORDER_CHANNEL = PRESENT_CHANNEL + 1 + 2 + 3  # (h)
CENTRE_CHANNEL = BORDER_CHANNEL + 4  # (i)
EXACT_CHANNEL = CENTRE_CHANNEL + 1  # (j)
FEATURE_DIM = EXACT_CHANNEL + 1
PERSON_CHANNELS = (0, 1, 2 + 2 * NUM_JOINTS, 3 + 2 * NUM_JOINTS, PRESENT_CHANNEL)  # (a) x y, (c) x y, (e)
RAY_CHANNELS = tuple(range(PRESENT_CHANNEL + 1, PRESENT_CHANNEL + 6)) + (PRESENT_CHANNEL,)  # (f) u v, (g) xyz, (e)
BORDER_CHANNELS = tuple(range(BORDER_CHANNEL, BORDER_CHANNEL + 4))  # (h)
# Feature sizes of older networks (75: before (e); 76: before (f), (g); 81: before (h); 85: before (i); 86: before
# (j)): training converts their checkpoints (train/surgery.py widen_features); inference feeds a network of 85 or 86
# its first 85 or 86 (runtime.py: (i) and (j) are the last channels), older ones are refused.
OLD_FEATURE_DIMS = (PRESENT_CHANNEL, PRESENT_CHANNEL + 1, BORDER_CHANNEL, CENTRE_CHANNEL, EXACT_CHANNEL)
LIFTER_CHANNELS = {"frame": PERSON_CHANNELS, "ray": RAY_CHANNELS, "ray_border": RAY_CHANNELS + BORDER_CHANNELS,
                   "ray_border_centre": RAY_CHANNELS + BORDER_CHANNELS + (CENTRE_CHANNEL,),
                   "ray_border_centre_exact": RAY_CHANNELS + BORDER_CHANNELS + (CENTRE_CHANNEL, EXACT_CHANNEL)}
# networks before (e), before (f) and (g), and before (h)


@dataclass(frozen=True)
class SceneGraph:
    """The graph of one scene with N people.
    joint_features: (N, J, 87) float32; mesh_features: (N, Vc, 87) float32;
    joint_laplacian: (N*J, N*J) float32 scaled Laplacian of the joint graph (see edges.py);
    inter_edges: (E, 2) int64 joint-node pairs across people; xy_px: (N, J, 2) float32 filled 2D joints,
    pixels, image frame; present: (N, J) bool."""

    joint_features: np.ndarray
    mesh_features: np.ndarray
    joint_laplacian: np.ndarray
    inter_edges: np.ndarray
    xy_px: np.ndarray
    present: np.ndarray

    def __post_init__(self):
        n = len(self.joint_features)
        if self.joint_features.shape[1:] != (NUM_JOINTS, FEATURE_DIM) or len(self.mesh_features) != n:
            raise ValueError(f"SceneGraph: bad feature shapes {self.joint_features.shape}, {self.mesh_features.shape}")
        if self.joint_laplacian.shape != (n * NUM_JOINTS, n * NUM_JOINTS):
            raise ValueError(f"SceneGraph: joint_laplacian shape {self.joint_laplacian.shape} for {n} people")

    @property
    def num_people(self) -> int:
        return len(self.joint_features)


def to_frame(xy_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixels of a width x height image -> pixels of the centred 1000 x 1000 frame (same shape)."""
    s = FRAME_PX / max(width, height)
    offset = np.array([(FRAME_PX - width * s) / 2.0, (FRAME_PX - height * s) / 2.0], np.float32)
    return (np.asarray(xy_px, np.float32) * s + offset).astype(np.float32)


def ray_rotations(xy_root: np.ndarray, camera: Camera) -> np.ndarray:
    """(N, 2) root pixels -> (N, 3, 3) rotations R (camera -> virtual camera axes): R @ ray = +z (the root ray,
    normalised), the virtual x axis level in the camera (perpendicular to the camera's y axis)."""
    xy_root = np.asarray(xy_root, np.float64).reshape(-1, 2)
    ray = np.stack([(xy_root[:, 0] - camera.cx) / camera.fx, (xy_root[:, 1] - camera.cy) / camera.fy,
                    np.ones(len(xy_root))], 1)
    z = ray / np.linalg.norm(ray, axis=1, keepdims=True)
    x = np.stack([z[:, 2], np.zeros(len(z)), -z[:, 0]], 1)  # (0, 1, 0) x z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], 1)


def ray_features(xy_px: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Filled (N, J, 2) pixels -> (f) (N, J, 2) virtual-camera coordinates and (g) (N, 3) root ray directions."""
    r = ray_rotations(xy_px[:, ROOT], camera)
    rays = np.stack([(xy_px[..., 0] - camera.cx) / camera.fx, (xy_px[..., 1] - camera.cy) / camera.fy,
                     np.ones(xy_px.shape[:2])], -1) @ np.swapaxes(r, 1, 2)  # (N, J, 3) in virtual camera axes
    return (rays[..., :2] / rays[..., 2:]).astype(np.float32), r[:, 2].astype(np.float32)


def border_features(xy_px: np.ndarray, width: int, height: int, spread_px: np.ndarray) -> np.ndarray:
    """(N, J, 2) filled pixels of a width x height image, (N,) or broadcastable 2D spreads (pixels) -> (h), (N, J, 4):
    with n = exp(-d / spread) for the distance d >= 0 to each edge, (n_left - n_right, n_left + n_right, n_top,
    n_bottom). 1 on or beyond an edge, ~0 a few spreads inside."""
    x, y = xy_px[..., 0], xy_px[..., 1]
    s = np.asarray(spread_px, np.float64).reshape(-1, 1)
    near = [np.exp(-np.maximum(d, 0.0) / s) for d in (x, width - x, y, height - y)]
    return np.stack([near[0] - near[1], near[0] + near[1], near[2], near[3]], -1).astype(np.float32)


def fill_missing(xy: np.ndarray, present: np.ndarray) -> np.ndarray:
    """(N, J, 2) positions, (N, J) bool -> positions with absent joints filled (module docstring rule)."""
    out = np.array(xy, np.float32, copy=True)
    for n in range(len(out)):
        if present[n].all():
            continue
        mean = out[n][present[n]].mean(0) if present[n].any() else out[n].mean(0)
        for j in range(NUM_JOINTS):
            if present[n, j]:
                continue
            a = PARENTS[j]
            while a >= 0 and not present[n, a]:
                a = PARENTS[a]
            out[n, j] = xy[n, a] if a >= 0 else mean
    return out


def template_features(assets: BodyAssets) -> tuple[np.ndarray, np.ndarray]:
    """(J, 33) joint and (Vc, 33) vertex template features (11 templates x xyz, metres)."""
    tj = assets.template_joints.transpose(1, 0, 2).reshape(NUM_JOINTS, -1)
    tv = assets.template_vertices.transpose(1, 0, 2).reshape(assets.num_coarse, -1)
    return tj.astype(np.float32), tv.astype(np.float32)


WHOLE_POSE_FORMS = ("standardised", "frame")


def node_features(xy_px: np.ndarray, width: int, height: int, assets: BodyAssets,
                  whole_pose: str = "standardised", present: np.ndarray | None = None,
                  mesh: bool = True, camera: Camera | None = None,
                  centre=None, exact=None) -> tuple[np.ndarray, np.ndarray]:
    """Filled (N, J, 2) pixels and (N, J) bool present (default all) -> (N, J, 87) joint and (N, Vc, 87)
    mesh features ((N, 0, 87) when mesh is False). camera: the image's intrinsics for (f) and (g); None: the
    default camera of a width x height image (camera.make_camera). centre: (i), a bool or (N,) bools: the 2D marks
    joint centres (None, False: surface keypoints); exact: (j), a bool or (N,) bools: the 2D positions are exact
    (None, False: a detector's)."""
    if whole_pose not in WHOLE_POSE_FORMS:
        raise ValueError(f"whole_pose {whole_pose!r}: use one of {WHOLE_POSE_FORMS}")
    n = len(xy_px)
    frame = to_frame(xy_px, width, height) / (FRAME_PX / 2.0) - 1.0  # (N, J, 2) in [-1, 1]
    centred = xy_px - xy_px.mean(1, keepdims=True)
    std = np.maximum(np.sqrt((centred ** 2).mean(axis=(1, 2), keepdims=True)), 1e-3)
    standard = (centred / std).astype(np.float32)  # (N, J, 2)
    whole = (standard if whole_pose == "standardised" else frame).reshape(n, 1, -1)  # (N, 1, 2J)
    tj, tv = template_features(assets)
    flag = (np.ones((n, NUM_JOINTS)) if present is None else np.asarray(present)).astype(np.float32)[..., None]
    uv, ray = ray_features(xy_px, camera or make_camera(width, height))
    ray = np.repeat(ray[:, None], NUM_JOINTS, 1)
    border = border_features(xy_px, width, height, std.reshape(n))
    flags = [np.broadcast_to(np.asarray(False if v is None else v, np.float32), (n,)) for v in (centre, exact)]
    kind = np.repeat(np.stack(flags, -1)[:, None], NUM_JOINTS, 1)  # (i), (j): one value a person
    joint = np.concatenate([frame, np.repeat(whole, NUM_JOINTS, 1), standard,
                            np.broadcast_to(tj, (n,) + tj.shape), flag, uv, ray, border, kind], axis=-1)
    if not mesh:
        return joint.astype(np.float32), np.zeros((n, 0, FEATURE_DIM), np.float32)
    near = assets.nearest_joints[:, 0]
    mesh = np.concatenate([frame[:, near], np.repeat(whole, assets.num_coarse, 1), standard[:, near],
                           np.broadcast_to(tv, (n,) + tv.shape), flag[:, near], uv[:, near], ray[:, near],
                           border[:, near], kind[:, near]], axis=-1)
    return joint.astype(np.float32), mesh.astype(np.float32)


def build_scene_graph(xy_px: np.ndarray, score: np.ndarray, width: int, height: int, assets: BodyAssets,
                      epsilon_px: float = EPSILON_PX, inter: str = "full",
                      whole_pose: str = "standardised", full: bool = True, camera: Camera | None = None,
                      centre=None, mesh: bool = True, exact=None) -> SceneGraph:
    """(N, J, 2) pixels and (N, J) confidences of one image -> its SceneGraph.

    epsilon_px is in the 1000-px frame (0 disables epsilon edges); inter is one of edges.INTER_MODES;
    whole_pose is the form of feature (b), WHOLE_POSE_FORMS (it must match the network's).
    full False: joint features only, no mesh features ((N, 0, 87)), inter-human edges or operator (zeros):
    what the person lifter trains on (train/person.py), at half the cost.
    camera: the image's intrinsics (features (f), (g)); None: the default camera (camera.make_camera).
    centre: feature (i), a bool or (N,) bools: the 2D marks joint centres (joints.is_centre_layout); None: surface.
    exact: feature (j), a bool or (N,) bools: the 2D positions are exact (ground truth); None: a detector's.
    mesh False: no mesh features ((N, 0, 87)), the rest as full says: for a network that does not read them (one
    without the GCN pose branches, runtime.MugSession.reads_mesh): half the time (1.5 -> 0.7 ms for 4 people).
    """
    if len(xy_px) == 0:
        return SceneGraph(np.zeros((0, NUM_JOINTS, FEATURE_DIM), np.float32),
                          np.zeros((0, assets.num_coarse, FEATURE_DIM), np.float32), np.zeros((0, 0), np.float32),
                          np.zeros((0, 2), np.int64), np.zeros((0, NUM_JOINTS, 2), np.float32),
                          np.zeros((0, NUM_JOINTS), bool))
    present = np.asarray(score) >= MIN_JOINT_SCORE
    xy = fill_missing(np.asarray(xy_px, np.float32), present)
    if camera is not None and (camera.width, camera.height) != (width, height):
        raise ValueError(f"camera of a {camera.width}x{camera.height} image for a {width}x{height} one")
    jf, mf = node_features(xy, width, height, assets, whole_pose, present, mesh=full and mesh, camera=camera,
                           centre=centre, exact=exact)
    if not full:
        n = len(xy) * NUM_JOINTS
        return SceneGraph(jf, mf, np.zeros((n, n), np.float32), np.zeros((0, 2), np.int64), xy, present)
    inter_e = edges.inter_human_edges(to_frame(xy, width, height), present, epsilon_px, inter)
    return SceneGraph(jf, mf, edges.scene_laplacian(len(xy), inter_e), inter_e, xy, present)


__all__ = ["BORDER_CHANNELS", "CENTRE_CHANNEL", "EXACT_CHANNEL", "FEATURE_DIM", "LIFTER_CHANNELS", "MIN_PRESENT_JOINTS",
           "OLD_FEATURE_DIMS",
           "PERSON_CHANNELS", "RAY_CHANNELS", "SceneGraph", "border_features", "build_scene_graph", "fill_missing",
           "node_features", "ray_features", "ray_rotations", "to_frame"]
