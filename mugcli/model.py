"""The MUG network in torch (training and ONNX export only; inference runs the ONNX file).

Dual branch over the multi-human graph (paper section 3.3 and supplementary):
  joint branch: 2 GCN blocks -> (a) connection block into the mesh branch,
                                (b) 1 block -> 1 channel at the root node -> depth measure D~ (see below),
                                (c) 1 block -> 3 channels = root-relative 3D joints (metres, camera axes);
  mesh branch:  1 block, + connection output, 3 blocks -> 3 channels = root-relative coarse vertices.
A GCN block is a residual block of two Chebyshev graph convolutions with GroupNorm (per person).

Person lifter (ours, `person_width` > 0; 0 is the paper's network): a per-person MLP (Martinez et al. 2017
style, residual, LayerNorm) from the person's standardised 2D pose, where it is, its 2D size and which joints
are present (in the image frame, or as seen looking down the person's root ray: `lifter_input`, PersonLifter), to
root-relative joints and coarse vertices; the two GCN branches add their outputs to it as corrections, and the
depth branch is the paper's. Why: such an MLP trained 8 minutes reached PA-MPJPE 61.9 / 79.9 mm clean / noisy where
the GCN after ~4 CPU hours had 70.6 / 85.1 (`benchmarks/mlp_baseline.py`).

Without the pose GCN (`pose_gcn` False, needs the lifter): the joint branch makes only the depth; the pose is the
lifter's. train/surgery.py drop_pose_gcn makes it from a network whose GCN pose heads are zero (reset_pose_heads),
with the same outputs: the mesh branch is ~95 % of the network's time on a CPU. `mirror_average`: the lifter also
lifts the mirrored 2D pose (x -> -x, left and right swapped) and its pose, mirrored back (BodyAssets.coarse_mirror
for the vertices), is averaged with the plain one; measured in MODEL_CARD.md (`mug export --no-mirror` without).

Scene depth (ours, `scene_width` > 0, needs the lifter and the scaled head): a small transformer across the
people of the scene corrects the depth head's log value (SceneDepth, below); trained alone by train/depth.py.
Depth head. "direct" (the paper): the root node's channel is D~. "scaled" (ours, default): a log correction to a
reference from the person's 2D size, as RootNet's k: D~ = exp(out) / s, s the RMS spread of the joints in the
[-1, 1] frame (feature (a)); D~ * s is nearly constant for a pose, so the network learns only how pose, truncation
and shape change it (`benchmarks/ablation.py --study depth`).

People of one batch are stacked: P people, node tensors (P, n, C). The joint graph operator is per batch, (P*J,
P*J) (block-diagonal over scenes); the mesh operator a constant (Vc, Vc); both scaled Laplacians (graph/edges.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .body import BodyAssets
from .graph import edges
from .graph.features import FEATURE_DIM, LIFTER_CHANNELS
from .joints import FLIP_INDEX, NUM_JOINTS, ROOT


@dataclass
class MugConfig:
    hidden: int = 192  # channels of every GCN block
    cheb_k: int = 3  # Chebyshev order (T0, T1, T2)
    groups: int = 8  # GroupNorm groups
    feature_dim: int = FEATURE_DIM  # node feature size (87; 86, 85, 81, 76, 75 for older networks: graph/features.py)
    num_joints: int = NUM_JOINTS
    num_coarse: int = 0  # coarse vertices Vc; 0: those of the body assets (MugNet fills it in from its mesh operator)
    whole_pose: str = "standardised"  # form of node feature (b) the network is trained with (graph/features.py)
    depth_head: str = "scaled"  # "scaled" (ours) or "direct" (paper), module docstring
    person_width: int = 1024  # person lifter MLP width (module docstring); 0 = none (the paper's network)
    person_blocks: int = 2  # its residual blocks of two layers
    scene_width: int = 0  # scene depth transformer width (module docstring); 0 = none. Needs the person lifter
    scene_layers: int = 3  # its layers
    scene_mode: str = "scene"  # "scene": people attend to their scene; "self": each only to itself (an ablation)
    pose_gcn: bool = True  # the GCN joint and mesh branches (module docstring); False: the lifter's pose alone
    mirror_average: bool = False  # average the lifter's pose with that of the mirrored 2D pose (module docstring)
    lifter_input: str = "ray_border_centre_exact"  # the person lifter's input form, LIFTER_INPUTS (PersonLifter)


DEPTH_HEADS = ("scaled", "direct")
LIFTER_INPUTS = tuple(LIFTER_CHANNELS)  # also the order in which train/surgery.py convert_lifter_input converts
# Per-channel sign of the lifter's inputs (LIFTER_CHANNELS) under the mirror image (x -> -x, left and right swapped)
_BORDER_SIGN = (-1.0, 1.0, -1.0, 1.0, 1.0, 1.0, -1.0, 1.0, 1.0, 1.0)  # virtual u, v, ray x, y, z, present, (h)
MIRROR_INPUT_SIGN = {"frame": (-1.0, 1.0, -1.0, 1.0, 1.0), "ray": _BORDER_SIGN[:6],  # frame x, y, standard, present
                     "ray_border": _BORDER_SIGN, "ray_border_centre": _BORDER_SIGN + (1.0,),  # and (i), (j):
                     "ray_border_centre_exact": _BORDER_SIGN + (1.0, 1.0)}
SCENE_MODES = ("scene", "self")
# log(D~ * s) of the held-out synthetic people: median -5.83 (quartiles -6.15, -5.69); the scaled head starts there.
SCALED_DEPTH_BIAS = -5.83
DIRECT_DEPTH_BIAS = 0.04  # a typical D~


def _sparse_mm(op, x):
    """op (n, n) sparse float32 @ x (n, m); sparse kernels have no bfloat16, so this runs outside autocast."""
    with torch.autocast(x.device.type, enabled=False):
        return torch.sparse.mm(op, x.float()).to(x.dtype)


class GroupNorm(nn.Module):
    """GroupNorm over (nodes, channels of a group) of each person; x (P, n, C)."""

    def __init__(self, channels: int, groups: int, eps: float = 1e-5):
        super().__init__()
        self.groups, self.eps = groups, eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, x):  # (P, n, C)
        y = F.group_norm(x.transpose(1, 2), self.groups, self.weight, self.bias, self.eps)  # (P, C, n)
        return y.transpose(1, 2)


class ChebConv(nn.Module):
    """Chebyshev graph convolution: sum_k T_k(L~) x W_k, with T0 = x, T1 = L~x, Tk = 2 L~ T(k-1) - T(k-2)."""

    def __init__(self, cin: int, cout: int, k: int):
        super().__init__()
        self.k = k
        self.lin = nn.Linear(k * cin, cout)

    def forward(self, x, op):
        terms = [x]
        if self.k > 1:
            terms.append(op(x))
        for _ in range(2, self.k):
            terms.append(2.0 * op(terms[-1]) - terms[-2])
        return self.lin(torch.cat(terms, dim=-1))  # (P, n, K*Cin) -> (P, n, Cout)


class GCNBlock(nn.Module):
    def __init__(self, cin: int, cout: int, cfg: MugConfig):
        super().__init__()
        self.conv1 = ChebConv(cin, cout, cfg.cheb_k)
        self.norm1 = GroupNorm(cout, cfg.groups)
        self.conv2 = ChebConv(cout, cout, cfg.cheb_k)
        self.norm2 = GroupNorm(cout, cfg.groups)
        self.skip = nn.Identity() if cin == cout else nn.Linear(cin, cout)

    def forward(self, x, op):
        h = F.relu(self.norm1(self.conv1(x, op)))
        h = self.norm2(self.conv2(h, op))
        return F.relu(h + self.skip(x))


def spread_2d(frame, floor: float = 1e-4):
    """(P, J, 2) joints in the [-1, 1] frame -> (P,) RMS spread about their mean: the person's 2D size."""
    return (frame - frame.mean(1, keepdim=True)).pow(2).mean(dim=(1, 2)).sqrt().clamp_min(floor)


