"""Numbers from the MUG paper and our defaults, each with its unit."""

FRAME_PX = 1000.0
"""Side of the square frame the node features live in: the image's long edge is resized to this many
pixels and the image centred in a FRAME_PX x FRAME_PX square (paper section 3.2)."""

DEPTH_ALPHA = 200.0
"""alpha in the depth measure D~ = D_mm * S / (1000 * alpha * f) (paper eq. 3); dimensionless."""

DEFAULT_FOV_DEG = 60.0
"""Field of view across the image's long side assumed when neither intrinsics, --focal, --fov nor EXIF give a camera:
f = long side / (2 tan 30 deg) = 0.866 x the long side, so resizing a photo changes no depth (docs/architecture.md,
"Default camera": the paper's fixed f = 1500 px made a 298-px photo's people 8-9 m away)."""

FOCAL_RANGE_PX = (1.0, 1e6)
"""Focal lengths outside this range (pixels) are refused: no real camera has them, and they overflow the depths."""

FOV_RANGE_DEG = (1.0, 179.0)

MAX_IMAGE_SIDE_PX = 100_000
"""Image widths and heights in a poses file above this are refused (a typo or garbage, not a photo)."""

MAX_PEOPLE = 128
"""People in one image at most: the scene graph's joint operator grows with the square of the people (19 N)^2;
an image with more is refused with one line (poses) or keeps its best-scored MAX_PEOPLE (images: --max-people)."""

DEFAULT_MAX_PEOPLE = MAX_PEOPLE
"""People kept per photo by default (the best scored; `--max-people`, Stage2D, Detector): the bound itself, so no
crowd is cut silently; people past it are counted in result.json's `left_out` and the summary."""

MULTIPOSE_MIN_SCORE = 0.15
"""The bottom-up stage's person threshold: MoveNet MultiPose's person score (multipose.py)."""

DETECTOR_MIN_SCORE = 0.3
"""The top-down stage's person threshold: the detector's box score (detect.py)."""

EPSILON_PX = 200.0
"""Inter-human edge threshold: joints of different people closer than this, in the 1000-px frame,
are connected (the paper's best in its ablation)."""

MIN_JOINT_SCORE = 0.1
"""A 2D joint with a confidence below this is treated as missing by the node features (see graph/features.py)."""

BORDER_MARGIN = 0.02
BORDER_MIN_SCORE = 0.3
"""The image 2D stage's joints within BORDER_MARGIN x the long side of the image border and scored below
BORDER_MIN_SCORE are treated as missing: the models put a joint outside the frame on the border with a low score
(on the shared photos none of the 9 such joints was right, the astronaut's hips and the cameraman's
ankles among them; `python benchmarks/noise_model.py --border`), and training marks joints outside the frame missing."""

NUM_TEMPLATES = 11
"""Template bodies in the node features: the Anny default plus 10 fixed bodies."""

DETECTOR_KINDS = ("ssd-raw", "yolox", "yolox-decoded", "yolox-e2e", "tfod")
"""The kinds of person detector the top-down stage runs (detect.py describes each)."""

STAGES = ("bottom-up", "top-down")
"""The 2D stages of `mug infer` on images (stage2d.Stage2D); the first is the default."""
