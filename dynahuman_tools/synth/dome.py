"""A dome of cameras around the capture volume: rings at different heights, all looking
at the subject's centre, with realistic intrinsics and a distance that keeps the whole
motion in every view."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from dynahuman_tools.camera import Camera, look_at

UP = np.array([0.0, 0.0, 1.0])
RING_ELEVATIONS_DEG = (2.0, 22.0, 42.0)
MARGIN = 0.06  # fraction of the image kept free around the subject on every side


def ring_counts(n_cameras: int) -> list[int]:
    """Cameras per ring: 1 ring up to 6 cameras, 2 up to 12, else 3 (lower rings fuller)."""
    n_rings = 1 if n_cameras <= 6 else 2 if n_cameras <= 12 else 3
    weights = np.array([1.0, 0.8, 0.6])[:n_rings]
    counts = np.floor(n_cameras * weights / weights.sum()).astype(int)
    counts[0] += n_cameras - counts.sum()
    return counts.tolist()


def _fits(camera: Camera, points: np.ndarray) -> bool:
    if np.any(camera.depth(points) <= 0.1):
        return False
    uv = camera.project(points)
    mx, my = MARGIN * camera.width, MARGIN * camera.height
    return bool(np.all((uv[:, 0] >= mx) & (uv[:, 0] <= camera.width - 1 - mx)
                       & (uv[:, 1] >= my) & (uv[:, 1] <= camera.height - 1 - my)))


def dome_cameras(
    points: np.ndarray,
    n_cameras: int,
    resolution: int,
    rng: np.random.Generator,
    *,
    distance: tuple[float, float] = (2.6, 3.4),
    fov_deg: tuple[float, float] = (40.0, 52.0),
    distortion: bool = False,
) -> list[Camera]:
    """Cameras `cam00`… on rings around `points` ([N, 3], the motion's surface samples).

    Each camera looks at the centre of the points' bounding box from a random distance in
    `distance` (meters), with a vertical field of view drawn from `fov_deg`, a principal
    point within ±1.5% of the image centre and, with `distortion`, small k1 k2 p1 p2. When
    the motion does not fit the image with a 6% margin the camera backs off (5% steps).
    """
    lo, hi = points.min(0), points.max(0)
    centre = 0.5 * (lo + hi)
    cameras = []
    for ring, count in enumerate(ring_counts(n_cameras)):
        elevation = np.deg2rad(RING_ELEVATIONS_DEG[ring])
        offset = rng.uniform(0, 2 * np.pi) if ring else 0.0
        for k in range(count):
            name = f"cam{len(cameras):02d}"
            azimuth = offset + 2 * np.pi * k / count + rng.uniform(-0.08, 0.08)
            fov = np.deg2rad(rng.uniform(*fov_deg))
            focal = 0.5 * resolution / np.tan(0.5 * fov)
            pp = rng.uniform(-0.015, 0.015, size=2) * resolution
            dist = _distortion(rng) if distortion else np.zeros(0)
            direction = np.array([np.sin(azimuth) * np.cos(elevation),
                                  -np.cos(azimuth) * np.cos(elevation), np.sin(elevation)])
            radius = rng.uniform(*distance)
            while True:
                cam = look_at(name, centre + radius * direction, centre, UP,
                              focal=focal, width=resolution, height=resolution, dist=dist)
                K = cam.K.copy()
                K[0, 2] += pp[0]
                K[1, 2] += pp[1]
                cam = replace(cam, K=K)
                if _fits(cam, points) or radius > 50:
                    break
                radius *= 1.05
            cameras.append(cam)
    return cameras


def _distortion(rng: np.random.Generator) -> np.ndarray:
    """k1 k2 p1 p2 k3 of a mildly distorting lens (a few pixels at the corners)."""
    return np.array([rng.uniform(-0.08, 0.04), rng.uniform(-0.02, 0.02),
                     rng.uniform(-5e-4, 5e-4), rng.uniform(-5e-4, 5e-4), 0.0])
