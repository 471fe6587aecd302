"""Training loop for the MUG network on synthetic scenes. Reads top to bottom (nanoGPT style):
config, setup (seed, device, assets, bodies, model, optimizer, resume), estimate_loss, get_lr, loop.

    mug train --out runs/main --minutes 90          # resumes from runs/main/ckpt.pt when present

Checkpoints are checkpoint.py's; the --init network is made into this run's by surgery.py; the pretraining stages
before the loop are person.py and depth.py.
"""
from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch

from ..body import load_body_assets
from ..errors import MugError
from ..model import MugConfig, MugNet, count_parameters
from . import data as D
from . import require_torch
from .checkpoint import load_model, save_checkpoint
from .config import TrainConfig
from .losses import mug_losses
from .surgery import adapt_to_config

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


def pose_sampler(cfg: TrainConfig, arm_mix: float | None = None):
    """The training poses (arm_mix: cfg's unless given; the held-out set's are made with 0)."""
    if Path(cfg.pose_bank).is_file():
        log.info("poses from %s", cfg.pose_bank)
        return D.pose_bank_sampler(cfg.pose_bank, cfg.arm_mix if arm_mix is None else arm_mix)
    log.warning("no pose bank at %s: using rest-pose noise (build one with tools/build_pose_bank.py)", cfg.pose_bank)
    return D.rest_pose_sampler


def heldout_scenes(maker: D.BodyMaker, assets, scene_cfg: D.SceneConfig, count: int, noise: bool,
                   keep_full: bool = False, noise_level: float = 1.0) -> list:
    """The fixed held-out set: bodies and scenes from HELDOUT_SEED (same 3D scenes with and without noise, and at
    any noise level; training and the model card use level 1)."""
    rng = np.random.default_rng(HELDOUT_SEED)
    pool = maker.make(rng, max(256, 2 * count), keep_full=keep_full)
    return D.make_scenes(rng, scene_cfg, pool, assets, count, noise=noise, noise_level=noise_level)


def scene_width(cfg: TrainConfig) -> int:
    """The scene depth module's width for a new network: it needs the person lifter and the scaled depth head."""
    return cfg.scene_width if cfg.person_width and cfg.depth_head == "scaled" else 0


def make_optimizer(model: MugNet, cfg: TrainConfig) -> torch.optim.Adam:
    """Adam; the person lifter (pretrained on many more people, person.py) at person_lr_scale of the lr."""
    person = [p for n, p in model.named_parameters() if n.startswith("person.")]
    rest = [p for n, p in model.named_parameters() if not n.startswith("person.")]
    groups = [{"params": rest, "lr_scale": 1.0}]
    if person:
        groups.append({"params": person, "lr_scale": cfg.person_lr_scale})
    return torch.optim.Adam(groups, lr=cfg.lr)


def main(cfg: TrainConfig) -> dict:
    require_torch("training")
    t_start = time.time()
    cfg.out = Path(cfg.out)
    cfg.out.mkdir(parents=True, exist_ok=True)
    if cfg.init is not None and not (cfg.out / "ckpt.pt").is_file() and not Path(cfg.init).is_file():
        raise MugError(f"--init {cfg.init}: no such file; pass a .pt written by mug train or mug export")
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
    maker = D.BodyMaker(assets, pose_sampler(cfg), device=device, min_age=cfg.min_age)

    ckpt = cfg.out / "ckpt.pt"
    step, best, base = 0, math.inf, 0
    model = MugNet.from_assets(assets, MugConfig(hidden=cfg.hidden, num_coarse=assets.num_coarse,
                                                 whole_pose=cfg.scene.whole_pose, depth_head=cfg.depth_head,
                                                 person_width=cfg.person_width, person_blocks=cfg.person_blocks,
                                                 scene_width=scene_width(cfg), scene_mode=cfg.scene_mode,
                                                 lifter_input=cfg.lifter_input)).to(device)
    source = ckpt if ckpt.is_file() else cfg.init
    if source is not None:
        model, ck = load_model(Path(source), assets, device)
        if source != ckpt:
            model = adapt_to_config(model, cfg)  # surgery.py: depth head, lifter, scene depth, input form
    opt = make_optimizer(model, cfg)
    if source is not None:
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
    held_maker = maker if not cfg.arm_mix else D.BodyMaker(assets, pose_sampler(cfg, 0.0), device=device,
                                                          min_age=cfg.min_age)  # the held-out poses as ever
    held = heldout_scenes(held_maker, assets, cfg.scene, cfg.eval_scenes, noise=True)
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