def ray_axes(ray):
    """(P, 3) unit root rays (camera axes) -> (P, 3, 3) rotations camera -> virtual camera (rows: its x, y, z axes),
    as graph/features.py ray_rotations."""
    z = ray.float()
    x = torch.stack([z[:, 2], torch.zeros_like(z[:, 0]), -z[:, 0]], 1)
    x = x / x.norm(dim=1, keepdim=True).clamp_min(1e-6)
    y = torch.stack([z[:, 1] * x[:, 2], z[:, 2] * x[:, 0] - z[:, 0] * x[:, 2], -z[:, 1] * x[:, 0]], 1)  # z x x
    return torch.stack([x, y, z], 1)


class PersonLifter(nn.Module):
    """(P, J, C) per-joint channels (graph/features.py LIFTER_CHANNELS[form]) -> joints (P, J, 3), vertices (P, Vc, 3),
    root-relative, camera axes.

    form "frame" (networks up to run 8): the standardised 2D pose, where it is in the 1000-px frame, its 2D size,
    which joints are present; the output is in camera axes. form "ray" (ours, since run 9): the pose as seen by a
    virtual camera looking down the person's root ray (features (f), (g)): standardised, its size there (the angle
    it spans), the ray's direction, present flags; the MLP's output is in the virtual camera's axes and is turned
    back to camera axes (to_camera). Why: the frame form never sees the focal length, so a person at the image edge
    looks skewed by perspective in a way that depends on the lens; measured, its orientation error grows with the
    ray's angle off the optical axis (median yaw error 2.5° under 5°, 5.3° at 20-40°), and with
    `benchmarks/mlp_baseline.py --inputs frame ray` the ray form was ahead on every figure (MODEL_CARD.md).
    form "ray_border" (ours, since run 10): the ray form's inputs and how near each joint is to the image's borders
    (features.py (h)), so that the lifter knows where a person cut by the image's edge goes out of it.
    form "ray_border_centre" (ours, issue 28): and whether the 2D marks joint centres or surface keypoints (features.py
    (i)), so that H36M / MPI 2D (hips inside the pelvis) is not read as COCO's; "ray_border_centre_exact" (run 20):
    and whether it is exact ((j)), so that ground-truth 2D is not hedged toward a detector's errors."""

    def __init__(self, num_joints: int, num_coarse: int, width: int, blocks: int, form: str = "frame"):
        super().__init__()
        if form not in LIFTER_INPUTS:
            raise ValueError(f"lifter_input {form!r}: use one of {LIFTER_INPUTS}")
        self.num_joints, self.num_coarse, self.form = num_joints, num_coarse, form
        din = self.input_dim(num_joints, form)

        self.inp = nn.Sequential(*self._layer(din, width))
        self.blocks = nn.ModuleList([self.residual_block(width) for _ in range(blocks)])
        self.out = nn.Linear(width, 3 * (num_joints + num_coarse))

    @staticmethod
    def _layer(a: int, b: int) -> list:
        return [nn.Linear(a, b), nn.LayerNorm(b), nn.ReLU()]

    @classmethod
    def residual_block(cls, width: int) -> nn.Sequential:
        """A residual block: two Linear-LayerNorm-ReLU layers (index 4 is the second LayerNorm)."""
        return nn.Sequential(*cls._layer(width, width), *cls._layer(width, width))

    @staticmethod
    def input_dim(num_joints: int, form: str) -> int:
        border = 4 * num_joints if form.startswith("ray_border") else 0
        kinds = {"ray_border_centre": 1, "ray_border_centre_exact": 2}.get(form, 0)  # (i), (j)
        return 3 * num_joints + (3 if form == "frame" else 4) + border + kinds

    def inputs(self, x):
        """frame: (P, J, 5) -> (P, 3J + 3): standardised pose, frame mean, log 2D spread, present flags.
        ray: (P, J, 6) -> (P, 3J + 4): standardised virtual-camera pose, root ray, log spread there, present flags;
        ray_border: (P, J, 10) -> (P, 7J + 4): those, then the border channels (h) of every joint;
        ray_border_centre(_exact): (P, J, 11 / 12) -> (P, 7J + 5 / 6): those, then the person's (i) (and (j))."""
        if self.form == "frame":
            frame, standard, present = x[..., 0:2], x[..., 2:4], x[..., 4]
            return torch.cat([standard.flatten(1), frame.mean(1), spread_2d(frame).log()[:, None], present], dim=1)
        uv, ray, present = x[..., 0:2], x[:, 0, 2:5], x[..., 5]
        spread = spread_2d(uv, 1e-6)
        standard = (uv - uv.mean(1, keepdim=True)) / spread[:, None, None]
        parts = [standard.flatten(1), ray, spread.log()[:, None], present]
        if self.form.startswith("ray_border"):
            parts.append(x[..., 6:10].flatten(1))
        if self.form.startswith("ray_border_centre"):
            parts.append(x[:, 0, 10:])  # (i), and (j) for the exact form
        return torch.cat(parts, dim=1)

    def encode(self, x):
        """(P, J, C) -> its inputs (P, input_dim) and the last hidden vector (P, width)."""
        inputs = self.inputs(x.float())
        h = self.inp(inputs)
        for block in self.blocks:
            h = h + block(h)
        return inputs, h

    def decode(self, h):
        """Hidden (P, width) -> joints (P, J, 3), vertices (P, Vc, 3) in the lifter's axes (to_camera)."""
        out = self.out(h)
        j = 3 * self.num_joints
        return out[:, :j].reshape(-1, self.num_joints, 3), out[:, j:].reshape(-1, self.num_coarse, 3)

    def to_camera(self, x, joints, vertices):
        """The lifter's joints and vertices (its axes) of the people of input x -> camera axes."""
        if self.form == "frame":
            return joints, vertices
        r = ray_axes(x[:, 0, 2:5]).to(joints.dtype)  # (P, 3, 3); p_camera = R^T p_virtual = p_virtual @ R
        return torch.matmul(joints, r), torch.matmul(vertices, r)

    def forward(self, x):
        return self.to_camera(x, *self.decode(self.encode(x)[1]))


