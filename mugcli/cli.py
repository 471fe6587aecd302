"""`mug`: the command line. Parses flags, calls the library, reports; nothing else lives here.

Exit codes: 0 every input done (or already done), 1 some input failed or the run stopped on a disk fault,
2 a usage error (a bad option or option value), 130 interrupted (Ctrl-C; finished images are kept).
Every error is one line on stderr: `error: <what>; <what to do>`.
"""
from __future__ import annotations

import logging
import math
import os
import sys
from pathlib import Path

import click

from . import __version__, terminal
from .constants import (
    DEFAULT_FOV_DEG,
    DEFAULT_MAX_PEOPLE,
    DETECTOR_KINDS,
    DETECTOR_MIN_SCORE,
    EPSILON_PX,
    FOCAL_RANGE_PX,
    FOV_RANGE_DEG,
    MAX_PEOPLE,
    MULTIPOSE_MIN_SCORE,
    STAGES,
)
from .errors import MugError
from .export import AXES, FORMATS
from .graph.edges import INTER_MODES
from .joints import LAYOUTS
from .runtime import DEFAULT_MODEL, MAX_THREADS

MAX_ERROR_LINES = 50
"""Error lines printed for one run; the rest are counted (every one is in failures.jsonl)."""


def _fail(msg: str) -> None:
    click.echo(f"error: {msg}", err=True)


QUICK_EXIT = False
"""Set by `entry` (the `mug` command): a finished local run leaves by `os._exit` (`_finish`)."""


def _finish(code: int) -> None:
    """The end of a local `mug infer` run: every file is written and renamed, its threads and worker processes are
    joined (the engine's `with` blocks), the summary is printed. From the `mug` command the process then leaves at
    once: the interpreter's teardown (freeing the onnxruntime sessions, numpy and OpenCV, the model loader's idle
    thread) took 64-165 ms of a one-photo run and writes nothing (benchmarks/bench_pipeline.py, its row "same, GLB,
    by cli.main"; docs/architecture.md). Library callers and tests (click's CliRunner) get SystemExit as before.
    Not for --engine ray, whose shutdown runs at exit."""
    if not QUICK_EXIT:
        sys.exit(code)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken stream (terminal.guard_streams) loses nothing written
            pass
    os._exit(code)


