"""onnxruntime sessions: created in one place, plus MugSession, the MUG network at run time (the torch network
that is trained and exported is model.MugNet)."""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MugError
from .graph.features import CENTRE_CHANNEL, FEATURE_DIM, SceneGraph
from .joints import JOINT_NAMES, NUM_JOINTS
from .models import MUG_ONNX, file_sha256, verified

log = logging.getLogger(__name__)

MAX_THREADS = 256
"""More onnxruntime threads than this are refused (a thread pool of a million threads exhausts memory)."""


def _default_threads() -> int:
    try:
        env = int(os.environ.get("MUG_THREADS", "0"))
    except ValueError:
        env = 0
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return min(env, MAX_THREADS) if env > 0 else min(4, cores)


DEFAULT_THREADS = _default_threads()
"""MUG_THREADS when set, else the usable cores, at most 4 (more gain little for these small models)."""


def check_threads(threads: int) -> int:
    if isinstance(threads, bool) or not isinstance(threads, int) or not 1 <= threads <= MAX_THREADS:
        raise MugError(f"threads = {threads!r}: give 1 to {MAX_THREADS} (0 or none picks the machine's cores)")
    return threads


def create_session(path: str | Path, threads: int = DEFAULT_THREADS, rebuild_hint: str = ""):
    """An onnxruntime CPU session for the model at `path`.

    Spinning is off: several sessions share the few cores of a laptop, and idle spinning threads
    steal CPU from the session that is working (measured ~30 % on 2 cores, docs/architecture.md).
    """
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise MugError(f"{path}: model file not found; {rebuild_hint or 'reinstall mugcli or pass the right path'}")
    verified(path)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = check_threads(threads)
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped errors on a corrupt file
        raise MugError(f"{path}: cannot load ONNX model ({str(exc).splitlines()[0][:120]}); "
                       f"{rebuild_hint or 'reinstall mugcli'}") from exc

DEFAULT_MODEL = MUG_ONNX
MODEL_HINT = "export one with `mug export CHECKPOINT` or pass --model"


@dataclass(frozen=True)
class NetOutput:
    """What the network predicts for N people.
    depth_measure: (N,) float32 D~ (camera.py); joints: (N, J, 3) float32 m, root-relative, camera axes;
    vertices: (N, Vc, 3) float32 m, root-relative coarse mesh, camera axes."""

    depth_measure: np.ndarray
    joints: np.ndarray
    vertices: np.ndarray


class MugSession:
    """The MUG network under onnxruntime: SceneGraph -> NetOutput.

    The ONNX file carries its joint order, feature size, coarse vertex count, whether it is trained and
    the sha256 of the body assets it was trained with; all are checked here at load.
    """

    def __init__(self, path: str | Path = DEFAULT_MODEL, assets_path: str | Path | None = None,
                 threads: int = DEFAULT_THREADS):
        self.path = Path(path)
        self.session = create_session(self.path, threads, MODEL_HINT)
        meta = self.session.get_modelmeta().custom_metadata_map
        names = tuple(meta.get("mug.joint_names", "").split(","))
        self.feature_dim = int(meta.get("mug.feature_dim", -1))
        # networks from before feature (i) read the first CENTRE_CHANNEL features (graph/features.py): (i) is the last
        if names != JOINT_NAMES or self.feature_dim not in (FEATURE_DIM, CENTRE_CHANNEL):
            raise MugError(f"{self.path}: not a MUG network for this mugcli (joint order or feature size differ); "
                           f"{MODEL_HINT}")
        self.inputs = [i.name for i in self.session.get_inputs()]
        self.trained = meta.get("mug.trained") == "1"
        self.step = int(meta.get("mug.step", 0))
        self.num_coarse = int(meta["mug.num_coarse"])
        self.assets_sha256 = meta.get("mug.body_assets_sha256", "")
        self.whole_pose = meta.get("mug.whole_pose", "frame")  # networks without the key used the paper's form
        # whether the network reads feature (i), the joint kind (joints.CENTRE_LAYOUTS); older ones read surface only
        self.reads_joint_kind = "ray_border_centre" in meta.get("mug.config", "")
        self.reads_mesh = "mesh_features" in self.inputs  # the GCN pose branches' input (features.build_scene_graph)
        if assets_path is not None and self.assets_sha256 and file_sha256(assets_path) != self.assets_sha256:
            raise MugError(f"{self.path}: trained with other body assets than {assets_path}; "
                           "use the matching mugcli/models/body_assets.npz")

    def __call__(self, graph: SceneGraph) -> NetOutput:
        n = graph.num_people
        if n == 0:
            return NetOutput(np.zeros(0, np.float32), np.zeros((0, NUM_JOINTS, 3), np.float32),
                             np.zeros((0, self.num_coarse, 3), np.float32))
        d = self.feature_dim

        def cut(f):  # a network from before feature (i) reads the channels before it
            return f if d == f.shape[-1] else np.ascontiguousarray(f[..., :d])

        feed = {"joint_features": cut(graph.joint_features), "mesh_features": cut(graph.mesh_features),
                "joint_laplacian": graph.joint_laplacian}
        # a network without the GCN pose branches (model.py pose_gcn) has no mesh_features input
        depth, joints, verts = self.session.run(None, {k: feed[k] for k in self.inputs})
        if not (np.isfinite(depth).all() and np.isfinite(joints).all() and np.isfinite(verts).all()):
            raise MugError(f"{self.path}: the network computed NaN or infinity for this input; if it is your own "
                           "--model, check it (the shipped one never does)")
        return NetOutput(depth.astype(np.float32), joints.astype(np.float32), verts.astype(np.float32))
