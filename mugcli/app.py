"""Batch jobs behind `mug infer` and `mug export`: inputs in, per-image result folders out.

A job goes on past a bad input and reports it; an image whose result.json exists is skipped unless
overwrite is set, so an interrupted folder run resumes where it stopped.
"""
from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from . import export
from .camera import make_camera
from .errors import MugError
from .pipeline import Reconstructor, output_dir_for, write_result
from .poses import ImagePoses, poses_to_json
from .runtime import DEFAULT_THREADS

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class InferJob:
    out: Path
    fmt: str = "obj"
    focal: float | None = None
    intrinsics: dict | None = None  # applies to images without their own intrinsics
    epsilon: float = 200.0
    inter: str = "full"
    axes: str = "opencv"
    model: Path | None = None
    assets: Path | None = None
    overwrite: bool = False
    threads: int | None = None
    progress: bool = True
    preview: bool = False  # also write preview.jpg (meshes over the photo + bird's-eye view)


@dataclass
class Report:
    done: int = 0
    skipped: int = 0
    people: int = 0
    failures: list = field(default_factory=list)
    seconds: float = 0.0

    def summary(self) -> str:
        s = f"{self.done} images done ({self.people} people), {self.skipped} skipped (already done)"
        if self.failures:
            s += f", {len(self.failures)} failed"
        return s + f" in {self.seconds:.1f} s"


def make_reconstructor(job: InferJob) -> Reconstructor:
    kw = {"epsilon_px": job.epsilon, "inter": job.inter, "threads": job.threads or DEFAULT_THREADS}
    if job.model is not None:
        kw["model"] = job.model
    if job.assets is not None:
        kw["assets"] = job.assets
    return Reconstructor(**kw)


def _progress(items, job: InferJob, unit: str):
    if not job.progress or len(items) < 2:
        return items
    from tqdm import tqdm

    return tqdm(items, unit=unit, leave=False)


def _done_already(job: InferJob, name: str) -> bool:
    return not job.overwrite and (output_dir_for(job.out, name) / "result.json").is_file()


def _reconstruct_one(job: InferJob, recon: Reconstructor, entry: ImagePoses, report: Report, image=None) -> None:
    from .pipeline import preview_jpeg

    camera = make_camera(entry.width, entry.height, job.focal, entry.intrinsics or job.intrinsics, entry.exif_focal_px)
    result = recon.reconstruct(entry.name, entry.keypoints, camera)
    extra = {"preview.jpg": preview_jpeg(result, recon.assets.faces, image)} if job.preview else None
    write_result(job.out, result, recon.assets.faces, job.fmt, job.axes, extra)
    report.done += 1
    report.people += len(result.people)


def run_poses(job: InferJob, recon: Reconstructor, entries: list[ImagePoses], source: str = "the poses file") -> Report:
    """Every image of a poses file (read with poses.load_poses) -> its result folder."""
    t0 = time.time()
    report = Report()
    seen: set = set()
    for entry in _progress(entries, job, "image"):
        key = output_dir_for(job.out, entry.name)
        if key in seen:
            report.failures.append(f"{entry.name}: appears twice in {source}; give each image a distinct name")
            continue
        seen.add(key)
        if _done_already(job, entry.name):
            report.skipped += 1
            continue
        try:
            _reconstruct_one(job, recon, entry, report)
        except MugError as exc:
            report.failures.append(str(exc))
    report.seconds = time.time() - t0
    return report


def collect_images(inputs: list[Path], recursive: bool) -> list[tuple[Path, str]]:
    """(path, name) of every image to process; a folder's images are named by their path inside it."""
    from .images import list_images

    out = []
    for p in inputs:
        if p.is_dir():
            out += [(f, f.relative_to(p).as_posix()) for f in list_images(p, recursive)]
        elif p.exists():
            out.append((p, p.name))
        else:
            raise MugError(f"{p}: no such file or folder")
    return out


def run_images(job: InferJob, recon: Reconstructor, inputs: list[Path], recursive: bool = False,
               save_poses: Path | None = None, front=None) -> Report:
    """Photos -> 2D people (images.ImageTo2D) -> result folders; `front` defaults to the bundled bottom-up stage."""
    from .images import exif_focal_px, read_image

    t0 = time.time()
    report = Report()
    items = collect_images(list(inputs), recursive)
    if front is None:
        from .images import ImageTo2D

        front = ImageTo2D(threads=job.threads or DEFAULT_THREADS)
    saved: list[ImagePoses] = []
    for path, name in _progress(items, job, "image"):
        if _done_already(job, name) and save_poses is None:
            report.skipped += 1
            continue
        try:
            image = read_image(path)
            kp = front(image)
            h, w = image.shape[:2]
            entry = ImagePoses(name, w, h, kp, None, exif_focal_px(path, w, h))
            saved.append(entry)
            if _done_already(job, name):
                report.skipped += 1
                continue
            _reconstruct_one(job, recon, entry, report, image)
        except MugError as exc:
            report.failures.append(str(exc))
    if save_poses is not None:
        export.write_atomic(save_poses, export.json_bytes(poses_to_json(saved)))
    report.seconds = time.time() - t0
    return report


def export_checkpoint(checkpoint: Path, out: Path, assets: Path | None = None, *, mirror: bool = True,
                      drop_pose_gcn: bool = True) -> None:
    """A training checkpoint -> the ONNX network with its metadata, plus its weights (no optimizer) as
    <out>.pt for resuming elsewhere (needs the train extra). mirror: the lifter's pose averaged with that of
    the mirrored 2D pose (model.py); drop_pose_gcn: without the GCN pose branches when their heads are zero
    (the same outputs, ~20x faster on a CPU)."""
    try:
        from .model import export_onnx
        from .train.loop import load_model
    except ImportError as exc:
        raise MugError("exporting needs torch: pip install torch==2.13.0 && pip install mugcli[train]") from exc
    import torch

    from .body import DEFAULT_ASSETS, load_body_assets
    from .runtime import file_sha256

    assets = assets or DEFAULT_ASSETS
    model, ck = load_model(Path(checkpoint), load_body_assets(assets))
    if mirror and model.person is not None:
        model.cfg = replace(model.cfg, mirror_average=True)
    if drop_pose_gcn and model.person is not None and model.cfg.pose_gcn and model.pose_heads_zero():
        model.drop_pose_gcn()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    # mug.step: all optimizer steps the weights had (the run's own, its --init's and its pretraining stages'), so a run
    # from --init that only trains stages is not reported as step 0.
    steps = ck["step"] + ck.get("base_steps", 0)
    export_onnx(model, out, trained=steps > 0, step=steps, assets_sha256=file_sha256(assets), half_weights=True)
    # Beside the ONNX file, the same weights without optimizer state: `mug train --init` resumes from it
    # on a fresh machine. Parameters in float16 (half the size in git; load_state_dict casts them back),
    # the constant graph operators (buffers) exact.
    buffers = {n for n, _ in model.named_buffers()}
    weights = {k: v for k, v in ck.items() if k != "optimizer"}
    weights["model_config"] = asdict(model.cfg)
    weights["model"] = {k: v.half() if v.is_floating_point() and k not in buffers else v
                        for k, v in model.state_dict().items()}
    tmp = Path(out).with_suffix(".pt.tmp")
    torch.save(weights, tmp)
    tmp.replace(Path(out).with_suffix(".pt"))