class MugGroup(click.Group):
    """click's group with our error path: usage errors as one `error:` line (exit 2), MugError (exit 1),
    Ctrl-C (exit 130), instead of click's multi-line usage text or a traceback."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        terminal.guard_streams()  # a closed or broken stderr never stops a run (terminal.py)
        terminal.interrupts_raise()  # Ctrl-C from here on: the handlers below
        try:
            # "mug" also under `python -m mugcli.cli`, so that every message names the command the user types
            return super().main(args, prog_name or "mug", complete_var, standalone_mode=False, **extra)
        except click.UsageError as exc:
            cmd = exc.ctx.command_path if exc.ctx else "mug"
            _fail(f"{exc.format_message().rstrip('.')}; see `{cmd} --help`")  # click's own messages end in a stop
            sys.exit(2)
        except (click.Abort, KeyboardInterrupt):
            _fail("interrupted; finished results are kept, run the same command again to resume")
            sys.exit(130)
        except click.ClickException as exc:
            _fail(exc.format_message())
            sys.exit(exc.exit_code)
        except MugError as exc:
            _fail(str(exc))
            sys.exit(1)
        finally:
            terminal.interrupts_raise()  # infer's start-up handler never outlives the command (library callers)


def _in_range(lo: float, hi: float, unit: str):
    def check(ctx, param, value):
        if value is not None and not (math.isfinite(value) and lo <= value <= hi):
            raise click.BadParameter(f"{value!r} is not a number of {unit} from {lo:g} to {hi:g}", ctx, param)
        return value
    return check


# Options that one kind of run reads and the other ignores: given there, they are a usage error, not a silent no-op.
IMAGE_ONLY = ("recursive", "save_poses", "detector_model", "detector_kind", "pose_model", "min_score", "max_people",
              "stage", "no_tiles", "refine", "processes")
POSES_ONLY = ("coco_images", "layout", "exact_2d")
RAY_ONLY = ("address", "workers", "batch_size")
RAY_UNSUPPORTED = ("save_poses", "processes")


def _refuse_ignored_options(ctx: click.Context, poses: bool, engine: str) -> None:
    """A usage error (exit 2, one line) for an option the run would silently ignore."""
    from click.core import ParameterSource

    given = [p for p in ctx.command.params
             if ctx.get_parameter_source(p.name) not in (ParameterSource.DEFAULT, ParameterSource.DEFAULT_MAP, None)]

    def flag(p):
        return p.opts[-1] if p.opts[-1].startswith("--") else p.opts[0]

    for p in given:
        if poses and p.name in IMAGE_ONLY:
            raise click.UsageError(f"{flag(p)} is for images, and --poses reads no images; leave it out")
        if not poses and p.name in POSES_ONLY:
            raise click.UsageError(f"{flag(p)} is for --poses files; leave it out or give --poses FILE")
        if engine != "ray" and p.name in RAY_ONLY:
            raise click.UsageError(f"{flag(p)} is for --engine ray; leave it out or add --engine ray")
        if engine == "ray" and p.name in RAY_UNSUPPORTED:
            raise click.UsageError(f"{flag(p)} is not supported with --engine ray; run the local engine for it")
    if "detector_kind" in [p.name for p in given] and ctx.params.get("detector_model") is None:
        raise click.UsageError("--detector-kind names the kind of --detector-model; give --detector-model too")


def _axes_note(fmt: str, axes: str | None, done: int) -> str:
    """The summary's reminder that OBJ/PLY files are in OpenCV camera axes, which ordinary viewers show upside down."""
    if not done or axes is not None or fmt not in ("obj", "ply"):  # their own axes: export.FORMAT_AXES
        return ""
    return (f"; {fmt.upper()} files in OpenCV camera axes (y down): most viewers show people upside down, "
            "--axes opengl for Blender and the like")


def _nonempty_path(ctx, param, value):
    if value is not None and str(value) == "":
        raise click.BadParameter("an empty path; give a folder (it is created if missing)", ctx, param)
    return None if value is None else Path(value)


def _read_intrinsics(path: Path | None) -> dict | None:
    if path is None:
        return None
    from .poses import parse_intrinsics, read_json

    return parse_intrinsics(read_json(path, "intrinsics JSON"), str(path))


@click.group(cls=MugGroup, name="mug")
@click.version_option(__version__, "--version", prog_name="mug", message="%(prog)s %(version)s",
                      help="Print the version and exit.")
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
@click.option("--layout", type=click.Choice(sorted(LAYOUTS)), default=None,
              help="Keypoint layout of --poses (default: the file's \"layout\" key, else each person's row count: 17 "
              "coco17, 19 mug19, 16 mpii16, 25 body25, 26 halpe26; h36m17 must be named).")
@click.option("--exact-2d", is_flag=True, help="The --poses are exact (ground truth, annotations, projected mocap), "
              "not a 2D detector's: the network reads them as such (docs/accuracy.md).")
@click.option("--out", required=True, type=click.Path(), callback=_nonempty_path,
              help="Output folder (one sub-folder per image).")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="obj", show_default=True,
              help="Mesh files: obj/ply/glb per person + scene; npz one array file; none only result.json. OBJ and "
              "PLY are in OpenCV camera axes (y down): most viewers show them upside down, use --axes opengl.")
@click.option("--axes", type=click.Choice(sorted(AXES)), default=None,
              help="Axes of the files: opencv (y down, z forward), opengl (y up, z backward, as glTF and Blender). "
              "Default: opencv, and glTF's own (opengl) for GLB.")
@click.option("--focal", type=float, callback=_in_range(*FOCAL_RANGE_PX, "pixels"),
              help="Focal length in pixels, principal point at the centre.")
@click.option("--fov", type=float, callback=_in_range(*FOV_RANGE_DEG, "degrees"),
              help=f"Field of view across the long side, degrees (default: the photo's EXIF, else "
              f"{DEFAULT_FOV_DEG:g}).")
