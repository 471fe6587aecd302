"""The pose source for training: a bank of Anny poses (retargeted mocap + procedural families) and the sampler.

Pose bank (.npz): `rotations` (M, 104, 3, 3) float32 and `family` (M,) str, plus `bone_labels` (104,) str to check
the rig. rotations[m, c] is the pose parameter of Anny bone c for `anny.Anny()` (default rig,
pose_parameterization="local-ref"): build P (M, 104, 4, 4) with P[..., :3, :3] = rotations, P[..., :3, 3] = 0 and
call model(pose_parameters=P). The root rotation carries the body's tilt (lying, bending) but no heading about +Z:
the scene sampler adds a yaw. With zero root translation the root (mid-pelvis) is at the origin; a standing body's
lowest vertex is then ~0.83 m below it for the default 1.63 m body (it scales with height), sitting on a chair ~0.53,
crouching ~0.41, kneeling ~0.48, lying ~0.15: put each body's lowest vertex on the ground. Axes and the world-delta
convention are those of train/bvh.py.

sample_poses mixes with FAMILY_MIX: 30 % mocap (uniform over all retargeted CMU frames, whatever the conversion),
5 % MakeHuman poses, 45 % procedural (even over its families, uniform within one), 20 % recombined (upper body of one
pose, root and legs of another, each drawn with the weights above); then mirrors half of all poses and perturbs 70 %
of them with bounded per-joint noise (PERTURB_RAD). A result whose body parts overlap more than its source allows
(pose_build.self_penetration_m) is drawn again. With arm_mix > 0 (`mug train --arm-mix F`, off by default), that
share of the poses takes its left arm from another drawn pose, and again its right (ARM_PREFIXES, local rotations:
the arm as it was on its shoulder): MuPoTS's real poses lie farthest from the training poses in the arms (model card,
"What limits it").
"""
from __future__ import annotations

import functools
import io
import logging
from pathlib import Path

import numpy as np

from ..errors import MugError
from ..outputs import write_atomic
from .bvh import (
    AnnyRig,
    bone_heads,
    bvh_keypoints,
    detect_skeleton,
    fill_world_deltas,
    local_to_world,
    matrix_to_rotvec,
    read_bvh,
    rotvec_to_matrix,
    solve_world_deltas,
    world_to_local,
)
from .pose_build import CONTACT_ALLOWANCE_M, MAX_PENETRATION_M, MOCAP_MAX_PENETRATION_M, self_penetration_m
from .pose_families import FAMILIES

log = logging.getLogger(__name__)

MOCAP_FAMILY = {"cmu-daz": "mocap-cmu-daz", "cmu-iclone": "mocap-cmu-iclone", "cmu-asf": "mocap-cmu-asf",
                "cmu-mb": "mocap-cmu-mb", "makehuman": "makehuman"}
FAMILY_MIX = {"mocap": 0.30, "makehuman": 0.05, "procedural": 0.45, "recombined": 0.20}
MIRROR_PROB = 0.5
PERTURB_PROB = 0.7
# Bounded per-joint noise (radians, largest rotation angle) by bone-name prefix; knees and elbows turn about
# their hinge only. Bones not listed are not perturbed.
PERTURB_RAD = {"spine": 0.06, "neck01": 0.15, "head": 0.2, "clavicle": 0.08, "upperarm01": 0.25,
               "lowerarm01": 0.25, "wrist": 0.3, "upperleg01": 0.15, "lowerleg01": 0.15, "foot": 0.2, "root": 0.05}
MAX_FLEXION_DEG = 150.0        # perturbed knees and elbows stay between straight and this much bent
LOWER_PREFIXES = ("root", "pelvis", "upperleg", "lowerleg", "foot", "toe")
ARM_PREFIXES = ("clavicle", "shoulder01", "upperarm", "lowerarm", "wrist", "finger", "metacarpal")
# Joints compared when dropping near-duplicate frames (metres, Anny default body, root-aligned, no heading).
DEDUP_BONES = ("lowerleg01", "foot", "toe3-1", "lowerarm01", "wrist", "finger3-1", "upperarm01")
DEDUP_CENTRAL = ("neck01", "head")
DEDUP_RADIUS_M = 0.04
MAX_FPS = 30.0


