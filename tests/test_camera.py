import numpy as np
import pytest

from mugcli.camera import Camera, backproject, depth_to_measure, make_camera, measure_to_depth, project_points
from mugcli.errors import MugError


def test_known_projection():
    cam = Camera(1500.0, 1500.0, 640.0, 360.0, 1280, 720, "focal")
    np.testing.assert_allclose(project_points(np.array([0.5, 0.0, 2.0]), cam), [1015.0, 360.0], atol=1e-9)


def test_backprojection_inverts_projection():
    cam = Camera(1200.0, 1180.0, 600.0, 350.0, 1280, 720, "intrinsics")
    pts = np.array([[0.5, -0.2, 2.0], [-1.0, 0.7, 9.5]])
    np.testing.assert_allclose(backproject(project_points(pts, cam), pts[:, 2], cam), pts, atol=1e-9)


def test_depth_measure_round_trip_and_value():
    # D = 5 m, S = 1000 px, f = 1500 px: D~ = 5000 * 1000 / (1000 * 200 * 1500) = 1/60
    np.testing.assert_allclose(depth_to_measure(5.0, 1000, 1500), 1 / 60, rtol=1e-12)
    d = np.array([2.0, 7.3, 20.0])
    np.testing.assert_allclose(measure_to_depth(depth_to_measure(d, 1920, 1100), 1920, 1100), d, rtol=1e-12)


def test_default_and_user_intrinsics():
    cam = make_camera(640, 480)  # 60 degrees across the long side: f = 320 / tan(30 deg) = 554.26 px
    assert (cam.cx, cam.cy, cam.source) == (320.0, 240.0, "default")
    np.testing.assert_allclose(cam.fx, 320.0 / np.tan(np.radians(30.0)), rtol=1e-12)
    half = make_camera(320, 240)  # the same photo at half size: half the focal length, so the same depths
    np.testing.assert_allclose(half.fx, cam.fx / 2, rtol=1e-12)
    np.testing.assert_allclose(make_camera(1000, 2000, fov_deg=90.0).fx, 1000.0, rtol=1e-12)  # long side / 2
    cam = make_camera(640, 480, focal_px=800)
    assert (cam.fx, cam.fy, cam.source) == (800.0, 800.0, "focal")
    cam = make_camera(640, 480, focal_px=800, intrinsics={"fx": 700.0, "fy": 710.0, "cx": 300.0, "cy": None})
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.source) == (700.0, 710.0, 300.0, 240.0, "intrinsics")


def test_bad_camera_is_a_user_error():
    with pytest.raises(MugError, match="focal lengths must be"):
        Camera(0.0, 1.0, 0.0, 0.0, 10, 10, "focal")
    for fx in (float("inf"), float("nan"), 1e-300, 1e9):
        with pytest.raises(MugError, match="focal lengths must be"):
            Camera(fx, fx, 5.0, 5.0, 10, 10, "focal")
    with pytest.raises(MugError, match="principal point"):
        Camera(100.0, 100.0, -1e308, 5.0, 10, 10, "intrinsics")
    with pytest.raises(MugError, match="field of view"):
        make_camera(10, 10, fov_deg=180.0)


def test_a_root_that_was_not_seen_is_placed_by_the_joints_that_were():
    """Cut at the waist: the pelvis is absent, its filled-in pixel a guess. The root comes out where the person's
    root-relative joints project onto its seen 2D joints: exactly the true root for exact joints."""
    from mugcli.camera import place_roots

    cam = Camera(1000.0, 1000.0, 640.0, 360.0, 1280, 720, "focal")
    rel = np.array([[[0.0, -0.5, 0.02], [0.2, -0.45, 0.0], [-0.2, -0.45, 0.05], [0.1, 0.4, -0.1]]])  # (1, 4, 3)
    root = np.array([0.7, -0.3, 4.0])
    xy = project_points(rel + root, cam)  # (1, 4, 2)
    present = np.array([[True, True, True, False]])  # the last joint (below the frame) not seen
    got = place_roots(np.array([[900.0, 900.0]]), xy, present, rel, np.array([4.0]), np.array([False]), cam)
    np.testing.assert_allclose(got[0], root, rtol=1e-9, atol=1e-9)
    seen = place_roots(xy[:, 3], xy, present, rel, np.array([4.0]), np.array([True]), cam)  # a seen root: its ray
    np.testing.assert_allclose(project_points(seen[0], cam), xy[0, 3], atol=1e-6)
