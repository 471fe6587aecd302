"""Synthetic multi-person scenes with exact ground truth, built with the Anny body model.

World frame: camera axes of an upright, level camera (x right, y down, z forward), metres; the ground
is the plane y = 0. A body at yaw 0 faces the camera (-z). The camera sits at height h above the ground,
pitched down by `pitch`, rolled slightly; its intrinsics and image size are random.

Targets (per person, camera frame): root-relative coarse vertices and 19 joints in metres, the depth
measure D~ of the root (camera.py). Inputs: 2D joints, clean or with simulated detector errors.
Everything is deterministic given the np.random.Generator passed in.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ..body import ANNY_TO_CAM, BodyAssets
from ..camera import Camera, depth_to_measure, project_points
from ..constants import MIN_JOINT_SCORE
from ..errors import MugError
from ..graph.features import MIN_PRESENT_JOINTS, SceneGraph, build_scene_graph
from ..joints import ROOT, coco17_to_19
from . import TORCH_INSTALL
from .config import SceneConfig
from .noise import (  # the 2D-input simulation; callers know DETECTOR_ERRORS and NOISE_MODELS as data.* too
    DETECTOR_ERRORS,  # noqa: F401
    NOISE_MODELS,  # noqa: F401
    cut_frame,
    occlusion_misses,
    photo_scene,
    simulate_detector,
)

log = logging.getLogger(__name__)


@dataclass
class BodyPool:
    """Posed, shaped bodies in the world frame at yaw 0, root-relative.
    coarse: (M, Vc, 3) float32 m; joints: (M, J, 3) float32 m; floor: (M,) float32, the largest y
    (lowest point) of each body relative to its root; centres: (M, 12, 3) float32 m, the rig's joint centres of the
    12 COCO limb joints (shoulders .. ankles, body.JointCentres), what mocap-style 2D marks there."""

    coarse: np.ndarray
    joints: np.ndarray
    full: np.ndarray | None = None  # (M, V, 3) full meshes, root-relative; kept only for evaluation
    centres: np.ndarray | None = None
    floor: np.ndarray = field(init=False)

    def __post_init__(self):
        self.floor = self.coarse[..., 1].max(1)

    def refresh(self, maker: "BodyMaker", rng: np.random.Generator, count: int) -> None:
        """Replace `count` random bodies (at most all of them) with new ones from maker."""
        count = min(count, len(self.coarse))
        new = maker.make(rng, count)
        at = rng.choice(len(self.coarse), count, replace=False)
        self.coarse[at], self.joints[at], self.floor[at] = new.coarse, new.joints, new.floor
        if self.centres is not None and new.centres is not None:
            self.centres[at] = new.centres


# Anny's SimpleShapeDistribution draws a morphological age uniformly in 0..90 years; bodies younger than this are
# drawn again from min_age..90 (BodyMaker). 0 keeps Anny's own distribution.
SHAPE_MIN_AGE = 0.0


class BodyMaker:
    """Runs Anny on sampled shapes and poses; pose_sampler(rng, n) -> (n, 104, 3, 3) local-ref rotations.
    min_age: the youngest morphological age of a sampled body (SHAPE_MIN_AGE)."""

    def __init__(self, assets: BodyAssets, pose_sampler, device: str = "cpu", min_age: float = SHAPE_MIN_AGE):
        try:
            import anny
        except ImportError as exc:
            raise MugError(f"synthetic bodies need Anny ({exc.name} missing): {TORCH_INSTALL}") from exc

        self.model = anny.Anny().to(torch.float32).to(device)
        self.device = device
        self.min_age = float(min_age)
        self.assets = assets
        self.pose_sampler = pose_sampler
        self.regressor = torch.as_tensor(assets.regressor, device=device)
        from ..body import load_joint_centres
        from ..joints import CENTRE_NAMES, COCO17_NAMES

        rows = [CENTRE_NAMES.index(n) for n in COCO17_NAMES[5:]]
        self.centre_regressor = torch.as_tensor(load_joint_centres().centre[rows], device=device)
        self.coarse_index = torch.as_tensor(assets.coarse_index, device=device)
        self.to_cam = torch.as_tensor(ANNY_TO_CAM, dtype=torch.float32, device=device)

    @torch.no_grad()
    def make(self, rng: np.random.Generator, n: int, chunk: int = 128, keep_full: bool = False,
             with_ages: bool = False):
        """n bodies -> BodyPool (and with_ages: their (n,) morphological ages in years)."""
        from anny.shape_distribution import SimpleShapeDistribution

        coarse, joints, full, centres, ages = [], [], [], [], []
        shapes = SimpleShapeDistribution(self.model)
        if self.min_age > 0:
            shapes.morphological_age_distribution = torch.distributions.Uniform(
                torch.tensor(self.min_age, dtype=self.model.dtype, device=self.model.device),
                torch.tensor(90.0, dtype=self.model.dtype, device=self.model.device))
        for s in range(0, n, chunk):
            b = min(chunk, n - s)
            torch.manual_seed(int(rng.integers(2**31)))
            age, pheno = shapes.sample(b)
            ages.append(age.cpu().numpy())
            rot = torch.as_tensor(self.pose_sampler(rng, b), dtype=torch.float32)
            pose = torch.eye(4).repeat(b, rot.shape[1], 1, 1)
            pose[:, :, :3, :3] = rot
            out = self.model(pose_parameters=pose.to(self.device),
                             phenotype_kwargs={k: v.to(self.device) for k, v in pheno.items()})
            v = out["vertices"] @ self.to_cam.T  # (b, V, 3) world frame
            j = torch.einsum("jv,bvd->bjd", self.regressor, v)
            root = j[:, ROOT:ROOT + 1]
            coarse.append((v[:, self.coarse_index] - root).cpu().numpy())
            joints.append((j - root).cpu().numpy())
            centres.append((torch.einsum("jv,bvd->bjd", self.centre_regressor, v) - root).cpu().numpy())
            if keep_full:
                full.append((v - root).cpu().numpy().astype(np.float32))
        pool = BodyPool(np.concatenate(coarse).astype(np.float32), np.concatenate(joints).astype(np.float32),
                        np.concatenate(full) if keep_full else None, np.concatenate(centres).astype(np.float32))
        return (pool, np.concatenate(ages)) if with_ages else pool


def rest_pose_sampler(rng: np.random.Generator, n: int, num_bones: int = 104, sigma: float = 0.12) -> np.ndarray:
    """Fallback pose source: small random rotations of every non-root bone around the rest pose."""
    from scipy.spatial.transform import Rotation

    rot = np.tile(np.eye(3, dtype=np.float32), (n, num_bones, 1, 1))
    rv = rng.normal(0.0, sigma, (n * (num_bones - 1), 3))
    rot[:, 1:] = Rotation.from_rotvec(rv).as_matrix().reshape(n, num_bones - 1, 3, 3)
    return rot


def pose_bank_sampler(path: Path, arm_mix: float = 0.0):
    """The mixed pose source of train/poses.py, from a bank built by tools/build_pose_bank.py."""
    from . import poses

    bank = poses.load_pose_bank(path)
    return lambda rng, n: poses.sample_poses(bank, rng, n, arm_mix=arm_mix)


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass(frozen=True)
class Scene:
    """One synthetic image. graph: its SceneGraph (from the 2D input); camera: Camera;
    vertices: (N, Vc, 3) and joints: (N, J, 3) root-relative, camera frame, m; root_cam: (N, 3) m;
    depth_measure: (N,); xy_true: (N, J, 2) exact projections, pixels."""

    graph: SceneGraph
    camera: Camera
    vertices: np.ndarray
    joints: np.ndarray
    root_cam: np.ndarray
    depth_measure: np.ndarray
    xy_true: np.ndarray
    vertices_full: np.ndarray | None = None  # (N, V, 3) root-relative, camera frame; evaluation pools only


def sample_camera(rng: np.random.Generator, cfg: SceneConfig) -> tuple[Camera, np.ndarray, np.ndarray]:
    """Random intrinsics and pose. Returns (camera, R world->camera (3, 3), camera centre (3,) world)."""
    long_edge = int(rng.integers(cfg.long_edge_px[0], cfg.long_edge_px[1] + 1))
    aspect = float(rng.choice(cfg.aspects))
    w, h = (long_edge, round(long_edge / aspect)) if aspect >= 1 else (round(long_edge * aspect), long_edge)
    fov = np.radians(rng.uniform(*cfg.fov_deg))
    f = long_edge / (2 * np.tan(fov / 2))
    cx, cy = w / 2 * (1 + rng.uniform(-0.03, 0.03)), h / 2 * (1 + rng.uniform(-0.03, 0.03))
    cam = Camera(float(f), float(f), float(cx), float(cy), int(w), int(h), "synthetic")
    pitch = np.radians(rng.uniform(*cfg.pitch_deg))
    roll = np.radians(rng.uniform(-cfg.roll_deg, cfg.roll_deg))
    # Looking down by `pitch` turns the optical axis toward +y: rotate world into camera about x by -pitch.
    r = _rot_z(roll) @ _rot_x(-pitch)
    centre = np.array([0.0, -rng.uniform(*cfg.camera_height_m), 0.0])
    return cam, r, centre


def place_people(rng, cfg: SceneConfig, pool: BodyPool, cam: Camera, r: np.ndarray, centre: np.ndarray, n: int):
    """Pick n bodies, yaw them, and stand them on the ground inside the view.
    Returns [(pool index, yaw (3, 3), root in the world (3,))] for k <= n people (fewer when placement fails)."""
    half_fov_x = np.arctan(cam.width / 2 / cam.fx)
    placed, out = [], []
    for _ in range(n * 12):
        if len(out) == n:
            break
        i = int(rng.integers(len(pool.coarse)))
        dist = float(np.exp(rng.uniform(np.log(cfg.distance_m[0]), np.log(cfg.distance_m[1]))))
        ang = rng.uniform(-1.0 - cfg.outside_frac, 1.0 + cfg.outside_frac) * half_fov_x
        ground = np.array([dist * np.tan(ang), 0.0, dist])
        if any(np.linalg.norm(ground[[0, 2]] - p[[0, 2]]) < cfg.min_spacing_m for p in placed):
            continue
        yaw = _rot_y(rng.uniform(0, 2 * np.pi))
        root_w = ground - np.array([0.0, pool.floor[i], 0.0])
        root_c = r @ (root_w - centre)
        if not (1.0 < root_c[2] < cfg.distance_m[1] * 1.2):
            continue
        placed.append(ground)
        out.append((i, yaw, root_w))
    return out


# simulate_detector's limb errors, as joint indices: the left elbow and wrist, the left knee and ankle (each pair
# swapped with the right one), and the whole limbs (shoulder, elbow, wrist; hip, knee, ankle) that may be missed
def make_scene(rng: np.random.Generator, cfg: SceneConfig, pool: BodyPool, assets: BodyAssets,
               num_people: int | None = None, noise: bool | None = None, full: bool = True,
               noise_level: float = 1.0) -> Scene | None:
    """One synthetic scene; None when no person ends up visible (rare; the caller draws again).
    full False: a graph of joint features only (features.build_scene_graph), for the person lifter.
    noise overrides cfg.noise; the 2D errors come from their own generator spawned from rng, so the
    same rng state gives the same 3D scene with and without noise. noise_level: simulate_detector's level."""
    noise_rng = np.random.default_rng(rng.integers(2**63))
    cam, r, centre = sample_camera(rng, cfg)
    n = int(num_people or rng.integers(1, cfg.max_people + 1))
    people = place_people(rng, cfg, pool, cam, r, centre, n)
    verts_c, joints_c, roots_c, xy_true, full_c, centre_xy = [], [], [], [], [], []
    for i, yaw, root_w in people:
        root_c = r @ (root_w - centre)
        jc = (pool.joints[i] @ yaw.T) @ r.T
        vc = (pool.coarse[i] @ yaw.T) @ r.T
        verts_c.append(vc)
        joints_c.append(jc)
        roots_c.append(root_c)
        if pool.full is not None:
            full_c.append(((pool.full[i] @ yaw.T) @ r.T).astype(np.float32))
        xy_true.append(project_points(jc + root_c, cam))
        if cfg.centre_frac > 0 and pool.centres is not None:
            centre_xy.append(project_points((pool.centres[i] @ yaw.T) @ r.T + root_c, cam))
    if not people:
        return None
    xy_true = np.stack(xy_true)  # (N, J, 2)
    photo = max(cfg.cut_frac, cfg.face_miss, cfg.eyes_ears_miss, cfg.legs_miss, cfg.side_miss, cfg.behind_miss) > 0
    photo_rng = np.random.default_rng(rng.integers(2**63)) if photo else None  # v1 scenes: no extra draws
    if photo and photo_rng.random() < cfg.cut_frac:
        new = cut_frame(photo_rng, cam, xy_true)
        shift = np.array([cam.cx - new.cx, cam.cy - new.cy])
        xy_true = xy_true - shift
        centre_xy = [c - shift for c in centre_xy]
        cam = new
    # mocap-style 2D (joints.CENTRE_LAYOUTS): the limbs at the rig's joint centres, no face (feature (i) set)
    centre_rng = np.random.default_rng(rng.integers(2**63))
    centre = bool(centre_xy) and centre_rng.random() < cfg.centre_frac
    exact = centre and cfg.centre_exact > 0 and centre_rng.random() < cfg.centre_exact
    xy17 = xy_true[:, :17].copy()
    if centre:
        xy17[:, 5:17] = np.stack(centre_xy)
    inside = (xy17[..., 0] >= 0) & (xy17[..., 0] < cam.width) & (xy17[..., 1] >= 0) & (xy17[..., 1] < cam.height)
    size = np.linalg.norm(xy17.max(1) - xy17.min(1), axis=-1)
    detector = bool(cfg.noise if noise is None else noise) and not exact  # feature (j) is its negation
    if detector:
        xy_in, score = simulate_detector(noise_rng, xy17, size, level=noise_level, model=cfg.noise_model)
    else:
        xy_in, score = xy17.copy(), np.ones(xy17.shape[:2])
    score = np.where(inside, score, 0.0)  # truncated joints are missing
    if photo:
        hidden = occlusion_misses(photo_rng, cfg, xy17, np.array([rc[2] for rc in roots_c]))
        score = np.where(hidden, photo_rng.uniform(0.0, 0.09, score.shape), score)
    if centre:
        score[:, :5] = 0.0  # the mocap-style layouts have no face (joints.py)
    xy19, s19 = coco17_to_19(xy_in.astype(np.float32), score.astype(np.float32))
    keep = (s19 >= MIN_JOINT_SCORE).sum(1) >= MIN_PRESENT_JOINTS
    if not keep.any():
        return None
    order = rng.permutation(np.flatnonzero(keep))
    graph = build_scene_graph(xy19[order], s19[order], cam.width, cam.height, assets, cfg.epsilon_px, cfg.inter,
                              cfg.whole_pose, full, camera=cam, centre=centre, exact=not detector)
    roots = np.stack(roots_c)[order]
    return Scene(graph, cam, np.stack(verts_c)[order].astype(np.float32), np.stack(joints_c)[order].astype(np.float32),
                 roots.astype(np.float32),
                 depth_to_measure(roots[:, 2], cam.long_edge, cam.focal).astype(np.float32),
                 xy_true[order].astype(np.float32), np.stack(full_c)[order] if full_c else None)