@functools.lru_cache(maxsize=1)
def load_rig() -> AnnyRig:
    """Anny's default rig (reference bone heads from an identity pose). Needs torch and anny; honours
    ANNY_CACHE_DIR."""
    try:
        import anny
        import torch
    except ImportError as exc:
        raise MugError(f"pose bank needs the train extra ({exc.name} missing); pip install mugcli[train]") from exc
    with torch.no_grad():
        model = anny.Anny()
        out = model()
    return AnnyRig(tuple(model.bone_labels), np.asarray(model.bone_parents, dtype=np.int64),
                   out["bone_poses"][0, :, :3, 3].double().numpy())


def remove_heading(D: np.ndarray) -> np.ndarray:
    """Take the yaw about +Z out of the root rotation: R_root = Rz(yaw) R_tilt, keep R_tilt (R_tilt's axis is
    horizontal). (..., 104, 3, 3) -> same."""
    from scipy.spatial.transform import Rotation
    R = D[..., 0, :, :]
    x, y, z, w = np.moveaxis(Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat().reshape(R.shape[:-2] + (4,)), -1, 0)
    yaw = 2.0 * np.arctan2(z, w)                      # 0 where z = w = 0 (a half turn about a level axis)
    out = D.copy()
    out[..., 0, :, :] = rotvec_to_matrix(-yaw[..., None] * np.array([0.0, 0.0, 1.0])) @ R
    return out


@functools.lru_cache(maxsize=4)
def _mirror_index(labels: tuple[str, ...]) -> np.ndarray:
    swap = {".L": ".R", ".R": ".L"}
    return np.array([labels.index(n[:-2] + swap[n[-2:]]) if n[-2:] in swap else i for i, n in enumerate(labels)])


def mirror_poses(D: np.ndarray, rig: AnnyRig) -> np.ndarray:
    """Left/right mirror image (x -> -x) of local-ref rotations: D'_c = M D_swap(c) M, M = diag(-1, 1, 1)."""
    M = np.diag([-1.0, 1.0, 1.0]).astype(D.dtype)
    return M @ D[..., _mirror_index(rig.labels), :, :] @ M


def _dedup_features(rig: AnnyRig, D: np.ndarray) -> np.ndarray:
    heads = bone_heads(rig, local_to_world(rig, D.astype(np.float64)))
    idx = [rig.index(b + s) for b in DEDUP_BONES for s in (".L", ".R")] + [rig.index(b) for b in DEDUP_CENTRAL]
    return heads[:, idx].reshape(len(D), -1)


def dedup_poses(rig: AnnyRig, D: np.ndarray, radius_m: float = DEDUP_RADIUS_M, kept: np.ndarray | None = None):
    """Greedy near-duplicate removal: a pose is dropped when every compared joint coordinate is within radius_m of
    an earlier kept pose (or of a row of `kept` features). Returns (indices kept, their features)."""
    from scipy.spatial import cKDTree
    X = _dedup_features(rig, D)
    if kept is not None and len(kept):
        near = cKDTree(kept).query(X, k=1, distance_upper_bound=radius_m, p=np.inf)[0]
        fresh = np.flatnonzero(~np.isfinite(near))
    else:
        fresh = np.arange(len(X))
    tree = cKDTree(X[fresh])
    alive = np.ones(len(fresh), bool)
    keep = []
    for k in range(len(fresh)):
        if alive[k]:
            keep.append(fresh[k])
            alive[tree.query_ball_point(X[fresh[k]], radius_m, p=np.inf)] = False
    keep = np.array(keep, dtype=np.int64)
    return keep, X[keep]


def retarget_bvh(path: Path, rig: AnnyRig, max_fps: float = MAX_FPS) -> tuple[np.ndarray, str]:
    """Retarget one BVH file onto Anny: frames at <= max_fps (a leading T-pose frame skipped), local-ref rotations
    (F, 104, 3, 3) float64 without heading, and the skeleton kind."""
    bvh = read_bvh(path)
    kind = detect_skeleton(bvh, str(path))
    step = max(1, int(round(1.0 / (max_fps * bvh.frame_time)))) if bvh.frame_time > 0 else 1
    first = 1 if kind.startswith("cmu") and len(bvh.motion) > 1 else 0     # CMU files open with a T-pose
    frames = np.arange(first, len(bvh.motion), step)
    kp, neutral = bvh_keypoints(bvh, kind, frames, str(path))
    G = solve_world_deltas(rig, kp, neutral)
    return remove_heading(world_to_local(rig, G)), kind


