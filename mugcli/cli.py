"""`mug`: the command line. Parses flags, calls the library, reports; nothing else lives here."""
from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import click

from .body import DEFAULT_ASSETS
from .constants import EPSILON_PX, STAGES
from .errors import MugError
from .graph.edges import INTER_MODES
from .runtime import DEFAULT_MODEL, DEFAULT_THREADS

FORMATS = ("obj", "ply", "glb")


def _fail(msg: str) -> None:
    click.echo(f"error: {msg}", err=True)


def _read_intrinsics(path: Path | None) -> dict | None:
    if path is None:
        return None
    from .poses import parse_intrinsics

    try:
        return parse_intrinsics(json.loads(Path(path).read_text()), str(path))
    except (OSError, json.JSONDecodeError) as exc:
        raise MugError(f"{path}: cannot read intrinsics JSON ({exc}); give {{\"fx\", \"fy\", \"cx\", \"cy\"}}") from exc


@click.group()
@click.option("-v", "--verbose", is_flag=True, help="Log what each stage does.")
def main(verbose: bool) -> None:
    """mugcli: 3D body meshes of everyone in a photo, in camera space, on a CPU, offline."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(message)s")


@main.command()
@click.argument("inputs", nargs=-1, type=click.Path(path_type=Path))
@click.option("--poses", type=click.Path(path_type=Path),
              help="2D poses JSON (our schema or COCO results) instead of images.")
@click.option("--coco-images", type=click.Path(path_type=Path),
              help="COCO-style file with image sizes, for COCO results.")
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Output folder (one sub-folder per image).")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="obj", show_default=True)
@click.option("--focal", type=float, help="Focal length in pixels, principal point at the centre (default: a photo's "
              "EXIF 35 mm-equivalent focal length, else 1500).")
@click.option("--intrinsics", type=click.Path(path_type=Path), help='JSON {"fx", "fy", "cx", "cy"} in pixels.')
@click.option("--epsilon", type=float, default=EPSILON_PX, show_default=True,
              help="Inter-human edge threshold, px in the 1000-px frame; 0 = root edges only.")
@click.option("--inter", type=click.Choice(INTER_MODES), default="full", show_default=True, help="Inter-human edges.")
@click.option("--axes", type=click.Choice(["opencv", "opengl"]), default="opencv", show_default=True,
              help="opencv: y down, z forward; opengl: y up, z backward (Blender-friendly).")
@click.option("--model", type=click.Path(path_type=Path), default=DEFAULT_MODEL, help="MUG network (.onnx).")
@click.option("--overwrite", is_flag=True,
              help="Redo images whose result.json already exists (default: skip them).")
@click.option("--recursive", is_flag=True, help="Look for images in sub-folders too.")
@click.option("--save-poses", type=click.Path(path_type=Path),
              help="Also write the detected 2D poses in the poses schema.")
@click.option("--detector-model", type=click.Path(path_type=Path),
              help="Your own person detector (.onnx, SSD- or YOLOX-style; see mugcli/detect.py).")
@click.option("--pose-model", type=click.Path(path_type=Path),
              help="Your own top-down 2D pose model (.onnx, heatmap or SimCC; see mugcli/pose2d.py).")
@click.option("--min-score", type=float, default=None,
              help="Person threshold: MoveNet's person score bottom-up (default 0.15), the detector's box score "
              "top-down (default 0.3).")
@click.option("--max-people", type=int, default=20, show_default=True, help="At most this many people per image.")
@click.option("--stage", type=click.Choice(STAGES), default=None,
              help="2D stage: bottom-up (MoveNet MultiPose on the whole image; the default) or top-down (person "
              "detector + BlazePose; the default with --detector-model or --pose-model). See the README.")
@click.option("--no-tiles", is_flag=True,
              help="Top-down stage: detect on the whole image only (faster, misses small people).")
@click.option("--preview", is_flag=True, help="Also write preview.jpg: meshes over the photo + bird's-eye view.")
@click.option("--threads", type=int, default=0, help="CPU threads for onnxruntime (0: up to 4).")
def infer(inputs, poses, coco_images, out, fmt, focal, intrinsics, epsilon, inter, axes, model, overwrite, recursive,
          save_poses, detector_model, pose_model, min_score, max_people, stage, no_tiles, preview, threads):
    """Reconstruct everyone in photos (INPUTS: images or folders) or in a poses JSON (--poses)."""
    from . import app
    from .poses import load_poses

    try:
        if bool(inputs) == bool(poses):
            raise click.UsageError("give images/folders or --poses FILE (one of them)")
        if focal is not None and focal <= 0:
            raise click.UsageError("--focal must be a positive number of pixels")
        job = app.InferJob(out=out, fmt=fmt, focal=focal, intrinsics=_read_intrinsics(intrinsics), epsilon=epsilon,
                           inter=inter, axes=axes, model=model, assets=DEFAULT_ASSETS, overwrite=overwrite,
                           threads=threads or None, preview=preview)
        bad_entries: list = []
        entries = load_poses(poses, coco_images, bad_entries.append) if poses else None  # before models load
        recon = app.make_reconstructor(job)
        if not recon.net.trained:
            click.echo(f"warning: {model} is an UNTRAINED network (initial weights): its meshes are not results. "
                       "Train one with `mug train` and export it with `mug export`.", err=True)
        if poses:
            report = app.run_poses(job, recon, entries, str(poses))
            report.failures[:0] = [str(e) for e in bad_entries]
        else:
            from .images import ImageTo2D

            front = ImageTo2D(detector_model, pose_model, min_score=min_score, max_people=max_people,
                              tiles=not no_tiles, threads=job.threads or DEFAULT_THREADS, stage=stage)
            report = app.run_images(job, recon, list(inputs), recursive, save_poses, front)
    except MugError as exc:
        _fail(str(exc))
        sys.exit(1)
    for line in report.failures:
        _fail(line)
    click.echo(report.summary(), err=True)
    sys.exit(1 if report.failures else 0)


@main.command()
@click.argument("checkpoint", type=click.Path(exists=True, path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=DEFAULT_MODEL, show_default=True)
@click.option("--mirror/--no-mirror", default=True, show_default=True,
              help="average the lifter's pose with that of the mirrored 2D pose (a second lifter pass)")
@click.option("--keep-pose-gcn", is_flag=True,
              help="keep the GCN pose branches even when their heads are zero (they add nothing then)")
def export(checkpoint, out, mirror, keep_pose_gcn):
    """Export a training checkpoint (.pt) to the ONNX network `mug infer` runs."""
    from . import app

    try:
        app.export_checkpoint(checkpoint, out, mirror=mirror, drop_pose_gcn=not keep_pose_gcn)
    except MugError as exc:
        _fail(str(exc))
        sys.exit(1)
    click.echo(f"wrote {out}", err=True)


def _train_options(f):
    from .train.config import TrainConfig

    defaults = TrainConfig()
    for name in ("out init pose_bank seed device threads hidden batch_scenes max_steps lr minutes pool_size eval_every "
                 "ckpt_every noise_frac noise_level_max depth_head depth_space lr_drop_at warmup_steps stage_steps "
                 "person_width lifter_input person_blocks person_minutes person_batch person_lr person_buffer "
                 "person_lr_scale scene_width depth_minutes depth_batch depth_lr depth_buffer").split():
        value = getattr(defaults, name)
        kind = Path if name in ("out", "init", "pose_bank") else type(value) if value is not None else str
        f = click.option(f"--{name.replace('_', '-')}", name, type=kind, default=value, show_default=True)(f)
    f = click.option("--no-amp", "no_amp", is_flag=True, help="Train in float32 instead of bfloat16 autocast.")(f)
    f = click.option("--loss-weights", "loss_weights", default="", show_default=False,
                     help="Override loss weights, e.g. 'joints=1,regressed=1' (see mugcli/train/losses.py).")(f)
    return f


@main.command()
@_train_options
def train(no_amp, loss_weights, **kw):
    """Train the MUG network on synthetic scenes (needs the train extra). Resumes from OUT/ckpt.pt."""
    from .train.config import DEFAULT_WEIGHTS, TrainConfig
    from .train.loop import main as train_main

    logging.getLogger().setLevel(logging.INFO)
    weights = dict(DEFAULT_WEIGHTS)
    for item in filter(None, loss_weights.split(",")):
        key, _, value = item.partition("=")
        if key.strip() not in weights:
            raise click.BadParameter(f"{key!r}: not a loss term ({', '.join(weights)})", param_hint="--loss-weights")
        try:
            weights[key.strip()] = float(value)
        except ValueError as exc:
            raise click.BadParameter(f"{item!r}: give term=number", param_hint="--loss-weights") from exc
    cfg = TrainConfig(**kw, amp=not no_amp, weights=weights)
    result = train_main(cfg)
    click.echo(json.dumps(result), err=True)


@main.command(name="eval")
@click.option("--model", type=click.Path(path_type=Path), default=DEFAULT_MODEL, show_default=True)
@click.option("--scenes", type=int, default=400, show_default=True, help="Held-out synthetic scenes.")
@click.option("--real", type=click.Path(path_type=Path), default=Path("../shared/data/real3d/h36m"),
              show_default=True, help="Folder of the real Human3.6M frames (skipped when absent).")
@click.option("--noise-level", type=float, default=1.0, show_default=True,
              help="Strength of the simulated detector errors of the noisy set (1: the held-out set of the model card; "
                   "the real 2D stage errs about like 2, benchmarks/noise_model.py).")
@click.option("--stage", type=click.Choice(STAGES), default=STAGES[0], show_default=True,
              help="2D stage for the real photos (as mug infer --stage).")
@click.option("--json-out", type=click.Path(path_type=Path), help="Also write the metrics here.")
def evaluate(model, scenes, real, noise_level, stage, json_out):
    """Accuracy of a network on the held-out synthetic set and on real frames (needs the train extra)."""
    from .train import evaluate as ev

    try:
        report = ev.run(model, scenes, real, noise_level=noise_level, stage=stage)
    except MugError as exc:
        _fail(str(exc))
        sys.exit(1)
    click.echo(ev.format_report(report))
    if json_out:
        Path(json_out).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