def training_scenes(rng, cfg, pool: BodyPool, assets: BodyAssets, count: int, full: bool = True) -> list[Scene]:
    """count training scenes, each with simulated detector errors with probability cfg.noise_frac (a TrainConfig),
    of a level uniform in [1, cfg.noise_level_max]; cfg.scene_style "photo": scenes of photo_scene(cfg.scene)."""
    noisy = rng.random(count) < cfg.noise_frac
    levels = rng.uniform(1.0, cfg.noise_level_max, count) if cfg.noise_level_max > 1.0 else np.ones(count)
    scene = photo_scene(cfg.scene) if cfg.scene_style == "photo" else cfg.scene
    if cfg.centre_exact:
        scene = replace(scene, centre_exact=cfg.centre_exact)
    return [make_scenes(rng, scene, pool, assets, 1, noise=bool(z), full=full, noise_level=lv)[0]
            for z, lv in zip(noisy, levels, strict=True)]


def collate(scenes: list[Scene], device: str = "cpu") -> dict:
    """Stack scenes into one batch of P people: features, a sparse block-diagonal joint operator,
    targets, and scene_id (P,) for the pairwise depth loss."""
    lap_idx, lap_val, off = [], [], 0
    for s in scenes:
        nz = np.nonzero(s.graph.joint_laplacian)
        lap_idx.append(np.stack(nz) + off)
        lap_val.append(s.graph.joint_laplacian[nz])
        off += s.graph.joint_laplacian.shape[0]
    idx = torch.as_tensor(np.concatenate(lap_idx, 1), dtype=torch.long)
    lap = torch.sparse_coo_tensor(idx, torch.as_tensor(np.concatenate(lap_val)), (off, off),
                                  check_invariants=False).coalesce()

    def cat(get):
        return torch.as_tensor(np.concatenate([get(s) for s in scenes]), device=device)

    return {
        "joint_features": cat(lambda s: s.graph.joint_features),
        "mesh_features": cat(lambda s: s.graph.mesh_features),
        "joint_laplacian": lap.to(device),
        "vertices": cat(lambda s: s.vertices),
        "joints": cat(lambda s: s.joints),
        "depth_measure": cat(lambda s: s.depth_measure),
        "scene_id": torch.as_tensor(np.concatenate([np.full(s.graph.num_people, k) for k, s in enumerate(scenes)]),
                                    device=device),
    }


def make_scenes(rng, cfg: SceneConfig, pool: BodyPool, assets: BodyAssets, count: int,
                num_people: int | None = None, noise: bool | None = None, full: bool = True,
                noise_level: float = 1.0) -> list[Scene]:
    out = []
    while len(out) < count:
        s = make_scene(rng, cfg, pool, assets, num_people, noise, full, noise_level)
        if s is not None:
            out.append(s)
    return out


__all__ = ["BodyMaker", "BodyPool", "Scene", "SceneConfig", "collate", "make_scene", "make_scenes", "training_scenes",
           "photo_scene", "pose_bank_sampler", "rest_pose_sampler", "simulate_detector", "NOISE_MODELS"]
