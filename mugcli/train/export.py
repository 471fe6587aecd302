"""`mug export`: a training checkpoint -> the ONNX network `mug infer` runs, plus its weights for `mug train --init`.

    mug export runs/main/ckpt.pt                       # -> mugcli/models/mug.onnx and checkpoints/mug.pt
    mug export runs/main/ckpt.pt --out net/my.onnx     # -> net/my.onnx and net/my.pt

The weights never go into the installed package: beside an ONNX file there, they go to checkpoints/ of the
current folder instead (the repository keeps its training weights in checkpoints/mug.pt).
"""
from __future__ import annotations

import io
import logging
import re
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from ..errors import MugError
from ..joints import JOINT_NAMES
from ..models import MODELS_DIR
from ..outputs import write_atomic
from ..runtime import ROW_SCALES_KEY
from . import require_torch
from .config import WEIGHT_FORMATS

log = logging.getLogger(__name__)


def default_weights_path(out: Path) -> Path:
    """Where the weights of an ONNX file exported to `out` go: <out>.pt, or checkpoints/<out stem>.pt when `out`
    lies in the package's models folder (mugcli/models/mug.onnx -> checkpoints/mug.pt)."""
    out = Path(out)
    if out.resolve().is_relative_to(MODELS_DIR):
        return Path("checkpoints") / f"{out.stem}.pt"
    return out.with_suffix(".pt")


def export_checkpoint(checkpoint: Path | list[Path], out: Path, assets: Path | None = None, *,
                      weights_out: Path | None = None, mirror: bool = True, drop_pose_gcn: bool = True,
                      weights: str = "int8") -> Path:
    """A training checkpoint -> the ONNX network with its metadata at `out`, plus its weights (no optimizer) at
    `weights_out` (default_weights_path(out) if None) for `mug train --init` elsewhere. Several checkpoints: their
    weights averaged (checkpoint.average_models; metadata mug.averaged_from). mirror: the lifter's pose
    averaged with that of the mirrored 2D pose (model.py); drop_pose_gcn: without the GCN pose branches when their
    heads are zero (the same outputs, ~20x faster on a CPU); weights: the ONNX file's WEIGHT_FORMATS. Returns the
    weights' path."""
    require_torch("exporting")
    from ..body import DEFAULT_ASSETS, load_body_assets
    from ..models import file_sha256
    from . import surgery
    from .checkpoint import average_models, write_torch

    assets = assets or DEFAULT_ASSETS
    sources = [Path(p) for p in checkpoint] if isinstance(checkpoint, (list, tuple)) else [Path(checkpoint)]
    weights_out = default_weights_path(out) if weights_out is None else Path(weights_out)
    files = [p.resolve() for p in (*sources, Path(out), weights_out)]
    if len(set(files)) < len(files):  # e.g. `mug export run/ckpt.pt --out run/ckpt.onnx`: the weights replace ckpt.pt
        raise MugError(f"{', '.join(map(str, sources))}, {out}, {weights_out}: the checkpoints, the ONNX file and the "
                       "weights must be different files; pass another --out or --weights-out")
    model, ck = average_models(sources, load_body_assets(assets))
    if mirror and model.person is not None:
        model.cfg = replace(model.cfg, mirror_average=True)
    if drop_pose_gcn and model.person is not None and model.cfg.pose_gcn and surgery.pose_heads_zero(model):
        surgery.drop_pose_gcn(model)
    # mug.step: all optimizer steps the weights had (the run's own, its --init's and its pretraining stages'), so a run
    # from --init that only trains stages is not reported as step 0.
    steps = ck["step"] + ck.get("base_steps", 0)
    export_onnx(model, out, trained=steps > 0, step=steps, assets_sha256=file_sha256(assets), weights=weights,
                averaged_from=["/".join(p.parts[-2:]) for p in sources] if len(sources) > 1 else None)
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


INT8_NODES = r"^/blocks\.\d+/"
"""The matrix products quantize_int8 quantises: the person lifter's residual blocks (8.4 M of the network's 12.4 M
parameters; their torch.onnx names). Quantising also the lifter's input and output layers, the GCN and the scene depth
module made it faster again but moved the root depth of held-out scenes by 0.9 points (mean error 7.3 -> 8.2 %) and
their clean MPJPE by 2.6 mm; the blocks alone move neither (docs/training.md, "The int8 network")."""


