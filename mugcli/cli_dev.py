"""`mug export`, `mug train`, `mug eval`: the developer commands (they need the train extra); cli.py adds them to
`mug`. Like cli.py they parse flags, call the library (mugcli/train/) and report."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import click

from .constants import STAGES
from .errors import MugError
from .runtime import DEFAULT_MODEL
from .train.config import WEIGHT_FORMATS


@click.command()
@click.argument("checkpoint", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=DEFAULT_MODEL, show_default=True,
              help="The ONNX network to write.")
@click.option("--weights-out", type=click.Path(path_type=Path), default=None,
              help="Also the float16 weights for `mug train --init` (default: OUT with .pt, or checkpoints/mug.pt "
              "for the shipped network).")
@click.option("--mirror/--no-mirror", default=True, show_default=True,
              help="Average the lifter's pose with that of the mirrored 2D pose (a second lifter pass).")
@click.option("--keep-pose-gcn", is_flag=True,
              help="Keep the GCN pose branches even when their heads are zero (they add nothing then).")
@click.option("--weights", "weight_format", type=click.Choice(WEIGHT_FORMATS), default=WEIGHT_FORMATS[0],
              show_default=True, help="How the ONNX file stores the weights: int8 (the person lifter's blocks in "
              "8 bits, the rest float16: 1.1-1.4x faster on a CPU, docs/training.md), float16 or float32.")
def export(checkpoint, out, weights_out, mirror, keep_pose_gcn, weight_format):
    """Export a training checkpoint (.pt) to the ONNX network `mug infer` runs (needs the train extra). Several
    checkpoints of one network (runs fine-tuned from one --init): their weights averaged (a model soup)."""
    from .train import require_torch

    require_torch("mug export")
    from .train.export import export_checkpoint

    export_checkpoint(list(checkpoint), out, weights_out=weights_out, mirror=mirror, drop_pose_gcn=not keep_pose_gcn,
                      weights=weight_format)
    click.echo(f"wrote {out}", err=True)


def _train_options(f):
    from .train.config import CHOICES, RANGES, TRAIN_HELP, TrainConfig

    defaults = TrainConfig()
    for name in ("out init pose_bank seed device threads hidden batch_scenes max_steps lr minutes pool_size eval_every "
                 "ckpt_every noise_frac noise_level_max depth_head depth_space lr_drop_at warmup_steps stage_steps "
                 "person_width lifter_input person_blocks person_minutes person_batch person_lr person_buffer "
                 "person_lr_scale scene_width depth_minutes depth_batch depth_lr depth_buffer scene_style "
                 "min_age centre_exact arm_mix").split():
        value = getattr(defaults, name)
        kind = Path if name in ("out", "init", "pose_bank") else type(value) if value is not None else str
        if name in CHOICES:  # the same choices and ranges TrainConfig checks
            kind = click.Choice(CHOICES[name])
        elif name in RANGES:
            kind = (click.IntRange if kind is int else click.FloatRange)(*RANGES[name])
        f = click.option(f"--{name.replace('_', '-')}", name, type=kind, default=value, show_default=True,
                         help=TRAIN_HELP.get(name, "See mugcli/train/config.py."))(f)
    f = click.option("--no-amp", "no_amp", is_flag=True, help="Train in float32 instead of bfloat16 autocast.")(f)
    f = click.option("--loss-weights", "loss_weights", default="", show_default=False,
                     help="Override loss weights, e.g. 'joints=1,regressed=1' (see mugcli/train/losses.py).")(f)
    return f


@click.command()
@_train_options
def train(no_amp, loss_weights, **kw):
    """Train the MUG network on synthetic scenes (needs the train extra). Resumes from OUT/ckpt.pt."""
    from .train.config import DEFAULT_WEIGHTS, TrainConfig

    weights = dict(DEFAULT_WEIGHTS)
    for item in filter(None, loss_weights.split(",")):
        key, _, value = item.partition("=")
        if key.strip() not in weights:
            raise click.BadParameter(f"{key!r}: not a loss term ({', '.join(weights)})", param_hint="--loss-weights")
        try:
            weights[key.strip()] = float(value)
        except ValueError as exc:
            raise click.BadParameter(f"{item!r}: give term=number", param_hint="--loss-weights") from exc
    try:
        cfg = TrainConfig(**kw, amp=not no_amp, weights=weights)  # its checks, before torch loads
    except MugError as exc:
        raise click.UsageError(str(exc)) from exc
    from .train import require_torch

    require_torch("mug train")
    from .train.loop import main as train_main

    logging.getLogger().setLevel(logging.INFO)
    result = train_main(cfg)
    click.echo(json.dumps(result), err=True)


@click.command(name="eval")
@click.option("--model", type=click.Path(path_type=Path), default=DEFAULT_MODEL, show_default=True,
              help="The ONNX network to measure.")
@click.option("--scenes", type=click.IntRange(1, 100_000), default=400, show_default=True,
              help="Held-out synthetic scenes.")
@click.option("--real", type=click.Path(path_type=Path), default=Path("../shared/data/real3d/h36m"),
              show_default=True, help="Folder of the real Human3.6M frames (skipped when absent).")
@click.option("--noise-level", type=click.FloatRange(0, 10), default=1.0, show_default=True,
              help="Strength of the simulated detector errors of the noisy set (1: the held-out set of the model card; "
                   "the real 2D stage errs about like 2, benchmarks/noise_model.py).")
@click.option("--stage", type=click.Choice(STAGES), default=STAGES[0], show_default=True,
              help="2D stage for the real photos (as mug infer --stage).")
@click.option("--mupots", type=click.Path(path_type=Path), default=Path("../shared/data/real3d/mupots"),
              show_default=True, help="Folder of MuPoTS-3D's odd sequences (the real multi-person rows; skipped when "
                                      "absent).")
@click.option("--mupots-every", type=click.IntRange(1, 1000), default=5, show_default=True,
              help="MuPoTS: every Nth frame of each sequence (1: all 4,470 frames).")
@click.option("--real-only", is_flag=True, help="Only the real rows (MuPoTS, Human3.6M), no synthetic scenes.")
@click.option("--exact-2d/--detector-2d", default=True, show_default=True,
              help="The real rows' ground-truth 2D told exact (as `mug infer --exact-2d`), or read as a 2D "
              "detector's (a network that reads it: graph/features.py (j)).")
@click.option("--json-out", type=click.Path(path_type=Path), help="Also write the metrics here.")
def evaluate(model, scenes, real, noise_level, stage, mupots, mupots_every, real_only, exact_2d, json_out):
    """Accuracy of a network on the held-out synthetic set and on real frames (needs the train extra)."""
    from .train import require_torch

    require_torch("mug eval")
    from .export import json_bytes
    from .outputs import write_atomic
    from .train import evaluate as ev

    report = ev.run(model, scenes, real, noise_level=noise_level, stage=stage, mupots=mupots,
                    mupots_every=mupots_every, synthetic=not real_only, exact_2d=exact_2d)
    click.echo(ev.format_report(report))
    if json_out:
        write_atomic(json_out, json_bytes(report))