class SceneLayer(nn.Module):
    """Pre-norm transformer layer over the people of a batch; bias (P, P) masks people of other scenes."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm1, self.norm2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.ff = nn.Sequential(nn.Linear(width, 2 * width), nn.ReLU(), nn.Linear(2 * width, width))

    def forward(self, t, bias, alone: bool = False):  # t (P, W); alone: each person attends only to itself
        w = self.proj.in_features
        q, k, v = self.qkv(self.norm1(t)).reshape(-1, 3, self.heads, w // self.heads).permute(1, 2, 0, 3).unbind(0)
        if alone:
            y = v.transpose(0, 1).reshape(-1, w)  # softmax over the person itself alone: its own value
        else:
            att = torch.matmul(q, k.transpose(1, 2)) * (1.0 / math.sqrt(w // self.heads))  # (heads, P, P)
            if bias is not None:
                att = att + bias
            y = torch.matmul(att.softmax(-1), v).transpose(0, 1).reshape(-1, w)
        t = t + self.proj(y)
        return t + self.ff(self.norm2(t))


class SceneDepth(nn.Module):
    """Log depth correction per person from all people of its scene (ours, `scene_width` > 0).

    One token per person: the person lifter's inputs (where the person is, how big, its standardised pose,
    which joints are present), its last hidden vector and the GCN depth head's log value; a few transformer
    layers across the people of the scene; a linear head, zero at the start, adds to the GCN's log value.
    Why: the GCN depth head did not improve in whole-network training and read children as farther adults
    (61 % too far, `mug eval`); the lifter's hidden vector describes the body, and people stand on one ground
    plane (a person's foot height in the image over its 2D size is camera height over body height, one camera
    for all). Measured with `benchmarks/ablation.py --study scene`: most of the gain comes from the per-person
    part (scene_mode "self": each person attends only to itself); attending across people adds a little
    (8 minutes each: 12.7 % -> 12.3 % root depth error, children 42.9 % -> 38.5 %). Training passes scene_id
    (P,) so people attend only within their scene; at run time (and in the ONNX graph) all people are one scene."""

    def __init__(self, num_joints: int, lifter_width: int, width: int, layers: int, heads: int = 4,
                 mode: str = "scene", lifter_input: str = "frame"):
        super().__init__()
        if mode not in SCENE_MODES:
            raise ValueError(f"scene_mode {mode!r}: use one of {SCENE_MODES}")
        self.mode = mode
        self.inp = nn.Linear(PersonLifter.input_dim(num_joints, lifter_input) + 1, width)
        self.hidden = nn.Linear(lifter_width, width)
        self.layers = nn.ModuleList([SceneLayer(width, heads) for _ in range(layers)])
        self.norm = nn.LayerNorm(width)
        self.out = nn.Linear(width, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, inputs, hidden, base, scene_id=None):
        """inputs (P, lifter input_dim), hidden (P, lifter width), base (P,) log value -> correction (P,)."""
        t = self.inp(torch.cat([inputs, base[:, None]], 1).float()) + self.hidden(hidden.float())
        bias = None
        if scene_id is not None:
            bias = torch.where(scene_id[:, None] == scene_id[None, :], 0.0, -1e9).to(t.dtype)
        for layer in self.layers:
            t = layer(t, bias, alone=self.mode == "self")  # "self": the ablation, no person sees another
        return self.out(self.norm(t))[:, 0]


class MugNet(nn.Module):
    def __init__(self, cfg: MugConfig, mesh_laplacian: np.ndarray, joint_to_mesh: np.ndarray,
                 coarse_mirror: tuple[np.ndarray, np.ndarray] | None = None):
        super().__init__()
        vc = len(mesh_laplacian)
        if cfg.num_coarse not in (0, vc):
            raise ValueError(f"num_coarse {cfg.num_coarse}: the body assets' coarse mesh has {vc} vertices")
        cfg = replace(cfg, num_coarse=vc)
        self.cfg = cfg
        h = cfg.hidden
        if not cfg.pose_gcn and not cfg.person_width:
            raise ValueError("pose_gcn False needs the person lifter (person_width > 0)")
        self.register_buffer("mesh_laplacian", torch.as_tensor(mesh_laplacian, dtype=torch.float32))
        self.register_buffer("joint_to_mesh", torch.as_tensor(joint_to_mesh, dtype=torch.float32))
        if cfg.mirror_average and coarse_mirror is None:
            raise ValueError("mirror_average needs the coarse mirror map (MugNet.from_assets)")
        # BodyAssets.coarse_mirror (not saved: made from the body assets)
        idx, w = coarse_mirror if coarse_mirror is not None else (np.zeros((cfg.num_coarse, 1)),) * 2
        self.register_buffer("mirror_index", torch.as_tensor(idx, dtype=torch.long), persistent=False)
        self.register_buffer("mirror_weight", torch.as_tensor(w, dtype=torch.float32), persistent=False)
        self.register_buffer("mirror_sign", torch.tensor([-1.0, 1.0, 1.0]), persistent=False)  # x -> -x
        self.register_buffer("mirror_input_sign", torch.tensor(MIRROR_INPUT_SIGN[cfg.lifter_input]), persistent=False)
        self.joint1 = GCNBlock(cfg.feature_dim, h, cfg)
        self.joint2 = GCNBlock(h, h, cfg)
        self.depth_block = GCNBlock(h, h, cfg)
        self.depth_out = nn.Linear(h, 1)
        self.joints_block = self.joints_out = self.connect = self.mesh1 = self.mesh_blocks = self.mesh_out = None
        if cfg.pose_gcn:
            self.joints_block = GCNBlock(h, h, cfg)
            self.joints_out = nn.Linear(h, 3)
            self.connect = GCNBlock(h, h, cfg)
            self.mesh1 = GCNBlock(cfg.feature_dim, h, cfg)
            self.mesh_blocks = nn.ModuleList([GCNBlock(h, h, cfg) for _ in range(3)])
            self.mesh_out = ChebConv(h, 3, cfg.cheb_k)
        self.sparse_mesh = None  # set by use_sparse_mesh() for faster CPU training
        self.person = (PersonLifter(cfg.num_joints, cfg.num_coarse, cfg.person_width, cfg.person_blocks,
                                    cfg.lifter_input) if cfg.person_width else None)
        self.scene = None
        if cfg.scene_width:
            if not cfg.person_width or cfg.depth_head != "scaled":
                raise ValueError("scene_width needs the person lifter (person_width > 0) and the scaled depth head")
            self.scene = SceneDepth(cfg.num_joints, cfg.person_width, cfg.scene_width, cfg.scene_layers,
                                    mode=cfg.scene_mode, lifter_input=cfg.lifter_input)
        # Outputs start at zero offsets (and a typical depth measure), not at the random scale of a deep stack.
        for head in self.pose_heads() + [self.depth_out]:
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)
        if cfg.depth_head not in DEPTH_HEADS:
            raise ValueError(f"depth_head {cfg.depth_head!r}: use one of {DEPTH_HEADS}")
        self.reset_depth_head()

    def reset_depth_head(self) -> None:
        """Zero the depth head's weights and set its bias to a typical value for the head's form."""
        nn.init.zeros_(self.depth_out.weight)
        bias = SCALED_DEPTH_BIAS if self.cfg.depth_head == "scaled" else DIRECT_DEPTH_BIAS
        nn.init.constant_(self.depth_out.bias, bias)

    def pose_heads(self) -> list:
        """The last layers of the GCN joint and mesh branches (none without them)."""
        return [self.joints_out, self.mesh_out.lin] if self.cfg.pose_gcn else []

    def reset_pose_heads(self) -> None:
        """Zero the GCN joint and mesh heads: the output is then the person lifter's alone."""
        for head in self.pose_heads():
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    def mirror_pose(self, joints, vertices):
        """Root-relative joints (P, J, 3) and coarse vertices (P, Vc, 3) of a body -> those of its mirror image."""
        sign = self.mirror_sign.to(joints.dtype)
        vm = (vertices * sign)[:, self.mirror_index]  # (P, Vc, K, 3)
        return (joints * sign)[:, list(FLIP_INDEX)], (vm * self.mirror_weight[None, :, :, None]).sum(2)

    @classmethod
    def from_assets(cls, assets: BodyAssets, cfg: MugConfig | None = None) -> "MugNet":
        cfg = cfg or MugConfig()
        lap = edges.scaled_laplacian(edges.mesh_adjacency(assets.coarse_faces, assets.num_coarse))
        return cls(cfg, lap, edges.joint_to_mesh(assets.nearest_joints), assets.coarse_mirror())

    def use_sparse_mesh(self, on: bool = True) -> None:
        """Apply the mesh operator as a sparse matrix (training); ONNX export uses the dense one."""
        self.sparse_mesh = self.mesh_laplacian.to_sparse() if on else None

    def mesh_op(self, x):  # x (P, Vc, C)
        if self.sparse_mesh is None:
            return torch.matmul(self.mesh_laplacian, x)
        p, v, c = x.shape
        flat = x.transpose(0, 1).reshape(v, p * c)  # (Vc, P*C)
        return _sparse_mm(self.sparse_mesh, flat).reshape(v, p, c).transpose(0, 1)

    def _joint_op(self, joint_laplacian, p: int):
        j = self.cfg.num_joints

        def op(x):  # x (P, J, C)
            flat = x.reshape(p * j, x.shape[-1])  # (P*J, C)
            if joint_laplacian.is_sparse:  # training batches; sparse kernels are float32 only
                return _sparse_mm(joint_laplacian, flat).reshape(x.shape)
            return torch.matmul(joint_laplacian, flat).reshape(x.shape)
        return op

    def lifter_channels(self, features):
        """Node features (P, J, D) -> the person lifter's input channels (P, J, C)."""
        return features[..., list(LIFTER_CHANNELS[self.cfg.lifter_input])]

    def depth_parts(self, joint_features, joint_laplacian):
        """The joint branch's hidden nodes (P, J, H), the depth head's value at the root (P,) and, with a
        person lifter, its inputs and hidden vector (else None, None)."""
        op = self._joint_op(joint_laplacian, joint_features.shape[0])
        hj = self.joint2(self.joint1(joint_features, op), op)  # (P, J, H)
        head = self.depth_out(self.depth_block(hj, op))[:, ROOT, 0].float()  # (P,)
        pin = ph = None
        if self.person is not None:
            pin, ph = self.person.encode(self.lifter_channels(joint_features))
        return hj, head, pin, ph

    def forward(self, joint_features, mesh_features, joint_laplacian, scene_id=None):
        """joint_features (P, J, 87), mesh_features (P, Vc, 87), joint_laplacian (P*J, P*J) dense or sparse;
        scene_id (P,) for a batch of several scenes (training), None for one scene.
        Returns depth measure (P,), joints (P, J, 3) m and coarse vertices (P, Vc, 3) m, root-relative."""
        op = self._joint_op(joint_laplacian, joint_features.shape[0])
        hj, depth, pin, ph = self.depth_parts(joint_features, joint_laplacian)
        if self.scene is not None:
            depth = depth + self.scene(pin, ph, depth, scene_id)
        if self.cfg.depth_head == "scaled":
            xy = joint_features[..., 0:2].float()  # feature (a): the joints in the [-1, 1] frame
            depth = torch.exp(depth) / spread_2d(xy)
        joints = vertices = None
        if self.cfg.pose_gcn:
            joints = self.joints_out(self.joints_block(hj, op))  # (P, J, 3)
            conn = self.connect(torch.matmul(self.joint_to_mesh, hj), self.mesh_op)  # (P, Vc, H)
            hm = self.mesh1(mesh_features, self.mesh_op) + conn
            for block in self.mesh_blocks:
                hm = block(hm, self.mesh_op)
            vertices = self.mesh_out(hm, self.mesh_op)  # (P, Vc, 3)
        if self.person is not None:
            x = self.lifter_channels(joint_features)
            j0, v0 = self.person.decode(ph)  # the lifter's axes (PersonLifter.to_camera)
            if self.cfg.mirror_average:  # in the lifter's axes: the ray form's mirror is u -> -u there too
                xm = x[:, list(FLIP_INDEX)] * self.mirror_input_sign.to(x.dtype)
                j1, v1 = self.mirror_pose(*self.person.decode(self.person.encode(xm)[1]))
                j0, v0 = 0.5 * (j0 + j1), 0.5 * (v0 + v1)
            j0, v0 = self.person.to_camera(x, j0, v0)
            if joints is None:
                joints, vertices = j0, v0
            else:
                joints, vertices = joints + j0.to(joints.dtype), vertices + v0.to(vertices.dtype)
        return depth, joints, vertices


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
