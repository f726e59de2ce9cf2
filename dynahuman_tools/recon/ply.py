"""Binary PLY files of oriented coloured points, written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import atomic_path
from dynahuman_tools.ply_header import check_ply_size
from dynahuman_tools.recon.surface import PointCloud

_FIELDS = [("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4"),
           ("red", "u1"), ("green", "u1"), ("blue", "u1")]


def write_point_cloud(path: str | Path, cloud: PointCloud) -> None:
    """Write `cloud` as a binary little-endian PLY with normals and colours."""
    data = np.empty(len(cloud.points), dtype=_FIELDS)
    for i, name in enumerate("xyz"):
        data[name] = cloud.points[:, i]
        data["n" + name] = cloud.normals[:, i]
    for i, name in enumerate(("red", "green", "blue")):
        data[name] = cloud.colors[:, i]
    with atomic_path(path) as tmp:
        PlyData([PlyElement.describe(data, "vertex")], byte_order="<").write(str(tmp))


def read_point_cloud(path: str | Path) -> PointCloud:
    """Read a PLY written by `write_point_cloud` (normals/colours default when absent)."""
    fix = "re-run `dyna reconstruct`"
    check_ply_size(path, fix)
    try:
        v = PlyData.read(str(path))["vertex"].data
    except Exception as e:
        raise DynaError(f"cannot read point cloud ({e})", path=path, fix=fix) from e
    names = v.dtype.names
    points = np.stack([v[n] for n in "xyz"], axis=1).astype(np.float32)
    normals = (np.stack([v[n] for n in ("nx", "ny", "nz")], axis=1).astype(np.float32)
               if "nx" in names else np.zeros_like(points))
    colors = (np.stack([v[n] for n in ("red", "green", "blue")], axis=1).astype(np.uint8)
              if "red" in names else np.full(points.shape, 128, np.uint8))
    return PointCloud(points, normals, colors)
