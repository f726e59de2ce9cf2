"""A dome of cameras around the capture volume: rings at different heights, all looking
at the subject, with realistic intrinsics and a framing that keeps the whole motion in
every view.

Two framings: by default each camera looks at the centre of the points' bounding box with
a drawn field of view and backs off until the motion fits with a 6% margin (a loose, box
framing). With `fit_margin`, each camera instead aims at the centre of the motion's image
and takes the longest focal length that keeps every point `fit_margin` of the image away
from the borders: a real studio zooms in on its subject, so it fills most of the frame.
"""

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


def _fits(camera: Camera, points: np.ndarray, margin: float = MARGIN) -> bool:
    if np.any(camera.depth(points) <= 0.1):
        return False
    uv = camera.project(points)
    mx, my = margin * camera.width, margin * camera.height
    return bool(np.all((uv[:, 0] >= mx) & (uv[:, 0] <= camera.width - 1 - mx)
                       & (uv[:, 1] >= my) & (uv[:, 1] <= camera.height - 1 - my)))


def _with_principal_offset(cam: Camera, pp: np.ndarray) -> Camera:
    K = cam.K.copy()
    K[0, 2] += pp[0]
    K[1, 2] += pp[1]
    return replace(cam, K=K)


def _normalized(cam: Camera, points: np.ndarray) -> np.ndarray:
    """[N, 2] pinhole image coordinates x/z, y/z of the points in `cam`."""
    pc = cam.to_camera(points)
    return pc[:, :2] / pc[:, 2:3]


def _zoomed(name: str, eye: np.ndarray, target: np.ndarray, points: np.ndarray,
            resolution: int, pp: np.ndarray, dist: np.ndarray, margin: float) -> Camera:
    """The camera at `eye` aimed at the points' image centre, with the longest focal length
    that keeps them `margin` away from every border (principal point offset `pp` pixels)."""
    radius = np.linalg.norm(target - eye)
    for _ in range(2):  # re-aim: the box centre in the image converges in two steps
        cam = look_at(name, eye, target, UP, focal=1.0, width=resolution, height=resolution)
        xy = _normalized(cam, points)
        mid = 0.5 * (xy.min(0) + xy.max(0))
        ray = cam.R.T @ np.array([mid[0], mid[1], 1.0])
        target = eye + radius * ray / np.linalg.norm(ray)
    cam = look_at(name, eye, target, UP, focal=1.0, width=resolution, height=resolution)
    xy = _normalized(cam, points)
    centre = (resolution - 1) / 2 + pp
    low, high = margin * resolution, resolution - 1 - margin * resolution
    focal = min(min((high - centre[k]) / max(xy[:, k].max(), 1e-9),
                    (centre[k] - low) / max(-xy[:, k].min(), 1e-9)) for k in range(2))
    while True:  # distortion can push points out: step back until they fit
        cam = _with_principal_offset(
            look_at(name, eye, target, UP, focal=focal, width=resolution, height=resolution,
                    dist=dist), pp)
        if _fits(cam, points, margin) or focal < 1.0:
            return cam
        focal *= 0.98


def dome_cameras(
    points: np.ndarray,
    n_cameras: int,
    resolution: int,
    rng: np.random.Generator,
    *,
    distance: tuple[float, float] = (2.6, 3.4),
    fov_deg: tuple[float, float] = (40.0, 52.0),
    distortion: bool = False,
    fit_margin: float | None = None,
    elevations_deg: tuple[float, ...] = RING_ELEVATIONS_DEG,
) -> list[Camera]:
    """Cameras `cam00`… on rings around `points` ([N, 3], the motion's surface samples).

    Each camera looks at the centre of the points' bounding box from a random distance in
    `distance` (meters), with a vertical field of view drawn from `fov_deg`, a principal
    point within ±1.5% of the image centre and, with `distortion`, small k1 k2 p1 p2. When
    the motion does not fit the image with a 6% margin the camera backs off (5% steps).
    With `fit_margin` (a fraction of the image) the camera keeps its distance and zooms in
    on the motion instead (module doc); the random draws are the same. Ring k sits at
    `elevations_deg[k]` degrees above the horizon (up to 3 rings).
    """
    lo, hi = points.min(0), points.max(0)
    centre = 0.5 * (lo + hi)
    cameras = []
    for ring, count in enumerate(ring_counts(n_cameras)):
        elevation = np.deg2rad(elevations_deg[ring])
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
            if fit_margin is not None:
                cameras.append(_zoomed(name, centre + radius * direction, centre, points,
                                       resolution, pp, dist, fit_margin))
                continue
            while True:
                cam = _with_principal_offset(
                    look_at(name, centre + radius * direction, centre, UP, focal=focal,
                            width=resolution, height=resolution, dist=dist), pp)
                if _fits(cam, points) or radius > 50:
                    break
                radius *= 1.05
            cameras.append(cam)
    return cameras


def _distortion(rng: np.random.Generator) -> np.ndarray:
    """k1 k2 p1 p2 k3 of a mildly distorting lens (a few pixels at the corners)."""
    return np.array([rng.uniform(-0.08, 0.04), rng.uniform(-0.02, 0.02),
                     rng.uniform(-5e-4, 5e-4), rng.uniform(-5e-4, 5e-4), 0.0])