def quantize_int8(m):
    """The onnx model m with the weights of its INT8_NODES products in 8 bits: onnxruntime.quantization.
    quantize_dynamic (symmetric int8 per output channel; their inputs quantised to uint8 per call), then each weight
    stored as uint8 = int8 + 128 with zero point 128 (u8_weights), which leaves every integer product the same. Why:
    for uint8 x int8 onnxruntime's x86 kernels without VNNI (AVX2, older AVX-512) add pairs of products in saturating
    16-bit lanes, so results would depend on the CPU, and the session option that avoids it
    (session.x64quantprecision) fails to load this graph in onnxruntime 1.32; uint8 x uint8 is exact on every CPU (on
    this VNNI CPU the same outputs to the bit as int8). Quantised as uint8 with zero points of their own instead, the
    weights placed MuPoTS's people 7.7 % off, not 7.2. m: float32 weights (no Cast in front of them). None when m has
    no INT8_NODES (a network without the person lifter)."""
    import tempfile

    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    root = logging.getLogger()
    level = root.level
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "f32.onnx", Path(tmp) / "int8.onnx"
        onnx.save(m, src)
        # quantize_dynamic turns each Gemm into a MatMul named <Gemm's name>_MatMul before it quantises
        nodes = [n.name + ("_MatMul" if n.op_type == "Gemm" else "") for n in m.graph.node
                 if n.op_type in ("MatMul", "Gemm") and re.match(INT8_NODES, n.name)]
        if not nodes:
            return None
        root.setLevel(logging.ERROR)  # its advice to run its shape pre-processing (a graph without symbolic shapes)
        try:
            quantize_dynamic(src, dst, weight_type=QuantType.QInt8, nodes_to_quantize=nodes, per_channel=True)
        finally:
            root.setLevel(level)
        out = onnx.load(dst)
    u8_weights(out)
    row_scales(out)
    return out


def row_scales(m) -> int:
    """Each DynamicQuantizeLinear of m (an activation quantised with one scale for the whole call) made per row, in
    place: scale = max of the row / 255, q = uint8(clip(round(x / scale), 0, 255)), zero point 0. Its inputs are ReLU
    outputs or sums of them (the lifter's residual stream), never negative, so that is what DynamicQuantizeLinear
    computes for a call of one person (the same outputs to the bit), and each person's result no longer depends on
    the other people of the call (a person's mesh moved up to 6 mm with other images' people batched beside it).
    The product's float(A W) * Mul(a_scale, w_scale) becomes (float(A W) * row scales) * w_scale: onnxruntime fuses
    MatMulInteger, Cast and a Mul by a Mul of two scales into MatMulIntegerToFloat, whose a_scale is one value for
    the whole call (with (P, 1) scales it reads the first person's for all, measured). Returns how many were
    rewritten."""
    import onnx
    from onnx import helper, numpy_helper

    g = m.graph
    producer = {o: n for n in g.node for o in n.output}
    consumers: dict = {}
    for node in g.node:
        for i in node.input:
            consumers.setdefault(i, []).append(node)
    after: dict = {}  # Cast node name -> the row-scale Mul placed right after it
    done = 0
    for node in g.node:
        if node.op_type != "DynamicQuantizeLinear":
            continue
        x, (q, scale, zp) = node.input[0], node.output
        if producer.get(x) is None or producer[x].op_type not in ("Relu", "Add"):
            raise MugError(f"{node.name}: quantises {x}, not a ReLU output or a residual sum of them")
        for c in consumers.get(zp, []):
            if c.op_type != "MatMulInteger":
                raise MugError(f"{node.name}: its zero point feeds a {c.op_type}, not a MatMulInteger")
            c.input[2] = "row_scales_zero"
        for c in consumers.get(scale, []):  # Mul(a_scale, w_scale) -> Mul(1, w_scale)
            if c.op_type != "Mul":
                raise MugError(f"{node.name}: its scale feeds a {c.op_type}, not the Mul of the scales")
            c.input[list(c.input).index(scale)] = "row_scales_one"
            for mul in consumers.get(c.output[0], []):
                cast = next(producer[i] for i in mul.input if i in producer and producer[i].op_type == "Cast")
                rows = cast.output[0] + "_rows"
                after[cast.name] = helper.make_node("Mul", [cast.output[0], scale], [rows], name=cast.name + "_rows")
                mul.input[list(mul.input).index(cast.output[0])] = rows
        done += 1
    out = []
    for node in g.node:
        if node.op_type != "DynamicQuantizeLinear":
            out.append(node)
            out += [after[node.name]] if node.name in after else []
            continue
        x, (q, scale, _) = node.input[0], node.output
        t = node.name + "_row"
        out += [helper.make_node("ReduceMax", [x], [t + "_max"], axes=[-1], keepdims=1, name=t + "_max"),
                helper.make_node("Max", [t + "_max", "row_scales_floor"], [t + "_maxf"], name=t + "_maxf"),
                helper.make_node("Div", [t + "_maxf", "row_scales_255"], [scale], name=t + "_scale"),  # (P, 1)
                helper.make_node("Div", [x, scale], [t + "_div"], name=t + "_div"),
                helper.make_node("Round", [t + "_div"], [t + "_round"], name=t + "_round"),  # half to even
                helper.make_node("Clip", [t + "_round", "row_scales_0f", "row_scales_255"], [t + "_clip"],
                                 name=t + "_clip"),
                helper.make_node("Cast", [t + "_clip"], [q], to=onnx.TensorProto.UINT8, name=t + "_quant")]
    if done:
        g.initializer.extend([numpy_helper.from_array(np.array(v, dt), name) for name, v, dt in (
            ("row_scales_255", 255.0, np.float32), ("row_scales_floor", 1e-12, np.float32),
            ("row_scales_0f", 0.0, np.float32), ("row_scales_one", 1.0, np.float32),
            ("row_scales_zero", 0, np.uint8))])
    del g.node[:]
    g.node.extend(out)
    onnx.checker.check_model(m)
    return done


