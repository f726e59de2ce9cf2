"""Per-frame point clouds from calibrated silhouettes (`dyna reconstruct`).

`reconstruct_frame` carves a visual hull as an implicit function (the largest
silhouette signed distance over the views), extracts its surface with marching cubes,
samples oriented points on it and colours them from the least oblique visible view.
"""

from dynahuman_tools.recon.frame import ReconConfig, reconstruct_frame
from dynahuman_tools.recon.hull import HullGrid, capture_bounds, silhouette_sdf, visual_hull_sdf
from dynahuman_tools.recon.surface import PointCloud, extract_surface, sample_points

__all__ = [
    "HullGrid",
    "PointCloud",
    "ReconConfig",
    "capture_bounds",
    "extract_surface",
    "reconstruct_frame",
    "sample_points",
    "silhouette_sdf",
    "visual_hull_sdf",
]
