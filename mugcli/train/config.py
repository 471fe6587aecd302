"""Training and scene settings: plain dataclasses, importable without torch (the CLI builds its flags from them)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ..body import DEFAULT_ASSETS
from ..constants import EPSILON_PX
from ..errors import MugError

# Paper eq. 7: L = L_M + l1 L_J + l2 L_JM + l3 L_N + l4 L_E + l5 L_D + l6 L_rD.
PAPER_WEIGHTS = {"mesh": 1.0, "joints": 1e-3, "regressed": 1e-3, "normal": 0.1, "edge": 20.0, "depth": 1.0,
                 "rel_depth": 20.0}
# Ours: the edge term at 20 dominates our mean-normalised losses and stalls the mesh. Fitting 13 people
# (hidden 64, 120 Adam steps): mesh L1 0.137 m with the paper's weights, 0.057 m with edge = 1.
# The depth terms are on log D~ (losses.py), so relative depth no longer needs the paper's 20 (made for
# differences of D~ ~ 0.01): a 10 % depth error is 0.1, as a 10 cm mesh error.
DEFAULT_WEIGHTS = dict(PAPER_WEIGHTS, edge=1.0, rel_depth=1.0)


DEFAULT_POSE_BANK = Path("cache/pose_bank.npz")


@dataclass
class SceneConfig:
    max_people: int = 8  # people per scene: uniform in 1..max_people
    distance_m: tuple[float, float] = (2.0, 20.0)  # horizontal distance to the camera, log-uniform
    long_edge_px: tuple[int, int] = (480, 1920)  # image long edge
    aspects: tuple[float, ...] = (4 / 3, 3 / 2, 16 / 9, 1.0, 3 / 4, 2 / 3, 9 / 16)  # width / height choices
    fov_deg: tuple[float, float] = (35.0, 85.0)  # field of view across the long edge
    camera_height_m: tuple[float, float] = (0.4, 3.0)
    pitch_deg: tuple[float, float] = (-8.0, 30.0)  # positive looks down
    roll_deg: float = 4.0  # |roll| bound
    min_spacing_m: float = 0.55  # roots at least this far apart on the ground
    outside_frac: float = 0.15  # how far past the image edge (fraction of the half FOV) a root may be
    noise: bool = True  # simulate 2D detector errors
    noise_model: str = "v1"  # data.simulate_detector's model: "v1" (held-out set, mug eval) or "fitted" (photos)
    cut_frac: float = 0.0  # share of scenes whose image window is cut through one person (chest..knees, or a side)
    face_miss: float = 0.0  # share of people whose face joints (nose, eyes, ears) are all hidden
    eyes_ears_miss: float = 0.0  # share of the others whose eyes and ears are hidden, the nose kept (H36M, MPII)
    legs_miss: float = 0.0  # share of people whose knees and ankles are hidden
    side_miss: float = 0.0  # share of people with one side's arm and leg hidden
    behind_miss: float = 0.0  # chance that a joint inside a nearer person's joint box is hidden
    centre_frac: float = 0.0  # share of scenes whose 2D marks joint centres (mocap-style layouts: limbs from the rig's
    # joint centres, the face absent, feature (i) set; joints.CENTRE_LAYOUTS)
    centre_exact: float = 0.0  # share of those centre scenes given without detector errors (mocap-style 2D mostly
    # comes from mocap or annotations, exact)
    epsilon_px: float = EPSILON_PX
    inter: str = "full"
    whole_pose: str = "standardised"  # form of node feature (b) (graph/features.py)


# The training scenes' departures from SceneConfig's defaults (which stay the held-out set's, so that mug eval stays
# comparable across runs): people as photos show them (issue 19). Measured on 400 seeded scenes
# (tests/test_train_data.py): see data.photo_scene.
PHOTO_SCENE = {"noise_model": "fitted", "fov_deg": (20.0, 85.0), "cut_frac": 0.3, "face_miss": 0.16,
               "eyes_ears_miss": 0.12, "legs_miss": 0.05, "side_miss": 0.04, "behind_miss": 0.5, "centre_frac": 0.3}


WEIGHT_FORMATS = ("int8", "float16", "float32")
"""How `mug export` stores the network's weights (train/export.py export_onnx): "int8", the default: the person
lifter's blocks in 8 bits per output channel (quantize_int8), the rest float16 behind Casts (half_initializers), all
computed in float32 but those blocks' integer products; "float16": all large weights stored as float16; "float32"."""


