"""2D keypoint detectors: the `Detector` interface, mediapipe BlazePose, and GT projection.

A detector maps (dataset, camera, frame) to [K, 3] keypoints (x, y, confidence) in the
`coco17_feet` layout and pixel convention of DESIGN.md (pixel centres at integers), or
None when it sees no person in that view. Detectors are small picklable dataclasses, so a
stage can ship them to worker processes; heavy state (the mediapipe graph) lives in a
module-level cache, built once per process.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from dynahuman_tools.errors import StageError
from dynahuman_tools.io import read_npz
from dynahuman_tools.markers.importers import EasyMocapJsonDetector, OpenPoseJsonDetector
from dynahuman_tools.markers.layouts import (
    BLAZEPOSE33_TO_COCO17_FEET,
    COCO17_FEET,
    mapping_by_name,
    remap_keypoints,
)

DETECTORS = ("mediapipe", "openpose-json", "easymocap-json", "gt")
MEDIAPIPE_INSTALL = (
    'pip install --no-deps mediapipe==0.10.14 && pip install absl-py attrs flatbuffers "protobuf<5,>=4.25.3"'
)


class Detector(Protocol):
    name: str

    def detect(self, dataset, camera: str, frame: int) -> np.ndarray | None:
        """[K, 3] keypoints (x, y, confidence) of `camera` at `frame`, or None."""


_POSE_MODELS: dict[tuple[int, float], object] = {}


def _pose_model(model_complexity: int, min_confidence: float):
    key = (int(model_complexity), float(min_confidence))
    if key not in _POSE_MODELS:
        try:
            from mediapipe.python.solutions import pose as mp_pose
        except ImportError as e:
            raise StageError(
                f"the mediapipe detector needs the 'mediapipe' package ({e})",
                fix=f"`{MEDIAPIPE_INSTALL}` (`make setup` does this), "
                "or use --detector openpose-json|easymocap-json",
            ) from None
        _POSE_MODELS[key] = mp_pose.Pose(
            static_image_mode=True, model_complexity=key[0], min_detection_confidence=key[1]
        )
    return _POSE_MODELS[key]


def landmarks_to_keypoints(landmarks: Sequence, width: int, height: int) -> np.ndarray:
    """33 BlazePose landmarks (`.x`, `.y` normalised, `.visibility`) → [23, 3] coco17_feet.

    Normalised coordinates span the image edge to edge (0 = left edge of the first
    pixel), so our pixel (centre-at-integer) coordinate is `x · width − 0.5`.
    """
    if len(landmarks) != 33:
        raise ValueError(f"BlazePose has 33 landmarks, got {len(landmarks)}")
    raw = np.array([[lm.x * width - 0.5, lm.y * height - 0.5, lm.visibility] for lm in landmarks],
                   dtype=np.float32)
    raw[:, 2] = np.clip(raw[:, 2], 0.0, 1.0)
    return remap_keypoints(raw, BLAZEPOSE33_TO_COCO17_FEET)


def detect_keypoints(
    image_rgb: np.ndarray, *, model_complexity: int = 1, min_confidence: float = 0.5
) -> np.ndarray | None:
    """[H, W, 3] uint8 RGB image → [23, 3] coco17_feet keypoints, or None if no person."""
    image_rgb = np.ascontiguousarray(image_rgb[..., :3], dtype=np.uint8)
    result = _pose_model(model_complexity, min_confidence).process(image_rgb)
    if result.pose_landmarks is None:
        return None
    h, w = image_rgb.shape[:2]
    return landmarks_to_keypoints(result.pose_landmarks.landmark, w, h)


@dataclass(frozen=True)
class MediapipeDetector:
    """mediapipe BlazePose (legacy `solutions.pose`, model shipped inside the wheel)."""

    model_complexity: int = 1
    min_confidence: float = 0.5
    name: str = "mediapipe"

    def detect(self, dataset, camera: str, frame: int) -> np.ndarray | None:
        image = dataset.read_image(camera, frame)
        return detect_keypoints(image, model_complexity=self.model_complexity,
                                min_confidence=self.min_confidence)


@dataclass
class GroundTruthDetector:
    """Projects a synthetic capture's GT markers (`gt/markers3d.npz`) into each camera.

    Noise-free and deterministic: for tests and for measuring the rest of the pipeline.
    Points behind the camera or outside the image get confidence 0.
    """

    path: Path
    name: str = "gt"
    _cache: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    def detect(self, dataset, camera: str, frame: int) -> np.ndarray | None:
        frames, markers = self._load()
        row = np.flatnonzero(frames == int(frame))
        if row.size == 0:
            return None
        cam = dataset.cameras[camera]
        xyz, conf = markers[row[0], :, :3], markers[row[0], :, 3]
        uv = cam.project(xyz)
        inside = (cam.depth(xyz) > 0) & (uv[:, 0] > -0.5) & (uv[:, 0] < cam.width - 0.5) \
            & (uv[:, 1] > -0.5) & (uv[:, 1] < cam.height - 0.5)
        return np.concatenate([uv, np.where(inside, conf, 0.0)[:, None]], 1).astype(np.float32)

    def _load(self) -> tuple[np.ndarray, np.ndarray]:
        if self._cache is None:
            self._cache = read_gt_markers(self.path)
        return self._cache


def read_gt_markers(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """GT markers file → (frames [F], markers [F, 23, 4]) in coco17_feet (x, y, z, confidence).

    Reads `dyna synth`'s `gt/markers3d.npz` (`coco17_feet` [F, K, 3] with
    `coco17_feet_names` [K]) and this stage's own `markers3d.npz` (`markers` [F, K, 4],
    `names` [K]); a missing confidence column reads as 1.
    """
    path = Path(path)
    if not path.is_file():
        raise StageError("GT markers file not found", path=path,
                         fix="--detector gt needs a synthetic capture (`dyna synth`); pass --gt PATH")
    layout = COCO17_FEET.name
    z = read_npz(path, fix="regenerate the capture with `dyna synth` (nothing else writes its "
                 "gt/), or pass --gt PATH to a whole markers file", error=StageError)
    if {"frames", "markers", "names"} <= set(z):
        markers, names = z["markers"], z["names"]
    elif {"frames", layout, f"{layout}_names"} <= set(z):
        markers, names = z[layout], z[f"{layout}_names"]
    else:
        raise StageError(
            f"holds {sorted(z)}, neither '{layout}' + '{layout}_names' nor 'markers' + 'names'",
            path=path, fix="write it with `dyna synth` (or `dyna markers`)",
        )
    frames = z["frames"].astype(np.int64)
    markers = markers.astype(np.float32)
    if markers.shape[-1] == 3:
        markers = np.concatenate([markers, np.ones_like(markers[..., :1])], -1)
    return frames, remap_keypoints(markers, mapping_by_name([str(n) for n in names], COCO17_FEET))


def make_detector(
    name: str,
    *,
    keypoints_dir: str | Path | None = None,
    gt_path: str | Path | None = None,
    model_complexity: int = 1,
) -> Detector:
    """The detector called `name` (one of `DETECTORS`)."""
    if name == "mediapipe":
        return MediapipeDetector(model_complexity=model_complexity)
    if name in ("openpose-json", "easymocap-json"):
        if keypoints_dir is None or not Path(keypoints_dir).is_dir():
            raise StageError(
                f"--detector {name} reads keypoint files, but --keypoints-dir "
                f"{'was not given' if keypoints_dir is None else repr(str(keypoints_dir)) + ' is not a folder'}",
                fix="pass --keypoints-dir FOLDER holding one sub-folder of JSON files per camera",
            )
        cls = OpenPoseJsonDetector if name == "openpose-json" else EasyMocapJsonDetector
        return cls(Path(keypoints_dir))
    if name == "gt":
        if gt_path is None:
            raise StageError("--detector gt needs the GT markers file",
                             fix="pass --gt PATH/gt/markers3d.npz of a `dyna synth` capture")
        if not Path(gt_path).is_file():
            raise StageError("GT markers file not found", path=gt_path,
                             fix="--detector gt needs a `dyna synth` capture; pass --gt PATH/gt/markers3d.npz")
        return GroundTruthDetector(Path(gt_path))
    raise StageError(f"unknown detector {name!r}", fix=f"choose one of {', '.join(DETECTORS)}")
