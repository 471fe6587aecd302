"""Preview pictures: meshes drawn over the photo, and a bird's-eye view of where everyone stands.

Painter's algorithm with OpenCV (far triangles first, flat shading by the face normal); no GPU, no
OpenGL. Input frames: camera (OpenCV axes, metres) and image pixels.
"""
from __future__ import annotations

import numpy as np

from .camera import Camera, project_points

COLOURS = [(66, 135, 245), (245, 150, 66), (80, 200, 120), (200, 80, 200), (60, 200, 220), (230, 90, 90),
           (150, 150, 60), (120, 120, 230)]  # BGR, one per person


def _shade(tri: np.ndarray) -> np.ndarray:
    """(F, 3, 3) camera-space triangles -> (F,) brightness 0.25..1 from the normal facing the camera."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    view = -tri.mean(1)
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
    return 0.25 + 0.75 * np.abs((n * view).sum(1))


def draw_meshes(image: np.ndarray, meshes: list[np.ndarray], faces: np.ndarray, camera: Camera,
                alpha: float = 0.7) -> np.ndarray:
    """Overlay (V, 3) camera-space meshes on a BGR image (H, W, 3) uint8; returns a new image."""
    import cv2

    canvas = image.copy()
    tris, shades, depth, colour = [], [], [], []
    for k, v in enumerate(meshes):
        tri = v[faces]  # (F, 3, 3)
        front = (tri[..., 2] > 0.05).all(1)
        tri = tri[front]
        tris.append(project_points(tri, camera))
        shades.append(_shade(tri))
        depth.append(tri[..., 2].mean(1))
        colour.append(np.full(len(tri), k))
    if not tris:
        return canvas
    px = np.concatenate(tris)
    shade, z, who = np.concatenate(shades), np.concatenate(depth), np.concatenate(colour)
    order = np.argsort(-z)
    pts = np.round(px * 4).astype(np.int32)  # 2 bits of sub-pixel precision
    base = np.array(COLOURS, np.float64)
    for i in order:
        c = base[who[i] % len(COLOURS)] * shade[i]
        cv2.fillConvexPoly(canvas, pts[i], c.tolist(), lineType=cv2.LINE_AA, shift=2)
    return cv2.addWeighted(canvas, alpha, image, 1 - alpha, 0)


def draw_topdown(roots: np.ndarray, meshes: list[np.ndarray], size_px: int = 480, max_depth_m: float | None = None):
    """Bird's-eye view (x right, depth up), metres grid; roots (N, 3) camera frame. Returns BGR image."""
    import cv2

    img = np.full((size_px, size_px, 3), 255, np.uint8)
    far = max_depth_m or max(5.0, float(np.max(roots[:, 2], initial=0)) * 1.15)
    scale = (size_px - 40) / far
    cx = size_px // 2

    def to_px(x, z):
        return np.stack([cx + x * scale, size_px - 20 - z * scale], -1)

    step = next(s for s in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 10**9) if far / s <= 12)
    for m in range(0, int(far) + 1, step):  # depth grid
        y = int(size_px - 20 - m * scale)
        cv2.line(img, (0, y), (size_px, y), (225, 225, 225), 1)
        cv2.putText(img, f"{m} m", (4, y - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (150, 150, 150), 1)
    cv2.circle(img, (cx, size_px - 20), 5, (0, 0, 0), -1)  # the camera
    for k, v in enumerate(meshes):
        pts = to_px(v[::7, 0], v[::7, 2]).astype(np.int32)
        for p in pts:
            cv2.circle(img, (int(p[0]), int(p[1])), 1, COLOURS[k % len(COLOURS)], -1)
        r = to_px(roots[k, 0], roots[k, 2]).astype(int)
        cv2.putText(img, str(k), (int(r[0]) + 6, int(r[1])), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    return img


def preview(image: np.ndarray | None, roots: np.ndarray, meshes: list[np.ndarray], faces: np.ndarray,
            camera: Camera) -> np.ndarray:
    """The overlay (on a grey canvas when there is no photo) beside the bird's-eye view, as one BGR image."""
    import cv2

    if image is None:
        image = np.full((camera.height, camera.width, 3), 90, np.uint8)
    over = draw_meshes(image, meshes, faces, camera)
    top = draw_topdown(roots, meshes, size_px=over.shape[0])
    return cv2.hconcat([over, top])


def encode_jpeg(image: np.ndarray, quality: int = 90) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("OpenCV could not encode the preview")
    return buf.tobytes()


def preview_jpeg(res, faces: np.ndarray, image: np.ndarray | None = None, max_side: int = 1600) -> bytes:
    """preview.jpg of a pipeline.SceneResult: the meshes over the photo (grey when none) beside a bird's-eye view."""
    import cv2

    roots = np.array([p.root for p in res.people]).reshape(-1, 3)
    pic = preview(image, roots, [p.vertices for p in res.people], faces, res.camera)
    s = max_side / max(pic.shape[:2])
    if s < 1:
        pic = cv2.resize(pic, (round(pic.shape[1] * s), round(pic.shape[0] * s)), interpolation=cv2.INTER_AREA)
    return encode_jpeg(pic)