# The settings of TrainConfig that take one of a few words, and the number ranges of the others (lo, hi; None: no
# bound): checked by TrainConfig.__post_init__, and the choices and ranges of `mug train`'s options (cli.py).
# DEPTH_HEADS, LIFTER_INPUTS and SCENE_MODES are model.py's (tests/test_train.py checks that they agree; model.py
# imports torch, this module must not).
DEPTH_HEADS = ("scaled", "direct")
DEPTH_SPACES = ("log", "measure")
LIFTER_INPUTS = ("frame", "ray", "ray_border", "ray_border_centre", "ray_border_centre_exact")
SCENE_MODES = ("scene", "self")
SCENE_STYLES = ("photo", "heldout")
CHOICES = {"depth_head": DEPTH_HEADS, "depth_space": DEPTH_SPACES, "lifter_input": LIFTER_INPUTS,
           "scene_mode": SCENE_MODES, "scene_style": SCENE_STYLES}
RANGES = {"threads": (0, None), "hidden": (1, None), "batch_scenes": (1, None), "max_steps": (0, None),
          "lr": (1e-12, 10.0), "lr_drop_at": (0.0, 1.0), "stage_steps": (0, None), "warmup_steps": (0, None),
          "minutes": (0.0, None), "pool_size": (1, None), "refresh_every": (1, None), "refresh_count": (0, None),
          "eval_every": (1, None), "eval_scenes": (1, None), "ckpt_every": (1, None), "noise_frac": (0.0, 1.0),
          "noise_level_max": (1.0, 10.0), "person_width": (0, None), "person_blocks": (0, None),
          "person_minutes": (0.0, None), "person_batch": (1, None), "person_lr": (1e-12, 10.0),
          "person_buffer": (1, None), "person_lr_scale": (0.0, 10.0), "scene_width": (0, None),
          "depth_minutes": (0.0, None), "depth_batch": (1, None), "depth_lr": (1e-12, 10.0), "depth_buffer": (1, None),
          "min_age": (0.0, 80.0), "centre_exact": (0.0, 1.0), "arm_mix": (0.0, 1.0)}