def read_mocap(mocap_dir: Path, rig: AnnyRig, radius_m: float = DEDUP_RADIUS_M) -> tuple[np.ndarray, np.ndarray]:
    """All *.bvh under mocap_dir (recursively, sorted), retargeted and without near-duplicates.
    Returns rotations (M, 104, 3, 3) float32 and family (M,) str. Unreadable files are skipped with a warning."""
    paths = sorted(Path(mocap_dir).rglob("*.bvh"))
    if not paths:
        raise MugError(f"{mocap_dir}: no .bvh files found; pass a folder of BVH motion files")
    rots, fams, feats = [], [], np.zeros((0, 3 * (2 * len(DEDUP_BONES) + len(DEDUP_CENTRAL))))
    for path in paths:
        try:
            D, kind = retarget_bvh(path, rig)
        except MugError as exc:
            log.warning("skipping %s", exc)
            continue
        clean = self_penetration_m(rig, D) <= MOCAP_MAX_PENETRATION_M       # retargeting onto other proportions
        keep, X = dedup_poses(rig, D[clean], radius_m, feats)
        feats = np.concatenate([feats, X])
        rots.append(D[clean][keep].astype(np.float32))
        fams += [MOCAP_FAMILY[kind]] * len(keep)
        log.info("%s: %d frames retargeted, %d overlapping dropped, %d kept", path, len(D), int((~clean).sum()),
                 len(keep))
    if not rots:
        raise MugError(f"{mocap_dir}: none of {len(paths)} BVH files could be read")
    return np.concatenate(rots), np.array(fams)


def sample_family(name: str, rng: np.random.Generator, n: int, rig: AnnyRig) -> np.ndarray:
    """n poses of one family as local-ref rotations (n, 104, 3, 3) float64 (root without heading); draws whose body
    parts overlap deeper than the family allows (pose_build.self_penetration_m) are replaced by new draws."""
    limit = CONTACT_ALLOWANCE_M.get(name, MAX_PENETRATION_M)
    parts, need = [], n
    for _ in range(50):
        k = need + need // 2 + 4
        D = world_to_local(rig, fill_world_deltas(rig, FAMILIES[name](rng, k, rig), k))
        D = D[self_penetration_m(rig, D) <= limit][:need]
        parts.append(D)
        need -= len(D)
        if need <= 0:
            return remove_heading(np.concatenate(parts))
    raise RuntimeError(f"pose family {name}: fewer than {n} draws free of self-overlap; widen its ranges")


def build_pose_bank(mocap_dir: Path, rng: np.random.Generator, n_procedural: int,
                    families: tuple[str, ...] | None = None, radius_m: float = DEDUP_RADIUS_M) -> dict:
    """Mocap under mocap_dir plus n_procedural poses split evenly over the procedural `families` (all if None).
    Returns {"rotations": (M, 104, 3, 3) float32, "family": (M,) str, "bone_labels": (104,) str}."""
    rig = load_rig()
    rots, fams = read_mocap(mocap_dir, rig, radius_m)
    names = tuple(FAMILIES) if families is None else families
    unknown = [f for f in names if f not in FAMILIES]
    if unknown:
        raise MugError(f"unknown pose families {unknown}; choose from {sorted(FAMILIES)}")
    parts, labels = [rots], [fams]
    for k, name in enumerate(names):
        n = n_procedural // len(names) + (k < n_procedural % len(names))
        if n:
            parts.append(sample_family(name, rng, n, rig).astype(np.float32))
            labels.append(np.full(n, name))
    return {"rotations": np.concatenate(parts), "family": np.concatenate(labels).astype(str),
            "bone_labels": np.array(rig.labels)}


