"""Robust multi-view triangulation of many keypoints at once.

Every (frame, keypoint) is one point seen by up to C cameras. Each point is solved
independently (a numba kernel, parallel over points): two-view DLT hypotheses from all
pairs of its most confident views, scored on pixel reprojection error over every view
(MSAC), then a confidence-weighted DLT refit on the inliers, reweighted by depth so that
its algebraic residual becomes the pixel residual (iterative linear triangulation), with
the inliers updated after each refit.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numba
import numpy as np

from dynahuman_tools.camera import Camera


@dataclass(frozen=True)
class Triangulation:
    """Result for N points seen by C cameras.

    Attributes:
        points: [N, 3] world points (zeros where rejected).
        confidence: [N] mean inlier confidence × (1 − 0.5^(inliers − 1)); 0 when rejected.
        inliers: [N, C] views that agree with the point within the threshold.
        residuals: [N, C] pixel reprojection error per observed view (NaN where unobserved
            or rejected).
    """

    points: np.ndarray
    confidence: np.ndarray
    inliers: np.ndarray
    residuals: np.ndarray

    @property
    def accepted(self) -> np.ndarray:
        """[N] points with enough agreeing views."""
        return self.confidence > 0


def triangulate(
    keypoints: np.ndarray,
    projections: np.ndarray,
    *,
    reproj_thresh: float = 10.0,
    min_views: int = 2,
    max_hypothesis_views: int = 8,
    refit_iterations: int = 3,
) -> Triangulation:
    """Triangulate [N, C, 3] pinhole keypoints (x, y, confidence) with [C, 3, 4] matrices.

    Pixel coordinates must be undistorted (see `triangulate_cameras`). A view with
    confidence 0 is unobserved. RANSAC hypotheses are all pairs among each point's
    `max_hypothesis_views` most confident views; a point needs `min_views` inlier views
    (reprojection error < `reproj_thresh` px, in front of the camera) to be accepted.
    """
    keypoints = np.asarray(keypoints, dtype=np.float64)
    projections = np.asarray(projections, dtype=np.float64)
    if keypoints.ndim != 3 or keypoints.shape[2] != 3:
        raise ValueError(f"keypoints must be [N, C, 3], got {keypoints.shape}")
    if projections.shape != (keypoints.shape[1], 3, 4):
        raise ValueError(f"projections must be [{keypoints.shape[1]}, 3, 4], got {projections.shape}")
    if min_views < 2:
        raise ValueError(f"min_views must be at least 2, got {min_views}")
    # A non-finite coordinate cannot be an observation, whatever its confidence.
    finite = np.isfinite(keypoints).all(-1)
    keypoints = np.where(finite[..., None], keypoints, 0.0)
    n, c = keypoints.shape[:2]
    points = np.zeros((n, 3))
    confidence = np.zeros(n)
    inliers = np.zeros((n, c), dtype=np.bool_)
    residuals = np.full((n, c), np.nan)
    pairs = np.array(list(combinations(range(min(c, max_hypothesis_views)), 2)), dtype=np.int64)
    if len(pairs):
        _triangulate_points(np.ascontiguousarray(keypoints), np.ascontiguousarray(projections),
                            pairs.reshape(-1, 2), float(reproj_thresh), int(min_views),
                            int(refit_iterations), points, confidence, inliers, residuals)
    return Triangulation(points, confidence, inliers, residuals)


def triangulate_cameras(keypoints: np.ndarray, cameras: list[Camera], **options) -> Triangulation:
    """`triangulate` for [N, C, 3] *distorted* pixels of `cameras` (undistorted first)."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    if keypoints.shape[1] != len(cameras):
        raise ValueError(f"{keypoints.shape[1]} views of keypoints for {len(cameras)} cameras")
    pinhole = keypoints.copy()
    for v, cam in enumerate(cameras):
        if cam.has_distortion:
            pinhole[:, v, :2] = cam.undistort_points(keypoints[:, v, :2])
    projections = np.stack([cam.projection_matrix for cam in cameras])
    return triangulate(pinhole, projections, **options)


