"""Surface of the hull grid: marching cubes, clean-up, oriented point samples."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from skimage import measure

from dynahuman_tools.recon.hull import HullGrid


@dataclass
class PointCloud:
    """Oriented, coloured points: points [N, 3] m, normals [N, 3] unit, colors [N, 3] uint8."""

    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray


def extract_surface(grid: HullGrid, min_component_fraction: float = 0.02) -> trimesh.Trimesh:
    """Zero level set of the hull grid as a mesh with outward-facing triangles.

    Components smaller than `min_component_fraction` of the total area are dropped:
    they are ghosts carved where few views overlap, not parts of the person.
    """
    values = np.nan_to_num(grid.values, nan=1.0)
    if values.min() > 0 or values.max() <= 0:
        raise ValueError("the hull grid holds no surface (everything inside or outside)")
    verts, faces, _, _ = measure.marching_cubes(values, level=0.0, spacing=(grid.voxel,) * 3)
    mesh = trimesh.Trimesh(verts + grid.origin, faces, process=True)
    parts = mesh.split(only_watertight=False)
    total = sum(p.area for p in parts)
    kept = [p for p in parts if p.area >= min_component_fraction * total]
    mesh = trimesh.util.concatenate(kept) if len(kept) > 1 else kept[0]
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def sample_points(mesh: trimesh.Trimesh, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """`count` points spread evenly over the surface, with smooth (vertex-interpolated) normals.

    Returns points [N, 3] and unit normals [N, 3].
    """
    points, face_index = trimesh.sample.sample_surface_even(mesh, count, seed=seed)
    if len(points) < count:
        extra, extra_faces = trimesh.sample.sample_surface(mesh, count - len(points), seed=seed)
        points = np.concatenate([points, extra])
        face_index = np.concatenate([face_index, extra_faces])
    tri = mesh.triangles[face_index]
    bary = trimesh.triangles.points_to_barycentric(tri, points)
    vn = mesh.vertex_normals[mesh.faces[face_index]]
    normals = np.einsum("nk,nkd->nd", bary, vn)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return points.astype(np.float32), normals.astype(np.float32)
