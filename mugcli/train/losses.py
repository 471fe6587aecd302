"""The paper's training losses (section 3.5 and supplementary), pure functions on torch tensors.

Shapes: P people, Vc coarse vertices, J joints, Fc coarse faces. Positions in metres (camera frame,
root-relative); the depth measure is dimensionless.

Depth terms: the paper takes L1 on D~ itself ("measure"); ours ("log", default) takes L1 on log D~, the
relative error, which is what a user sees (and the target: error <= 8 % of depth). D~ spans 0.006-0.18
over our scenes, so in measure space a far person's 30 % error weighs as a near person's 1 %.
"""
from __future__ import annotations

import torch

from .config import DEFAULT_WEIGHTS, PAPER_WEIGHTS  # noqa: F401  (re-exported)


def l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute error over all elements."""
    return (pred - target).abs().mean()


def face_edges(faces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(Fc, 3) long -> the three edges of each face as index pairs a, b: (Fc, 3) each."""
    return faces, faces[:, [1, 2, 0]]


def normal_loss(pred: torch.Tensor, target: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Mean over faces and their edges of |<unit(pred_a - pred_b), n*_f>| (n* the target face normal).
    pred, target: (P, Vc, 3); faces: (Fc, 3)."""
    a, b = face_edges(faces)
    tri = target[:, faces]  # (P, Fc, 3, 3)
    n = torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0], dim=-1)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)  # (P, Fc, 3)
    e = pred[:, a] - pred[:, b]  # (P, Fc, 3, 3)
    e = e / e.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return (e * n[:, :, None]).sum(-1).abs().mean()


def edge_loss(pred: torch.Tensor, target: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Mean over faces and their edges of | |pred_a - pred_b| - |target_a - target_b| | (metres)."""
    a, b = face_edges(faces)
    return ((pred[:, a] - pred[:, b]).norm(dim=-1) - (target[:, a] - target[:, b]).norm(dim=-1)).abs().mean()


def relative_depth_loss(pred: torch.Tensor, target: torch.Tensor, scene_id: torch.Tensor) -> torch.Tensor:
    """Mean over ordered pairs (m, n) of people in the same scene of |(D_m - D_n) - (D*_m - D*_n)|.
    pred, target: (P,); scene_id: (P,) long. Zero when no scene has two people."""
    same = (scene_id[:, None] == scene_id[None, :]) & ~torch.eye(len(pred), dtype=torch.bool, device=pred.device)
    if not same.any():
        return pred.sum() * 0.0
    diff = (pred[:, None] - pred[None, :]) - (target[:, None] - target[None, :])
    return diff.abs()[same].mean()


DEPTH_SPACES = ("log", "measure")


def mug_losses(out: tuple, batch: dict, faces: torch.Tensor, regressor_coarse: torch.Tensor,
               weights: dict | None = None, depth_space: str = "log") -> tuple[torch.Tensor, dict]:
    """Weighted total and the named terms. out = (depth (P,), joints (P, J, 3), vertices (P, Vc, 3))."""
    w = weights or DEFAULT_WEIGHTS
    depth, joints, verts = out
    target_depth = batch["depth_measure"]
    if depth_space == "log":
        depth, target_depth = depth.clamp_min(1e-6).log(), target_depth.log()
    elif depth_space != "measure":
        raise ValueError(f"depth_space {depth_space!r}: use one of {DEPTH_SPACES}")
    terms = {
        "mesh": l1(verts, batch["vertices"]),
        "joints": l1(joints, batch["joints"]),
        "regressed": l1(torch.einsum("jv,pvd->pjd", regressor_coarse, verts), batch["joints"]),
        "normal": normal_loss(verts, batch["vertices"], faces),
        "edge": edge_loss(verts, batch["vertices"], faces),
        "depth": l1(depth, target_depth),
        "rel_depth": relative_depth_loss(depth, target_depth, batch["scene_id"]),
    }
    total = sum(w[k] * v for k, v in terms.items())
    return total, {k: float(v.detach()) for k, v in terms.items()}
