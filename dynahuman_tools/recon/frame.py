"""One frame's reconstruction: masks → hull grid → surface → coloured oriented points."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import trimesh

from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import StageError
from dynahuman_tools.recon.colors import (
    least_oblique_colors,
    rasterize_mesh,
    silhouette_agreement,
    visibility,
)
from dynahuman_tools.recon.hull import capture_bounds, carve, silhouette_sdf
from dynahuman_tools.recon.surface import PointCloud, extract_surface, sample_points


@dataclass
class ReconConfig:
    """Parameters of `dyna reconstruct` (stored in the stage record)."""

    voxel: float = 0.008
    """Fine grid spacing in meters."""
    max_misses: int = 0
    """Views allowed to reject a hull point (robustness to a mask missing the person)."""
    points: int = 60000
    """Points sampled on the surface per frame."""
    min_mask_fraction: float = 1e-4
    """Masks covering less of the image are treated as empty."""
    max_mask_fraction: float = 0.95
    """Masks covering more are treated as broken (all white) and ignored."""
    poisson_mesh: bool = False
    """Also write a screened-Poisson watertight mesh (pymeshlab, threads=1)."""
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def usable_views(masks: list[np.ndarray], config: ReconConfig) -> tuple[list[int], dict[int, str]]:
    """Indices of masks that constrain the hull, and the reason each other one was dropped."""
    keep, dropped = [], {}
    for k, m in enumerate(masks):
        fraction = float(m.mean())
        if fraction < config.min_mask_fraction:
            dropped[k] = "empty mask"
        elif fraction > config.max_mask_fraction:
            dropped[k] = f"mask covers {fraction:.0%} of the image"
        else:
            keep.append(k)
    return keep, dropped


def reconstruct_frame(
    cameras: list[Camera],
    images: list[np.ndarray],
    masks: list[np.ndarray],
    config: ReconConfig = ReconConfig(),
) -> tuple[PointCloud, trimesh.Trimesh, dict]:
    """Carve, mesh and sample one frame.

    Args:
        cameras: C calibrated cameras.
        images: C [H, W, 3] uint8 sRGB images.
        masks: C [H, W] bool person masks.
    Returns:
        the point cloud, the hull mesh (outward oriented) and an info dict
        (views used, views dropped with reasons, point count).
    """
    keep, dropped = usable_views(masks, config)
    if len(keep) < 2:
        raise StageError(
            f"only {len(keep)} view(s) see the person (dropped: {dropped})",
            fix="check the masks of this frame; at least 2 views must show the person",
        )
    cams = [cameras[k] for k in keep]
    sdfs = [silhouette_sdf(masks[k]) for k in keep]
    lo, hi = capture_bounds(cams, sdfs, config.max_misses)
    grid = carve(cams, sdfs, lo, hi, config.voxel, config.max_misses)
    mesh = extract_surface(grid)
    points, normals = sample_points(mesh, config.points, seed=config.seed)
    frags = rasterize_mesh(mesh, cams)
    visible = visibility(points, frags, cams)
    colors = least_oblique_colors(points, normals, visible, cams, [images[k] for k in keep])
    agreement = silhouette_agreement(frags, [masks[k] for k in keep])
    info = {
        "views_used": len(keep),
        "views_dropped": {cameras[k].name: why for k, why in dropped.items()},
        "points": int(len(points)),
        "unseen_points": int((~visible.any(axis=0)).sum()),
        "mask_iou": {cam.name: round(float(iou), 4) for cam, iou in zip(cams, agreement)},
    }
    return PointCloud(points, normals, colors), mesh, info
