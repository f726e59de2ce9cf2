"""Where the point cloud supports the body, and the point-to-plane pairs that pull it there.

Per frame and correspondence round, every posed vertex looks for its nearest cloud point
(body → scan, plane of the cloud point) and every cloud point for its nearest vertex
(scan → body, plane of the vertex). A pair counts when the two are closer than
`max_distance` and their normals agree (cosine ≥ `min_normal_cos`), which drops pairs
across thin parts and onto hull bridges between limbs. A vertex is *supported* when its
own body → scan pair counts; elsewhere the fit pulls the displacement to zero.

Each pair contributes `w (nᵀ(y − p))²` for the vertex position `y`, with `w` the
Geman–McClure IRLS weight of the current residual times the normal agreement; the pairs of
a vertex sum to the quadratic form `yᵀ M y − 2 yᵀ m + c`, which is what the solver needs.
Visual-hull points sit outside the true surface in concavities: the robust weight, the
normal test and the smoothness of the solve keep those from pulling the cloth outwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dynahuman_tools.track.io import Scan


@dataclass
class FramePairs:
    """The data term of one frame.

    matrix [V, 3, 3] Σ w n nᵀ per vertex; vector [V, 3] Σ w n nᵀ p; supported [V] bool;
    residual: median |point-to-plane distance| (m) of the cloud points to the body.
    """

    matrix: np.ndarray
    vector: np.ndarray
    supported: np.ndarray
    residual: float


class ScanIndex:
    """One frame's cloud with its k-d tree (built once: the cloud does not move)."""

    def __init__(self, scan: Scan):
        self.points = scan.points.astype(np.float64)
        self.normals = scan.normals.astype(np.float64)
        self.tree = cKDTree(self.points)


def robust_weight(residual: np.ndarray, scale: float) -> np.ndarray:
    """IRLS weight of ρ(r²) = s² r² / (r² + s²): dρ/d(r²) = s⁴ / (r² + s²)², 1 at r = 0."""
    s2 = scale * scale
    return (s2 / (residual * residual + s2)) ** 2


def frame_pairs(vertices: np.ndarray, normals: np.ndarray, scan: ScanIndex, *, max_distance: float,
                min_normal_cos: float, scale: float) -> FramePairs:
    """Pairs of posed `vertices` [V, 3] (unit `normals` [V, 3]) with `scan`, both directions.

    The scan → body pairs are scaled so that, in total, they weigh as much as the
    body → scan pairs (one per supported vertex), whatever the cloud's density.
    """
    num = len(vertices)
    dist, idx = scan.tree.query(vertices, distance_upper_bound=max_distance, workers=1)
    found = np.isfinite(dist)
    idx = np.where(found, idx, 0)
    n_scan = scan.normals[idx]
    agree = (n_scan * normals).sum(1)
    b2s = found & (agree >= min_normal_cos)
    residual = ((vertices - scan.points[idx]) * n_scan).sum(1)
    w_b2s = np.where(b2s, robust_weight(residual, scale) * agree, 0.0)

    dist, vid = cKDTree(vertices).query(scan.points, distance_upper_bound=max_distance, workers=1)
    found = np.isfinite(dist)
    vid = np.where(found, vid, 0)
    n_body = normals[vid]
    agree_s = (n_body * scan.normals).sum(1)
    s2b = found & (agree_s >= min_normal_cos)
    residual_s = ((vertices[vid] - scan.points) * n_body).sum(1)
    share = b2s.sum() / max(int(s2b.sum()), 1)
    w_s2b = np.where(s2b, robust_weight(residual_s, scale) * agree_s * share, 0.0)

    matrix = np.zeros((num, 3, 3))
    vector = np.zeros((num, 3))
    _accumulate(matrix, vector, np.arange(num), w_b2s, n_scan, scan.points[idx])
    _accumulate(matrix, vector, vid, w_s2b, n_body, scan.points)
    unsigned = np.abs(residual_s[found])
    return FramePairs(matrix, vector, b2s, float(np.median(unsigned)) if unsigned.size else float("nan"))


def _accumulate(matrix: np.ndarray, vector: np.ndarray, vertex: np.ndarray, weight: np.ndarray,
                normal: np.ndarray, point: np.ndarray) -> None:
    """matrix[v] += w n nᵀ, vector[v] += w n (nᵀ p) for every pair (v, w, n, p)."""
    num = len(matrix)
    offset = weight * (normal * point).sum(1)
    for a in range(3):
        vector[:, a] += np.bincount(vertex, offset * normal[:, a], minlength=num)
        for b in range(3):
            matrix[:, a, b] += np.bincount(vertex, weight * normal[:, a] * normal[:, b], minlength=num)


def cloud_residual(vertices: np.ndarray, normals: np.ndarray, scan: ScanIndex, max_distance: float) -> float:
    """Median |point-to-plane distance| (m) of the cloud points to their nearest vertex's
    plane, over the points within `max_distance` of the body (NaN if none)."""
    dist, vid = cKDTree(vertices).query(scan.points, distance_upper_bound=max_distance, workers=1)
    found = np.isfinite(dist)
    vid = vid[found]
    unsigned = np.abs(((vertices[vid] - scan.points[found]) * normals[vid]).sum(1))
    return float(np.median(unsigned)) if unsigned.size else float("nan")
