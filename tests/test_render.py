import numpy as np

from mugcli.camera import Camera
from mugcli.render import draw_meshes, draw_topdown


def test_a_near_triangle_covers_its_projection():
    cam = Camera(100.0, 100.0, 50.0, 50.0, 100, 100, "focal")
    tri = np.array([[-0.2, -0.2, 1.0], [0.2, -0.2, 1.0], [0.0, 0.2, 1.0]])  # projects to (30,30) (70,30) (50,70)
    img = np.zeros((100, 100, 3), np.uint8)
    out = draw_meshes(img, [tri], np.array([[0, 1, 2]]), cam, alpha=1.0)
    assert out[45, 50].any() and not out[10, 10].any() and not out[80, 50].any()


def test_topdown_marks_each_person():
    roots = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, 6.0]])
    img = draw_topdown(roots, [roots[:1] + 0.01, roots[1:] + 0.01], size_px=200)
    assert img.shape == (200, 200, 3) and (img != 255).any()
