"""Per-frame residuals of a fitted motion, with the full body model (what goes in files)."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from dynahuman_tools.body import BodyModel
from dynahuman_tools.track.io import MarkerTrack, Scan
from dynahuman_tools.track.kinematics import vertex_normals


def posed_bodies(body: BodyModel, shape: np.ndarray, pose: np.ndarray, transl: np.ndarray,
                 batch: int = 60):
    """Yield (rows, BodyOutput) of the full forward pass, `batch` frames at a time."""
    shape_t = torch.as_tensor(shape, dtype=torch.float32).reshape(1, -1)
    with torch.no_grad():
        for start in range(0, len(pose), batch):
            rows = slice(start, min(start + batch, len(pose)))
            yield rows, body(torch.as_tensor(pose[rows], dtype=torch.float32), shape_t,
                             torch.as_tensor(transl[rows], dtype=torch.float32))


def residuals(body: BodyModel, layout: str, shape: np.ndarray, pose: np.ndarray, transl: np.ndarray,
              track: MarkerTrack, scans: list[Scan | None] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Marker residual [F] (mean distance over the observed, non-interpolated markers, m)
    and, with `scans`, point residual [F] (median |point-to-plane| distance from the scan
    points to the nearest body vertex along its normal, m; NaN without a scan)."""
    marker_res = np.full(len(pose), np.nan)
    point_res = None if scans is None else np.full(len(pose), np.nan)
    observed = (track.confidence > 0) & ~track.interpolated
    for rows, out in posed_bodies(body, shape, pose, transl):
        predicted = body.markers(layout, out).double().numpy()
        distance = np.linalg.norm(predicted - track.positions[rows], axis=-1)
        seen = observed[rows]
        count = seen.sum(1)
        marker_res[rows] = np.where(count > 0, (distance * seen).sum(1) / np.maximum(count, 1), np.nan)
        if scans is None:
            continue
        for offset, frame in enumerate(range(rows.start, rows.stop)):
            scan = scans[frame]
            if scan is None:
                continue
            vertices = out.vertices[offset]
            normals = vertex_normals(vertices, body.faces).numpy()
            vertices = vertices.numpy()
            _, nearest = cKDTree(vertices).query(scan.points)
            along = ((scan.points - vertices[nearest]) * normals[nearest]).sum(1)
            point_res[frame] = float(np.median(np.abs(along)))
    return marker_res, point_res
