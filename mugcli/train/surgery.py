"""Network surgery: an older network (a --init checkpoint) made into the one a run asks for, keeping what it learnt.

Each function returns the same network changed in place (or unchanged when there is nothing to do) and says in its
docstring what the change keeps: the same outputs (widen_features, border inputs, dropped-in modules that start at
zero, drop_pose_gcn), nearly the same (deepen_person_lifter, frame -> ray inputs), or all but one reset layer
(convert_depth_head). adapt_to_config applies them in the one order that works (loop.py, for --init); export.py
drops a zeroed pose GCN.
"""
from __future__ import annotations

import logging
import math
from dataclasses import replace

import torch

from ..model import LIFTER_INPUTS, MIRROR_INPUT_SIGN, MugNet, PersonLifter, SceneDepth
from .config import TrainConfig

log = logging.getLogger(__name__)

# frame -> ray inputs (convert_lifter_input): a typical tan(half the field of view across the long edge), the
# ratio of the two forms' positions and sizes near the optical axis (SceneConfig.fov_deg 35-85°: 0.32-0.92)
TYPICAL_TAN_HALF_FOV = 0.6


def widen_features(state: dict, old_dim: int, new_dim: int, k: int) -> dict:
    """A state dict of a network with old_dim node features made for new_dim (> old_dim, the new channels
    appended): the first blocks' weights get zero columns for them, so the network computes the same."""
    out = dict(state)
    for branch in ("joint1", "mesh1"):
        if f"{branch}.conv1.lin.weight" not in state:  # a network without the GCN pose branches has no mesh1
            continue
        w = state[f"{branch}.conv1.lin.weight"]  # (H, k * old_dim): [T0 | T1 | T2] blocks
        blocks = w.reshape(w.shape[0], k, old_dim)  # (H, k, old_dim)
        pad = blocks.new_zeros(w.shape[0], k, new_dim - old_dim)
        out[f"{branch}.conv1.lin.weight"] = torch.cat([blocks, pad], -1).reshape(w.shape[0], k * new_dim)
        s = state[f"{branch}.skip.weight"]  # (H, old_dim)
        out[f"{branch}.skip.weight"] = torch.cat([s, s.new_zeros(s.shape[0], new_dim - old_dim)], 1)
    return out


def add_person_lifter(model: MugNet, width: int, blocks: int) -> MugNet:
    """The same network with a new person lifter (model.py) when it has none and width > 0."""
    if model.person is not None or not width:
        return model
    log.info("adding a person lifter (width %d, %d blocks)", width, blocks)
    model.cfg = replace(model.cfg, person_width=width, person_blocks=blocks)
    model.person = PersonLifter(model.cfg.num_joints, model.cfg.num_coarse, width, blocks, model.cfg.lifter_input).to(
        model.depth_out.weight.device)
    return model


def _ray_input_layer(old: torch.nn.Linear, num_joints: int) -> torch.nn.Linear:
    """A Linear over the frame lifter's inputs [standardised pose 2J, frame mean 2, log spread, present J] (+ any
    columns after them) -> one over the ray form's [standardised pose 2J, ray 3, log spread, present J] (+ the same):
    the pose, present and trailing columns copied, the frame mean's onto the ray's x, y (divided by the typical
    tan(half fov), about the ray's x, y per frame unit), the ray's z at 0, the log spread's shifted in the bias."""
    j2 = 2 * num_joints
    w, b = old.weight.detach(), old.bias.detach()
    new = torch.nn.Linear(w.shape[1] + 1, w.shape[0]).to(w.device)
    k = TYPICAL_TAN_HALF_FOV
    with torch.no_grad():
        new.weight.zero_()
        new.weight[:, :j2] = w[:, :j2]
        new.weight[:, j2:j2 + 2] = w[:, j2:j2 + 2] / k
        new.weight[:, j2 + 3:] = w[:, j2 + 2:]
        new.bias.copy_(b - w[:, j2 + 2] * math.log(k))  # log spread (ray) = log spread (frame) + log k
    return new


def _border_input_layer(old: torch.nn.Linear, at: int, count: int) -> torch.nn.Linear:
    """A Linear with `count` zero input columns inserted before column `at`: it computes what `old` did."""
    w, b = old.weight.detach(), old.bias.detach()
    new = torch.nn.Linear(w.shape[1] + count, w.shape[0]).to(w.device)
    with torch.no_grad():
        new.weight.copy_(torch.cat([w[:, :at], w.new_zeros(w.shape[0], count), w[:, at:]], 1))
        new.bias.copy_(b)
    return new


