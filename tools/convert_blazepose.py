"""Convert MediaPipe's BlazePose models from the mediapipe wheel (or the @mediapipe/pose npm package) to ONNX.

From the wheel: mugcli/models/pose_landmark_full.onnx (landmarks; the batch dimension made dynamic so that all crops
of one image go through one call; only the landmark, pose-flag and heatmap outputs are kept) and
mugcli/models/pose_detection.onnx (BlazePose person detector; its sparse DENSIFY fp16 weights are folded into
dense constants first, which tf2onnx cannot read). From the npm package `@mediapipe/pose` (Apache-2.0, the same
MediaPipe release: its pose_landmark_full.tflite is byte-identical to the wheel's), which also holds the other
two sizes of the landmark model: pose_landmark_lite.onnx and pose_landmark_heavy.onnx (in --out-dir), made the
same way as the full one.
Each converted model is checked against the TFLite interpreter on a seeded input.

Needs a separate conversion venv (never the run-time one):
    python3.11 -m venv /work/tfenv/venv
    /work/tfenv/venv/bin/pip install tensorflow-cpu==2.21.0 tf2onnx==1.17.0 onnxruntime
    pip download --no-deps mediapipe==0.10.21 -d wheels/
    /work/tfenv/venv/bin/python tools/convert_blazepose.py \
        wheels/mediapipe-0.10.21-cp311-cp311-manylinux_2_28_x86_64.whl
    npm pack @mediapipe/pose@0.5.1675469404 --pack-destination wheels/   # the tarball only, nothing installed
    /work/tfenv/venv/bin/python tools/convert_blazepose.py wheels/mediapipe-pose-0.5.1675469404.tgz
"""
from __future__ import annotations

import argparse
import hashlib
import sys
import tarfile
import tempfile
import zipfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
WHEEL_MEMBERS = {
    "pose_landmark_full": "mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
    "pose_detection": "mediapipe/modules/pose_detection/pose_detection.tflite",
}
NPM_MEMBERS = {
    "pose_landmark_lite": "package/pose_landmark_lite.tflite",
    "pose_landmark_heavy": "package/pose_landmark_heavy.tflite",
}
LANDMARK_RANGE, DETECTOR_RANGE = (0.0, 1.0), (-1.0, 1.0)
# Outputs kept (TFLite name -> ONNX name), the same for the three landmark models. The landmark model's
# segmentation mask (256x256) and world landmarks are dropped: the mask decoder is half of the model's run time
# and mugcli uses neither.
LANDMARK_OUTPUTS = {"Identity": "landmarks", "Identity_1": "pose_flag", "Identity_3": "heatmap"}
DETECTOR_OUTPUTS = {"Identity": "box_regressors", "Identity_1": "scores"}


def read_members(source: Path) -> tuple[str, dict[str, tuple[str, bytes]]]:
    """A mediapipe wheel or an @mediapipe/pose npm tarball -> (package spec, {name: (member, tflite bytes)})."""
    if source.suffix == ".whl":
        with zipfile.ZipFile(source) as zf:
            return (f"mediapipe=={source.name.split('-')[1]}",
                    {name: (m, zf.read(m)) for name, m in WHEEL_MEMBERS.items()})
    if source.name.endswith(".tgz"):
        with tarfile.open(source) as tf:
            version = source.name[:-len(".tgz")].split("-")[-1]
            return (f"@mediapipe/pose@{version} (npm)",
                    {name: (m, tf.extractfile(m).read()) for name, m in NPM_MEMBERS.items()})
    raise SystemExit(f"{source}: expected the mediapipe .whl or the @mediapipe/pose .tgz")


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def densify(src: Path, dst: Path) -> int:
    """Replace every DENSIFY op by the dense constant the TFLite interpreter computes; returns their count."""
    import tensorflow as tf
    from tensorflow.lite.python import schema_py_generated as schema
    from tensorflow.lite.tools import flatbuffer_utils

    interp = tf.lite.Interpreter(
        model_path=str(src), experimental_preserve_all_tensors=True,
        experimental_op_resolver_type=tf.lite.experimental.OpResolverType.BUILTIN_WITHOUT_DEFAULT_DELEGATES)
    interp.allocate_tensors()
    inp = interp.get_input_details()[0]
    interp.set_tensor(inp["index"], np.zeros(inp["shape"], np.float32))
    interp.invoke()

    model = flatbuffer_utils.read_model(str(src))
    graph = model.subgraphs[0]
    densify_codes = {i for i, code in enumerate(model.operatorCodes)
                     if max(code.builtinCode, code.deprecatedBuiltinCode) == schema.BuiltinOperator.DENSIFY}
    kept, count = [], 0
    for op in graph.operators:
        if op.opcodeIndex not in densify_codes:
            kept.append(op)
            continue
        sparse_t, dense_t = op.inputs[0], op.outputs[0]
        dense = interp.get_tensor(dense_t)
        if list(dense.shape) != list(graph.tensors[dense_t].shape):
            raise RuntimeError(f"DENSIFY output shape {dense.shape} != tensor shape {graph.tensors[dense_t].shape}")
        buf = schema.BufferT()
        buf.data = np.frombuffer(dense.tobytes(), np.uint8)
        model.buffers.append(buf)
        graph.tensors[dense_t].buffer = len(model.buffers) - 1
        # The sparse tensor becomes an unused tensor without data (keeping its data makes the model invalid).
        sparse = graph.tensors[sparse_t]
        model.buffers[sparse.buffer].data = None
        sparse.buffer = 0
        sparse.sparsity = None
        count += 1
    graph.operators = kept
    flatbuffer_utils.write_model(model, str(dst))
    return count