@dataclass
class TrainConfig:
    out: Path = Path("runs/main")  # checkpoints and log.jsonl go here
    init: Path | None = None  # start from these weights (a checkpoint .pt) when out has no checkpoint
    assets: Path = DEFAULT_ASSETS  # body assets the network is built for
    pose_bank: Path = DEFAULT_POSE_BANK  # tools/build_pose_bank.py; falls back to rest-pose noise if absent
    seed: int = 1  # random seed of scenes, bodies and weights
    device: str = "auto"  # auto: cuda when available
    threads: int = 0  # torch CPU threads, 0 = all cores
    hidden: int = 192  # GCN channels (MugConfig)
    batch_scenes: int = 12  # scenes per step (about 4.5 people each)
    max_steps: int = 20000  # learning-rate schedule length
    lr: float = 1e-3  # Adam, paper
    lr_drop_at: float = 0.7  # fraction of max_steps where lr drops by 10x (paper: epoch 10 of 15)
    stage_steps: int = 0  # also end each pretraining stage after this many steps (0: by its minutes only)
    warmup_steps: int = 100  # linear lr warmup, whole network and each pretraining stage (checkpoint.stage_lr)
    minutes: float = 0.0  # stop after this wall time (0 = run to max_steps)
    pool_size: int = 4096  # posed bodies kept in memory
    refresh_every: int = 20  # steps between pool refreshes
    refresh_count: int = 256  # bodies replaced per refresh
    eval_every: int = 200  # steps between held-out evaluations
    eval_scenes: int = 96  # held-out scenes for the running estimate (mug eval uses more)
    ckpt_every: int = 100  # steps between checkpoints (OUT/ckpt.pt)
    depth_head: str = "scaled"  # model.py: "scaled" (ours) or "direct" (paper); --init converts between them
    depth_space: str = "log"  # losses.py: depth terms on "log" D~ (ours) or the "measure" itself (paper)
    amp: bool = True  # bfloat16 autocast, all stages, where it is fast (loop.bf16_fast: CUDA, CPUs with AMX or
    # AVX-512 BF16: whole net 1.35x, lifter 2.8x; elsewhere it is off: emulated, a lifter step took 3.8x longer)
    noise_frac: float = 0.8  # share of training scenes with simulated detector errors
    noise_level_max: float = 1.0  # their strength (data.simulate_detector level) is uniform in [1, this]
    person_width: int = 1024  # person lifter width (model.py); 0 = the paper's network; --init adds one
    lifter_input: str = "ray_border_centre_exact"  # its input form (model.py PersonLifter); --init converts older
    person_blocks: int = 2  # its residual blocks; --init with more grows an existing lifter (surgery.py)
    person_minutes: float = 0.0  # first train the person lifter alone this long (person.py), then the whole net
    person_batch: int = 1024  # people per person-lifter step
    person_lr: float = 1e-3  # Adam lr of that stage (drops 10x at lr_drop_at of person_minutes)
    person_buffer: int = 400_000  # people kept in memory for it (about 6 kB each)
    person_lr_scale: float = 0.1  # the lifter's lr relative to lr once the whole network trains
    scene_width: int = 256  # scene depth transformer width (model.py SceneDepth); 0 = none; --init adds one
    scene_mode: str = "scene"  # "self": the module's people see only themselves (benchmarks/ablation.py)
    depth_minutes: float = 0.0  # then train the scene depth module alone this long (depth.py)
    depth_batch: int = 128  # scenes per step of that stage
    depth_lr: float = 3e-4  # Adam lr of that stage (drops 10x at lr_drop_at of depth_minutes)
    depth_buffer: int = 24_000  # scenes kept in memory for it
    centre_exact: float = 0.0  # share of the centre (mocap-style) training scenes without detector errors
    min_age: float = 0.0  # youngest morphological age of a training body, years (data.BodyMaker); 0 = Anny's own 0..90
    arm_mix: float = 0.0  # share of the training poses whose left (and, again, right) arm is another pose's (poses.py)
    scene_style: str = "photo"  # training scenes: "photo" (SceneConfig with PHOTO_SCENE) or "heldout" (as mug eval's)
    weights: dict = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    scene: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self):
        """Refuse a bad setting with one line (MugError), before anything trains: the names are the fields'."""
        for name, allowed in CHOICES.items():
            if getattr(self, name) not in allowed:
                raise MugError(f"train setting {name} = {getattr(self, name)!r}: use one of {', '.join(allowed)}")
        for name, (lo, hi) in RANGES.items():
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not (ok and (lo is None or v >= lo) and (hi is None or v <= hi)):
                span = f"{lo:g} to {hi:g}" if hi is not None else f"{lo:g} or more"
                raise MugError(f"train setting {name} = {v!r}: give a number from {span}")
        if not (self.device in ("auto", "cpu", "mps") or str(self.device).partition(":")[0] == "cuda"):
            raise MugError(f"train setting device = {self.device!r}: use auto, cpu, cuda, cuda:N or mps")
        for key, value in dict(self.weights).items():
            if key not in DEFAULT_WEIGHTS:
                raise MugError(f"train setting weights: {key!r} is not a loss term ({', '.join(DEFAULT_WEIGHTS)})")
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise MugError(f"train setting weights: {key} = {value!r}; give a number of 0 or more")


def _field_comments(cls) -> dict[str, str]:
    """{field: its trailing comment} from the class's source: the one place each setting is explained, shown by
    `mug train --help`."""
    import inspect

    out = {}
    for line in inspect.getsource(cls).splitlines():
        name, sep, rest = line.strip().partition(":")
        if sep and name.isidentifier() and "#" in rest:
            out[name] = rest.split("#", 1)[1].strip()
    return out


TRAIN_HELP = _field_comments(TrainConfig)

