"""The 2D values the stages exchange: person boxes (Detections), 2D people (Keypoints2D) and one image's people
with its size and camera hints (ImagePoses).

Image frame: origin at the top-left pixel corner, x right, y down, pixels. Joint order: joints.JOINT_NAMES.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .joints import NUM_JOINTS


@dataclass(frozen=True)
class Detections:
    """Person boxes in one image.
    box_xyxy: (N, 4) float32, pixels, image frame (x0, y0, x1, y1); score: (N,) float32 0..1"""

    box_xyxy: np.ndarray
    score: np.ndarray

    def __post_init__(self):
        _check(self.box_xyxy, (-1, 4), "box_xyxy")
        _check(self.score, (len(self.box_xyxy),), "score")


@dataclass(frozen=True)
class Keypoints2D:
    """2D joints of N people in JOINT_NAMES order.
    xy: (N, J, 2) float32, pixels, image frame; score: (N, J) float32 0..1 per-joint confidence;
    person_score: (N,) float32 0..1; box_xyxy: (N, 4) float32 pixels, NaN rows where no box is known."""

    xy: np.ndarray
    score: np.ndarray
    person_score: np.ndarray
    box_xyxy: np.ndarray

    def __post_init__(self):
        _check(self.xy, (-1, NUM_JOINTS, 2), "xy")
        n = len(self.xy)
        _check(self.score, (n, NUM_JOINTS), "score")
        _check(self.person_score, (n,), "person_score")
        _check(self.box_xyxy, (n, 4), "box_xyxy")

    @property
    def num_people(self) -> int:
        return len(self.xy)

    def scaled(self, sx: float, sy: float) -> "Keypoints2D":
        """The same people in an image sx times as wide and sy times as tall (the image frame's origin is the
        top-left pixel corner, so pixel positions scale as they are)."""
        if sx == 1 and sy == 1:
            return self
        s = np.array([sx, sy], np.float32)
        return replace(self, xy=(self.xy * s).astype(np.float32),
                       box_xyxy=(self.box_xyxy * np.tile(s, 2)).astype(np.float32))

    @staticmethod
    def empty() -> "Keypoints2D":
        return Keypoints2D(np.zeros((0, NUM_JOINTS, 2), np.float32), np.zeros((0, NUM_JOINTS), np.float32),
                           np.zeros(0, np.float32), np.zeros((0, 4), np.float32))


@dataclass(frozen=True)
class ImagePoses:
    """One image's entry of a poses file: its name, size in pixels, optional intrinsics, and people."""

    name: str
    width: int
    height: int
    keypoints: Keypoints2D
    intrinsics: dict | None = None  # {"fx", "fy", "cx", "cy"} in pixels, or None
    exif_focal_px: float | None = None  # a photo's EXIF focal length, pixels (images.exif_focal_px)
    image: np.ndarray | None = None  # the decoded photo (H, W, 3) uint8 BGR, for previews; None in poses mode
    layout: str | None = None  # the keypoints' layout as given (joints.LAYOUTS; None: photos, our own joints)

    def without_image(self) -> "ImagePoses":
        return replace(self, image=None)


def _check(a: np.ndarray, shape: tuple[int, ...], name: str) -> None:
    if not isinstance(a, np.ndarray) or a.ndim != len(shape) or any(
        s != -1 and s != d for s, d in zip(shape, a.shape)
    ):
        got = getattr(a, "shape", type(a).__name__)
        raise ValueError(f"{name}: expected shape {shape}, got {got}")


def stack_people(people: list[tuple[np.ndarray, np.ndarray, float, np.ndarray]]) -> Keypoints2D:
    """[(xy (J, 2), score (J,), person score, box (4,)), ...] -> Keypoints2D."""
    if not people:
        return Keypoints2D.empty()
    return Keypoints2D(
        xy=np.stack([p[0] for p in people]).astype(np.float32),
        score=np.stack([p[1] for p in people]).astype(np.float32),
        person_score=np.asarray([p[2] for p in people], np.float32),
        box_xyxy=np.stack([p[3] for p in people]).astype(np.float32),
    )


# ---- checking one value ----------------------------------------------------------------------------------------
