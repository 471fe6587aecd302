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
    cam = make_camera(640, 480)
    assert (cam.fx, cam.cx, cam.cy, cam.source) == (1500.0, 320.0, 240.0, "default")
    cam = make_camera(640, 480, focal_px=800)
    assert (cam.fx, cam.fy, cam.source) == (800.0, 800.0, "focal")
    cam = make_camera(640, 480, focal_px=800, intrinsics={"fx": 700.0, "fy": 710.0, "cx": 300.0, "cy": None})
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.source) == (700.0, 710.0, 300.0, 240.0, "intrinsics")


def test_bad_camera_is_a_user_error():
    with pytest.raises(MugError, match="positive"):
        Camera(0.0, 1.0, 0.0, 0.0, 10, 10, "focal")
