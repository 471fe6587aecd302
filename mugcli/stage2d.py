"""The 2D stage on one image: which stage runs (bottom-up or top-down), its thresholds, and the fallback.

BGR (H, W, 3) uint8 image -> Keypoints2D (poses.py: 19 joints in JOINT_NAMES order, image pixels). The stages
themselves: multipose.py (bottom-up, the default), detect.py + pose2d.py (top-down).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .constants import BORDER_MARGIN, BORDER_MIN_SCORE, DEFAULT_MAX_PEOPLE, MIN_JOINT_SCORE, STAGES
from .detect import DETECTOR_MIN_SCORE, SSDLITE_PATH, Detector
from .errors import MugError
from .keypoints import Keypoints2D
from .multipose import MULTIPOSE_MAX, MULTIPOSE_MIN_SCORE, MultiPoseEstimator
from .pose2d import load_pose_estimator
from .runtime import DEFAULT_THREADS

log = logging.getLogger(__name__)

COINCIDE_DIST = 0.05  # joints of two people closer than this x the smaller one's 2D size coincide (one_per_person)
COINCIDE_MIN_JOINTS = 3  # this many coinciding joints make them share joints: each goes to the surer person


class Stage2D:
    """The 2D stage: BGR image -> Keypoints2D.

    stage "bottom-up" (the default): MoveNet MultiPose on the whole image (multipose.MultiPoseEstimator, one model
    call, or a few square windows across a wide photo). Its model returns at most MULTIPOSE_MAX people: an image
    where one call finds that many (there may be more) goes through the top-down stage instead, unless max_people
    is at most MULTIPOSE_MAX.
    stage "top-down": person boxes by Detector (whole image + 2x2 tiles), then 2D joints by the pose model
    (BlazePose, two passes); detector_model / pose_model: None for the bundled models, or a user's ONNX file (see
    detect.py and pose2d.py for the accepted shapes). A user's model makes "top-down" the default.
    min_score: the person threshold, None for the stage's own (bottom-up: MoveNet's person score, default
    pose2d.MULTIPOSE_MIN_SCORE; top-down: the detector's box score, default DETECTOR_MIN_SCORE). tiles and
    second_pass apply to the top-down stage. The README's 2D section compares the two stages."""

    def __init__(self, detector_model: str | Path | None = None, pose_model: str | Path | None = None,
                 min_score: float | None = None, max_people: int = DEFAULT_MAX_PEOPLE, tiles: bool = True,
                 second_pass: bool = True, threads: int = DEFAULT_THREADS, stage: str | None = None,
                 border_guesses: bool = False, refine: bool = False, multipose_tiles: int = 0,
                 detector_kind: str | None = None):
        self.border_guesses = border_guesses  # keep the joints guessed on the border (drop_border_guesses)
        own_models = detector_model is not None or pose_model is not None
        stage = stage or ("top-down" if own_models else "bottom-up")
        if stage not in STAGES:
            raise MugError(f"2D stage {stage!r} is unknown; use one of {', '.join(STAGES)}")
        self.max_people, self.stage = max_people, stage
        if stage == "bottom-up":
            if own_models:
                raise MugError("the bottom-up stage runs its own model (MoveNet MultiPose); --detector-model and "
                               "--pose-model need --stage top-down")
            self.detector = None
            self.pose = MultiPoseEstimator(min_pose_score=MULTIPOSE_MIN_SCORE if min_score is None else min_score,
                                           threads=threads, refine=refine, tiles=multipose_tiles)
            # The top-down stage for an image with more people than MultiPose returns: its own threshold.
            self._full, self._full_args = None, dict(max_people=max_people, tiles=tiles, second_pass=second_pass,
                                                     threads=threads, stage="top-down", border_guesses=border_guesses)
            return
        # Twice as many boxes as people may come out: part-body boxes of one person merge in the pose stage.
        self.detector = Detector(detector_model or SSDLITE_PATH,
                                 min_score=DETECTOR_MIN_SCORE if min_score is None else min_score,
                                 max_people=2 * max_people,
                                 tiles=tiles, threads=threads, kind=detector_kind)
        self.pose = load_pose_estimator(pose_model, second_pass=second_pass, threads=threads)

    def __call__(self, image: np.ndarray) -> Keypoints2D:
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 BGR image, got {image.shape} {image.dtype}")
        if self.detector is None:
            people, full = self.pose.run(image)
            if full and self.max_people > MULTIPOSE_MAX:
                # The model's limit: there may be more people than it can return. The full stage sees them all.
                log.info("MultiPose found %d people in one window, its model's limit: the top-down stage reads "
                         "this image", MULTIPOSE_MAX)
                if self._full is None:
                    self._full = Stage2D(**self._full_args)
                return self._full(image)
        else:
            detections = self.detector(image)
            people = self.pose(image, detections)
            log.debug("%d boxes -> %d people", len(detections.score), people.num_people)
        people, duplicates = one_per_person(people)
        over = max(0, people.num_people - self.max_people)
        if over:
            order = np.argsort(-people.person_score, kind="stable")[: self.max_people]
            people = Keypoints2D(people.xy[order], people.score[order], people.person_score[order],
                                 people.box_xyxy[order])
            log.warning("%d people over --max-people %d left out (the lowest scored)", over, self.max_people)
        people = people if self.border_guesses else drop_border_guesses(people, image.shape[1], image.shape[0])
        return StagePeople(people.xy, people.score, people.person_score, people.box_xyxy, duplicates, over)


