"""Speed yardstick for the paper's 2D stage: HRNet-W32 at 256 x 192, top-down, under onnxruntime on the CPU.

    .venv/bin/python benchmarks/hrnet_yardstick.py [--out cache/hrnet_w32.onnx] [--people 1 4 16] [--threads 2]
                                                   [--repeat 20]

Architecture only, random weights (no pretrained checkpoint is used or needed): the timing of a dense conv net
does not depend on its weight values. The network follows Sun et al. 2019 ("Deep High-Resolution Representation
Learning for Human Pose Estimation") and mmpose's `hrnet_w32_coco_256x192` config:
stem of two 3x3 stride-2 convs to 64 channels; stage 1 of 4 Bottleneck blocks (64 -> 256); stages 2/3/4 with
1/4/3 modules of 2/3/4 branches of widths 32/64/128/256, 4 BasicBlocks per branch per module, each module ending
in a multi-resolution fusion (upsampling: 1x1 conv + BN + nearest; downsampling: strided 3x3 conv + BN chains);
the last module of stage 4 fuses into the highest-resolution branch only (mmpose `multiscale_output=False`); a
1x1 conv from that branch to 17 COCO heatmaps at 64 x 48. About 28.5 M parameters (mmpose model zoo: 28.54 M).

One call of the exported model runs a batch of person crops (N, 3, 256, 192) -> (N, 17, 64, 48); a top-down
2D stage runs it once per image on all detected people (the person detector is not included here).

From another script in benchmarks/ (run as `python benchmarks/x.py`, so benchmarks/ is on sys.path); importing
this module imports torch, and a cached ONNX file is reused without exporting again:

    from hrnet_yardstick import export_hrnet_w32, time_hrnet
    onnx_path = export_hrnet_w32(Path("cache/hrnet_w32.onnx"))
    time_hrnet(onnx_path, batch=4, threads=2)  # {"ms_per_call": ..., "ms_per_person": ..., ...}
"""
from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

REPO = Path(__file__).resolve().parents[1]

INPUT_HW = (256, 192)
HEATMAP_HW = (64, 48)
NUM_JOINTS = 17
OPSET = 17
# (modules, BasicBlocks per branch, branch widths) of stages 2, 3 and 4 of HRNet-W32.
STAGES = ((1, 4, (32, 64)), (4, 4, (32, 64, 128)), (3, 4, (32, 64, 128, 256)))
SPEC = {"arch": "hrnet_w32", "input_chw": [3, *INPUT_HW], "heatmaps_chw": [NUM_JOINTS, *HEATMAP_HW],
        "stages": [[m, b, list(w)] for m, b, w in STAGES], "opset": OPSET}
SPEC_KEY, PARAMS_KEY = "yardstick.spec", "yardstick.params"
EXPECTED_PARAMS = 28.5e6  # Sun et al. 2019, Table 1; mmpose model zoo: 28.54 M


def conv_bn(cin: int, cout: int, k: int, stride: int = 1, relu: bool = True) -> nn.Sequential:
    layers = [nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout)]
    return nn.Sequential(*layers, nn.ReLU(inplace=True)) if relu else nn.Sequential(*layers)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = conv_bn(cin, planes, 3, stride)
        self.conv2 = conv_bn(planes, planes, 3, relu=False)
        self.downsample = None if stride == 1 and cin == planes else conv_bn(cin, planes, 1, stride, relu=False)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        return self.relu(self.conv2(self.conv1(x)) + identity)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, planes: int, stride: int = 1):
        super().__init__()
        cout = planes * self.expansion
        self.conv1 = conv_bn(cin, planes, 1)
        self.conv2 = conv_bn(planes, planes, 3, stride)
        self.conv3 = conv_bn(planes, cout, 1, relu=False)
        self.downsample = None if stride == 1 and cin == cout else conv_bn(cin, cout, 1, stride, relu=False)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        return self.relu(self.conv3(self.conv2(self.conv1(x))) + identity)


