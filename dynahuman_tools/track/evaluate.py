"""Per-frame residuals of a fitted motion, with the full body model (what goes in files),
and the frames whose residual stands out from the others."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from dynahuman_tools.body import BodyModel
from dynahuman_tools.track.config import TrackConfig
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


# Anny bones (by name prefix) of each body part group of the tracking benchmark; the
# groups cover every bone, so every vertex lands in exactly one group.
ANNY_PART_BONES = {
    "head": ("neck", "head", "eye"),
    "torso": ("root", "pelvis", "spine", "clavicle", "shoulder"),
    "upper_arms": ("upperarm",),
    "lower_arms": ("lowerarm",),
    "hands": ("wrist", "metacarpal", "finger"),
    "thighs": ("upperleg",),
    "shins": ("lowerleg",),
    "feet": ("foot", "toe"),
}


def body_part_vertices(body: BodyModel) -> dict[str, np.ndarray]:
    """Group → indices [N_g] of the vertices whose dominant skinning bone is in that group
    (`ANNY_PART_BONES`); the groups partition the V vertices of an Anny body.

    Raises ValueError naming a bone that no group claims (e.g. a body that is not Anny).
    """
    group_of_bone = []
    for bone in body.joint_names:
        groups = [g for g, prefixes in ANNY_PART_BONES.items() if bone.startswith(prefixes)]
        if len(groups) != 1:
            raise ValueError(f"bone '{bone}' of body model '{body.name}' is in {len(groups)} part "
                             f"groups of {sorted(ANNY_PART_BONES)}; the grouping is Anny's")
        group_of_bone.append(groups[0])
    dominant = body.lbs_weights.argmax(dim=1).numpy()
    names = np.array(group_of_bone)[dominant]
    return {group: np.flatnonzero(names == group) for group in ANNY_PART_BONES}


def outliers(values: np.ndarray, mads: float, floor: float) -> np.ndarray:
    """[F] bool: values [F] above `median + mads × MAD` (the MAD scaled by 1.4826 to a normal
    σ) and above `floor`; NaN never is. The floor keeps a uniformly good fit (MAD ~ 0) from
    flagging frames a millimetre above the others."""
    finite = np.isfinite(values)
    if not finite.any():
        return np.zeros(len(values), bool)
    median = float(np.median(values[finite]))
    mad = 1.4826 * float(np.median(np.abs(values[finite] - median)))
    threshold = max(median + mads * mad, floor)
    return np.nan_to_num(values, nan=-np.inf) > threshold


def flagged_frames(markers: np.ndarray, points: np.ndarray, config: TrackConfig) -> np.ndarray:
    """[F] bool: frames whose final marker or point residual [F] (m) is an outlier among
    the frames (`outliers` with `config.flag_mads` and the per-term floors)."""
    return (outliers(markers, config.flag_mads, config.flag_floor_markers)
            | outliers(points, config.flag_mads, config.flag_floor_points))
