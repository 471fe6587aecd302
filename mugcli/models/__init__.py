"""The models that ship inside the package, where they lie, and their recorded sha256.

Every file here is package data: a wheel or `pip install .` carries them, so `mug` runs offline from any folder.
Where each comes from and its licence: PROVENANCE.md beside this file; the MUG network's facts: MODEL_CARD.md.

`verified(path)` checks a shipped file against its recorded sha256 the first time a process uses it (a flipped byte
in a 25 MB network otherwise gives NaN roots or joints 5 cm off with exit 0); files a user passes (their own
--model) are not in the table and are checked by what they compute instead (runtime.MugSession).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from ..errors import MugError

MODELS_DIR = Path(__file__).resolve().parent

MUG_ONNX = MODELS_DIR / "mug.onnx"
BODY_ASSETS = MODELS_DIR / "body_assets.npz"
JOINT_CENTRES = MODELS_DIR / "joint_centres.npz"  # each layout's own joints (body.load_joint_centres)
MOVENET_MULTIPOSE = MODELS_DIR / "movenet_multipose.onnx"
SSDLITE_PERSON = MODELS_DIR / "ssdlite_person.onnx"
BLAZEPOSE_LANDMARK = MODELS_DIR / "pose_landmark_full.onnx"
BLAZEPOSE_DETECTOR = MODELS_DIR / "pose_detection.onnx"
RIG_ASSETS = MODELS_DIR / "rig_assets.npz"

SHA256 = {
    "mug.onnx": "c9588ace3efe91308b5baddb7d0e4d2188c3f9b8e37de15d4414ebf5783d0a6a",
    "body_assets.npz": "6166635bcf0617ca7c74542d30366ea7eccbf7c5e6dfbccb01021b2fee8a5766",
    "joint_centres.npz": "533634f88f552316522334c1f1afe82190b1e1b3797dc9d5818187f090208c64",
    "movenet_multipose.onnx": "79abbab8f20c2289632fbff12ae364731b0887418e9f84cce6440237a5465ef7",
    "ssdlite_person.onnx": "61992ed0188c4591207c13ce635d0809b915f2068c85c05b5c7b45613516901e",
    "pose_landmark_full.onnx": "2495b4ef6c2f871f750cd9ae039a83772c619777ba0512bf752b35a0a8d632cc",
    "pose_detection.onnx": "fd13527f03bfeec4b8f72ea28cbd23f4cc7ed3e74e8718bf6ba537d546ea648d",
    "rig_assets.npz": "5e2e7f2a19ef2b9d894a8ba8b844863d710e5fd2e7f67255ebf1026e21fbdaf8",
}
"""sha256 of each shipped file; a new network or asset file that ships updates its line here (a test checks)."""

_verified: set[Path] = set()


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def is_shipped(path: str | Path) -> bool:
    path = Path(path).resolve()
    return path.parent == MODELS_DIR and path.name in SHA256


def verified(path: str | Path) -> Path:
    """`path` itself, after checking it against SHA256 once per process when it is one of the shipped files."""
    path = Path(path)
    if not is_shipped(path):
        return path
    real = path.resolve()
    if real in _verified:
        return path
    try:
        digest = file_sha256(real)
    except OSError as exc:
        raise MugError(f"{path}: cannot read shipped model ({exc.strerror}); reinstall mugcli") from exc
    if digest != SHA256[real.name]:
        raise MugError(f"{path}: shipped model is damaged (sha256 {digest[:12]}… differs from the recorded one); "
                       "reinstall mugcli (pip install --force-reinstall mugcli)")
    _verified.add(real)
    return path
