"""Training loop for the MUG network on synthetic scenes. Reads top to bottom (nanoGPT style):
config, setup (seed, device, assets, bodies, model, optimizer, resume), estimate_loss, get_lr, loop.

    mug train --out runs/main --minutes 90          # resumes from runs/main/ckpt.pt when present
"""
from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from ..body import load_body_assets
from ..graph.features import FEATURE_DIM
from ..joints import JOINT_NAMES
from ..model import (
    LIFTER_INPUTS,
    MIRROR_INPUT_SIGN,
    MugConfig,
    MugNet,
    PersonLifter,
    SceneDepth,
    count_parameters,
    widen_features,
)
from . import data as D
from .config import TrainConfig
from .losses import mug_losses

log = logging.getLogger(__name__)

HELDOUT_SEED = 777_000  # held-out scenes: own seed, own bodies


def bf16_fast(device: str, cpuinfo: str | Path = "/proc/cpuinfo") -> bool:
    """Whether bfloat16 autocast speeds training up on this device: CUDA with bfloat16, or a CPU with AMX or
    AVX-512 BF16 (read from cpuinfo; False where it cannot be read). Elsewhere it is emulated and slower:
    measured on a 2-core Xeon without either, a lifter step (1024 people, 4 blocks) took 1.03 s with it, 0.27 s
    without."""
    if device.startswith("cuda"):
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    try:
        flags = Path(cpuinfo).read_text().split()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def pose_sampler(cfg: TrainConfig):
    if Path(cfg.pose_bank).is_file():
        log.info("poses from %s", cfg.pose_bank)
        return D.pose_bank_sampler(cfg.pose_bank)
    log.warning("no pose bank at %s: using rest-pose noise (build one with tools/build_pose_bank.py)", cfg.pose_bank)
    return D.rest_pose_sampler


def heldout_scenes(maker: D.BodyMaker, assets, scene_cfg: D.SceneConfig, count: int, noise: bool,
                   keep_full: bool = False, noise_level: float = 1.0) -> list:
    """The fixed held-out set: bodies and scenes from HELDOUT_SEED (same 3D scenes with and without noise, and at
    any noise level; training and the model card use level 1)."""
    rng = np.random.default_rng(HELDOUT_SEED)
    pool = maker.make(rng, max(256, 2 * count), keep_full=keep_full)
    return D.make_scenes(rng, scene_cfg, pool, assets, count, noise=noise, noise_level=noise_level)


def save_checkpoint(path: Path, model: MugNet, opt, step: int, cfg: TrainConfig, best: float, with_optimizer: bool,
                    base_steps: int = 0):
    """base_steps: optimizer steps the weights had before this run (its --init's, the person lifter's)."""
    ck = {"model": model.state_dict(), "model_config": asdict(model.cfg), "joint_names": list(JOINT_NAMES),
          "step": step, "base_steps": base_steps, "best": best,
          "train_config": {k: str(v) for k, v in asdict(cfg).items()}}
    if with_optimizer:
        ck["optimizer"] = opt.state_dict()
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ck, tmp)
    os.replace(tmp, path)


def resume_stage(path: Path, key: str, module, opt, device: str, name: str) -> tuple[int, float, bool]:
    """A pretraining stage's checkpoint (person.py, depth.py): loads `module` (and, unless the stage is done,
    its optimizer) from `path` when it exists. Returns (step, seconds spent, done)."""
    if not path.is_file():
        return 0, 0.0, False
    ck = torch.load(path, map_location=device, weights_only=False)
    module.load_state_dict(ck[key])
    if ck.get("done"):
        log.info("%s: trained (%s, step %d)", name, path, ck["step"])
        return ck["step"], ck["spent_s"], True
    opt.load_state_dict(ck["optimizer"])
    log.info("%s: resumed at step %d", name, ck["step"])
    return ck["step"], ck["spent_s"], False


