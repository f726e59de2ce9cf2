"""Camera model: projection vs OpenCV, inverses, resizing, undistortion, serialisation."""

import json

import cv2
import numpy as np
import pytest

from dynahuman_tools.camera import Camera, look_at

DIST5 = np.array([-0.21, 0.08, 0.0012, -0.0009, -0.015])
DIST8 = np.array([0.12, -0.05, 0.0011, 0.0007, 0.01, 0.03, -0.02, 0.004])


def _camera(dist) -> Camera:
    rvec = np.array([0.2, -0.4, 0.1])
    K = np.array([[812.0, 0.0, 330.2], [0.0, 805.5, 241.7], [0.0, 0.0, 1.0]])
    return Camera("cam", K, dist, cv2.Rodrigues(rvec)[0], [0.1, -0.2, 3.0], 640, 480)


def _points_in_view(cam: Camera, n: int, seed: int = 0, margin: float = 0.35) -> np.ndarray:
    """[n, 3] world points whose undistorted projections lie well inside the image."""
    rng = np.random.default_rng(seed)
    und = cam.undistorted()
    pix = rng.uniform([margin * cam.width, margin * cam.height],
                      [(1 - margin) * cam.width, (1 - margin) * cam.height], size=(n, 2))
    return und.unproject(pix, rng.uniform(2.0, 5.0, n))


def _render_dot(shape, centre, sigma) -> np.ndarray:
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    return np.exp(-((xs - centre[0]) ** 2 + (ys - centre[1]) ** 2) / (2 * sigma**2))


def _centroid(image: np.ndarray) -> np.ndarray:
    ys, xs = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
    w = image.astype(np.float64)
    return np.array([(xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()])


@pytest.mark.parametrize("dist", [DIST5, DIST8], ids=["5-term", "8-term"])
def test_project_matches_opencv(dist):
    cam = _camera(dist)
    pts = np.random.default_rng(1).uniform(-1, 1, (200, 3)) + [0, 0, 1.0]
    rvec = cv2.Rodrigues(cam.R)[0]
    ref = cv2.projectPoints(pts, rvec, cam.t, cam.K, cam.dist)[0][:, 0]
    np.testing.assert_allclose(cam.project(pts), ref, atol=1e-6, rtol=0)


@pytest.mark.parametrize("dist", [DIST5, DIST8], ids=["5-term", "8-term"])
def test_undistort_points_inverts_distortion(dist):
    cam = _camera(dist)
    pts = _points_in_view(cam, 100, margin=0.05)
    distorted = cam.project(pts)
    assert np.abs(distorted - cam.undistorted().project(pts)).max() > 1.0  # distortion matters
    np.testing.assert_allclose(cam.undistort_points(distorted), cam.undistorted().project(pts),
                               atol=1e-6, rtol=0)


@pytest.mark.parametrize("dist", [np.zeros(0), DIST5, DIST8], ids=["none", "5-term", "8-term"])
def test_unproject_inverts_project(dist):
    cam = _camera(dist)
    pts = _points_in_view(cam, 100, seed=2)
    np.testing.assert_allclose(cam.unproject(cam.project(pts), cam.depth(pts)), pts, atol=1e-6)


def test_rays_pass_through_points():
    cam = _camera(DIST5)
    pts = _points_in_view(cam, 20, seed=3)
    origin, dirs = cam.rays(cam.project(pts))
    to_pts = (pts - origin) / np.linalg.norm(pts - origin, axis=1, keepdims=True)
    np.testing.assert_allclose(dirs, to_pts, atol=1e-7)
    np.testing.assert_allclose(origin, cam.center, atol=1e-12)


def test_resized_matches_exact_image_downscale():
    cam = Camera("c", [[300.0, 0, 91.3], [0, 310.0, 62.8], [0, 0, 1]], [], np.eye(3), [0, 0, 0],
                 192, 128)
    point = np.array([[0.071, -0.043, 1.0]])
    u = cam.project(point)[0]
    image = _render_dot((cam.height, cam.width), u, sigma=3.0)
    half = cv2.resize(image, (96, 64), interpolation=cv2.INTER_AREA)  # exact 2x2 box average
    small = cam.resized(96, 64)
    expected = (u + 0.5) * 0.5 - 0.5
    np.testing.assert_allclose(small.project(point)[0], expected, atol=1e-12)
    np.testing.assert_allclose(_centroid(half), small.project(point)[0], atol=1e-3)
    np.testing.assert_allclose(cam.scaled(0.5).K, small.K)


def test_undistort_image_moves_dot_to_undistorted_projection():
    cam = Camera("c", [[220.0, 0, 99.5], [0, 220.0, 79.5], [0, 0, 1]], [-0.3, 0.1, 0.002, -0.001, 0],
                 np.eye(3), [0, 0, 0], 200, 160)
    point = np.array([[0.33, -0.24, 1.0]])
    distorted, undistorted = cam.project(point)[0], cam.undistorted().project(point)[0]
    assert np.linalg.norm(distorted - undistorted) > 3.0
    image = _render_dot((cam.height, cam.width), distorted, sigma=1.5).astype(np.float32)
    out = cam.undistort_image(image)
    np.testing.assert_allclose(_centroid(out), undistorted, atol=0.1)


def test_to_dict_from_dict_round_trip():
    cam = _camera(DIST8)
    back = Camera.from_dict("cam", json.loads(json.dumps(cam.to_dict())))
    assert back.allclose(cam, atol=0)
    assert back.dist.size == 8 and back.width == 640 and back.height == 480


def test_look_at_centre_direction_and_orientation():
    eye, target, up = np.array([0.0, -3.0, 1.2]), np.array([0.1, 0.0, 1.0]), np.array([0, 0, 1.0])
    cam = look_at("c", eye, target, up, focal=500, width=640, height=480)
    np.testing.assert_allclose(cam.center, eye, atol=1e-12)
    d = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(cam.viewing_direction, d, atol=1e-12)
    assert np.isclose(np.linalg.det(cam.R), 1.0)
    np.testing.assert_allclose(cam.project(target[None])[0], [cam.cx, cam.cy], atol=1e-9)
    above, right = cam.project(np.array([target + 0.3 * up, target + [0.3, 0, 0]]))
    assert above[1] < cam.cy - 10  # image rows point down, away from `up`
    assert right[0] > cam.cx + 10  # +x of the world is on the right when looking along +y


def test_projection_matrix_matches_project_without_distortion():
    cam = _camera(np.zeros(0))
    pts = _points_in_view(cam, 10, seed=4)
    h = np.concatenate([pts, np.ones((10, 1))], axis=1) @ cam.projection_matrix.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], cam.project(pts), atol=1e-9)