@click.option("--intrinsics", type=click.Path(path_type=Path), help='JSON {"fx", "fy", "cx", "cy"} in pixels.')
@click.option("--epsilon", type=float, callback=_in_range(0, 1e4, "pixels"), default=EPSILON_PX, show_default=True,
              help="Inter-human edge threshold, px in the 1000-px frame; 0 = root edges only.")
@click.option("--inter", type=click.Choice(INTER_MODES), default="full", show_default=True, help="Inter-human edges.")
@click.option("--align", "align_steps", type=click.IntRange(0, 50), default=0, show_default=True,
              help="Gauss-Newton steps pulling each mesh's joints onto its 2D joints (mugcli/align.py): the meshes "
              "line up better with the photo; 3D accuracy is not better (docs/accuracy.md). 0 = off.")
@click.option("--model", type=click.Path(path_type=Path), default=DEFAULT_MODEL, help="MUG network (.onnx).")
@click.option("--overwrite", is_flag=True, help="Redo images whose result.json already exists (default: skip them).")
@click.option("--recursive", is_flag=True, help="Look for images in sub-folders too.")
@click.option("--save-poses", type=click.Path(path_type=Path), help="Also write the 2D poses in the poses schema.")
@click.option("--detector-model", type=click.Path(path_type=Path),
              help="Your own person detector (.onnx, SSD- or YOLOX-style; see mugcli/detect.py); its kind is "
              "--detector-kind or recorded in the model's metadata.")
@click.option("--detector-kind", type=click.Choice(DETECTOR_KINDS), default=None,
              help="The kind of --detector-model (mugcli/detect.py), unless its metadata records it.")
@click.option("--pose-model", type=click.Path(path_type=Path),
              help="Your own top-down 2D pose model (.onnx, heatmap or SimCC; see mugcli/pose2d.py).")
@click.option("--min-score", type=float, callback=_in_range(0, 1, "confidence"), default=None,
              help=f"Person threshold: MoveNet's person score bottom-up (default {MULTIPOSE_MIN_SCORE:g}), the "
              f"detector's box score top-down (default {DETECTOR_MIN_SCORE:g}).")
@click.option("--max-people", type=click.IntRange(1, MAX_PEOPLE), default=DEFAULT_MAX_PEOPLE, show_default=True,
              help="At most this many people per image (the best scored).")
@click.option("--stage", type=click.Choice(STAGES), default=None,
              help="2D stage: bottom-up (MoveNet MultiPose, the default) or top-down (person detector + BlazePose; "
              "the default with --detector-model or --pose-model).")
@click.option("--no-tiles", is_flag=True, help="Top-down stage: detect on the whole image only (faster, misses small "
              "people).")
@click.option("--refine", is_flag=True, help="Bottom-up stage: a second MoveNet call on a crop about each person "
              "found, at most 8 (slower; docs/2d-stage.md).")
@click.option("--preview", is_flag=True, help="Also write preview.jpg: meshes over the photo + bird's-eye view "
              "(--poses: over the photo each entry names, when it is beside the poses file).")
@click.option("--rig", is_flag=True, help="Also fit Anny's skeleton to each person and write rig.glb (skinned, posed, "
              "with the camera; opens in Blender) and person_XX.bvh, and the body-model parameters in result.json "
              "(docs/rig.md); a video: per track an animated track_XX_rig.glb and track_XX.bvh (docs/video.md).")
@click.option("--threads", type=click.IntRange(0, MAX_THREADS), default=0, help="CPU threads for the models "
              "(0: the machine's cores, at most 4; never more than the cores; --engine ray: per actor).")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local: this machine (--processes); ray: a Ray cluster (pip install 'mugcli[ray]', "
              "docs/cluster.md).")
@click.option("--processes", type=click.IntRange(0, 64), default=1, show_default=True,
              help="Local engine, photos: worker processes, each with its own models and --threads threads (default "
              "1 each); 1: all in this process (measured fastest on 2 cores); 0: one per core (at most 4) for folders "
              "of at least 50 images per process; never more than the cores. The files are the same either way.")
