"""Preview pictures: meshes drawn over the photo, and a bird's-eye view of where everyone stands.

A z-buffer rasteriser in numpy (flat shading by the face normal, the nearest triangle per pixel; no GPU, no
OpenGL), on a canvas whose long side is at most OVERLAY_MAX_SIDE px whatever the photo's size or shape, so that a
preview costs a bounded time and memory. Parts of a body drawn from joints that were not seen (inferred) are drawn
lighter. Input frames: camera (OpenCV axes, metres) and image pixels.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from .camera import Camera, project_points

COLOURS = [(66, 135, 245), (245, 150, 66), (80, 200, 120), (200, 80, 200), (60, 200, 220), (230, 90, 90),
           (150, 150, 60), (120, 120, 230)]  # BGR, one per person
OVERLAY_MAX_SIDE = 800  # the overlay's long side at most, px (the photo is scaled down to it first)
PANEL_SIDE = (256, 800)  # the bird's-eye panel: the overlay's height, within these bounds, px
PREVIEW_DETAIL = 0.5  # the preview's meshes are rasterised at half the overlay's size, scaled up smoothly
INFERRED_LIGHT = 0.55  # inferred parts: this much of the colour is replaced by white
MAX_CANDIDATES = 40_000_000  # rasteriser work bound (pixel candidates of all triangles' boxes)
CHUNK = 1_000_000  # candidates per rasteriser pass (memory: ~60 bytes each)


def _shade(tri: np.ndarray) -> np.ndarray:
    """(F, 3, 3) camera-space triangles -> (F,) brightness 0.25..1 from the normal facing the camera, signed:
    negative for a triangle whose front (the body's outside: Anny's winding) faces away from the camera."""
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    view = -(tri[:, 0] + tri[:, 1] + tri[:, 2])
    dot = n[:, 0] * view[:, 0] + n[:, 1] * view[:, 1] + n[:, 2] * view[:, 2]
    nn = n[:, 0] ** 2 + n[:, 1] ** 2 + n[:, 2] ** 2
    vv = view[:, 0] ** 2 + view[:, 1] ** 2 + view[:, 2] ** 2
    cos = dot / np.sqrt(np.maximum(nn * vv, 1e-30))
    return np.sign(cos + 1e-12) * (0.25 + 0.75 * np.abs(cos))


class Canvas:
    """A z-buffer of height x width pixels that triangles are drawn into, a batch at a time (a person each: memory
    of one person's triangles, not a crowd's), the nearest triangle per pixel winning whatever the order; work:
    at most MAX_CANDIDATES pixel candidates in all."""

    def __init__(self, height: int, width: int):
        self.height, self.width = height, width
        self.img, self.mask = np.zeros((height * width, 3)), np.zeros(height * width, bool)
        self.zbuf = np.full(height * width, np.inf)
        self.budget = MAX_CANDIDATES

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) float image and (H, W) bool coverage."""
        return self.img.reshape(self.height, self.width, 3), self.mask.reshape(self.height, self.width)

    def draw(self, px: np.ndarray, z: np.ndarray, colour: np.ndarray) -> None:
        """Triangles (F, 3, 2) px, depth (F,) m and colour (F, 3). A pixel is covered when its centre (integer
        coordinates) is inside the triangle (either winding)."""
        height, width = self.height, self.width
        # the pixel centres (integer points) within each triangle's box: none for most sub-pixel triangles
        lo = np.ceil(np.minimum(np.minimum(px[:, 0], px[:, 1]), px[:, 2])).astype(np.int64)
        hi = np.floor(np.maximum(np.maximum(px[:, 0], px[:, 1]), px[:, 2])).astype(np.int64)
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, [width - 1, height - 1])
        size = np.maximum(hi - lo + 1, 0)
        ok = (size[:, 0] > 0) & (size[:, 1] > 0)
        px, z, colour, lo, size = px[ok], z[ok], colour[ok], lo[ok], size[ok]
        count = size[:, 0] * size[:, 1]
        if count.sum() > self.budget:  # triangles far larger than the canvas: keep the nearest work-bound share
            keep = np.cumsum(count[np.argsort(z)]) <= self.budget
            sel = np.argsort(z)[keep]
            px, z, colour, lo, size, count = px[sel], z[sel], colour[sel], lo[sel], size[sel], count[sel]
        self.budget -= int(count.sum())
        if not count.sum():
            return
        # edge functions e_k = A_k x + B_k y + C_k of each triangle, the sign of the area folded in (either winding)
        p, q = px, np.roll(px, -1, axis=1)
        coef = np.stack([-(q[..., 1] - p[..., 1]), q[..., 0] - p[..., 0],
                         (q[..., 1] - p[..., 1]) * p[..., 0] - (q[..., 0] - p[..., 0]) * p[..., 1]], -1)  # (F, 3, 3)
        area = (px[:, 1, 0] - px[:, 0, 0]) * (px[:, 2, 1] - px[:, 0, 1]) - (px[:, 1, 1] - px[:, 0, 1]) * (
            px[:, 2, 0] - px[:, 0, 0])
        coef = (coef * np.where(area < 0, -1.0, 1.0)[:, None, None]).reshape(-1, 9).astype(np.float32)
        lo, size, count = lo.astype(np.int32), size.astype(np.int32), count.astype(np.int64)
        zbuf, img, mask = self.zbuf, self.img, self.mask
        # in chunks of about CHUNK candidates (bounded memory): a chunk's nearer triangles overwrite earlier ones'
        edges = np.searchsorted(np.cumsum(count), np.arange(CHUNK, count.sum() + CHUNK, CHUNK), side="right")
        for a, b in zip(np.r_[0, edges[:-1]], np.r_[edges[:-1], len(count)]):
            b = max(b, a + 1)
            if a >= len(count):
                break
            n = count[a:b].astype(np.int32)
            tri = np.repeat(np.arange(a, b, dtype=np.int32), n)
            local = np.arange(int(n.sum()), dtype=np.int32) - np.repeat(np.cumsum(n, dtype=np.int32) - n, n)
            w = size[tri, 0]
            xi, yi = lo[tri, 0] + local % w, lo[tri, 1] + local // w
            x, y = xi.astype(np.float32), yi.astype(np.float32)
            k = coef[tri]
            inside = k[:, 0] * x + k[:, 1] * y + k[:, 2] >= 0
            inside &= k[:, 3] * x + k[:, 4] * y + k[:, 5] >= 0
            inside &= k[:, 6] * x + k[:, 7] * y + k[:, 8] >= 0
            tri, pix = tri[inside], yi[inside] * width + xi[inside]
            np.minimum.at(zbuf, pix, z[tri])
            win = z[tri] <= zbuf[pix]
            img[pix[win]] = colour[tri[win]]
            mask[pix[win]] = True


