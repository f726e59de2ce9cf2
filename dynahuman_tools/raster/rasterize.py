"""Rasterize triangle meshes into per-pixel triangle ids, barycentrics and depth."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dynahuman_tools.camera import Camera
from dynahuman_tools.raster import kernels


@dataclass
class Fragments:
    """What each pixel centre sees of a mesh, for B views of H × W pixels.

    Attributes:
        tri_id: [B, H, W] int32 face index, -1 on background.
        bary: [B, H, W, 3] float32 perspective-correct barycentrics of the face's
            vertices 0, 1, 2 (zeros on background).
        depth: [B, H, W] float32 camera-frame z in meters, +inf on background.
    """

    tri_id: np.ndarray
    bary: np.ndarray
    depth: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """[B, H, W] bool, True where a face covers the pixel centre."""
        return self.tri_id >= 0


def _camera_stack(cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    if len(cameras) == 0:
        raise ValueError("rasterize: no cameras given; pass a sequence of at least one Camera")
    sizes = {(c.width, c.height) for c in cameras}
    if len(sizes) > 1:
        listing = ", ".join(f"{c.name} {c.width}x{c.height}" for c in cameras)
        raise ValueError(
            f"rasterize: cameras differ in image size ({listing}); "
            "rasterize each size separately or resize the cameras with Camera.resized"
        )
    K = np.stack([c.K for c in cameras])
    R = np.stack([c.R for c in cameras])
    t = np.stack([c.t for c in cameras])
    return K, R, t, cameras[0].width, cameras[0].height


def _check_mesh(
    vertices: np.ndarray, faces: np.ndarray, n_views: int
) -> tuple[np.ndarray, np.ndarray]:
    verts = np.asarray(vertices, dtype=np.float64)
    if verts.ndim == 2:
        verts = verts[None]
    if verts.ndim != 3 or verts.shape[2] != 3 or verts.shape[0] not in (1, n_views):
        raise ValueError(
            f"rasterize: vertices have shape {np.shape(vertices)}; expected [V, 3] or "
            f"[{n_views}, V, 3] (one mesh per camera)"
        )
    if not np.isfinite(verts).all():
        bad = np.argwhere(~np.isfinite(verts))[0]
        raise ValueError(
            f"rasterize: vertex {tuple(int(i) for i in bad[:-1])} is not finite "
            f"({verts[tuple(bad)]}); remove NaN/inf vertices before rasterizing"
        )
    faces = np.ascontiguousarray(faces, dtype=np.int32).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= verts.shape[1]):
        raise ValueError(
            f"rasterize: faces index vertices {faces.min()}..{faces.max()} but the mesh has "
            f"{verts.shape[1]} vertices; faces must be 0-based indices into vertices"
        )
    return np.ascontiguousarray(verts), faces


def rasterize(
    vertices: np.ndarray,
    faces: np.ndarray,
    cameras: Sequence[Camera],
    *,
    cull_backfaces: bool = False,
    near: float = 1e-3,
    out: Fragments | None = None,
) -> Fragments:
    """Rasterize one mesh per view with a z-buffer, in parallel over views.

    Views are spread over numba's threads (`numba.set_num_threads`); one view runs on
    one thread.

    A pixel is covered when its centre (integer pixel coordinates, (0, 0) = centre of
    the top-left pixel) lies inside the projected face. A centre exactly on an edge
    shared by two faces (the same two vertex indices) goes to one face only
    (top-left rule), so a closed mesh has no cracks and no pixel is claimed twice.
    Of overlapping faces the nearest wins; on equal depth the lower face index wins.

    Cameras are used as pinholes: their distortion is ignored (edges stay straight).
    For distorted images rasterize the `camera.undistorted()` view and warp the
    result with the camera's distortion. Faces with any vertex closer than `near`
    (or behind the camera) are skipped, not clipped.

    Args:
        vertices: [V, 3] one mesh seen by every camera, or [B, V, 3] one per camera;
            world coordinates.
        faces: [F, 3] vertex indices.
        cameras: B cameras of equal width and height (ValueError otherwise).
        cull_backfaces: skip faces that turn away from the camera, i.e. faces whose
            vertices 0, 1, 2 appear clockwise in the image, the back faces of an
            outward-oriented mesh (counter-clockwise seen from outside, like
            trimesh's and Anny's meshes).
        near: minimum camera-frame z in meters.
        out: Fragments of this call's shapes and dtypes to overwrite instead of
            allocating new arrays (saves the page faults of fresh memory when
            rasterizing many frames).

    Returns:
        Fragments with [B, H, W] arrays (`out` when given).
    """
    K, R, t, width, height = _camera_stack(cameras)
    verts, faces = _check_mesh(vertices, faces, len(cameras))
    frags = _output_buffers(out, len(cameras), height, width)
    kernels.rasterize_views(
        verts,
        faces,
        K,
        R,
        t,
        float(near),
        bool(cull_backfaces),
        frags.tri_id,
        frags.depth,
        frags.bary,
    )
    return frags


def _output_buffers(out: Fragments | None, B: int, H: int, W: int) -> Fragments:
    if out is None:
        return Fragments(
            tri_id=np.empty((B, H, W), np.int32),
            bary=np.empty((B, H, W, 3), np.float32),
            depth=np.empty((B, H, W), np.float32),
        )
    expected = {
        "tri_id": ((B, H, W), np.int32),
        "bary": ((B, H, W, 3), np.float32),
        "depth": ((B, H, W), np.float32),
    }
    for name, (shape, dtype) in expected.items():
        a = getattr(out, name)
        if a.shape != shape or a.dtype != dtype or not a.flags.c_contiguous:
            raise ValueError(
                f"rasterize: out.{name} is {a.dtype}{list(a.shape)}; expected a C-contiguous "
                f"{np.dtype(dtype)}{list(shape)} array (or pass out=None)"
            )
    return out


def interpolate(fragments: Fragments, faces: np.ndarray, attributes: np.ndarray) -> np.ndarray:
    """Per-pixel barycentric interpolation of per-vertex attributes.

    Args:
        fragments: output of `rasterize` for B views.
        faces: [F, 3] the faces that were rasterized.
        attributes: [V, C] shared by all views or [B, V, C] one set per view.

    Returns:
        [B, H, W, C] interpolated attributes, zeros on background; float64 when the
        attributes are float64, else float32.
    """
    attrs = np.asarray(attributes)
    if attrs.ndim == 2:
        attrs = attrs[None]
    B = fragments.tri_id.shape[0]
    if attrs.ndim != 3 or attrs.shape[0] not in (1, B):
        raise ValueError(
            f"interpolate: attributes have shape {np.shape(attributes)}; expected [V, C] or [{B}, V, C]"
        )
    dtype = np.float64 if attrs.dtype == np.float64 else np.float32
    attrs = np.ascontiguousarray(attrs, dtype=dtype)
    faces = np.ascontiguousarray(faces, dtype=np.int32).reshape(-1, 3)
    if faces.size and faces.max() >= attrs.shape[1]:
        raise ValueError(
            f"interpolate: faces index vertex {faces.max()} but attributes cover "
            f"{attrs.shape[1]} vertices; pass one attribute row per mesh vertex"
        )
    out = np.zeros(fragments.tri_id.shape + (attrs.shape[2],), dtype)
    kernels.interpolate_views(fragments.tri_id, fragments.bary, faces, attrs, out)
    return out