@numba.njit(parallel=True, cache=True)
def _triangulate_points(kp, P, pairs, thresh, min_views, iterations, points, conf, inl, res):
    n, c = kp.shape[0], kp.shape[1]
    for i in numba.prange(n):
        w = np.maximum(kp[i, :, 2], 0.0)
        order = np.argsort(-w, kind="mergesort")
        X = np.zeros(3)
        best = -1.0
        normal = np.zeros((3, 4))
        Y = np.zeros(3)
        for h in range(pairs.shape[0]):
            a, b = order[pairs[h, 0]], order[pairs[h, 1]]
            if w[a] <= 0.0 or w[b] <= 0.0:
                continue
            normal[:] = 0.0
            _add_rows(normal, P[a], kp[i, a, 0], kp[i, a, 1], 1.0)
            _add_rows(normal, P[b], kp[i, b, 0], kp[i, b, 1], 1.0)
            if not _solve(normal, Y):
                continue
            score = _msac_score(Y, kp[i], w, P, thresh)
            if score > best:
                best = score
                X[:] = Y
        if best < 0.0:
            continue
        count = _mark_inliers(X, kp[i], w, P, thresh, inl[i], res[i])
        for _ in range(iterations):
            if count < 2:
                break
            normal[:] = 0.0
            for v in range(c):
                if inl[i, v]:
                    depth = P[v, 2, 0] * X[0] + P[v, 2, 1] * X[1] + P[v, 2, 2] * X[2] + P[v, 2, 3]
                    _add_rows(normal, P[v], kp[i, v, 0], kp[i, v, 1], (w[v] / depth) ** 2)
            if not _solve(normal, Y):
                break
            X[:] = Y
            count = _mark_inliers(X, kp[i], w, P, thresh, inl[i], res[i])
        if count < min_views:
            inl[i, :] = False
            res[i, :] = np.nan
            continue
        total = 0.0
        for v in range(c):
            if inl[i, v]:
                total += w[v]
        points[i] = X
        conf[i] = total / count * (1.0 - 0.5 ** (count - 1))


@numba.njit(inline="always")
def _add_rows(normal, Pv, x, y, weight):
    """Add `weight` × (rᵀr) of the DLT rows x·P3 − P1, y·P3 − P2 to the [3, 4] system."""
    for r in range(2):
        coord = x if r == 0 else y
        r0 = coord * Pv[2, 0] - Pv[r, 0]
        r1 = coord * Pv[2, 1] - Pv[r, 1]
        r2 = coord * Pv[2, 2] - Pv[r, 2]
        r3 = coord * Pv[2, 3] - Pv[r, 3]
        for j in range(3):
            rj = weight * (r0 if j == 0 else (r1 if j == 1 else r2))
            normal[j, 0] += rj * r0
            normal[j, 1] += rj * r1
            normal[j, 2] += rj * r2
            normal[j, 3] += rj * r3


@numba.njit(inline="always")
def _solve(normal, out):
    """Solve A X = −b for the [3, 4] system [A | b] by Cramer's rule; False if singular."""
    a = normal
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    scale = 0.0
    for j in range(3):
        for k in range(3):
            scale = max(scale, abs(a[j, k]))
    if not abs(det) > 1e-12 * scale**3:
        return False
    c10 = a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]
    c11 = a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]
    c12 = a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]
    c20 = a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]
    c21 = a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]
    c22 = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    b0, b1, b2 = -a[0, 3], -a[1, 3], -a[2, 3]
    out[0] = (c00 * b0 + c10 * b1 + c20 * b2) / det
    out[1] = (c01 * b0 + c11 * b1 + c21 * b2) / det
    out[2] = (c02 * b0 + c12 * b1 + c22 * b2) / det
    return True


@numba.njit(inline="always")
def _reprojection_error2(X, Pv, x, y):
    """Squared pixel error of X in a view, or inf behind the camera."""
    u = Pv[0, 0] * X[0] + Pv[0, 1] * X[1] + Pv[0, 2] * X[2] + Pv[0, 3]
    v = Pv[1, 0] * X[0] + Pv[1, 1] * X[1] + Pv[1, 2] * X[2] + Pv[1, 3]
    d = Pv[2, 0] * X[0] + Pv[2, 1] * X[1] + Pv[2, 2] * X[2] + Pv[2, 3]
    if d <= 0.0:
        return np.inf
    return (u / d - x) ** 2 + (v / d - y) ** 2


@numba.njit(inline="always")
def _msac_score(X, kp, w, P, thresh):
    t2 = thresh * thresh
    score = 0.0
    for v in range(P.shape[0]):
        if w[v] > 0.0:
            e2 = _reprojection_error2(X, P[v], kp[v, 0], kp[v, 1])
            if e2 < t2:
                score += w[v] * (1.0 - e2 / t2)
    return score


@numba.njit(inline="always")
def _mark_inliers(X, kp, w, P, thresh, inl, res):
    count = 0
    for v in range(P.shape[0]):
        if w[v] > 0.0:
            e2 = _reprojection_error2(X, P[v], kp[v, 0], kp[v, 1])
            res[v] = np.sqrt(e2)
            inl[v] = e2 < thresh * thresh
            count += inl[v]
        else:
            res[v] = np.nan
            inl[v] = False
    return count