def rasterise(px: np.ndarray, z: np.ndarray, colour: np.ndarray, height: int, width: int):
    """Triangles (F, 3, 2) px, depth (F,) m and colour (F, 3) -> the nearest triangle's colour per pixel:
    (H, W, 3) float image and (H, W) bool coverage (Canvas.draw, once)."""
    canvas = Canvas(height, width)
    canvas.draw(px, z, colour)
    return canvas.result()


def draw_meshes(image: np.ndarray, meshes: list[np.ndarray], faces: np.ndarray, camera: Camera,
                alpha: float = 0.7, inferred: list[np.ndarray] | None = None, cull: bool = True,
                detail: float = 1.0) -> np.ndarray:
    """Overlay (V, 3) camera-space meshes on a BGR image (H, W, 3) uint8 of the camera's size (or scaled: the
    camera is scaled with it); returns a new image. inferred: per mesh (F,) bool, faces drawn lighter. cull: leave
    out the triangles turned away from the camera (a closed body's back, hidden by its front; half the work).
    detail < 1: the meshes are rasterised at that fraction of the image's size and scaled up smoothly (edges soft,
    the work ~ detail^2)."""
    import cv2

    h0, w0 = image.shape[:2]
    h, w = (max(1, round(h0 * detail)), max(1, round(w0 * detail))) if detail < 1 else (h0, w0)
    sx, sy = w / camera.width, h / camera.height
    cam = SimpleNamespace(fx=camera.fx * sx, fy=camera.fy * sy, cx=(camera.cx + 0.5) * sx - 0.5,
                          cy=(camera.cy + 0.5) * sy - 0.5)
    canvas, drawn = Canvas(h, w), 0
    # a person at a time, the nearest first (the work bound goes to them): memory of one person's triangles
    nearest = [float(np.min(v[:, 2], initial=np.inf)) if len(v) else np.inf for v in meshes]
    for k in sorted(range(len(meshes)), key=lambda i: nearest[i]):
        v = np.asarray(meshes[k], np.float32)
        tri = v[faces]  # (F, 3, 3)
        shade = _shade(tri)
        z3 = tri[..., 2]
        front = (z3[:, 0] > 0.05) & (z3[:, 1] > 0.05) & (z3[:, 2] > 0.05) & ((shade > 0) | (not cull))
        c = np.array(COLOURS[k % len(COLOURS)], np.float32)[None] * np.abs(shade[front])[:, None]
        if inferred is not None and inferred[k] is not None:
            light = np.asarray(inferred[k], bool)[front]
            c[light] = (1 - INFERRED_LIGHT) * c[light] + INFERRED_LIGHT * 255.0
        ok = v[:, 2] > 0.05  # each vertex projected once, then gathered per face
        pv = project_points(np.where(ok[:, None], v, 1.0), cam)
        canvas.draw(pv[faces[front]], (z3[front, 0] + z3[front, 1] + z3[front, 2]) / 3, c)
        drawn += int(front.sum())
    if not drawn:
        return image.copy()
    col, mask = canvas.result()
    if (h, w) != (h0, w0):  # premultiplied: the colour of covered pixels only, the coverage as a soft alpha
        cover = cv2.resize(mask.astype(np.float32), (w0, h0), interpolation=cv2.INTER_LINEAR)
        col = cv2.resize((col * mask[..., None]).astype(np.float32), (w0, h0), interpolation=cv2.INTER_LINEAR)
        a = (alpha * cover)[..., None]
        col = col / np.maximum(cover, 1e-6)[..., None]
        return np.clip(np.round(a * col + (1 - a) * image), 0, 255).astype(np.uint8)
    out = image.copy()
    out[mask] = np.clip(np.round(alpha * col[mask] + (1 - alpha) * image[mask]), 0, 255).astype(np.uint8)
    return out


