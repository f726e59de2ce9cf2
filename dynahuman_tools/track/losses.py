"""Data and smoothness terms of the body fit (per frame).

Robustness: squared data residuals (m²) pass through Geman–McClure, `ρ(r²) = s² r² / (r² + s²)`,
quadratic below the scale `s` and bounded by `s²` above it, so a wrong marker or a stray
point costs at most as much as a residual of about `s`. Squared accelerations pass through
Charbonnier, quadratic below its scale (jitter, smoothed away) and linear above it (real fast
motion, whose pull on the fit is bounded so the data terms keep it).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor


def geman_mcclure(squared: Tensor, scale: float) -> Tensor:
    """Elementwise ρ of squared residuals with scale `scale` (m)."""
    s2 = scale * scale
    return s2 * squared / (squared + s2)


def marker_term(predicted: Tensor, observed: Tensor, confidence: Tensor, scale: float) -> Tensor:
    """[B, K, 3], [B, K, 3], [B, K] → [B] confidence-weighted mean of ρ(‖p − m‖²)."""
    squared = (predicted - observed).square().sum(-1)
    weight_sum = confidence.sum(1).clamp_min(1e-6)
    return (confidence * geman_mcclure(squared, scale)).sum(1) / weight_sum


def point_to_plane_term(points: Tensor, targets: Tensor, normals: Tensor, valid: Tensor, scale: float) -> Tensor:
    """[B, P, 3] points, their [B, P, 3] target points with [B, P, 3] normals, [B, P] valid
    → [B] mean of ρ(((p − q)·n)²) over the valid pairs (0 for a frame without any)."""
    distance = ((points - targets) * normals).sum(-1)
    robust = geman_mcclure(distance.square(), scale) * valid
    return robust.sum(1) / valid.sum(1).clamp_min(1)


def charbonnier(squared: Tensor, scale: float) -> Tensor:
    """Elementwise ρ(r²) = 2 s² (√(1 + r²/s²) − 1) of squared values with scale `s`: r² for
    r ≪ s, growing like 2 s r above it (written in a form without cancellation near 0)."""
    return 2.0 * squared / (1.0 + torch.sqrt(1.0 + squared / (scale * scale)))


def acceleration(values: Tensor, fps: float, scale: float, weights: Tensor | None = None) -> Tensor:
    """[F, N, D] values sampled at `fps` Hz (N items of D coordinates: the joints, or one
    translation) → scalar mean over the F − 2 inner frames and the N items of
    `charbonnier(‖a‖², scale)`, with a = (x_{f+1} − 2 x_f + x_{f−1}) · fps² the acceleration
    in units/s² (`scale` in the same units). weights: [F − 2] factors per inner frame.
    0 for fewer than 3 frames."""
    if values.shape[0] < 3:
        return values.sum() * 0.0
    second = (values[2:] - 2 * values[1:-1] + values[:-2]) * (fps * fps)
    per_frame = charbonnier(second.square().sum(-1), scale).mean(-1)
    if weights is not None:
        per_frame = per_frame * weights
    return per_frame.mean()


class ScanCorrespondences:
    """Nearest-neighbour pairs between the body samples and each frame's scan, both ways.

    The scans are fixed, so their k-d trees are built once; the body moves, so its
    samples' trees are rebuilt on each `update`. Pairs farther than `max_distance` or
    whose normals disagree (opposite sides of a thin part) are marked invalid.
    scans: per frame a Scan or None (padded to the longest scan, padding invalid).
    """

    def __init__(self, scans: list, max_distance: float):
        self.max_distance = max_distance
        count = max([len(s.points) for s in scans if s is not None], default=1)
        batch = len(scans)
        self.has_scan = np.array([s is not None for s in scans])
        points = np.zeros((batch, count, 3), np.float32)
        normals = np.zeros((batch, count, 3), np.float32)
        self.scan_valid = np.zeros((batch, count), bool)
        for b, scan in enumerate(scans):
            if scan is not None:
                points[b, :len(scan.points)] = scan.points
                normals[b, :len(scan.points)] = scan.normals
                self.scan_valid[b, :len(scan.points)] = True
        self.trees = [None if s is None else cKDTree(s.points) for s in scans]
        self.points = torch.from_numpy(points)
        self.normals = torch.from_numpy(normals)
        self.body_to_scan = torch.zeros(batch, 1, dtype=torch.long)
        self.body_to_scan_valid = torch.zeros(batch, 1)
        self.scan_to_body = torch.zeros(batch, count, dtype=torch.long)
        self.scan_to_body_valid = torch.zeros(batch, count)

    def update(self, body_points: Tensor, body_normals: Tensor) -> None:
        """Re-pair with the current posed samples [B, N, 3] and their normals [B, N, 3]."""
        body = body_points.detach().cpu().numpy()
        body_n = body_normals.detach().cpu().numpy()
        batch, samples = body.shape[:2]
        b2s = np.zeros((batch, samples), np.int64)
        b2s_ok = np.zeros((batch, samples), bool)
        s2b = np.zeros(self.scan_valid.shape, np.int64)
        s2b_ok = np.zeros(self.scan_valid.shape, bool)
        scan_n = self.normals.numpy()
        for b, tree in enumerate(self.trees):
            if tree is None:
                continue
            dist, idx = tree.query(body[b], distance_upper_bound=self.max_distance, workers=1)
            found = np.isfinite(dist)
            idx = np.where(found, idx, 0)
            b2s[b], b2s_ok[b] = idx, found & ((scan_n[b, idx] * body_n[b]).sum(1) > 0)
            count = int(self.scan_valid[b].sum())
            dist, idx = cKDTree(body[b]).query(self.points[b, :count].numpy(),
                                               distance_upper_bound=self.max_distance)
            found = np.isfinite(dist)
            idx = np.where(found, idx, 0)
            s2b[b, :count] = idx
            s2b_ok[b, :count] = found & ((body_n[b, idx] * scan_n[b, :count]).sum(1) > 0)
        self.body_to_scan, self.body_to_scan_valid = torch.from_numpy(b2s), torch.from_numpy(b2s_ok).float()
        self.scan_to_body, self.scan_to_body_valid = torch.from_numpy(s2b), torch.from_numpy(s2b_ok).float()

    def terms(self, body_points: Tensor, body_normals: Tensor, scale: float) -> tuple[Tensor, Tensor]:
        """[B] body→scan and [B] scan→body point-to-plane costs for the current pairs."""
        b2s = self.body_to_scan[..., None].expand(-1, -1, 3)
        to_scan = point_to_plane_term(body_points, self.points.gather(1, b2s),
                                      self.normals.gather(1, b2s), self.body_to_scan_valid, scale)
        s2b = self.scan_to_body[..., None].expand(-1, -1, 3)
        to_body = point_to_plane_term(self.points, body_points.gather(1, s2b),
                                      body_normals.gather(1, s2b), self.scan_to_body_valid, scale)
        return to_scan, to_body