@click.option("--address", default=None, help="Ray: the cluster to join (auto, ray://host:10001); default a local one.")
@click.option("--workers", type=click.IntRange(1, 100_000), default=None,
              help="Ray: actors running the models (default: sized from the cluster's CPUs).")
@click.option("--batch-size", type=click.IntRange(1, 4096), default=8, show_default=True,
              help="Ray: images per batch handed to an actor.")
@click.option("--video", "as_video", is_flag=True, help="The folder of frames (sorted by name) or the poses file is "
              "one video: people tracked through it (a clip file is one without it; docs/video.md).")
@click.option("--fps", type=float, default=None, callback=_in_range(0.1, 1000, "frames per second"),
              help="Video: frames per second (default: the clip's own, a poses file's \"fps\", else 30).")
@click.option("--no-smooth", is_flag=True, help="Video: keep each frame's reconstruction as it is (no filtering over "
              "time, no single body size per track).")
def infer(inputs, poses, coco_images, layout, exact_2d, out, fmt, axes, focal, fov, intrinsics, epsilon, inter,
          align_steps, model, overwrite, recursive, save_poses, detector_model, detector_kind, pose_model, min_score,
          max_people, stage, no_tiles, refine, preview, rig, threads, engine, processes, address, workers, batch_size,
          as_video, fps, no_smooth):
    """Reconstruct everyone in photos (INPUTS: images, folders, a text file of paths or a glob with --engine ray)
    or in a poses JSON (--poses)."""
    terminal.quick_exit_on_interrupt()  # until the models are loaded Ctrl-C exits 130 at once (nothing written yet)
    from . import app
    from .poses import open_poses

    if bool(inputs) == bool(poses):
        raise click.UsageError("give images/folders or --poses FILE (one of them)")
    if poses and engine == "ray":
        raise click.UsageError("--engine ray reads images; run --poses files with the local engine")
    _refuse_ignored_options(click.get_current_context(), bool(poses), engine)
    stage_opts = dict(detector_model=detector_model, pose_model=pose_model, min_score=min_score,
                      max_people=max_people, tiles=not no_tiles, stage=stage, refine=refine)
    if detector_kind is not None:
        stage_opts["detector_kind"] = detector_kind
    job = app.InferJob(out=out, fmt=fmt, axes=axes, focal=focal, fov=fov, intrinsics=_read_intrinsics(intrinsics),
                       epsilon=epsilon, inter=inter, align=align_steps, model=model, overwrite=overwrite,
                       threads=threads or None,
                       preview=preview, photos=Path(poses).parent if poses else None, stage=stage_opts, rig=rig,
                       exact_2d=exact_2d)
    bad: list = []
    entries = open_poses(poses, coco_images, bad.append, layout=layout) if poses else None  # before models load
    rejected = [(str(poses), str(exc)) for exc in bad]  # the poses file's entries that could not be read
    from . import video

    meta = video.poses_meta(poses, as_video) if poses else {}
    if as_video or meta.get("video") or (len(inputs) == 1 and video.is_video_file(inputs[0])):
        _infer_video(job, inputs, poses, meta, entries, bad, fps, not no_smooth, engine)
    printed = [0]

    def on_record(rec, bar=None):
        if bar is not None:
            bar.update(1)
        if rec.status == "failed":
            printed[0] += 1
            if printed[0] <= MAX_ERROR_LINES:
                from .images import STDERR_LOCK

                with STDERR_LOCK:  # not while a decoder's stderr is captured in the reader thread
                    (bar.write if bar is not None else click.echo)(f"error: {rec.error}", file=sys.stderr)

    if engine == "ray":
        terminal.interrupts_raise()  # the Ray engine keeps what is finished and shuts its Ray down itself
        from . import distributed

        report = distributed.run(job, list(inputs), address=address, workers=workers, batch_size=batch_size,
                                 recursive=recursive, on_record=on_record)
    else:
        warned: list = []

        def make_worker():  # the models of this process: Ctrl-C while they load exits 130 at once
            terminal.quick_exit_on_interrupt()
            made = app.Worker(job, images=not poses)
            terminal.interrupts_raise()
            _warn_untrained(model, made.recon.net.trained, warned)
            return made

        worker = make_worker() if poses else make_worker
        if not poses and processes != 1 and Path(model).resolve() != Path(DEFAULT_MODEL).resolve():
            from .runtime import MugSession  # the models may load in worker processes only: ask the file itself

            _warn_untrained(model, MugSession(model, threads=1).trained, warned)
        terminal.interrupts_raise()
        from tqdm import tqdm

        total = len(entries) if poses else None
        with tqdm(total=total, unit="image", leave=False, disable=None, file=sys.stderr) as bar:
            if poses:
                from .engine import run_poses

                report = run_poses(job, worker, entries, lambda r: on_record(r, bar), rejected)
            else:
                from .engine import run_images

                report = run_images(job, worker, list(inputs), recursive, save_poses, lambda r: on_record(r, bar),
                                    processes)
    if printed[0] > MAX_ERROR_LINES:
        _fail(f"{printed[0] - MAX_ERROR_LINES} more failures not shown; all are listed in {out / 'failures.jsonl'}")
    if report.stopped:
        _fail(report.stopped)
    click.echo(report.summary() + _axes_note(fmt, axes, report.done), err=True)
    if report.interrupted:
        _fail("interrupted; finished results are kept, run the same command again to resume")
        sys.exit(130)
    code = 1 if report.failures or report.stopped else 0
    if engine == "ray":
        sys.exit(code)
    _finish(code)


