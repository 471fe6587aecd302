"""`mug export`: a training checkpoint -> the ONNX network `mug infer` runs, plus its weights for `mug train --init`.

    mug export runs/main/ckpt.pt                       # -> mugcli/models/mug.onnx and checkpoints/mug.pt
    mug export runs/main/ckpt.pt --out net/my.onnx     # -> net/my.onnx and net/my.pt

The weights never go into the installed package: beside an ONNX file there, they go to checkpoints/ of the
current folder instead (the repository keeps its training weights in checkpoints/mug.pt).
"""
from __future__ import annotations

import io
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from ..errors import MugError
from ..joints import JOINT_NAMES
from ..models import MODELS_DIR
from ..outputs import write_atomic
from . import require_torch


def default_weights_path(out: Path) -> Path:
    """Where the weights of an ONNX file exported to `out` go: <out>.pt, or checkpoints/<out stem>.pt when `out`
    lies in the package's models folder (mugcli/models/mug.onnx -> checkpoints/mug.pt)."""
    out = Path(out)
    if out.resolve().is_relative_to(MODELS_DIR):
        return Path("checkpoints") / f"{out.stem}.pt"
    return out.with_suffix(".pt")


def export_checkpoint(checkpoint: Path, out: Path, assets: Path | None = None, *, weights_out: Path | None = None,
                      mirror: bool = True, drop_pose_gcn: bool = True) -> Path:
    """A training checkpoint -> the ONNX network with its metadata at `out`, plus its weights (no optimizer) at
    `weights_out` (default_weights_path(out) if None) for `mug train --init` elsewhere. mirror: the lifter's pose
    averaged with that of the mirrored 2D pose (model.py); drop_pose_gcn: without the GCN pose branches when their
    heads are zero (the same outputs, ~20x faster on a CPU). Returns the weights' path."""
    require_torch("exporting")
    from ..body import DEFAULT_ASSETS, load_body_assets
    from ..models import file_sha256
    from . import surgery
    from .checkpoint import load_model, write_torch

    assets = assets or DEFAULT_ASSETS
    weights_out = default_weights_path(out) if weights_out is None else Path(weights_out)
    paths = [Path(p).resolve() for p in (checkpoint, out, weights_out)]
    if len(set(paths)) < 3:  # e.g. `mug export run/ckpt.pt --out run/ckpt.onnx`: the weights would replace ckpt.pt
        raise MugError(f"{checkpoint}, {out}, {weights_out}: the checkpoint, the ONNX file and the weights must be "
                       "three files; pass another --out or --weights-out")
    model, ck = load_model(Path(checkpoint), load_body_assets(assets))
    if mirror and model.person is not None:
        model.cfg = replace(model.cfg, mirror_average=True)
    if drop_pose_gcn and model.person is not None and model.cfg.pose_gcn and surgery.pose_heads_zero(model):
        surgery.drop_pose_gcn(model)
    # mug.step: all optimizer steps the weights had (the run's own, its --init's and its pretraining stages'), so a run
    # from --init that only trains stages is not reported as step 0.
    steps = ck["step"] + ck.get("base_steps", 0)
    export_onnx(model, out, trained=steps > 0, step=steps, assets_sha256=file_sha256(assets), half_weights=True)
    # The same weights without optimizer state: `mug train --init` resumes from them on a fresh machine. Parameters
    # in float16 (half the size in git; load_state_dict casts them back), the constant graph operators (buffers) exact.
    buffers = {n for n, _ in model.named_buffers()}
    weights = {k: v for k, v in ck.items() if k != "optimizer"}
    weights["model_config"] = asdict(model.cfg)
    weights["model"] = {k: v.half() if v.is_floating_point() and k not in buffers else v
                        for k, v in model.state_dict().items()}
    write_torch(weights_out, weights)
    return weights_out


def half_initializers(m, min_size: int = 4096) -> None:
    """Store the onnx model m's float32 initializers of at least min_size values as float16, each behind a Cast
    to float32 (onnxruntime folds the Casts when it loads the file): half the file, the same float32 graph."""
    import onnx
    from onnx import numpy_helper

    graph = m.graph
    keep, casts = [], []
    for init in graph.initializer:
        if init.data_type != onnx.TensorProto.FLOAT or int(np.prod(init.dims)) < min_size:
            keep.append(init)
            continue
        half = numpy_helper.from_array(numpy_helper.to_array(init).astype(np.float16), init.name + "_fp16")
        keep.append(half)
        casts.append(onnx.helper.make_node("Cast", [half.name], [init.name], to=onnx.TensorProto.FLOAT,
                                           name=init.name + "_cast"))
    del graph.initializer[:]
    graph.initializer.extend(keep)
    nodes = casts + list(graph.node)
    del graph.node[:]
    graph.node.extend(nodes)


def export_onnx(model, path, *, trained: bool, step: int, assets_sha256: str,
                half_weights: bool = False) -> None:
    """Write the network as ONNX with a variable number of people, and its metadata (a network with the scene depth
    module also takes scene_id (P,) int64: which image of a batch each person is in, so that one call serves
    several images: runtime.MugSession.run_many):
    joint order, feature size, coarse vertex count, whether it is trained, step, body-assets hash.
    half_weights: large weight matrices stored as float16 (half_initializers). model: a model.MugNet; written
    whole or not at all (write_atomic)."""
    import onnx
    import torch

    model = model.eval()
    model.use_sparse_mesh(False)
    cfg = model.cfg
    p = 2
    args = (torch.zeros(p, cfg.num_joints, cfg.feature_dim), torch.zeros(p, cfg.num_coarse, cfg.feature_dim),
            torch.zeros(p * cfg.num_joints, p * cfg.num_joints))
    names = ["joint_features", "mesh_features", "joint_laplacian"]
    axes = {"joint_features": {0: "people"}, "mesh_features": {0: "people"},
            "joint_laplacian": {0: "nodes", 1: "nodes"}, "depth_measure": {0: "people"}, "joints": {0: "people"},
            "vertices": {0: "people"}}
    if model.scene is not None and cfg.scene_mode == "scene":  # people attend to the others of their own image only
        args += (torch.tensor([0, 1], dtype=torch.int64),)
        names.append("scene_id")
        axes["scene_id"] = {0: "people"}
    buf = io.BytesIO()
    torch.onnx.export(model, args, buf, input_names=names, output_names=["depth_measure", "joints", "vertices"],
                      opset_version=17, dynamo=False, dynamic_axes=axes)
    m = onnx.load_from_string(buf.getvalue())
    if half_weights:
        half_initializers(m)
    meta = {"mug.joint_names": ",".join(JOINT_NAMES), "mug.feature_dim": str(cfg.feature_dim),
            "mug.num_coarse": str(cfg.num_coarse), "mug.trained": "1" if trained else "0", "mug.step": str(step),
            "mug.body_assets_sha256": assets_sha256, "mug.whole_pose": cfg.whole_pose, "mug.config": str(asdict(cfg))}
    for k, v in meta.items():
        entry = m.metadata_props.add()
        entry.key, entry.value = k, v
    write_atomic(path, m.SerializeToString())