def convert_lifter_input(model: MugNet, form: str) -> MugNet:
    """The same network with its person lifter (and scene depth module) reading the `form` inputs (model.py
    PersonLifter). frame -> ray: their first layers are mapped (_ray_input_layer), so for people near the optical
    axis (where the two forms nearly agree) they compute about what they did; they must then train on the new form.
    ray -> ray_border: zero columns for the border channels (features.py (h)): the same outputs; ray_border ->
    ray_border_centre: a zero column for the joint kind (features.py (i)): the same outputs."""
    if model.person is None or model.cfg.lifter_input == form:
        return model
    if form not in LIFTER_INPUTS or LIFTER_INPUTS.index(form) < LIFTER_INPUTS.index(
            model.cfg.lifter_input):
        raise ValueError(f"the network's lifter reads {model.cfg.lifter_input!r} inputs; it cannot go back to {form!r}")
    j = model.cfg.num_joints
    while model.cfg.lifter_input != form:
        to = LIFTER_INPUTS[LIFTER_INPUTS.index(model.cfg.lifter_input) + 1]
        if to == "ray":
            log.info("person lifter: frame -> ray inputs (first layers mapped; it must train on them)")
            model.person.inp[0] = _ray_input_layer(model.person.inp[0], j)
            if model.scene is not None:
                model.scene.inp = _ray_input_layer(model.scene.inp, j)  # + the depth head's value
        else:
            log.info("person lifter: %s -> %s inputs (zero weights for the new channels)", model.cfg.lifter_input, to)
            n = PersonLifter.input_dim(j, model.cfg.lifter_input)
            extra = PersonLifter.input_dim(j, to) - n
            model.person.inp[0] = _border_input_layer(model.person.inp[0], n, extra)
            if model.scene is not None:  # its inputs: the lifter's, then the depth head's value
                model.scene.inp = _border_input_layer(model.scene.inp, n, extra)
        model.person.form = to
        model.cfg = replace(model.cfg, lifter_input=to)
    model.mirror_input_sign = torch.tensor(MIRROR_INPUT_SIGN[form], device=model.depth_out.weight.device)
    return model


def add_lifter_blocks(lifter: PersonLifter, blocks: int) -> PersonLifter:
    """The lifter with residual blocks appended up to `blocks` that add almost nothing yet: their last LayerNorm's
    shift is zero and its scale 1e-3 (not 0: ReLU has no gradient at 0), so it computes nearly what it did (within
    0.1 % of its output in tests/test_model.py) and trains on from there."""
    while len(lifter.blocks) < blocks:
        block = PersonLifter.residual_block(lifter.out.in_features).to(lifter.out.weight.device)
        torch.nn.init.constant_(block[4].weight, 1e-3)  # index 4: the block's second LayerNorm
        torch.nn.init.zeros_(block[4].bias)
        lifter.blocks.append(block)
    return lifter


def deepen_person_lifter(model: MugNet, blocks: int) -> MugNet:
    """The same network (nearly the same outputs), its person lifter grown to `blocks` residual blocks (model.py)."""
    if model.person is None or blocks <= model.cfg.person_blocks:
        return model
    log.info("person lifter: %d -> %d residual blocks (the new ones add ~0 at first)", model.cfg.person_blocks, blocks)
    add_lifter_blocks(model.person, blocks)
    model.cfg = replace(model.cfg, person_blocks=blocks)
    return model


def add_scene_depth(model: MugNet, width: int, layers: int, mode: str = "scene") -> MugNet:
    """The same network with a new scene depth module (model.py, zero correction at first) when it has none,
    width > 0, a person lifter (whose hidden vector the module reads) and the scaled depth head."""
    if model.scene is not None or not width or model.person is None or model.cfg.depth_head != "scaled":
        return model
    log.info("adding a scene depth module (width %d, %d layers)", width, layers)
    model.cfg = replace(model.cfg, scene_width=width, scene_layers=layers, scene_mode=mode)
    model.scene = SceneDepth(model.cfg.num_joints, model.cfg.person_width, width, layers, mode=mode,
                             lifter_input=model.cfg.lifter_input).to(
        model.depth_out.weight.device)
    return model


def convert_depth_head(model: MugNet, head: str) -> MugNet:
    """The same network with another depth head form: all weights kept but the head's last layer, reset."""
    if model.cfg.depth_head == head:
        return model
    log.info("depth head %s -> %s: its last layer starts afresh", model.cfg.depth_head, head)
    model.cfg = replace(model.cfg, depth_head=head)
    model.reset_depth_head()
    return model


def pose_heads_zero(model: MugNet) -> bool:
    """Whether the GCN joint and mesh heads are all zero (MugNet.reset_pose_heads): the pose is the lifter's alone."""
    return not any(bool(t.any()) for h in model.pose_heads() for t in (h.weight, h.bias))


def drop_pose_gcn(model: MugNet) -> MugNet:
    """The same network without the GCN joint and mesh branches (pose_gcn False); the same outputs, as their heads
    must be zero (pose_heads_zero) and there must be a person lifter."""
    if not model.cfg.pose_gcn:
        return model
    if model.person is None or not pose_heads_zero(model):
        raise ValueError("the GCN pose heads are not zero (or there is no person lifter): dropping them "
                         "would change the network's output")
    model.cfg = replace(model.cfg, pose_gcn=False)
    model.joints_block = model.joints_out = model.connect = model.mesh1 = model.mesh_blocks = model.mesh_out = None
    return model


def adapt_to_config(model: MugNet, cfg: TrainConfig) -> MugNet:
    """The --init network made into the run's (cfg): depth head form, person lifter added and deepened, scene depth
    module added, lifter input form; the new modules are drawn from torch's generator in this order."""
    model = convert_depth_head(model, cfg.depth_head)
    model = add_person_lifter(model, cfg.person_width, model.cfg.person_blocks)
    model = deepen_person_lifter(model, cfg.person_blocks)
    model = add_scene_depth(model, cfg.scene_width, model.cfg.scene_layers, cfg.scene_mode)
    return convert_lifter_input(model, cfg.lifter_input)