@dataclass(frozen=True)
class StagePeople(Keypoints2D):
    """Keypoints2D of the 2D stage, with how many people it left out: duplicates (one_per_person) and over_max
    (beyond max_people, the lowest scored). result.json and the summary report them (pipeline.SceneResult)."""

    duplicates: int = 0
    over_max: int = 0


def one_per_person(people: Keypoints2D, dist: float = COINCIDE_DIST, min_joints: int = COINCIDE_MIN_JOINTS
                   ) -> tuple[Keypoints2D, int]:
    """One pose per person: where two people's seen joints (score >= MIN_JOINT_SCORE) coincide (within dist x the
    smaller one's 2D size, the diagonal of its joints' extent) at min_joints joints or more, each coinciding joint is
    kept by the person whose score there is higher and marked missing (score 0) in the other: a pose of joints
    taken from a neighbour keeps only its own. A person left with fewer than half its seen joints is a duplicate and
    dropped. Returns the people (in their order) and the number of duplicates dropped."""
    n = people.num_people
    if n < 2:
        return people, 0
    score = people.score.astype(np.float64).copy()
    seen = score >= MIN_JOINT_SCORE
    xy = people.xy.astype(np.float64)
    pts = np.where(seen[..., None], xy, np.nan)
    pts[~seen.any(1)] = 0.0
    size = np.maximum(np.linalg.norm(np.nanmax(pts, 1) - np.nanmin(pts, 1), axis=-1), 1.0)
    before = seen.sum(1)
    for i in range(n):
        for k in range(i + 1, n):
            both = seen[i] & seen[k] & (score[i] > 0) & (score[k] > 0)
            close = both & (np.linalg.norm(xy[i] - xy[k], axis=-1) < dist * min(size[i], size[k]))
            if close.sum() < min_joints:
                continue
            i_wins = score[i] >= score[k]
            score[k, close & i_wins] = 0.0
            score[i, close & ~i_wins] = 0.0
    keep = (score >= MIN_JOINT_SCORE).sum(1) * 2 >= before
    if keep.all() and (score == people.score).all():
        return people, 0
    out = Keypoints2D(people.xy[keep], score[keep].astype(people.score.dtype), people.person_score[keep],
                      people.box_xyxy[keep])
    if (~keep).any():
        log.info("%d duplicate people dropped (their joints coincide with another's)", int((~keep).sum()))
    return out, int((~keep).sum())


def drop_border_guesses(people: Keypoints2D, width: int, height: int) -> Keypoints2D:
    """people with the joints guessed on the image border (within BORDER_MARGIN of the long side, scored below
    BORDER_MIN_SCORE) marked missing (score 0): the models' stand-in for a joint outside the frame."""
    margin = BORDER_MARGIN * max(width, height)
    x, y = people.xy[..., 0], people.xy[..., 1]
    near = (x < margin) | (y < margin) | (x > width - 1 - margin) | (y > height - 1 - margin)
    guess = near & (people.score < BORDER_MIN_SCORE)
    if not guess.any():
        return people
    return Keypoints2D(people.xy, np.where(guess, 0.0, people.score).astype(people.score.dtype), people.person_score,
                       people.box_xyxy)