def prune_and_rename(model, outputs: dict[str, str]) -> None:
    """Keep only `outputs` (renamed), drop the nodes and initializers nothing uses, name the input 'image'."""
    keep = [o for o in model.graph.output if o.name in outputs]
    if len(keep) != len(outputs):
        raise RuntimeError(f"model outputs {[o.name for o in model.graph.output]} lack some of {list(outputs)}")
    renames = dict(outputs)
    renames[model.graph.input[0].name] = "image"
    needed, nodes = set(outputs), []
    for node in reversed(model.graph.node):
        if any(o in needed for o in node.output):
            nodes.append(node)
            needed.update(node.input)
    nodes.reverse()
    for node in nodes:
        node.input[:] = [renames.get(i, i) for i in node.input]
        node.output[:] = [renames.get(o, o) for o in node.output]
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    inits = [t for t in model.graph.initializer if t.name in needed]
    del model.graph.initializer[:]
    model.graph.initializer.extend(inits)
    del model.graph.output[:]
    model.graph.output.extend(keep)
    for vi in list(model.graph.input) + list(model.graph.output):
        vi.name = renames.get(vi.name, vi.name)


def make_batch_dynamic(model) -> int:
    """Give the input and outputs a symbolic batch 'N' and turn constant Reshape targets of batch 1 into -1.

    tf2onnx writes the TFLite model's fixed batch of 1 into every Reshape. Returns how many were changed.
    Only Reshapes whose target starts with 1 and has no other -1 are changed; the result is checked by
    verify_batch."""
    import onnx
    from onnx import numpy_helper

    for vi in list(model.graph.input) + list(model.graph.output):
        vi.type.tensor_type.shape.dim[0].dim_param = "N"
    del model.graph.value_info[:]
    inits = {t.name: t for t in model.graph.initializer}
    consts = {n.output[0]: n for n in model.graph.node if n.op_type == "Constant"}
    changed = 0
    for node in model.graph.node:
        if node.op_type != "Reshape":
            continue
        name = node.input[1]
        if name in inits:
            shape = numpy_helper.to_array(inits[name])
        elif name in consts:
            shape = numpy_helper.to_array(consts[name].attribute[0].t)
        else:
            continue
        if shape.ndim != 1 or shape.size < 2 or shape[0] != 1 or (shape == -1).any():
            continue
        new = shape.copy()
        new[0] = -1
        new_name = f"{name}__batch_dynamic_{changed}"
        model.graph.initializer.append(numpy_helper.from_array(new.astype(shape.dtype), new_name))
        node.input[1] = new_name
        changed += 1
    used = {i for node in model.graph.node for i in node.input}
    inits = [t for t in model.graph.initializer if t.name in used]
    del model.graph.initializer[:]
    model.graph.initializer.extend(inits)
    onnx.checker.check_model(model)
    return changed


def tflite_run(path: Path, x: np.ndarray, names: list[str]) -> list[np.ndarray]:
    import tensorflow as tf

    interp = tf.lite.Interpreter(model_path=str(path))
    interp.allocate_tensors()
    interp.set_tensor(interp.get_input_details()[0]["index"], x)
    interp.invoke()
    index = {d["name"]: d["index"] for d in interp.get_output_details()}
    return [interp.get_tensor(index[n]) for n in names]


