"""Checkpoints: the whole network's (loop.py, export.py) and those of the pretraining stages (person.py, depth.py).

A network checkpoint is one dict, as nanoGPT's train.py saves `model_args` beside the weights:
    model         state_dict of the uncompiled model.MugNet
    model_config  asdict(MugConfig): all that rebuilds exactly that network (load_model)
    joint_names   JOINT_NAMES at training time (checked at load)
    step          optimizer steps of this run; base_steps: those the weights had before it (--init, stages)
    best          lowest held-out total loss seen; train_config: the TrainConfig, as strings
    optimizer     Adam's state (ckpt.pt only; best.pt and `mug export`'s weights have none)
A stage checkpoint (OUT/person.pt, OUT/depth.pt) holds the module under its key, its optimizer, step, the seconds
spent and `done`. Every file is written whole or not at all (write_torch).
"""
from __future__ import annotations

import io
import logging
import pickle
from dataclasses import asdict
from pathlib import Path

import torch

from ..errors import MugError
from ..graph.features import FEATURE_DIM
from ..joints import JOINT_NAMES
from ..model import MugConfig, MugNet
from ..outputs import write_atomic
from .config import TrainConfig
from .surgery import widen_features

log = logging.getLogger(__name__)


def write_torch(path: Path, obj) -> None:
    """torch.save(obj) to path through mugcli.outputs.write_atomic: a reader never sees half a file."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    write_atomic(path, buf.getvalue())


def read_torch(path: Path, device: str = "cpu"):
    """torch.load of a checkpoint written by this package (pickled dicts: trusted files only)."""
    try:
        return torch.load(path, map_location=device, weights_only=False)
    except (OSError, EOFError, RuntimeError, pickle.UnpicklingError) as exc:
        reason = str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__
        raise MugError(f"{path}: cannot read checkpoint ({reason}); pass a .pt written by mug train or mug export") \
            from exc


def save_checkpoint(path: Path, model: MugNet, opt, step: int, cfg: TrainConfig, best: float, with_optimizer: bool,
                    base_steps: int = 0) -> None:
    """base_steps: optimizer steps the weights had before this run (its --init's, the person lifter's)."""
    ck = {"model": model.state_dict(), "model_config": asdict(model.cfg), "joint_names": list(JOINT_NAMES),
          "step": step, "base_steps": base_steps, "best": best,
          "train_config": {k: str(v) for k, v in asdict(cfg).items()}}
    if with_optimizer:
        ck["optimizer"] = opt.state_dict()
    write_torch(path, ck)


def load_model(path: Path, assets, device="cpu") -> tuple[MugNet, dict]:
    """The network of a checkpoint (or of `mug export`'s weights), on device, and the checkpoint dict. Checkpoints
    from before a MugConfig field existed get the value the network then had; fewer node features are widened."""
    ck = read_torch(path, device)
    if not isinstance(ck, dict) or "model" not in ck or "model_config" not in ck:
        raise MugError(f"{path}: not a mugcli checkpoint (no model weights or config); pass a .pt written by mug "
                       "train or mug export")
    if ck.get("joint_names") != list(JOINT_NAMES):
        raise MugError(f"{path}: joint order differs from this mugcli's; retrain the network with it")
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


def average_models(paths: list[Path], assets, device="cpu") -> tuple[MugNet, dict]:
    """The network whose weights are the mean of those of several checkpoints of one architecture (a "model soup":
    runs fine-tuned from one network; `mug export A.pt B.pt ...`) and the last one's checkpoint dict, its step the
    largest of theirs (their own plus base steps) and "averaged" their paths. The graph constants (buffers) must be
    the same in all; a different MugConfig is an error."""
    model, ck = load_model(Path(paths[0]), assets, device)
    if len(paths) == 1:
        return model, ck
    first = model.state_dict()
    buffers = {n for n, _ in model.named_buffers()} & set(first)  # the persistent ones
    total = {k: v.double() for k, v in first.items() if v.is_floating_point() and k not in buffers}
    steps = [ck["step"] + ck.get("base_steps", 0)]
    for path in paths[1:]:
        other, ck = load_model(Path(path), assets, device)
        if other.cfg != model.cfg:
            raise MugError(f"{path}: another network than {paths[0]} (its configuration differs); average "
                           "checkpoints of one architecture only")
        state = other.state_dict()
        for k in buffers:
            if not torch.equal(state[k], first[k]):
                raise MugError(f"{path}: its graph constant {k} differs from {paths[0]}'s; average checkpoints made "
                               "with the same body assets")
        for k in total:
            total[k] += state[k].double()
        steps.append(ck["step"] + ck.get("base_steps", 0))
    model.load_state_dict({k: (total[k] / len(paths)).to(v.dtype) if k in total else v for k, v in first.items()})
    ck = dict(ck, step=max(steps), base_steps=0, averaged=[str(p) for p in paths])
    return model, ck


def resume_stage(path: Path, key: str, module, opt, device: str, name: str) -> tuple[int, float, bool]:
    """A pretraining stage's checkpoint (person.py, depth.py): loads `module` (and, unless the stage is done,
    its optimizer) from `path` when it exists. Returns (step, seconds spent, done)."""
    if not path.is_file():
        return 0, 0.0, False
    ck = read_torch(path, device)
    module.load_state_dict(ck[key])
    if ck.get("done"):
        log.info("%s: trained (%s, step %d)", name, path, ck["step"])
        return ck["step"], ck["spent_s"], True
    opt.load_state_dict(ck["optimizer"])
    log.info("%s: resumed at step %d", name, ck["step"])
    return ck["step"], ck["spent_s"], False


def save_stage(path: Path, key: str, module, opt, step: int, spent: float, done: bool) -> None:
    write_torch(path, {key: module.state_dict(), "optimizer": opt.state_dict(), "step": step, "spent_s": spent,
                       "done": done})


def stage_lr(base: float, step: int, spent: float, budget: float, cfg: TrainConfig) -> float:
    """A pretraining stage's lr: linear warmup over cfg.warmup_steps (a fresh Adam's first steps move every
    weight by ~lr, which undoes much of a trained module: run 7's depth module went 9.1 % -> 19.8 % mean depth
    error in its first step without it), then base, 10x lower after cfg.lr_drop_at of the time budget."""
    return base * min(1.0, (step + 1) / max(cfg.warmup_steps, 1)) * (0.1 if spent >= cfg.lr_drop_at * budget else 1.0)


def stage_running(step: int, spent: float, budget: float, cfg: TrainConfig) -> bool:
    """Whether a pretraining stage goes on: time left in its budget and, with cfg.stage_steps, steps left too."""
    return spent < budget and not (cfg.stage_steps and step >= cfg.stage_steps)
