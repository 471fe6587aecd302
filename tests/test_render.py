import numpy as np

from mugcli.camera import Camera
from mugcli.render import draw_meshes, draw_topdown, preview, preview_size, rasterise


def test_a_near_triangle_covers_its_projection():
    cam = Camera(100.0, 100.0, 50.0, 50.0, 100, 100, "focal")
    tri = np.array([[-0.2, -0.2, 1.0], [0.2, -0.2, 1.0], [0.0, 0.2, 1.0]])  # projects to (30,30) (70,30) (50,70)
    img = np.zeros((100, 100, 3), np.uint8)
    out = draw_meshes(img, [tri], np.array([[0, 2, 1]]), cam, alpha=1.0)  # wound as Anny's: front to the camera
    assert out[45, 50].any() and not out[10, 10].any() and not out[80, 50].any()
    back = np.array([[0, 1, 2]])  # the other winding: the body's inside, turned away, left out unless cull=False
    assert not draw_meshes(img, [tri], back, cam, alpha=1.0).any()
    assert draw_meshes(img, [tri], back, cam, alpha=1.0, cull=False)[45, 50].any()
    assert not out[50, 35].any() and out[50, 45].any()  # the slanted edge x = 30 + 20 (y - 30) / 40 at y = 50: 40


def test_the_nearer_triangle_wins_and_inferred_parts_are_lighter():
    cam = Camera(100.0, 100.0, 50.0, 50.0, 100, 100, "focal")
    near = np.array([[-0.2, -0.2, 1.0], [0.2, -0.2, 1.0], [0.0, 0.2, 1.0]])
    far = near * 2.0  # the same projection, twice as far
    faces = np.array([[0, 2, 1]])
    img = np.zeros((100, 100, 3), np.uint8)
    only_near = draw_meshes(img, [near], faces, cam, alpha=1.0)
    # each person its colour (COLOURS[k] x the shade, ~1 facing the camera): the near one's shows, in either order
    assert np.abs(draw_meshes(img, [far, near], faces, cam, alpha=1.0)[45, 50].astype(int) - (245, 150, 66)).max() < 8
    assert np.abs(draw_meshes(img, [near, far], faces, cam, alpha=1.0)[45, 50].astype(int) - (66, 135, 245)).max() < 8
    light = draw_meshes(img, [near], faces, cam, alpha=1.0, inferred=[np.array([True])])
    lit, own = light[45, 50].astype(int), only_near[45, 50].astype(int)
    assert (lit >= own).all() and (lit - own).sum() > 150  # toward white


def test_rasterise_covers_a_square_made_of_two_triangles_once():
    px = np.array([[[10, 10], [29, 10], [29, 29]], [[10, 10], [29, 29], [10, 29]]], np.float64)
    col, mask = rasterise(px, np.array([1.0, 1.0]), np.array([[255.0, 0, 0], [255.0, 0, 0]]), 40, 40)
    assert mask.sum() == 20 * 20 and mask[10:30, 10:30].all()


def test_topdown_marks_each_person_where_it_stands():
    roots = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, 6.0]])
    mesh = roots[:1] + np.zeros((14, 3))  # 14 vertices at the first root: dots at its place
    img = draw_topdown(roots, [mesh], size_px=200, max_depth_m=10.0)
    margin, scale = 20 * 200 / 480, (200 - 2 * 20 * 200 / 480) / 10.0
    x, y = int(round(100)), int(round(200 - margin - 3.0 * scale))
    assert img.shape == (200, 200, 3) and tuple(img[y, x]) == (66, 135, 245)


def test_preview_is_bounded_for_huge_and_extreme_images():
    assert preview_size(40000, 10) == (800, 1) and preview_size(20, 40000) == (1, 800)
    for w, h in ((40000, 10), (20, 40000), (5000, 3000)):
        cam = Camera(1000.0, 1000.0, w / 2, h / 2, w, h, "focal")
        pic = preview(None, np.zeros((0, 3)), [], np.zeros((0, 3), np.int64), cam)
        assert max(pic.shape[:2]) <= 2048 and min(pic.shape[:2]) >= 1


def test_canvas_drawn_in_batches_equals_one_pass():
    """Triangles drawn a person at a time into one z-buffer (draw_meshes) give the one-pass picture: the nearest
    triangle per pixel, whatever the order."""
    from mugcli.render import Canvas, rasterise

    rng = np.random.default_rng(5)
    px = rng.uniform(0, 60, (300, 3, 2))
    z = rng.uniform(1, 5, 300)
    colour = rng.uniform(0, 255, (300, 3))
    img, mask = rasterise(px, z, colour, 48, 64)
    assert mask.mean() > 0.5
    canvas = Canvas(48, 64)
    for part in np.array_split(rng.permutation(300), 7):
        canvas.draw(px[part], z[part], colour[part])
    img2, mask2 = canvas.result()
    np.testing.assert_array_equal(mask2, mask)
    np.testing.assert_array_equal(img2, img)