def save_pose_bank(bank: dict, path: Path) -> None:
    """Write the bank as .npz, whole or not at all (mugcli.outputs.write_atomic)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, rotations=bank["rotations"].astype(np.float32), family=np.asarray(bank["family"], str),
                        bone_labels=np.asarray(bank["bone_labels"], str))
    write_atomic(Path(path), buf.getvalue())


def load_pose_bank(path: Path) -> dict:
    """Read a bank written by save_pose_bank: {"rotations", "family", "bone_labels"} as documented above."""
    try:
        with np.load(path, allow_pickle=False) as z:
            bank = {k: z[k] for k in ("rotations", "family", "bone_labels")}
    except (OSError, KeyError, ValueError) as exc:
        raise MugError(f"{path}: not a pose bank ({exc}); build one with tools/build_pose_bank.py") from exc
    if bank["rotations"].shape[1:] != (len(bank["bone_labels"]), 3, 3) or len(bank["family"]) != len(
            bank["rotations"]):
        raise MugError(f"{path}: pose bank arrays disagree in shape; rebuild it with tools/build_pose_bank.py")
    return bank


def recombine(upper: np.ndarray, lower: np.ndarray, rig: AnnyRig) -> np.ndarray:
    """Upper body (spine, arms, neck, head) of `upper` with root and legs of `lower`, (..., 104, 3, 3)."""
    is_lower = np.array([n.startswith(LOWER_PREFIXES) for n in rig.labels])
    return np.where(is_lower[:, None, None], lower, upper)


@functools.lru_cache(maxsize=4)
def _perturb_table(rig: AnnyRig):
    """Perturbed bones: (indices, radii, hinge axes or None, straight-limb hinge angles)."""
    bones, radius, hinge, straight = [], [], [], []
    q, p = rig.ref_heads, rig.parents
    for i, n in enumerate(rig.labels):
        r = next((v for k, v in PERTURB_RAD.items() if n.startswith(k)), None)
        if r is None:
            continue
        axis, limit = None, None
        if n.startswith(("lowerarm01", "lowerleg01")):
            # hinge axis (turning about it by + flexes), in world axes at reference: the normal of the reference
            # bend plane for the elbow; left-right for the nearly straight reference knee
            child = next(j for j in range(len(rig.labels)) if p[j] == i)
            upper, lower = q[i] - q[p[p[i]]], q[child] - q[i]
            axis = np.cross(upper, lower) if n.startswith("lowerarm01") else np.array([1.0, 0.0, 0.0])
            axis = axis / np.linalg.norm(axis)
            u, f = upper - (upper @ axis) * axis, lower - (lower @ axis) * axis
            limit = -np.arctan2(axis @ np.cross(u, f), u @ f)      # the hinge angle that makes the limb straight
        bones.append(i)
        radius.append(r)
        hinge.append(axis)
        straight.append(limit)
    return bones, radius, hinge, straight


def perturb(D: np.ndarray, rig: AnnyRig, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """Bounded per-joint noise: each bone in PERTURB_RAD is turned by a random rotation of angle <= scale * its
    radius (uniform direction, uniform angle); knees and elbows only about their hinge axis, kept between
    straight and MAX_FLEXION_DEG."""
    out = D.copy()
    n = D.shape[0]
    for i, r, axis, straight in zip(*_perturb_table(rig), strict=True):
        angle = rng.uniform(-1.0, 1.0, n) * r * scale
        if axis is None:
            v = rng.normal(size=(n, 3))
            if i == 0:
                v[:, 2] = 0.0                              # the root only tilts: no heading
            v /= np.linalg.norm(v, axis=-1, keepdims=True)
        else:
            v = np.broadcast_to(axis, (n, 3))
            now = matrix_to_rotvec(D[:, i].astype(np.float64)) @ axis
            angle = np.clip(now + angle, straight + np.radians(0.5), straight + np.radians(MAX_FLEXION_DEG)) - now
        out[:, i] = out[:, i] @ rotvec_to_matrix(v * angle[:, None]).astype(D.dtype)
    return out


def _draw(bank: dict, rng: np.random.Generator, n: int, groups: dict) -> np.ndarray:
    """Indices of n bank poses drawn with the mocap/procedural weights of FAMILY_MIX (recombined excluded)."""
    names = [g for g in FAMILY_MIX if g != "recombined" and len(groups[g])]
    p = np.array([FAMILY_MIX[g] for g in names])
    pick = rng.choice(len(names), size=n, p=p / p.sum())
    idx = np.empty(n, dtype=np.int64)
    for k, g in enumerate(names):
        sel = np.flatnonzero(pick == k)
        members = groups[g]
        if g == "procedural":                      # even over families, then uniform within one
            fam = rng.integers(len(members), size=len(sel))
            idx[sel] = [m[rng.integers(len(m))] for m in (members[f] for f in fam)]
        else:
            idx[sel] = members[rng.integers(len(members), size=len(sel))]
    return idx


def _groups(family: np.ndarray) -> dict:
    """Bank row indices per FAMILY_MIX group ("procedural": one index array per procedural family) and "allow",
    the overlap (metres) each row's family allows."""
    is_mocap = np.char.startswith(family, "mocap-")
    groups = {"mocap": np.flatnonzero(is_mocap), "makehuman": np.flatnonzero(family == "makehuman")}
    proc = sorted(set(family[~is_mocap].tolist()) - {"makehuman"})
    groups["procedural"] = [np.flatnonzero(family == f) for f in proc]
    groups["allow"] = np.array([CONTACT_ALLOWANCE_M.get(f, MAX_PENETRATION_M) for f in family.tolist()])
    return groups