class HRModule(nn.Module):
    """Parallel branches of BasicBlocks, then every output resolution sums all branches (fusion)."""

    def __init__(self, widths: tuple[int, ...], blocks: int, multiscale_output: bool = True):
        super().__init__()
        n = len(widths)
        self.branches = nn.ModuleList(nn.Sequential(*[BasicBlock(w, w) for _ in range(blocks)]) for w in widths)
        self.fuse_layers = nn.ModuleList()
        for i in range(n if multiscale_output else 1):
            row = nn.ModuleList()
            for j in range(n):
                if j > i:  # lower resolution -> 1x1 conv to width i, nearest upsampling
                    row.append(nn.Sequential(conv_bn(widths[j], widths[i], 1, relu=False),
                                             nn.Upsample(scale_factor=2 ** (j - i), mode="nearest")))
                elif j == i:
                    row.append(nn.Identity())
                else:  # higher resolution -> i - j strided 3x3 convs, ReLU between them, not after the last
                    steps = [conv_bn(widths[j], widths[j], 3, 2) for _ in range(i - j - 1)]
                    row.append(nn.Sequential(*steps, conv_bn(widths[j], widths[i], 3, 2, relu=False)))
            self.fuse_layers.append(row)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, xs: list[torch.Tensor]) -> list[torch.Tensor]:
        xs = [branch(x) for branch, x in zip(self.branches, xs)]
        out = []
        for row in self.fuse_layers:
            y = row[0](xs[0])
            for j in range(1, len(xs)):
                y = y + row[j](xs[j])
            out.append(self.relu(y))
        return out


class Transition(nn.Module):
    """Stage i -> stage i + 1: adapt the existing branches' widths, add one branch at half the resolution."""

    def __init__(self, prev: tuple[int, ...], widths: tuple[int, ...]):
        super().__init__()
        self.layers = nn.ModuleList()
        for i, w in enumerate(widths):
            if i < len(prev):
                self.layers.append(nn.Identity() if prev[i] == w else conv_bn(prev[i], w, 3))
            else:  # from the lowest-resolution branch of the previous stage
                self.layers.append(conv_bn(prev[-1], w, 3, 2))

    def forward(self, xs: list[torch.Tensor]) -> list[torch.Tensor]:
        return [layer(xs[i] if i < len(xs) else xs[-1]) for i, layer in enumerate(self.layers)]


class HRNetW32Pose(nn.Module):
    """HRNet-W32 top-down pose network: (N, 3, 256, 192) crops -> (N, 17, 64, 48) heatmaps."""

    def __init__(self, num_joints: int = NUM_JOINTS):
        super().__init__()
        self.stem = nn.Sequential(conv_bn(3, 64, 3, 2), conv_bn(64, 64, 3, 2))
        self.layer1 = nn.Sequential(Bottleneck(64, 64), *[Bottleneck(256, 64) for _ in range(3)])
        prev: tuple[int, ...] = (256,)
        self.transitions = nn.ModuleList()
        self.stages = nn.ModuleList()
        for s, (modules, blocks, widths) in enumerate(STAGES):
            self.transitions.append(Transition(prev, widths))
            last_stage = s == len(STAGES) - 1
            self.stages.append(nn.Sequential(*[
                HRModule(widths, blocks, multiscale_output=not (last_stage and m == modules - 1))
                for m in range(modules)]))
            prev = widths
        self.final_layer = nn.Conv2d(prev[0], num_joints, 1)  # mmpose TopdownHeatmapSimpleHead, no deconvs

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xs = [self.layer1(self.stem(x))]
        for transition, stage in zip(self.transitions, self.stages):
            xs = stage(transition(xs))
        return self.final_layer(xs[0])


def count_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def build_hrnet_w32(seed: int = 0) -> HRNetW32Pose:
    """The network with random weights (seeded), in eval mode; checks its parameter count and output shape."""
    torch.manual_seed(seed)
    model = HRNetW32Pose().eval()
    n = count_params(model)
    if abs(n - EXPECTED_PARAMS) > 0.01 * EXPECTED_PARAMS:
        raise AssertionError(f"HRNet-W32 has {n} parameters, expected ~{EXPECTED_PARAMS / 1e6:.1f} M")
    with torch.no_grad():
        out = model(torch.zeros(2, 3, *INPUT_HW))
    if tuple(out.shape) != (2, NUM_JOINTS, *HEATMAP_HW):
        raise AssertionError(f"HRNet-W32 output shape {tuple(out.shape)}, expected (2, {NUM_JOINTS}, 64, 48)")
    return model


