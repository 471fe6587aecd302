"""MoveNet MultiPose in 8 bits: onnxruntime's static quantisation of the shipped file, its speed and what it reads.

    .venv/bin/python benchmarks/movenet_int8.py [--out cache/movenet_int8] [--threads 2] [--repeat 30]
    .venv/bin/python benchmarks/bench_2d.py --multipose-model cache/movenet_int8/<variant>.onnx   # what it reads

The shipped file (float16 weights cast at load) is first written as float32 with its casts folded (onnxruntime's
basic graph optimisation), then quantised (onnxruntime.quantization.quantize_static, per-channel int8 weights,
uint8 activations, MinMax calibration) in the variants below. Calibration inputs: the two photos of examples/ and
their mirrors (free images; the benchmark photos with ground truth are not used). Printed per variant: one call on
a 256 x 256 input (median ms; the shipped file beside it) and the largest change of the person scores and keypoint
coordinates of mhp/10084.jpg against the shipped file. Measured 2026-12-25 (docs/2d-stage.md): 15-25 % faster and
the outputs destroyed (PCK@0.2 on the 15 photos 0.867 -> 0.03, or no person found): not shipped.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mugcli.images import read_image  # noqa: E402
from mugcli.models import MOVENET_MULTIPOSE  # noqa: E402
from mugcli.multipose import MultiPoseEstimator  # noqa: E402
from mugcli.runtime import create_session  # noqa: E402

OPS_ALL = ("Conv", "Add", "Clip", "Relu", "Concat", "Resize")
VARIANTS = {  # name: (format, ops, only the backbone (the feature extractor), reduce_range)
    "qop_conv": ("QOperator", ("Conv",), False, False),
    "qdq_all": ("QDQ", OPS_ALL, False, False),
    "qdq_backbone": ("QDQ", OPS_ALL, True, False),
    "qdq_backbone_rr": ("QDQ", OPS_ALL, True, True),
}


def fold_casts(out: Path) -> Path:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    so.optimized_model_filepath = str(out)
    ort.InferenceSession(str(MOVENET_MULTIPOSE), so, providers=["CPUExecutionProvider"])
    return out


def quantise(src: Path, out: Path, variant: tuple, inputs: list[np.ndarray], input_name: str) -> Path:
    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    fmt, ops, backbone, rr = variant

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter([{input_name: x} for x in inputs])

        def get_next(self):
            return next(self.it, None)

    nodes = [n.name for n in onnx.load(str(src)).graph.node
             if n.op_type in ops and (not backbone or "feature_extractor" in n.name)]
    quantize_static(str(src), str(out), Reader(), quant_format=getattr(QuantFormat, fmt), nodes_to_quantize=nodes,
                    per_channel=True, reduce_range=rr, activation_type=QuantType.QUInt8,
                    weight_type=QuantType.QInt8, calibrate_method=CalibrationMethod.MinMax)
    return out


def call_ms(path: Path, x: np.ndarray, threads: int, repeat: int) -> float:
    sess = create_session(path, threads)
    name = sess.get_inputs()[0].name
    for _ in range(3):
        sess.run(None, {name: x})
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        sess.run(None, {name: x})
        ts.append(time.perf_counter() - t)
    return 1000 * float(np.median(ts))


def scores(out: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in out[0, :, 55]) + "]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "cache" / "movenet_int8")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "images")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    est = MultiPoseEstimator(threads=args.threads)
    inputs = []
    for name in ("astronaut", "camera"):
        im = read_image(REPO / "examples" / f"{name}.jpg")
        inputs += [est.preprocess(np.ascontiguousarray(x))[0] for x in (im, im[:, ::-1])]
    probe = args.data / "mhp" / "10084.jpg"
    x = est.preprocess(read_image(probe))[0] if probe.is_file() else inputs[0]
    ref = est.session.run(None, {est.input_name: x})[0]
    fp32 = fold_casts(args.out / "fp32.onnx")
    x256 = np.random.default_rng(0).integers(0, 256, (1, 256, 256, 3)).astype(np.int32)
    print(f"shipped {MOVENET_MULTIPOSE.name}: {call_ms(MOVENET_MULTIPOSE, x256, args.threads, args.repeat):.1f} ms "
          f"a 256 x 256 call; float32 folded: {call_ms(fp32, x256, args.threads, args.repeat):.1f} ms")
    print(f"person scores of {probe.name if probe.is_file() else 'examples/astronaut.jpg'}, shipped: "
          f"{scores(ref)}")
    for name, variant in VARIANTS.items():
        path = quantise(fp32, args.out / f"{name}.onnx", variant, inputs, est.input_name)
        sess = create_session(path, args.threads)
        out = sess.run(None, {sess.get_inputs()[0].name: x})[0]
        moved = float(np.abs(out[0, :, :51] - ref[0, :, :51]).max())
        print(f"{name}: {call_ms(path, x256, args.threads, args.repeat):.1f} ms; person scores "
              f"{scores(out)}; keypoints moved up to {moved:.3f} (of the input's size); {path}")


if __name__ == "__main__":
    main()
