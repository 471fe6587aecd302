"""Pinhole camera, the MUG depth measure, and back-projection of the root joint.

Frame: OpenCV camera axes (x right, y down, z forward), metres; pixels with the origin at the
top-left corner of the image. K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].

Depth measure (paper eq. 3): D~ = D_mm * S / (1000 * alpha * f), S the raw image's long edge in
pixels, f the focal length in pixels (the mean of fx and fy when they differ), alpha = 200.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .constants import DEFAULT_FOV_DEG, DEPTH_ALPHA, FOCAL_RANGE_PX, FOV_RANGE_DEG
from .errors import MugError


@dataclass(frozen=True)
class Camera:
    """Intrinsics of one image. fx, fy, cx, cy: pixels; width, height: pixels;
    source: "default" (DEFAULT_FOV_DEG across the long side, centre), "fov" (the user's field of view), "focal"
    (user's focal length), "intrinsics" (user's K), "exif" (the photo's EXIF 35 mm-equivalent focal length, centre;
    images.exif_focal_px)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    source: str

    def __post_init__(self):
        lo, hi = FOCAL_RANGE_PX
        if not (self.width > 0 and self.height > 0):
            raise MugError(f"camera: image size must be positive, got {self.width}x{self.height}")
        if not all(math.isfinite(v) and lo <= v <= hi for v in (self.fx, self.fy)):
            raise MugError(f"camera: focal lengths must be {lo:g} to {hi:g} px, got fx={self.fx:g}, fy={self.fy:g}; "
                           "give the camera's focal length in pixels")
        for name, c, side in (("cx", self.cx, self.width), ("cy", self.cy, self.height)):
            if not (math.isfinite(c) and -10 * side <= c <= 11 * side):
                raise MugError(f"camera: principal point {name}={c:g} px lies far outside the {side}-px image; "
                               "give it in pixels of this image")

    @property
    def focal(self) -> float:
        """The focal length the depth measure uses, pixels."""
        return 0.5 * (self.fx + self.fy)

    @property
    def long_edge(self) -> int:
        return max(self.width, self.height)

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_json(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "source": self.source}


def focal_from_fov(long_edge_px: float, fov_deg: float) -> float:
    """Focal length in pixels of a camera whose field of view across the long side is fov_deg."""
    lo, hi = FOV_RANGE_DEG
    if not (math.isfinite(fov_deg) and lo <= fov_deg <= hi):
        raise MugError(f"field of view {fov_deg:g} deg: give {lo:g} to {hi:g} degrees across the long side")
    return float(long_edge_px) / (2.0 * math.tan(math.radians(fov_deg) / 2.0))


def make_camera(width: int, height: int, focal_px: float | None = None, intrinsics: dict | None = None,
                exif_focal_px: float | None = None, fov_deg: float | None = None) -> Camera:
    """Intrinsics for an image: the user's K if given, else their focal length with the principal
    point at the centre, else their field of view, else the photo's EXIF focal length (pixels) at the centre,
    else DEFAULT_FOV_DEG across the long side at the centre. A K without cx/cy takes the centre."""
    cx0, cy0 = width / 2.0, height / 2.0
    if intrinsics is not None:
        fx = float(intrinsics["fx"])
        fy = float(intrinsics.get("fy") or fx)
        cx = intrinsics.get("cx")
        cy = intrinsics.get("cy")
        return Camera(fx, fy, cx0 if cx is None else float(cx), cy0 if cy is None else float(cy),
                      int(width), int(height), "intrinsics")
    if focal_px is not None:
        return Camera(float(focal_px), float(focal_px), cx0, cy0, int(width), int(height), "focal")
    long_edge = max(width, height)
    lo, hi = FOCAL_RANGE_PX
    if fov_deg is not None:
        f = focal_from_fov(long_edge, fov_deg)
        if not lo <= f <= hi:
            raise MugError(f"camera: a {fov_deg:g} deg field of view on this {width}x{height} px image is a focal "
                           f"length of {f:.3g} px, outside {lo:g} to {hi:g} px; give a narrower field of view or "
                           "the focal length")
        return Camera(f, f, cx0, cy0, int(width), int(height), "fov")
    if exif_focal_px is not None and math.isfinite(exif_focal_px) and lo <= exif_focal_px <= hi:
        # EXIF is a hint: one that gives no valid camera for this image (a tiny one) is passed over
        return Camera(float(exif_focal_px), float(exif_focal_px), cx0, cy0, int(width), int(height), "exif")
    # the default camera of an image under 2 px (f = 0.87 x its side) is raised to the 1-px minimum: nobody fits in it
    f = max(focal_from_fov(long_edge, DEFAULT_FOV_DEG), lo)
    return Camera(f, f, cx0, cy0, int(width), int(height), "default")


def depth_to_measure(depth_m: np.ndarray, long_edge_px: float, focal_px: float) -> np.ndarray:
    """Root depth in metres -> depth measure D~ (dimensionless)."""
    return np.asarray(depth_m) * 1000.0 * long_edge_px / (1000.0 * DEPTH_ALPHA * focal_px)


def measure_to_depth(measure: np.ndarray, long_edge_px: float, focal_px: float) -> np.ndarray:
    """Depth measure D~ -> root depth in metres: D = D~ * 1000 * alpha * f / S (mm), / 1000."""
    return np.asarray(measure) * DEPTH_ALPHA * focal_px / long_edge_px


def backproject(xy_px: np.ndarray, depth_m: np.ndarray, camera: Camera) -> np.ndarray:
    """(N, 2) pixels and (N,) depths in metres -> (N, 3) camera-space points, metres: D [X, Y, 1] = K [x, y, D]."""
    xy_px = np.asarray(xy_px, np.float64)
    depth_m = np.asarray(depth_m, np.float64)
    x = (xy_px[:, 0] - camera.cx) * depth_m / camera.fx
    y = (xy_px[:, 1] - camera.cy) * depth_m / camera.fy
    return np.stack([x, y, depth_m], axis=1)


def project_points(points_m: np.ndarray, camera: Camera) -> np.ndarray:
    """(..., 3) camera-space points, metres (z > 0) -> (..., 2) pixels."""
    p = np.asarray(points_m, np.float64)
    z = p[..., 2]
    return np.stack([camera.fx * p[..., 0] / z + camera.cx, camera.fy * p[..., 1] / z + camera.cy], axis=-1)


def place_roots(root_xy_px: np.ndarray, joints_xy_px: np.ndarray, present: np.ndarray, joints_rel_m: np.ndarray,
                depth_m: np.ndarray, root_present: np.ndarray, camera: Camera) -> np.ndarray:
    """(N, 3) camera-space roots, metres, at the predicted depths.

    A person whose root joint was seen: on the ray of its pixel (backproject). One whose root was not seen (cut by
    the frame at the waist, hidden): the ray of a filled-in pixel would be a guess, so x and y are those that make
    its root-relative joints (N, J, 3) m project onto its present 2D joints (N, J, 2) px, least squares in pixels
    (closed form at a fixed depth: each joint k wants x = (u_k - cx) z_k / fx - X_k, weighted by 1 / z_k^2).
    present: (N, J) bool; root_present: (N,) bool."""
    roots = backproject(root_xy_px, depth_m, camera)
    for n in np.flatnonzero(~np.asarray(root_present, bool)):
        rel = np.asarray(joints_rel_m[n], np.float64)[present[n]]
        uv = np.asarray(joints_xy_px[n], np.float64)[present[n]]
        z = float(depth_m[n]) + rel[:, 2]
        ok = z > 0.05
        if not ok.any():
            continue
        w = 1.0 / z[ok] ** 2
        x = ((uv[ok, 0] - camera.cx) * z[ok] / camera.fx - rel[ok, 0]) @ w / w.sum()
        y = ((uv[ok, 1] - camera.cy) * z[ok] / camera.fy - rel[ok, 1]) @ w / w.sum()
        roots[n] = [x, y, float(depth_m[n])]
    return roots