def u8_weights(m) -> int:
    """The int8 weights and weight zero points of m's MatMulInteger nodes (inputs 1 and 3) + 128 as uint8, in place:
    sum(a (w + 128)) - (z + 128) sum(a) = sum(a w) - z sum(a), the same products. Returns how many initializers."""
    from onnx import numpy_helper

    inits = {i.name: i for i in m.graph.initializer}
    done = set()
    for node in m.graph.node:
        if node.op_type != "MatMulInteger":
            continue
        for name in (node.input[1], node.input[3] if len(node.input) > 3 else ""):
            if name in done or name not in inits:
                continue
            a = numpy_helper.to_array(inits[name])
            if a.dtype != np.int8:
                raise MugError(f"MatMulInteger input {name}: {a.dtype}, not int8")
            inits[name].CopyFrom(numpy_helper.from_array((a.astype(np.int16) + 128).astype(np.uint8), name))
            done.add(name)
    return len(done)


def export_onnx(model, path, *, trained: bool, step: int, assets_sha256: str, weights: str = "float32",
                averaged_from: list[str] | None = None) -> None:
    """Write the network as ONNX with a variable number of people, and its metadata (a network with the scene depth
    module also takes scene_id (P,) int64: which image of a batch each person is in, so that one call serves
    several images: runtime.MugSession.run_many):
    joint order, feature size, coarse vertex count, whether it is trained, step, body-assets hash.
    weights: WEIGHT_FORMATS ("float16": half_initializers; "int8": quantize_int8). model: a model.MugNet; written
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
    if weights not in WEIGHT_FORMATS:
        raise MugError(f"weights {weights!r}: use one of {', '.join(WEIGHT_FORMATS)}")
    m = onnx.load_from_string(buf.getvalue())
    if weights == "float16":
        half_initializers(m)
    elif weights == "int8":
        q = quantize_int8(m)
        if q is None:
            log.warning("%s: the network has no person-lifter blocks to quantise; its weights stored as float16", path)
            weights = "float16"
        else:
            m = q
            del m.metadata_props[:]
        half_initializers(m)  # the float weights left (min_size: not the quantisation's scales)
    meta = {"mug.joint_names": ",".join(JOINT_NAMES), "mug.feature_dim": str(cfg.feature_dim),
            "mug.num_coarse": str(cfg.num_coarse), "mug.trained": "1" if trained else "0", "mug.step": str(step),
            "mug.body_assets_sha256": assets_sha256, "mug.whole_pose": cfg.whole_pose, "mug.config": str(asdict(cfg)),
            "mug.weights": weights, **({ROW_SCALES_KEY: "row"} if weights == "int8" else {}),
            **({"mug.averaged_from": ",".join(averaged_from)} if averaged_from else {})}
    for k, v in meta.items():
        entry = m.metadata_props.add()
        entry.key, entry.value = k, v
    write_atomic(path, m.SerializeToString())
