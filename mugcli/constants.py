"""Numbers from the MUG paper and our defaults, each with its unit."""

FRAME_PX = 1000.0
"""Side of the square frame the node features live in: the image's long edge is resized to this many
pixels and the image centred in a FRAME_PX x FRAME_PX square (paper section 3.2)."""

DEPTH_ALPHA = 200.0
"""alpha in the depth measure D~ = D_mm * S / (1000 * alpha * f) (paper eq. 3); dimensionless."""

DEFAULT_FOCAL_PX = 1500.0
"""Focal length in pixels assumed when the user gives no intrinsics (paper section 3.5)."""

EPSILON_PX = 200.0
"""Inter-human edge threshold: joints of different people closer than this, in the 1000-px frame,
are connected (the paper's best in its ablation)."""

MIN_JOINT_SCORE = 0.1
"""A 2D joint with a confidence below this is treated as missing by the node features (see graph/features.py)."""

NUM_TEMPLATES = 11
"""Template bodies in the node features: the Anny default plus 10 fixed bodies."""

STAGES = ("bottom-up", "top-down")
"""The 2D stages of `mug infer` on images (images.ImageTo2D); the first is the default."""