def onnx_run(path: Path, x: np.ndarray, names: list[str] | None = None) -> list[np.ndarray]:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return sess.run(names, {sess.get_inputs()[0].name: x})


def seeded_input(shape, lo: float, hi: float, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(lo, hi, shape).astype(np.float32)


def verify(tflite: Path, onnx_path: Path, outputs: dict[str, str], lo: float, hi: float) -> float:
    """Max |ONNX - TFLite| over all outputs on a seeded input, relative to each output's range."""
    import onnxruntime as ort

    shape = [1] + list(ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
                       .get_inputs()[0].shape[1:])
    x = seeded_input(shape, lo, hi)
    worst = 0.0
    refs = tflite_run(tflite, x, list(outputs))
    for ref, got in zip(refs, onnx_run(onnx_path, x, list(outputs.values())), strict=True):
        worst = max(worst, float(np.abs(ref - got).max() / max(1.0, np.abs(ref).max())))
    return worst


def verify_batch(onnx_path: Path, lo: float, hi: float, batch: int = 3) -> float:
    """Max |batched - one at a time| over all outputs."""
    import onnxruntime as ort

    shape = [batch] + list(ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
                           .get_inputs()[0].shape[1:])
    x = seeded_input(shape, lo, hi, seed=1)
    together = onnx_run(onnx_path, x)
    worst = 0.0
    for b in range(batch):
        for t, one in zip(together, onnx_run(onnx_path, x[b:b + 1]), strict=True):
            worst = max(worst, float(np.abs(t[b:b + 1] - one).max()))
    return worst


def convert(source: Path, out_dir: Path) -> list[tuple[str, str, str, str]]:
    """Returns (name, member, source sha256, onnx sha256) for each written model."""
    import onnx
    import tf2onnx

    package, members = read_members(source)
    rows = []
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for name, (member, data) in members.items():
            landmarks = name.startswith("pose_landmark")
            outputs = LANDMARK_OUTPUTS if landmarks else DETECTOR_OUTPUTS
            src = tmp / f"{name}.tflite"
            src.write_bytes(data)
            tfl = src
            if name == "pose_detection":
                tfl = tmp / f"{name}_dense.tflite"
                print(f"{name}: densified {densify(src, tfl)} DENSIFY ops")
            model, _ = tf2onnx.convert.from_tflite(str(tfl), opset=13)
            prune_and_rename(model, outputs)
            if landmarks:
                print(f"{name}: {make_batch_dynamic(model)} Reshapes made batch-dynamic")
            meta = {"source": f"{package} {member}", "source_sha256": sha256(data),
                    "license": "Apache-2.0", "converter": "mugcli tools/convert_blazepose.py (tf2onnx)"}
            for k, v in meta.items():
                model.metadata_props.add(key=f"mugcli.{k}", value=v)
            out = out_dir / f"{name}.onnx"
            tmp_out = out.with_suffix(".onnx.tmp")
            onnx.save(model, str(tmp_out))
            lo, hi = LANDMARK_RANGE if landmarks else DETECTOR_RANGE
            err = verify(tfl, tmp_out, outputs, lo, hi)
            print(f"{name}: ONNX vs TFLite max relative diff {err:.2e}")
            if err > 1e-2:
                raise RuntimeError(f"{name}: ONNX output differs from TFLite by {err}")
            if landmarks:
                berr = verify_batch(tmp_out, lo, hi)
                print(f"{name}: batch of 3 vs one at a time max diff {berr:.2e}")
                if berr > 1e-3:
                    raise RuntimeError(f"{name}: batched output differs by {berr}")
            tmp_out.replace(out)
            rows.append((name, member, sha256(data), sha256(out.read_bytes())))
            print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", type=Path,
                    help="mediapipe-0.10.21-*.whl from `pip download --no-deps mediapipe==0.10.21`, "
                    "or mediapipe-pose-0.5.1675469404.tgz from `npm pack @mediapipe/pose@0.5.1675469404`")
    ap.add_argument("--out-dir", type=Path, default=REPO / "mugcli" / "models")
    args = ap.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    for name, member, src_sha, onnx_sha in convert(args.source, args.out_dir):
        print(f"{name}.onnx  source {member}  sha256 {src_sha}  onnx sha256 {onnx_sha}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
