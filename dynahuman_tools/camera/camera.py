"""OpenCV camera model with projection, unprojection, undistortion and resizing."""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

_DIST_LENGTHS = (0, 4, 5, 8)


@dataclass(frozen=True)
class Camera:
    """A calibrated pinhole camera with OpenCV distortion.

    Attributes:
        name: camera name, unique within a capture.
        K: [3, 3] intrinsics (fx, fy, cx, cy in pixels; pixel centres at integers).
        dist: [0|4|5|8] distortion `k1 k2 p1 p2 [k3 [k4 k5 k6]]`.
        R: [3, 3] world→camera rotation.
        t: [3] world→camera translation in meters.
        width, height: image size in pixels.
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self):
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if dist.size > 8:
            raise ValueError(f"camera '{self.name}': {dist.size} distortion coefficients (max 8)")
        if dist.size not in _DIST_LENGTHS:
            # Some formats store e.g. k1 k2 only; OpenCV needs 4, 5 or 8 values.
            dist = np.concatenate([dist, np.zeros(next(n for n in _DIST_LENGTHS if n >= dist.size) - dist.size)])
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64).reshape(3))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # ---- intrinsics / extrinsics -------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    @property
    def center(self) -> np.ndarray:
        """[3] camera centre in world coordinates, `-R^T t`."""
        return -self.R.T @ self.t

    @property
    def viewing_direction(self) -> np.ndarray:
        """[3] unit optical axis (camera +z) in world coordinates."""
        return self.R[2].copy()

    @property
    def world_to_camera(self) -> np.ndarray:
        """[4, 4] homogeneous world→camera transform."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T

    @property
    def projection_matrix(self) -> np.ndarray:
        """[3, 4] `K [R | t]` (ignores distortion)."""
        return self.K @ np.concatenate([self.R, self.t[:, None]], axis=1)

    # ---- points ------------------------------------------------------------------
    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] world points → [N, 3] camera-frame points."""
        return _rigid(np.asarray(points, dtype=np.float64), self.R, self.t)

    def project(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] world points → [N, 2] distorted pixel coordinates.

        Same numbers as `cv2.projectPoints`, computed in numpy (vectorised, float64).
        Points behind the camera project to mirrored positions, as in OpenCV; use
        `depth` to filter them.
        """
        pc = self.to_camera(points)
        z = pc[:, 2:3]
        xy = pc[:, :2] / np.where(z == 0, np.finfo(float).tiny, z)
        x, y = self._distort_normalized(xy).T
        u = self.fx * x + self.K[0, 1] * y + self.cx
        v = self.fy * y + self.cy
        return np.stack([u, v], axis=1)

    def depth(self, points: np.ndarray) -> np.ndarray:
        """[N, 3] world points → [N] depth along the optical axis (meters)."""
        return self.to_camera(points)[:, 2]

    def _distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        if not self.has_distortion:
            return xy
        d = np.concatenate([self.dist, np.zeros(8 - self.dist.size)])
        k1, k2, p1, p2, k3, k4, k5, k6 = d
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def undistort_points(self, pixels: np.ndarray) -> np.ndarray:
        """[N, 2] distorted pixels → [N, 2] pixels of the same camera without distortion."""
        pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion:
            return pixels.copy()
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        out = cv2.undistortPoints(pixels[:, None], self.K, self.dist, None, None, self.K, crit)
        return out[:, 0]

    def unproject(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """[N, 2] distorted pixels + [N] depths → [N, 3] world points."""
        und = self.undistort_points(pixels)
        ones = np.ones((len(und), 1))
        rays = np.linalg.solve(self.K, np.concatenate([und, ones], axis=1).T).T
        pc = rays * np.asarray(depth, dtype=np.float64).reshape(-1, 1)
        return _rigid(pc - self.t, self.R.T, np.zeros(3))

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[N, 2] pixels → (origin [3], unit directions [N, 3]) in world coordinates."""
        d = self.unproject(pixels, np.ones(len(pixels))) - self.center
        return self.center, d / np.linalg.norm(d, axis=1, keepdims=True)

    # ---- images ------------------------------------------------------------------
    def undistorted(self) -> Camera:
        """This camera with zero distortion (same K), the target of `undistort_image`."""
        return replace(self, dist=np.zeros(0))

    def undistort_image(self, image: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
        """Resample an [H, W, ...] image of this camera into `self.undistorted()`."""
        if not self.has_distortion:
            return image.copy()
        m1, m2 = cv2.initUndistortRectifyMap(
            self.K, self.dist, None, self.K, (self.width, self.height), cv2.CV_32FC1
        )
        return cv2.remap(image, m1, m2, interpolation, borderMode=cv2.BORDER_CONSTANT)

    def resized(self, width: int, height: int) -> Camera:
        """The camera of the same view resampled to `width` × `height` pixels.

        With pixel centres at integers, a pixel coordinate u maps to
        `(u + 0.5) * s - 0.5`, so the principal point shifts by half a pixel's change.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return replace(self, K=K, width=int(width), height=int(height))

    def scaled(self, factor: float) -> Camera:
        """`resized` by a uniform factor (rounded to whole pixels)."""
        return self.resized(round(self.width * factor), round(self.height * factor))

    # ---- serialisation -----------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-ready dict in the `cameras.json` layout (name is the key, not stored)."""
        return {
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, name: str, d: dict) -> Camera:
        return cls(
            name=name,
            K=np.asarray(d["K"], dtype=np.float64),
            dist=np.asarray(d.get("dist", []), dtype=np.float64),
            R=np.asarray(d["R"], dtype=np.float64),
            t=np.asarray(d["t"], dtype=np.float64),
            width=int(d["width"]),
            height=int(d["height"]),
        )

    def allclose(self, other: Camera, atol: float = 1e-9) -> bool:
        """True when every parameter matches `other` within `atol` (distortion zero-padded)."""
        pad = lambda d: np.concatenate([d, np.zeros(8 - d.size)])
        return (
            self.name == other.name
            and self.width == other.width
            and self.height == other.height
            and np.allclose(self.K, other.K, atol=atol, rtol=0)
            and np.allclose(pad(self.dist), pad(other.dist), atol=atol, rtol=0)
            and np.allclose(self.R, other.R, atol=atol, rtol=0)
            and np.allclose(self.t, other.t, atol=atol, rtol=0)
        )


def _rigid(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """[N, 3] → [N, 3] `points @ R.T + t`, written out per component.

    An [N, 3] @ [3, 3] product goes through BLAS gemm, which is 10× slower than this for
    tall-skinny inputs with some OpenBLAS kernels.
    """
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    return np.stack([R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i] for i in range(3)], axis=1)


def look_at(
    name: str,
    eye: np.ndarray,
    target: np.ndarray,
    up: np.ndarray,
    *,
    focal: float,
    width: int,
    height: int,
    dist: np.ndarray | None = None,
) -> Camera:
    """A camera at `eye` looking at `target`, image rows pointing along −`up`.

    OpenCV camera axes: +x right, +y down, +z forward.
    """
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(-up, z)  # right = down × forward in OpenCV's right-handed axes
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]])
    return Camera(name, K, np.zeros(0) if dist is None else dist, R, -R @ eye, width, height)