def _warn_untrained(model: Path, trained: bool, warned: list) -> None:
    """The warning for an untrained --model (initial weights), once a run (warned: whether it was given)."""
    if not trained and not warned:
        warned.append(True)
        click.echo(f"warning: {model} is an UNTRAINED network (initial weights): its meshes are not results; "
                   "train one with `mug train` and export it with `mug export`", err=True)


def _infer_video(job, inputs, poses, meta, entries, bad, fps, smooth, engine) -> None:
    """`mug infer` on a video (mugcli/video.py): one clip, folder of frames or poses file; exits."""
    from dataclasses import replace

    from click.core import ParameterSource

    from . import app, video

    if engine == "ray" or len(inputs) > 1:
        raise click.UsageError("a video is one clip, folder of frames or poses file, run with the local engine")
    video.start_imports()
    if click.get_current_context().get_parameter_source("fmt") == ParameterSource.DEFAULT:
        job = replace(job, fmt="none")  # per frame only result.json unless a format is named: the animations hold it
    if poses:
        source = video.poses_source(poses, entries, fps, meta)
    elif Path(inputs[0]).is_dir():
        source = video.folder_source(inputs[0], fps)
    else:
        source = video.clip_source(inputs[0], fps)
    for exc in bad:
        _fail(str(exc))
    worker = app.Worker(replace(job, rig=False), images=source.needs_2d)  # rigs: per track (video_files)
    terminal.interrupts_raise()
    report = video.run_video(job, worker, source, smooth, lambda msg: _fail(msg))
    report.failures[:0] = [(str(poses), str(exc)) for exc in bad]
    if bad:
        app.write_failures(job.out, report)
    if report.stopped:
        _fail(report.stopped)
    click.echo(report.summary(), err=True)
    if report.interrupted:
        _fail("interrupted; finished results are kept, run the same command again to resume")
        sys.exit(130)
    _finish(1 if report.failures or report.stopped else 0)


from .cli_dev import evaluate, export, train  # noqa: E402  (the developer commands: mugcli/cli_dev.py)

main.add_command(export)
main.add_command(train)
main.add_command(evaluate, name="eval")


def entry() -> None:
    """The `mug` command (pyproject's console script, and `python -m mugcli.cli`): `main` with QUICK_EXIT."""
    global QUICK_EXIT
    QUICK_EXIT = True
    main()


if __name__ == "__main__":
    entry()