def onnx_metadata(path: Path) -> dict[str, str]:
    """The metadata of an ONNX file ({} if it is missing or unreadable); exports of this module hold
    "yardstick.spec" (JSON: architecture, sizes, opset, seed) and "yardstick.params" (parameter count)."""
    import onnx

    try:
        m = onnx.load(str(path), load_external_data=False)
    except Exception:  # missing, truncated or foreign file: export again
        return {}
    return {p.key: p.value for p in m.metadata_props}


def export_hrnet_w32(path: Path, seed: int = 0) -> Path:
    """HRNet-W32 with random weights as ONNX (opset 17, dynamic batch: input "crops" (N, 3, 256, 192), output
    "heatmaps" (N, 17, 64, 48)) at `path`. A file already there whose stored spec (architecture, sizes, opset,
    seed) matches is reused as it is."""
    import onnx

    path = Path(path)
    spec = {**SPEC, "seed": seed}
    if path.is_file() and onnx_metadata(path).get(SPEC_KEY) == json.dumps(spec, sort_keys=True):
        return path
    model = build_hrnet_w32(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter, as mugcli.model uses
        torch.onnx.export(model, (torch.zeros(1, 3, *INPUT_HW),), str(tmp), input_names=["crops"],
                          output_names=["heatmaps"], opset_version=OPSET, dynamo=False,
                          dynamic_axes={"crops": {0: "people"}, "heatmaps": {0: "people"}})
    m = onnx.load(str(tmp))
    for key, value in ((SPEC_KEY, json.dumps(spec, sort_keys=True)), (PARAMS_KEY, str(count_params(model)))):
        entry = m.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(m, str(tmp))
    os.replace(tmp, path)
    return path


def time_hrnet(onnx_path: Path, batch: int, threads: int = 2, repeat: int = 20, warmup: int = 3) -> dict:
    """Median wall time of one onnxruntime CPU call on `batch` crops (float32 (batch, 3, 256, 192), random).

    Session as mugcli's: intra-op threads = `threads`, inter-op 1, no spinning.
    Returns {"batch", "threads", "repeat", "ms_per_call" (median), "ms_per_person", "min_ms", "max_ms"}."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3
    sess = ort.InferenceSession(str(onnx_path), sess_options=opts, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    x = np.random.default_rng(0).standard_normal((batch, 3, *INPUT_HW), dtype=np.float32)
    for _ in range(max(warmup, 1)):  # at least one, to check the output shape
        out = sess.run(None, {name: x})[0]
    if out.shape != (batch, NUM_JOINTS, *HEATMAP_HW):
        raise AssertionError(f"{onnx_path}: output shape {out.shape} for batch {batch}")
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        sess.run(None, {name: x})
        times.append(time.perf_counter() - t)
    ms = 1000 * float(np.median(times))
    return {"batch": batch, "threads": threads, "repeat": repeat, "ms_per_call": ms, "ms_per_person": ms / batch,
            "min_ms": 1000 * min(times), "max_ms": 1000 * max(times)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "cache" / "hrnet_w32.onnx")
    ap.add_argument("--people", type=int, nargs="+", default=[1, 4, 16])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    path = export_hrnet_w32(args.out, seed=args.seed)
    params = int(onnx_metadata(path)[PARAMS_KEY])
    print(f"HRNet-W32 256x192, random weights: {params:,} parameters ({params / 1e6:.2f} M); "
          f"{path} {path.stat().st_size / 2 ** 20:.1f} MiB")
    print(f"onnxruntime {__import__('onnxruntime').__version__} CPU, {args.threads} threads, "
          f"median of {args.repeat} calls")
    print(f"{'people':>6}  {'ms per call':>11}  {'ms per person':>13}")
    for n in args.people:
        r = time_hrnet(path, n, threads=args.threads, repeat=args.repeat)
        print(f"{n:>6}  {r['ms_per_call']:>11.1f}  {r['ms_per_person']:>13.1f}")


if __name__ == "__main__":
    main()