def stage_lr(base: float, step: int, spent: float, budget: float, cfg: TrainConfig) -> float:
    """A pretraining stage's lr: linear warmup over cfg.warmup_steps (a fresh Adam's first steps move every
    weight by ~lr, which undoes much of a trained module: run 7's depth module went 9.1 % -> 19.8 % mean depth
    error in its first step without it), then base, 10x lower after cfg.lr_drop_at of the time budget."""
    return base * min(1.0, (step + 1) / max(cfg.warmup_steps, 1)) * (0.1 if spent >= cfg.lr_drop_at * budget else 1.0)


def stage_running(step: int, spent: float, budget: float, cfg: TrainConfig) -> bool:
    """Whether a pretraining stage goes on: time left in its budget and, with cfg.stage_steps, steps left too."""
    return spent < budget and not (cfg.stage_steps and step >= cfg.stage_steps)


def save_stage(path: Path, key: str, module, opt, step: int, spent: float, done: bool) -> None:
    ck = {key: module.state_dict(), "optimizer": opt.state_dict(), "step": step, "spent_s": spent, "done": done}
    torch.save(ck, str(path) + ".tmp")
    os.replace(str(path) + ".tmp", path)


def load_model(path: Path, assets, device="cpu") -> tuple[MugNet, dict]:
    ck = torch.load(path, map_location=device, weights_only=False)
    if ck["joint_names"] != list(JOINT_NAMES):
        raise ValueError(f"{path}: joint order differs from this mugcli")
    saved = dict(ck["model_config"])
    saved.setdefault("depth_head", "direct")  # networks saved before the scaled head existed
    saved.setdefault("person_width", 0)  # ... and before the person lifter
    saved.setdefault("lifter_input", "frame")  # ... and before the ray form of its input
    state = ck["model"]
    if saved["feature_dim"] < FEATURE_DIM:  # ... and before features.py (e), or (f) and (g): appended channels
        state = widen_features(state, saved["feature_dim"], FEATURE_DIM, saved.get("cheb_k", 3))
        saved["feature_dim"] = FEATURE_DIM
    model = MugNet.from_assets(assets, MugConfig(**saved)).to(device)
    model.load_state_dict(state)
    return model, ck


def add_person_lifter(model: MugNet, width: int, blocks: int) -> MugNet:
    """The same network with a new person lifter (model.py) when it has none and width > 0."""
    if model.person is not None or not width:
        return model
    log.info("adding a person lifter (width %d, %d blocks)", width, blocks)
    model.cfg = replace(model.cfg, person_width=width, person_blocks=blocks)
    model.person = PersonLifter(model.cfg.num_joints, model.cfg.num_coarse, width, blocks, model.cfg.lifter_input).to(
        model.depth_out.weight.device)
    return model


# frame -> ray inputs (convert_lifter_input): a typical tan(half the field of view across the long edge), the
# ratio of the two forms' positions and sizes near the optical axis (SceneConfig.fov_deg 35-85°: 0.32-0.92)
TYPICAL_TAN_HALF_FOV = 0.6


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
    ray -> ray_border: zero columns for the border channels (features.py (h)): the same outputs."""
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
            log.info("person lifter: ray -> ray_border inputs (zero weights for the border channels)")
            n = PersonLifter.input_dim(j, "ray")
            extra = PersonLifter.input_dim(j, "ray_border") - n
            model.person.inp[0] = _border_input_layer(model.person.inp[0], n, extra)
            if model.scene is not None:  # its inputs: the lifter's, then the depth head's value
                model.scene.inp = _border_input_layer(model.scene.inp, n, extra)
        model.person.form = to
        model.cfg = replace(model.cfg, lifter_input=to)
    model.mirror_input_sign = torch.tensor(MIRROR_INPUT_SIGN[form], device=model.depth_out.weight.device)
    return model


def deepen_person_lifter(model: MugNet, blocks: int) -> MugNet:
    """The same network (nearly the same outputs), its person lifter grown to `blocks` residual blocks (model.py)."""
    if model.person is None or blocks <= model.cfg.person_blocks:
        return model
    log.info("person lifter: %d -> %d residual blocks (the new ones add ~0 at first)", model.cfg.person_blocks, blocks)
    model.person.deepen(blocks)
    model.cfg = replace(model.cfg, person_blocks=blocks)
    return model


def scene_width(cfg: TrainConfig) -> int:
    """The scene depth module's width for a new network: it needs the person lifter and the scaled depth head."""
    return cfg.scene_width if cfg.person_width and cfg.depth_head == "scaled" else 0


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


