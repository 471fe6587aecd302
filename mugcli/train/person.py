"""Pretraining of the person lifter (model.py) alone, before the whole network trains.

The lifter is a per-person MLP: it needs millions of people, and the whole network (its mesh GCN) sees
only ~50 a step at ~1.3 s a step on a CPU. Alone, it takes 1024 people a step at ~0.15 s. People come from
the same scene sampler as training (train/data.py), kept in a buffer that is partly replaced as it goes.
Resumable: OUT/person.pt holds the lifter, its optimizer, its step and the time spent; `done` once finished.
"""
from __future__ import annotations

import json
import logging
import time

import numpy as np
import torch

from ..graph.features import LIFTER_CHANNELS
from . import data as D
from .checkpoint import resume_stage, save_stage, stage_lr, stage_running
from .losses import edge_loss, l1, normal_loss

log = logging.getLogger(__name__)

REFRESH_EVERY = 50  # steps between buffer refreshes
REFRESH_FRACTION = 1 / 40  # share of the buffer replaced at each refresh
SURFACE_PEOPLE = 128  # edge and normal terms on this many people of a batch: on all 1024 they cost 3x the rest
SAVE_EVERY = 200  # steps between held-out passes and checkpoints (OUT/person.pt): ~10 minutes on a shared CPU


def person_arrays(scenes, form: str = "frame") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every person of the scenes: lifter input (N, J, C) of that form (model.py PersonLifter), joints (N, J, 3),
    coarse vertices (N, Vc, 3)."""
    x = np.concatenate([s.graph.joint_features[..., list(LIFTER_CHANNELS[form])] for s in scenes])
    return x, np.concatenate([s.joints for s in scenes]), np.concatenate([s.vertices for s in scenes])


def _people(rng, cfg, pool, assets, count: int, form: str):
    parts, n = [], 0
    while n < count:
        parts.append(person_arrays(D.training_scenes(rng, cfg, pool, assets, 64, full=False), form))
        n += len(parts[-1][0])
    return [np.concatenate(a)[:count] for a in zip(*parts)]


def pretrain_person(model, maker: D.BodyMaker, assets, cfg, held: list, device: str,
                    data_seed: int = 0) -> int:
    """Train model.person for cfg.person_minutes (resuming from cfg.out/person.pt); L1 on vertices and joints,
    edge and normal terms at the training weights. data_seed is mixed into the data's seed (loop.main passes the
    steps the weights had before, so a run from --init draws other people). Returns its number of steps."""
    lifter = model.person
    path = cfg.out / "person.pt"
    opt = torch.optim.Adam(lifter.parameters(), lr=cfg.person_lr)
    step, spent, done = resume_stage(path, "person", lifter, opt, device, "person lifter")
    if done:
        return step
    faces = torch.as_tensor(assets.coarse_faces, device=device)
    w = cfg.weights
    budget = cfg.person_minutes * 60.0
    rng = np.random.default_rng([cfg.seed, 97, data_seed, step])  # data_seed: see loop.main
    pool = maker.make(rng, cfg.pool_size)
    t0 = time.time()
    form = lifter.form
    x, jt, vt = (torch.as_tensor(a) for a in _people(rng, cfg, pool, assets, cfg.person_buffer, form))
    hx, hj, hv = (torch.as_tensor(a, device=device) for a in person_arrays(held, form))
    log.info("person lifter: %d people in the buffer (%.0f s)", len(x), time.time() - t0)
    logf = open(cfg.out / "log.jsonl", "a")

    def save(done: bool):
        save_stage(path, "person", lifter, opt, step, spent, done)

    def losses(j, v, jt_, vt_):
        k = SURFACE_PEOPLE
        terms = {"mesh": l1(v, vt_), "joints": l1(j, jt_), "edge": edge_loss(v[:k], vt_[:k], faces),
                 "normal": normal_loss(v[:k], vt_[:k], faces)}
        return terms["mesh"] + terms["joints"] + w["edge"] * terms["edge"] + w["normal"] * terms["normal"], terms

    lifter.train()
    t_last = time.time()
    while stage_running(step, spent, budget, cfg):
        if step % REFRESH_EVERY == 0 and step > 0:
            k = int(len(x) * REFRESH_FRACTION)
            at = torch.as_tensor(rng.choice(len(x), k, replace=False))
            new = _people(rng, cfg, pool, assets, k, form)
            x[at], jt[at], vt[at] = (torch.as_tensor(a) for a in new)
            pool.refresh(maker, rng, cfg.refresh_count)
        for g in opt.param_groups:
            g["lr"] = stage_lr(cfg.person_lr, step, spent, budget, cfg)
        idx = torch.randint(len(x), (cfg.person_batch,))
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=cfg.amp):
            j, v = lifter(x[idx].to(device))  # bfloat16 matmuls: ~3x faster with AMX (CPU) or on CUDA
        loss, _ = losses(j.float(), v.float(), jt[idx].to(device), vt[idx].to(device))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        now = time.time()
        spent += now - t_last
        t_last = now
        if step % SAVE_EVERY == 0 or step == 1 or not stage_running(step, spent, budget, cfg):
            lifter.eval()
            with torch.no_grad():
                _, terms = losses(*lifter(hx), hj, hv)
            lifter.train()
            rec = {"person_step": step, "loss": float(loss.detach()), "person_heldout": {k: float(v) for k, v in
                                                                                          terms.items()},
                   "time": now}
            logf.write(json.dumps(rec) + "\n")
            logf.flush()
            log.info("person step %d loss %.4f held-out mesh %.4f (%.0f of %.0f s)", step, rec["loss"],
                     rec["person_heldout"]["mesh"], spent, budget)
            save(done=False)
            t_last = time.time()  # the held-out pass and the save do not count
    save(done=True)
    logf.close()
    return step