def draw_topdown(roots: np.ndarray, meshes: list[np.ndarray], size_px: int = 480, max_depth_m: float | None = None):
    """Bird's-eye view (x right, depth up), metres grid, labels scaled with size_px; roots (N, 3) camera frame.
    Returns a BGR image."""
    import cv2

    img = np.full((size_px, size_px, 3), 255, np.uint8)
    far = max_depth_m or max(5.0, float(np.max(roots[:, 2], initial=0)) * 1.15)
    u = size_px / 480.0  # labels, margins and marks grow with the panel
    margin = int(round(20 * u))
    scale = (size_px - 2 * margin) / far
    cx = size_px // 2
    font, thick = 0.45 * u, max(1, int(round(u)))

    def to_px(x, z):
        return np.stack([cx + x * scale, size_px - margin - z * scale], -1)

    step = next(s for s in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 10**9) if far / s <= 12)
    for m in range(0, int(far) + 1, step):  # depth grid
        y = int(size_px - margin - m * scale)
        cv2.line(img, (0, y), (size_px, y), (225, 225, 225), thick)
        cv2.putText(img, f"{m} m", (int(4 * u), y - int(3 * u)), cv2.FONT_HERSHEY_SIMPLEX, font, (120, 120, 120),
                    thick, cv2.LINE_AA)
    cv2.circle(img, (cx, size_px - margin), int(round(5 * u)), (0, 0, 0), -1)  # the camera
    dot = max(1, int(round(u)))
    for k, v in enumerate(meshes):  # every 7th vertex as a dot of dot x dot px
        pts = np.round(to_px(v[::7, 0], v[::7, 2])).astype(np.int64)
        for dx in range(dot):
            for dy in range(dot):
                x, y = pts[:, 0] + dx, pts[:, 1] + dy
                ok = (x >= 0) & (x < size_px) & (y >= 0) & (y < size_px)
                img[y[ok], x[ok]] = COLOURS[k % len(COLOURS)]
        r = to_px(roots[k, 0], roots[k, 2]).astype(int)
        cv2.putText(img, str(k), (int(r[0] + 6 * u), int(r[1])), cv2.FONT_HERSHEY_SIMPLEX, 1.1 * font, (0, 0, 0),
                    thick, cv2.LINE_AA)
    return img


