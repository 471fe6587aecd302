"""The files of a video run (video.py): each frame's result.json with track IDs (and meshes of --format), tracks.json,
one animation per track (anim.py) and preview.mp4. Written once the whole clip is tracked and smoothed; tracks.json
last, so that its presence means the clip is done. Axes as export.py's (result.json: camera axes unless --axes;
animations: glTF's own unless --axes)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import export, outputs
from .anim import ANIMATION_WRITERS, TrackAnimation
from .errors import MugError
from .motion import FILTERS


def _frame_files(job, worker, res, ids: list[int], index: int, fps: float, smooth: bool) -> dict[str, bytes]:
    """One frame's result.json (each person with its "track") and its mesh files in job.fmt."""
    mesh_axes = job.axes or export.FORMAT_AXES.get(job.fmt, "opencv")
    t = export.AXES[mesh_axes]
    files = export.mesh_files(job.fmt, [p.vertices @ t.T for p in res.people], worker.recon.assets.faces,
                              [p.joints @ t.T for p in res.people], [t @ p.root for p in res.people])
    mesh_names = [n for n in files if n.startswith("person_")] or None
    if job.fmt == "npz" and res.people:
        mesh_names = [f"people.npz#{i}" for i in range(len(res.people))]
    doc = export.result_to_json(res, mesh_names, job.axes or "opencv", mesh_axes)
    for person, tid in zip(doc["people"], ids):
        person["track"] = int(tid)
    doc["video"] = {"frame": index, "time_s": round(index / fps, 6), "smoothed": smooth}
    files["result.json"] = export.json_bytes(doc)
    return files


def write_all(job, worker, source, frames, motions, names, smooth, rep) -> None:
    """Every file of the run: frames [(frame, SceneResult, track IDs)] and motions from motion.Clip.finish; names:
    frame -> its name; rep: the video.VideoReport (failures added)."""
    from .app import OutputError

    out = Path(job.out)
    folders = outputs.assign_folders([names[f] for f, _, _ in frames])
    for f, res, ids in frames:
        parts = folders[names[f]]
        if isinstance(parts, MugError):
            rep.failures.append((names[f], str(parts)))
            continue
        try:
            outputs.write_result_folder(out, ("frames", *parts), _frame_files(job, worker, res, ids, f, source.fps,
                                                                            smooth))
        except MugError as exc:
            if isinstance(exc, OutputError):
                raise
            rep.failures.append((names[f], str(exc)))
    axes = job.axes or "opengl"
    entries = []
    assets = worker.recon.assets
    heights = _heights(motions, assets)
    camera = frames[0][1].camera if frames else None
    for m in motions:
        name = f"track_{m.id:02d}"
        anim = TrackAnimation(name, m.frames / source.fps, m.root, m.coarse, assets.coarse_faces)
        outputs.write_atomic(out / f"{name}.glb", ANIMATION_WRITERS["mesh"](anim, axes))
        entries.append({"id": m.id, "first_frame": int(m.frames[0]), "last_frame": int(m.frames[-1]),
                        "seen": len(m.frames), "frames": m.frames.tolist(), "height_m": round(heights[m.id], 3),
                        "animation": f"{name}.glb"})
        if job.rig:
            entries[-1].update(_write_rig(out, name, m, assets, source.fps, camera))
    w, h = (frames[0][1].camera.width, frames[0][1].camera.height) if frames else (0, 0)
    doc = {"fps": source.fps, "fps_source": source.fps_source, "frames": rep.frames, "width": w, "height": h,
           "smoothed": smooth, "filters": {k: vars(v) for k, v in FILTERS.items()} if smooth else None,
           "animation_axes": axes, "units": "m", "frame_names": [names[f] for f, _, _ in frames], "tracks": entries}
    if job.preview:
        _write_preview(out, source, frames, assets)
    outputs.write_atomic(out / "tracks.json", export.json_bytes(doc))  # last: its presence means the clip is done


class _TrackMeshes:
    """A track's camera-space full meshes (T, V, 3), made one frame at a time (rig_fit.fit_track reads them so)."""

    def __init__(self, m, assets):
        self.m, self.assets = m, assets

    def __len__(self) -> int:
        return len(self.m.frames)

    def __getitem__(self, t: int) -> np.ndarray:
        return self.assets.upsample(self.m.coarse[t]) + self.m.root[t].astype(np.float32)


