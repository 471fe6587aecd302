"""Training of the scene depth module (model.py SceneDepth) alone, the rest of the network frozen.

The module reads, per person, the person lifter's inputs and hidden vector and the GCN depth head's value:
all of them fixed while it trains, so they are computed once per scene and kept in a buffer of scenes
(shards of SHARD_SCENES, one replaced every REFRESH_EVERY steps); a step then costs a few milliseconds and
sees depth_batch whole scenes. Loss: the training loss's depth terms (L1 on log D~ and on the log ratios
of the people of a scene, losses.py). Resumable: OUT/depth.pt holds the module, its optimizer, its step
and the time spent; `done` once finished.
"""
from __future__ import annotations

import json
import logging
import time

import numpy as np
import torch

from ..model import spread_2d
from . import data as D
from .checkpoint import resume_stage, save_stage, stage_lr, stage_running
from .losses import l1, relative_depth_loss

log = logging.getLogger(__name__)

SHARD_SCENES = 500
REFRESH_EVERY = 25  # steps between shard replacements
CHUNK = 64  # scenes per frozen forward pass


@torch.no_grad()
def depth_arrays(model, scenes: list, device: str) -> dict:
    """What the scene depth module needs for every person of the scenes, and the targets, as numpy arrays:
    inputs (N, 3J + 3), hidden (N, W), head (N,) the GCN depth head's value, log_spread (N,), target (N,)
    log D~, scene (N,) the scene's index in the list."""
    parts = []
    for k in range(0, len(scenes), CHUNK):
        chunk = scenes[k:k + CHUNK]
        b = D.collate(chunk, device)
        _, head, pin, ph = model.depth_parts(b["joint_features"], b["joint_laplacian"])
        parts.append({"inputs": pin, "hidden": ph, "head": head,
                      "log_spread": spread_2d(b["joint_features"][..., 0:2].float()).log(),
                      "target": b["depth_measure"].log(), "scene": b["scene_id"] + k})
    return {key: torch.cat([p[key] for p in parts]).cpu().numpy() for key in parts[0]}


def predict_log(module, a: dict) -> torch.Tensor:
    """log D~ of every person of the arrays a (torch tensors on device)."""
    return a["head"] + module(a["inputs"], a["hidden"], a["head"], a["scene"]) - a["log_spread"]


def _to(a: dict, device: str) -> dict:
    return {k: torch.as_tensor(v, device=device) for k, v in a.items()}


def _sample(shards: list, rng, count: int) -> dict:
    """count scenes drawn from 4 random shards, their people stacked (scene ids unique in the batch)."""
    picks = rng.choice(len(shards), min(4, len(shards)), replace=False)
    out, off = [], 0
    for i in picks:
        sh = shards[i]
        n = int(sh["scene"].max()) + 1
        chosen = rng.choice(n, min(n, max(1, count // len(picks))), replace=False)
        sel = np.flatnonzero(np.isin(sh["scene"], chosen))
        part = {k: v[sel] for k, v in sh.items()}
        part["scene"] = np.searchsorted(np.sort(chosen), part["scene"]) + off
        off += len(chosen)
        out.append(part)
    return {k: np.concatenate([p[k] for p in out]) for k in out[0]}


def _shard(model, rng, cfg, pool, assets, device) -> dict:
    size = max(1, min(SHARD_SCENES, cfg.depth_buffer // 4))
    return depth_arrays(model, D.training_scenes(rng, cfg, pool, assets, size), device)


def depth_errors(module, held: dict) -> dict:
    """Held-out log-depth L1 and median relative depth error of the module, and of the GCN head alone."""
    with torch.no_grad():
        pred = predict_log(module, held)
    base = held["head"] - held["log_spread"]
    out = {}
    for name, p in (("scene", pred), ("gcn", base)):
        rel = (torch.exp(p - held["target"]) - 1).abs()
        out[name] = {"log_l1": float((p - held["target"]).abs().mean()), "mean_pct": float(100 * rel.mean()),
                     "median_pct": float(100 * rel.median())}
    return out


def pretrain_depth(model, maker: D.BodyMaker, assets, cfg, held: list, device: str,
                   data_seed: int = 0) -> int:
    """Train model.scene for cfg.depth_minutes (resuming from cfg.out/depth.pt); data_seed as in person.py.
    Returns its number of steps."""
    module = model.scene
    path = cfg.out / "depth.pt"
    opt = torch.optim.Adam(module.parameters(), lr=cfg.depth_lr)
    step, spent, done = resume_stage(path, "scene", module, opt, device, "scene depth")
    if done:
        return step
    model.eval()  # the frozen parts; only the module trains
    w = cfg.weights
    budget = cfg.depth_minutes * 60.0
    rng = np.random.default_rng([cfg.seed, 131, data_seed, step])  # data_seed: see loop.main
    pool = maker.make(rng, cfg.pool_size)
    t0 = time.time()
    shards = [_shard(model, rng, cfg, pool, assets, device) for _ in range(max(4, cfg.depth_buffer // SHARD_SCENES))]
    hd = _to(depth_arrays(model, held, device), device)
    log.info("scene depth: %d scenes in the buffer (%.0f s); held-out %s",
             sum(int(s["scene"].max()) + 1 for s in shards), time.time() - t0, depth_errors(module, hd))
    logf = open(cfg.out / "log.jsonl", "a")

    def save(done: bool):
        save_stage(path, "scene", module, opt, step, spent, done)

    module.train()
    t_last = time.time()
    while stage_running(step, spent, budget, cfg):
        if step % REFRESH_EVERY == 0 and step > 0:
            shards[int(rng.integers(len(shards)))] = _shard(model, rng, cfg, pool, assets, device)
            if step % (20 * REFRESH_EVERY) == 0:
                pool.refresh(maker, rng, cfg.refresh_count)
        for g in opt.param_groups:
            g["lr"] = stage_lr(cfg.depth_lr, step, spent, budget, cfg)
        b = _to(_sample(shards, rng, cfg.depth_batch), device)
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=cfg.amp):
            pred = predict_log(module, b).float()
        loss = w["depth"] * l1(pred, b["target"]) + w["rel_depth"] * relative_depth_loss(pred, b["target"], b["scene"])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), 5.0)
        opt.step()
        step += 1
        now = time.time()
        spent += now - t_last
        t_last = now
        if step % 500 == 0 or step == 1 or not stage_running(step, spent, budget, cfg):
            module.eval()
            errs = depth_errors(module, hd)
            module.train()
            rec = {"depth_step": step, "loss": float(loss.detach()), "depth_heldout": errs, "time": now}
            logf.write(json.dumps(rec) + "\n")
            logf.flush()
            log.info("depth step %d loss %.4f held-out %s (%.0f of %.0f s)", step, rec["loss"], errs["scene"], spent,
                     budget)
            save(done=False)
            t_last = time.time()  # the held-out pass and the save do not count
    save(done=True)
    logf.close()
    module.eval()
    return step
