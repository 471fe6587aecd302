"""Training, evaluation and export of the MUG network (the train extra: torch and Anny).

    config.py      TrainConfig, SceneConfig, loss weights (no torch: the CLI builds its flags from them)
    data.py        synthetic scenes: bodies (Anny), cameras, simulated 2D detector errors, batches
    losses.py      the training losses
    loop.py        `mug train`: the main loop (nanoGPT train.py style)
    checkpoint.py  checkpoints: save, load, resume; the pretraining stages' own
    surgery.py     network surgery: an older network made into the one a run asks for
    person.py      pretraining stage of the person lifter;  depth.py  of the scene depth module
    export.py      `mug export`: checkpoint -> ONNX network (+ its weights for --init)
    evaluate.py    `mug eval`
    bvh.py, pose_build.py, pose_families.py, poses.py   the pose bank (tools/build_pose_bank.py)

This file imports nothing heavy: `require_torch` runs before any module that needs torch is imported.
"""
from __future__ import annotations

from ..errors import MugError

TORCH_INSTALL = "pip install torch==2.13.0 && pip install 'mugcli[train]'"


def require_torch(what: str) -> None:
    """Raise MugError("<what> needs torch: pip install ...") when torch cannot be imported (`what`: "training",
    "exporting", "mug eval")."""
    try:
        import torch  # noqa: F401
    except ImportError as exc:
        raise MugError(f"{what} needs torch: {TORCH_INSTALL}") from exc
