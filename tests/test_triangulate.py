"""Robust triangulation against known 3D points in a synthetic camera ring."""

from __future__ import annotations

import numpy as np
import pytest

from dynahuman_tools.camera import Camera, look_at
from dynahuman_tools.markers.triangulate import triangulate, triangulate_cameras


def ring(n: int = 8, radius: float = 3.0, dist=None) -> list[Camera]:
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return [
        look_at(f"cam{i:02d}", [radius * np.cos(a), radius * np.sin(a), 1.0 + 0.4 * (i % 2)],
                [0, 0, 0.9], [0, 0, 1], focal=900.0, width=1000, height=1000, dist=dist)
        for i, a in enumerate(angles)
    ]


def observe(cams, points, rng, noise=1.0, outlier_rate=0.2):
    """[N, C, 3] noisy pixels + confidences, and the [N, C] mask of injected outliers."""
    n, c = len(points), len(cams)
    kp = np.zeros((n, c, 3))
    for v, cam in enumerate(cams):
        kp[:, v, :2] = cam.project(points) + rng.normal(0, noise, (n, 2))
    kp[..., 2] = rng.uniform(0.5, 1.0, (n, c))
    outliers = rng.random((n, c)) < outlier_rate
    # Outliers 30-200 px off in a random direction: wrong limb, left/right swap.
    angle = rng.uniform(0, 2 * np.pi, outliers.sum())
    offset = rng.uniform(30, 200, outliers.sum())
    kp[outliers, :2] += np.stack([np.cos(angle), np.sin(angle)], 1) * offset[:, None]
    return kp, outliers


@pytest.fixture
def scene():
    rng = np.random.default_rng(0)
    points = rng.uniform([-0.4, -0.4, 0.05], [0.4, 0.4, 1.8], (3000, 3))
    return rng, points


def test_noise_and_outliers_median_error_below_5mm(scene):
    rng, points = scene
    cams = ring()
    kp, outliers = observe(cams, points, rng)
    tri = triangulate_cameras(kp, cams, reproj_thresh=10.0)
    err_mm = np.linalg.norm(tri.points - points, axis=1) * 1000
    assert np.median(err_mm) <= 5.0
    assert np.percentile(err_mm, 90) <= 10.0
    # Outliers (>= 30 px off) must not be inliers; clean views almost all are.
    assert (tri.inliers & outliers).sum() <= 0.01 * outliers.sum()
    assert (tri.inliers & ~outliers).sum() >= 0.99 * (~outliers).sum()
    assert np.nanmax(tri.residuals[tri.inliers]) < 10.0
    assert np.mean(tri.residuals[outliers & tri.accepted[:, None]] > 10.0) >= 0.99


def test_exact_observations_recover_points_and_confidence():
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.5, 0.5, (50, 3)) + [0, 0, 0.9]
    cams = ring(6)
    kp = np.concatenate([np.stack([c.project(points) for c in cams], 1), np.full((50, 6, 1), 0.8)], 2)
    tri = triangulate_cameras(kp, cams)
    np.testing.assert_allclose(tri.points, points, atol=1e-7)
    # Mean inlier confidence 0.8 × (1 − 0.5^(6 − 1)).
    np.testing.assert_allclose(tri.confidence, 0.8 * (1 - 0.5**5), rtol=1e-9)
    assert tri.inliers.all()


def test_distortion_is_undone_before_the_dlt():
    rng = np.random.default_rng(2)
    points = rng.uniform(-0.4, 0.4, (200, 3)) + [0, 0, 0.9]
    cams = ring(8, dist=np.array([-0.25, 0.08, 0.001, -0.001, 0.0]))
    kp = np.concatenate([np.stack([c.project(points) for c in cams], 1), np.ones((200, 8, 1))], 2)
    tri = triangulate_cameras(kp, cams, reproj_thresh=2.0)
    np.testing.assert_allclose(tri.points, points, atol=1e-5)


def test_min_views_rejects_points_seen_too_rarely():
    rng = np.random.default_rng(3)
    points = rng.uniform(-0.3, 0.3, (4, 3)) + [0, 0, 0.9]
    cams = ring(8)
    kp = np.concatenate([np.stack([c.project(points) for c in cams], 1), np.ones((4, 8, 1))], 2)
    kp[0, 1:, 2] = 0  # seen by one view
    kp[1, 2:, 2] = 0  # seen by two views
    kp[2, 3:, 2] = 0  # seen by three views
    tri = triangulate_cameras(kp, cams, min_views=3)
    assert tri.accepted.tolist() == [False, False, True, True]
    assert tri.confidence[0] == tri.confidence[1] == 0
    np.testing.assert_array_equal(tri.points[:2], 0)
    assert np.isnan(tri.residuals[:2]).all()
    np.testing.assert_allclose(tri.points[2:], points[2:], atol=1e-7)
    assert triangulate_cameras(kp, cams, min_views=2).accepted.tolist() == [False, True, True, True]


def test_two_views_that_disagree_are_rejected():
    cams = ring(8)
    point = np.array([[0.1, -0.2, 1.0]])
    kp = np.zeros((1, 8, 3))
    kp[0, :, :2] = np.stack([c.project(point)[0] for c in cams])
    kp[0, :2, 2] = 1.0
    kp[0, 1, 1] += 60.0  # vertical error: off the epipolar line of view 0
    assert not triangulate_cameras(kp, cams, reproj_thresh=10.0).accepted[0]


def test_shape_and_option_errors():
    with pytest.raises(ValueError, match="keypoints must be"):
        triangulate(np.zeros((3, 4)), np.zeros((4, 3, 4)))
    with pytest.raises(ValueError, match="projections must be"):
        triangulate(np.zeros((3, 4, 3)), np.zeros((5, 3, 4)))
    with pytest.raises(ValueError, match="min_views"):
        triangulate(np.zeros((3, 4, 3)), np.zeros((4, 3, 4)), min_views=1)
