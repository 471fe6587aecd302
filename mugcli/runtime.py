"""onnxruntime sessions: created in one place, plus MugSession, the MUG network at run time (the torch network
that is trained and exported is model.MugNet)."""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MugError
from .graph.features import CENTRE_CHANNEL, EXACT_CHANNEL, FEATURE_DIM, SceneGraph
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


CACHE_ENV = "MUG_CACHE_DIR"
"""Where the optimised copies of the shipped models are kept (optimised_cache_dir); "off" (or empty) keeps none."""


def optimised_cache_dir() -> Path | None:
    """The folder of onnxruntime's optimised copies of the shipped models for this onnxruntime and CPU: MUG_CACHE_DIR,
    else $XDG_CACHE_HOME/mugcli, else ~/.cache/mugcli; None when switched off. An optimised model may hold layouts
    for the CPU it was made on (onnxruntime's docs), so the folder is named after the onnxruntime version, the
    machine and a digest of the CPU's feature flags."""
    import hashlib
    import platform

    import onnxruntime as ort

    env = os.environ.get(CACHE_ENV)
    if env is not None and env.strip().lower() in ("", "off", "0", "none"):
        return None
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mugcli"
    flags = ""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            flags = next((line for line in f if line.startswith(("flags", "Features"))), "")
    except OSError:
        flags = platform.processor()
    cpu = hashlib.sha256(flags.encode()).hexdigest()[:12]
    return base / f"ort-{ort.__version__}-{platform.machine()}-{cpu}"


def _session(ort, path: Path, opts):
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def _cached_session(ort, path: Path, opts):
    """A shipped model's session from its optimised copy (made on the first load, then loaded with the graph
    optimisations off: ≈ 100 ms less for mug.onnx, 120 ms for MoveNet, benchmarks/bench_startup.py); None when
    there is no cache (off, unwritable); a copy that fails to load is made again. Making a copy removes the copies of
    the same model's other versions (named by their sha256) from the folder, so an upgrade leaves no stale 17-25 MB
    files behind (two installed versions sharing one cache each make theirs again, ≈ 100 ms, never fail)."""
    from .models import SHA256

    try:
        folder = optimised_cache_dir()
    except Exception:  # noqa: BLE001 - no home, no cpuinfo: no cache
        return None
    if folder is None:
        return None
    copy = folder / f"{SHA256[path.name][:16]}-{path.name}"
    if copy.is_file():
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        try:
            return _session(ort, copy, opts)
        except Exception:  # noqa: BLE001 - a damaged or foreign copy: drop it, load the shipped model
            log.info("%s: optimised copy cannot be loaded; made again", copy)
            opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            try:
                copy.unlink()
            except OSError:
                return None
    tmp = folder / f".{copy.name}.{os.getpid()}.tmp"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        opts.optimized_model_filepath = str(tmp)
        sess = _session(ort, path, opts)
        os.replace(tmp, copy)  # whole or not at all: a concurrent start reads either none or the whole copy
        for old in folder.glob(f"*-{path.name}"):
            if old != copy:
                old.unlink(missing_ok=True)
        return sess
    except Exception:  # noqa: BLE001 - a read-only home, a full disk: run without the cache
        log.info("%s: no optimised copy written in %s", path.name, folder)
        try:
            tmp.unlink()
        except OSError:
            pass
        return None


def create_session(path: str | Path, threads: int = DEFAULT_THREADS, rebuild_hint: str = ""):
    """An onnxruntime CPU session for the model at `path`; a shipped model's from its optimised copy
    (_cached_session) when the cache allows.

    Spinning is off: several sessions share the few cores of a laptop, and idle spinning threads
    steal CPU from the session that is working (measured ~30 % on 2 cores, docs/architecture.md).
    """
    import onnxruntime as ort

    from .models import is_shipped

    path = Path(path)
    if not path.is_file():
        raise MugError(f"{path}: model file not found; {rebuild_hint or 'reinstall mugcli or pass the right path'}")
    verified(path)

    def options():
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = check_threads(threads)
        opts.inter_op_num_threads = 1
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.log_severity_level = 3
        return opts

    try:
        if is_shipped(path):
            sess = _cached_session(ort, path.resolve(), options())
            if sess is not None:
                return sess
        return _session(ort, path, options())
    except Exception as exc:  # onnxruntime raises its own untyped errors on a corrupt file
        raise MugError(f"{path}: cannot load ONNX model ({str(exc).splitlines()[0][:120]}); "
                       f"{rebuild_hint or 'reinstall mugcli'}") from exc