def preview_size(width: int, height: int, max_side: int = OVERLAY_MAX_SIDE) -> tuple[int, int]:
    """The overlay's (width, height) px for a width x height photo: its long side at most max_side, each side at
    least 1 px."""
    s = min(1.0, max_side / max(width, height))
    return max(1, round(width * s)), max(1, round(height * s))


def preview(image: np.ndarray | None, roots: np.ndarray, meshes: list[np.ndarray], faces: np.ndarray,
            camera: Camera, inferred: list[np.ndarray] | None = None) -> np.ndarray:
    """The overlay (on a grey canvas when there is no photo), its long side at most OVERLAY_MAX_SIDE, beside the
    bird's-eye view (as tall as the overlay, within PANEL_SIDE; a very flat overlay is padded grey to it), as one
    BGR image."""
    import cv2

    w, h = preview_size(camera.width, camera.height)
    if image is None:
        small = np.full((h, w, 3), 90, np.uint8)
    else:
        small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA) if image.shape[:2] != (h, w) else image
    over = draw_meshes(small, meshes, faces, camera, inferred=inferred, detail=PREVIEW_DETAIL)
    side = int(np.clip(h, *PANEL_SIDE))
    if h < side:
        pad = np.full((side, w, 3), 90, np.uint8)
        pad[(side - h) // 2:(side - h) // 2 + h] = over
        over = pad
    top = draw_topdown(roots, meshes, size_px=side)
    return cv2.hconcat([over, top])


def encode_jpeg(image: np.ndarray, quality: int = 90) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("OpenCV could not encode the preview")
    return buf.tobytes()


def inferred_faces(res, faces: np.ndarray) -> list[np.ndarray] | None:
    """Per person of a SceneResult, (F,) bool: the faces whose body part follows a joint that was not seen
    (SceneResult.face_joint, PersonMesh.seen); None when the result does not say."""
    fj = getattr(res, "face_joint", None)
    if fj is None or len(fj) != len(faces):
        return None
    return [None if p.seen is None else ~np.asarray(p.seen, bool)[fj] for p in res.people]


def preview_jpeg(res, faces: np.ndarray, image: np.ndarray | None = None, max_side: int = 2048) -> bytes:
    """preview.jpg of a pipeline.SceneResult: the meshes over the photo (grey when none) beside a bird's-eye view,
    the inferred parts lighter; at most max_side px on its long side."""
    import cv2

    roots = np.array([p.root for p in res.people]).reshape(-1, 3)
    pic = preview(image, roots, [p.vertices for p in res.people], faces, res.camera, inferred_faces(res, faces))
    s = max_side / max(pic.shape[:2])
    if s < 1:
        pic = cv2.resize(pic, (max(1, round(pic.shape[1] * s)), max(1, round(pic.shape[0] * s))),
                         interpolation=cv2.INTER_AREA)
    return encode_jpeg(pic)