def _write_rig(out: Path, name: str, m, assets, fps: float, camera) -> dict:
    """--rig: the track's skinned, animated GLB (NAME_rig.glb, the camera of the first frame beside it) and its BVH
    (NAME.bvh), one keyframe per frame from its first to its last: Anny fitted to each seen frame with one shape
    (rig_fit.fit_track); a frame the tracker did not see holds the pose of the last one seen. Returns tracks.json's
    entries for them."""
    from .rig import Track, load_rig_assets
    from .rig_export import bvh_text, marker_offsets, write_rigged_glb
    from .rig_fit import fit_track

    rig = load_rig_assets()
    joints = np.einsum("jc,tcd->tjd", assets.regressor_coarse, m.coarse) + m.root[:, None]
    fitted = fit_track(rig, assets, _TrackMeshes(m, assets), joints, name)
    span = np.arange(int(m.frames[0]), int(m.frames[-1]) + 1)
    held = np.searchsorted(m.frames, span, side="right") - 1  # each frame of the span -> the last seen frame
    track = Track(name, fitted.rotations[held], fitted.translations[held], fitted.shape, fitted.errors[held])
    glb = write_rigged_glb(rig, assets.faces, [track], camera, fps=fps if len(span) > 1 else None)
    outputs.write_atomic(out / f"{name}_rig.glb", glb)
    bvh = bvh_text(rig, track, 1.0 / fps, marker_offsets(rig, assets, track, joints[0]))
    outputs.write_atomic(out / f"{name}.bvh", bvh.encode())
    err = fitted.errors
    return {"rig": f"{name}_rig.glb", "bvh": f"{name}.bvh", "rig_frames": len(span),
            "rig_fit_mm": {"vertex_median": round(float(np.median(err[:, 0])), 2),
                           "joint_median": round(float(np.median(err[:, 1])), 2)}}


def _heights(motions, assets) -> dict[int, float]:
    """Each track's body height, m: the median over its frames of the coarse mesh's extent along its own up axis
    (head to feet, whatever the pose's orientation: the largest principal extent)."""
    out = {}
    for m in motions:
        step = max(1, len(m.coarse) // 50)
        ext = [float(np.ptp(c @ np.linalg.svd(c - c.mean(0), full_matrices=False)[2][0])) for c in m.coarse[::step]]
        out[m.id] = float(np.median(ext))
    return out


def _write_preview(out: Path, source, frames, assets) -> None:
    """preview.mp4: each frame's tracked coarse meshes over the frame (grey without pixels), colour and label by
    track (render.draw_meshes colours by list position: holes are filled with a mesh behind the camera)."""
    import cv2

    from .camera import project_points
    from .render import COLOURS, draw_meshes

    if not frames:
        return
    by_index = {f: (res, ids) for f, res, ids in frames}
    cam0 = frames[0][1].camera
    tmp = out / f"{outputs.TMP_PREFIX}preview.mp4"
    vw = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), source.fps, (cam0.width, cam0.height))
    hidden = np.zeros((assets.num_coarse, 3), np.float32)
    ci = assets.coarse_index
    try:
        for i, img in source.pixels():
            if i not in by_index:
                continue
            res, ids = by_index[i]
            if img is not None and img.shape[:2] != (cam0.height, cam0.width) and img.shape[:2] == _reduced(cam0, img):
                img = cv2.resize(img, (cam0.width, cam0.height), interpolation=cv2.INTER_LINEAR)  # a large frame
            if img is None or img.shape[:2] != (cam0.height, cam0.width):
                img = np.full((cam0.height, cam0.width, 3), 90, np.uint8)
            slots: list = []
            coarse = [p.vertices if len(p.vertices) == assets.num_coarse else p.vertices[ci] for p in res.people]
            for c, tid in zip(coarse, ids):
                k = tid % len(COLOURS)
                while k < len(slots) and slots[k] is not None:
                    k += len(COLOURS)
                slots += [None] * (k + 1 - len(slots))
                slots[k] = c
            pic = draw_meshes(img, [hidden if s is None else s for s in slots], assets.coarse_faces, res.camera)
            for c, tid in zip(coarse, ids):
                top = c[np.argmin(c[:, 1])]
                if top[2] > 0.05:
                    x, y = project_points(top, res.camera)
                    cv2.putText(pic, str(tid), (int(x) - 6, int(y) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.8,
                                COLOURS[tid % len(COLOURS)], 2, cv2.LINE_AA)
            vw.write(pic)
    finally:
        vw.release()
    if tmp.is_file():
        os.replace(tmp, out / "preview.mp4")


def _reduced(cam, img: np.ndarray) -> tuple[int, int]:
    """The (H, W) images.read_photo decodes a frame of the camera's size to, at the reduction img's width shows."""
    f = max(1, round(cam.width / img.shape[1]))
    return -(-cam.height // f), -(-cam.width // f)