def make_optimizer(model: MugNet, cfg: TrainConfig) -> torch.optim.Adam:
    """Adam; the person lifter (pretrained on many more people, person.py) at person_lr_scale of the lr."""
    person = [p for n, p in model.named_parameters() if n.startswith("person.")]
    rest = [p for n, p in model.named_parameters() if not n.startswith("person.")]
    groups = [{"params": rest, "lr_scale": 1.0}]
    if person:
        groups.append({"params": person, "lr_scale": cfg.person_lr_scale})
    return torch.optim.Adam(groups, lr=cfg.lr)


def main(cfg: TrainConfig) -> dict:
    t_start = time.time()
    cfg.out = Path(cfg.out)
    cfg.out.mkdir(parents=True, exist_ok=True)
    device = ("cuda" if torch.cuda.is_available() else "cpu") if cfg.device == "auto" else cfg.device
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.amp and not bf16_fast(device):
        log.info("no fast bfloat16 on %s: training in float32", device)
        cfg.amp = False
    torch.manual_seed(cfg.seed)  # initial weights
    assets = load_body_assets(cfg.assets)
    faces = torch.as_tensor(assets.coarse_faces, device=device)
    reg_c = torch.as_tensor(assets.regressor_coarse, device=device)
    maker = D.BodyMaker(assets, pose_sampler(cfg), device=device)

    ckpt = cfg.out / "ckpt.pt"
    step, best, base = 0, math.inf, 0
    model = MugNet.from_assets(assets, MugConfig(hidden=cfg.hidden, num_coarse=assets.num_coarse,
                                                 whole_pose=cfg.scene.whole_pose, depth_head=cfg.depth_head,
                                                 person_width=cfg.person_width, person_blocks=cfg.person_blocks,
                                                 scene_width=scene_width(cfg), scene_mode=cfg.scene_mode,
                                                 lifter_input=cfg.lifter_input)).to(device)
    source = ckpt if ckpt.is_file() else cfg.init
    if source is not None and Path(source).is_file():
        model, ck = load_model(Path(source), assets, device)
        if source != ckpt:
            model = convert_depth_head(model, cfg.depth_head)
            model = add_person_lifter(model, cfg.person_width, model.cfg.person_blocks)
            model = deepen_person_lifter(model, cfg.person_blocks)
            model = add_scene_depth(model, cfg.scene_width, model.cfg.scene_layers, cfg.scene_mode)
            model = convert_lifter_input(model, cfg.lifter_input)
    opt = make_optimizer(model, cfg)
    if source is not None and Path(source).is_file():
        base = ck.get("base_steps", 0) + (0 if source == ckpt else ck["step"])
        if source == ckpt:
            step, best = ck["step"], ck.get("best", math.inf)
            if "optimizer" in ck:
                opt.load_state_dict(ck["optimizer"])
        log.info("resumed from %s at step %d", source, step)
    if model.cfg.whole_pose != cfg.scene.whole_pose:
        raise ValueError(f"the network uses whole_pose={model.cfg.whole_pose!r}, the scenes {cfg.scene.whole_pose!r}")
    if device == "cpu":
        model.use_sparse_mesh(True)
    log.info("MugNet: %d parameters, device %s", count_parameters(model), device)
    held = heldout_scenes(maker, assets, cfg.scene, cfg.eval_scenes, noise=True)
    if model.person is not None and source != ckpt and cfg.person_minutes > 0:
        from .person import pretrain_person

        base += pretrain_person(model, maker, assets, cfg, held, device, data_seed=base)
        model.reset_pose_heads()  # the GCN branches start as zero corrections to the pretrained lifter
    if model.scene is not None and source != ckpt and cfg.depth_minutes > 0:
        from .depth import pretrain_depth

        base += pretrain_depth(model, maker, assets, cfg, held, device, data_seed=base)

    # Each run (and each resume) draws fresh bodies and scenes from a seed mixed with the step and with the steps
    # the weights had before the run (`base`; the stages likewise): a run from --init would otherwise replay the
    # data of the run that made its weights (run 7's depth module, re-trained on its own first scenes, got worse on
    # the held-out ones: log-depth L1 0.090 -> 0.097 while its training loss fell 0.145 -> 0.095).
    rng = np.random.default_rng([cfg.seed, base, step])
    pool = maker.make(rng, cfg.pool_size)

    def get_lr(it: int) -> float:
        if it < cfg.warmup_steps:
            return cfg.lr * (it + 1) / cfg.warmup_steps
        return cfg.lr * (0.1 if it >= cfg.lr_drop_at * cfg.max_steps else 1.0)

    @torch.no_grad()
    def estimate_loss() -> dict:
        model.eval()
        sums: dict = {}
        for k in range(0, len(held), cfg.batch_scenes):
            batch = D.collate(held[k:k + cfg.batch_scenes], device)
            out = model(batch["joint_features"], batch["mesh_features"], batch["joint_laplacian"], batch["scene_id"])
            total, terms = mug_losses(out, batch, faces, reg_c, cfg.weights, cfg.depth_space)
            terms["total"] = float(total)
            for name, v in terms.items():
                sums[name] = sums.get(name, 0.0) + v
        model.train()
        n = math.ceil(len(held) / cfg.batch_scenes)
        return {k: v / n for k, v in sums.items()}

    logf = open(cfg.out / "log.jsonl", "a")
    model.train()
    t_last, seen = time.time(), 0
    while step < cfg.max_steps:
        if cfg.minutes and (time.time() - t_start) / 60 > cfg.minutes:
            break
        if step % cfg.eval_every == 0:
            ev = estimate_loss()
            rec = {"step": step, "heldout": ev, "time": time.time()}
            logf.write(json.dumps(rec) + "\n")
            logf.flush()
            log.info("step %d held-out %s", step, {k: round(v, 5) for k, v in ev.items()})
            if ev["total"] < best:
                best = ev["total"]
                save_checkpoint(cfg.out / "best.pt", model, opt, step, cfg, best, with_optimizer=False, base_steps=base)
        if step % cfg.refresh_every == 0 and step > 0:
            pool.refresh(maker, rng, cfg.refresh_count)
        scenes = D.training_scenes(rng, cfg, pool, assets, cfg.batch_scenes)
        batch = D.collate(scenes, device)
        for g in opt.param_groups:
            g["lr"] = get_lr(step) * g["lr_scale"]
        with torch.autocast(device, dtype=torch.bfloat16, enabled=cfg.amp):
            out = model(batch["joint_features"], batch["mesh_features"], batch["joint_laplacian"], batch["scene_id"])
        loss, terms = mug_losses(tuple(o.float() for o in out), batch, faces, reg_c, cfg.weights,
                                 cfg.depth_space)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        step += 1
        seen += len(scenes)
        if step % 10 == 0:
            dt = time.time() - t_last
            rec = {"step": step, "loss": float(loss.detach()), "terms": terms, "lr": get_lr(step - 1),
                   "scenes_per_s": seen / dt, "time": time.time()}
            logf.write(json.dumps(rec) + "\n")
            logf.flush()
            log.info("step %d loss %.4f mesh %.4f depth %.4f (%.1f scenes/s)", step, rec["loss"], terms["mesh"],
                     terms["depth"], seen / dt)
            t_last, seen = time.time(), 0
        if step % cfg.ckpt_every == 0:
            save_checkpoint(ckpt, model, opt, step, cfg, best, with_optimizer=True, base_steps=base)
    save_checkpoint(ckpt, model, opt, step, cfg, best, with_optimizer=True, base_steps=base)
    ev = estimate_loss()
    logf.write(json.dumps({"step": step, "heldout": ev, "time": time.time()}) + "\n")
    logf.close()
    if ev["total"] < best:
        save_checkpoint(cfg.out / "best.pt", model, opt, step, cfg, ev["total"], with_optimizer=False, base_steps=base)
    return {"step": step, "heldout": ev}