ROW_SCALES_KEY = "mug.activation_scale"
"""Metadata of an int8 network whose products quantise their inputs per person ("row": train/export.py row_scales),
so that one call may serve several images (MugSession.batches); int8 networks without it quantise per call."""
DEFAULT_MODEL = MUG_ONNX
BATCH_PEOPLE = 32
"""People in one batched MUG call at most (MugSession.run_many): the joint Laplacian is dense, (19 P)^2, so past
this the call costs more per person, not less (benchmarks/bench_pipeline.py, MUG rows)."""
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
        # networks from before feature (i) or (j) read the first CENTRE_CHANNEL or EXACT_CHANNEL features
        # (graph/features.py): (i) and (j) are the last
        if names != JOINT_NAMES or self.feature_dim not in (FEATURE_DIM, EXACT_CHANNEL, CENTRE_CHANNEL):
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
        # whether it reads feature (j), the 2D is exact (ground truth); older ones read every 2D as a detector's
        self.reads_exact = "ray_border_centre_exact" in meta.get("mug.config", "")
        self.reads_mesh = "mesh_features" in self.inputs  # the GCN pose branches' input (features.build_scene_graph)
        self.weights = meta.get("mug.weights", "float16")  # train/config.py WEIGHT_FORMATS
        self.row_scales = meta.get(ROW_SCALES_KEY) == "row"
        if assets_path is not None and self.assets_sha256 and file_sha256(assets_path) != self.assets_sha256:
            raise MugError(f"{self.path}: trained with other body assets than {assets_path}; "
                           "use the matching mugcli/models/body_assets.npz")

    @property
    def batches(self) -> bool:
        """Whether one call can serve several images: the network takes scene_id (train/export.py) and its weights
        are not int8, or int8 with its activations quantised per person (ROW_SCALES_KEY). An int8 network from before
        quantises its activations with one scale for all the people of a call (onnxruntime's DynamicQuantizeLinear),
        so another image's people in the call would move this image's meshes (up to 6 mm, measured): its images run
        one call each, and an image's files never depend on the others."""
        return "scene_id" in self.inputs and (self.weights != "int8" or self.row_scales)

    def __call__(self, graph: SceneGraph) -> NetOutput:
        n = graph.num_people
        if n == 0:
            return NetOutput(np.zeros(0, np.float32), np.zeros((0, NUM_JOINTS, 3), np.float32),
                             np.zeros((0, self.num_coarse, 3), np.float32))
        return self._run(graph.joint_features, graph.mesh_features, graph.joint_laplacian, np.zeros(n, np.int64))

    def run_many(self, graphs: list[SceneGraph]) -> list[NetOutput]:
        """Several images' graphs -> their outputs, in as few calls as the network allows: the people of up to
        BATCH_PEOPLE at a time in one call, each image's joint graph a block of one block-diagonal Laplacian and its
        people attending to their own image's alone (scene_id), so each image's output is its own call's to float
        rounding. A network without scene_id runs them one by one."""
        if not self.batches or len(graphs) < 2:
            return [self(g) for g in graphs]
        out: list[NetOutput | None] = [None] * len(graphs)
        group: list[int] = []

        def flush():
            if len(group) == 1:
                out[group[0]] = self(graphs[group[0]])
            elif group:
                gs = [graphs[i] for i in group]
                counts = [g.num_people for g in gs]
                nodes = [len(g.joint_laplacian) for g in gs]
                lap = np.zeros((sum(nodes), sum(nodes)), np.float32)
                at = np.cumsum([0] + nodes)
                for g, a, b in zip(gs, at[:-1], at[1:]):
                    lap[a:b, a:b] = g.joint_laplacian
                res = self._run(np.concatenate([g.joint_features for g in gs]),
                                np.concatenate([g.mesh_features for g in gs]), lap,
                                np.repeat(np.arange(len(gs), dtype=np.int64), counts))
                cut = np.cumsum([0] + counts)
                for i, a, b in zip(group, cut[:-1], cut[1:]):
                    out[i] = NetOutput(res.depth_measure[a:b], res.joints[a:b], res.vertices[a:b])
            group.clear()

        people = 0
        for i, g in enumerate(graphs):
            if g.num_people == 0:
                out[i] = self(g)
                continue
            if group and people + g.num_people > BATCH_PEOPLE:
                flush()
                people = 0
            group.append(i)
            people += g.num_people
        flush()
        return out

    def _run(self, joint_features, mesh_features, joint_laplacian, scene_id) -> NetOutput:
        d = self.feature_dim

        def cut(f):  # a network from before feature (i) or (j) reads the channels before it
            return f if d == f.shape[-1] else np.ascontiguousarray(f[..., :d])

        feed = {"joint_features": cut(joint_features), "mesh_features": cut(mesh_features),
                "joint_laplacian": joint_laplacian, "scene_id": scene_id}
        # a network without the GCN pose branches (model.py pose_gcn) has no mesh_features input
        depth, joints, verts = self.session.run(None, {k: feed[k] for k in self.inputs})
        if not (np.isfinite(depth).all() and np.isfinite(joints).all() and np.isfinite(verts).all()):
            raise MugError(f"{self.path}: the network computed NaN or infinity for this input; if it is your own "
                           "--model, check it (the shipped one never does)")
        return NetOutput(depth.astype(np.float32), joints.astype(np.float32), verts.astype(np.float32))