_GROUPS_CACHE: dict = {}


def _bank_groups(bank: dict) -> dict:
    """_groups of the bank's family array, computed once per array (kept alive by the cache, so ids stay unique)."""
    family = bank["family"]
    hit = _GROUPS_CACHE.get(id(family))
    if hit is None or hit[0] is not family:
        if len(_GROUPS_CACHE) > 8:
            _GROUPS_CACHE.clear()
        hit = _GROUPS_CACHE[id(family)] = (family, _groups(np.asarray(family)))
    return hit[1]


def swap_arm(pose: np.ndarray, other: np.ndarray, rig: AnnyRig, side: str) -> np.ndarray:
    """pose (..., 104, 3, 3) with the arm of `side` (".L" or ".R") of `other` (ARM_PREFIXES' bones)."""
    arm = np.array([n.startswith(ARM_PREFIXES) and n.endswith(side) for n in rig.labels])
    return np.where(arm[:, None, None], other, pose)


def _sample_once(bank: dict, rng: np.random.Generator, n: int, rig: AnnyRig, groups: dict, arm_mix: float = 0.0):
    """n mixed / recombined / mirrored / perturbed poses (float64) and the overlap each may have (metres)."""
    R, allow = bank["rotations"], groups["allow"]
    recombined = rng.random(n) < FAMILY_MIX["recombined"]
    first = _draw(bank, rng, n, groups)
    out, limit = R[first].astype(np.float64), allow[first]
    k = int(recombined.sum())
    if k:
        second = _draw(bank, rng, k, groups)
        out[recombined] = recombine(out[recombined], R[second].astype(np.float64), rig)
        limit[recombined] = np.maximum(limit[recombined], allow[second])
    for side in (".L", ".R") if arm_mix > 0 else ():  # no draws when off: the same poses as before
        mixed = np.flatnonzero(rng.random(n) < arm_mix)
        if len(mixed):
            donor = _draw(bank, rng, len(mixed), groups)
            out[mixed] = swap_arm(out[mixed], R[donor].astype(np.float64), rig, side)
            limit[mixed] = np.maximum(limit[mixed], allow[donor])
    flip = rng.random(n) < MIRROR_PROB
    out[flip] = mirror_poses(out[flip], rig)
    noisy = rng.random(n) < PERTURB_PROB
    out[noisy] = perturb(out[noisy], rig, rng)
    return out, limit


def sample_poses(bank: dict, rng: np.random.Generator, n: int, rig: AnnyRig | None = None,
                 arm_mix: float = 0.0) -> np.ndarray:
    """n poses (n, 104, 3, 3) float32 from the bank, mixed, recombined, mirrored and perturbed as the module
    docstring says; a result whose body parts overlap deeper than its source family allows (pose_build.
    self_penetration_m) is drawn again (up to 5 rounds). Deterministic given rng. rig defaults to load_rig()."""
    rig = load_rig() if rig is None else rig
    if tuple(np.asarray(bank["bone_labels"]).tolist()) != rig.labels:
        raise MugError("pose bank was built for another Anny rig; rebuild it with tools/build_pose_bank.py")
    groups = _bank_groups(bank)
    out, limit = _sample_once(bank, rng, n, rig, groups, arm_mix)
    for _ in range(5):
        bad = np.flatnonzero(self_penetration_m(rig, out) > limit)
        if not len(bad):
            break
        out[bad], limit[bad] = _sample_once(bank, rng, len(bad), rig, groups, arm_mix)
    return remove_heading(out).astype(np.float32)
