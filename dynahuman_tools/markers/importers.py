"""Readers of 2D keypoints written by other tools, mapped into `coco17_feet`.

- OpenPose JSON (`--write_json`): one `*_keypoints.json` per image with
  `people[i].pose_keypoints_2d` = 25 × (x, y, confidence) flat (BODY_25).
- EasyMocap `annots/<cam>/%06d.json`: `annots[i].keypoints` = [[x, y, c] × 25] (BODY_25
  first; whole-body files append hands and face, which are ignored).

Of several people in one file, the one with the highest mean confidence is taken:
captures for this toolkit hold one subject, and bystanders are detected less fully.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dynahuman_tools.errors import StageError
from dynahuman_tools.markers.layouts import BODY25_TO_COCO17_FEET, remap_keypoints

BODY25_SIZE = 25


def read_openpose_json(path: str | Path) -> np.ndarray | None:
    """[25, 3] BODY_25 keypoints of the most confident person in an OpenPose JSON file.

    Returns None when the file lists no person.
    """
    path = Path(path)
    data = _load_json(path)
    people = data.get("people", []) if isinstance(data, dict) else None
    if not isinstance(people, list):
        raise StageError("no 'people' list: not an OpenPose JSON file", path=path,
                         fix="point --keypoints-dir at OpenPose's --write_json output")
    poses = [_body25(p.get("pose_keypoints_2d", []), path, f"people[{i}].pose_keypoints_2d")
             for i, p in enumerate(people)]
    return _most_confident(poses)


def read_easymocap_annots(path: str | Path) -> np.ndarray | None:
    """[25, 3] BODY_25 keypoints of the most confident person in an EasyMocap annots file.

    Returns None when `annots` is empty.
    """
    path = Path(path)
    data = _load_json(path)
    annots = data.get("annots") if isinstance(data, dict) else None
    if not isinstance(annots, list):
        raise StageError("no 'annots' list: not an EasyMocap annots file", path=path,
                         fix="point --keypoints-dir at the capture's annots/ folder")
    poses = [_body25(a.get("keypoints", []), path, f"annots[{i}].keypoints")
             for i, a in enumerate(annots)]
    return _most_confident(poses)


def body25_to_layout(body25: np.ndarray | None) -> np.ndarray | None:
    """[25, 3] BODY_25 → [23, 3] coco17_feet (None stays None)."""
    return None if body25 is None else remap_keypoints(body25, BODY25_TO_COCO17_FEET)


@dataclass
class OpenPoseJsonDetector:
    """Keypoints from `<folder>/<cam>/*_keypoints.json`; the frame is the last number in a name.

    OpenPose names its files after the input images (`<image>_keypoints.json`), so
    `000012_keypoints.json` and `cam1_000000000012_keypoints.json` are both frame 12.
    """

    folder: Path
    name: str = "openpose-json"
    _index: dict[str, dict[int, Path]] = field(default_factory=dict, repr=False)

    def detect(self, dataset, camera: str, frame: int) -> np.ndarray | None:
        path = self._files(camera).get(int(frame))
        return None if path is None else body25_to_layout(read_openpose_json(path))

    def _files(self, camera: str) -> dict[int, Path]:
        if camera not in self._index:
            folder = _camera_folder(self.folder, camera, "OpenPose JSON")
            files = {}
            for p in sorted(folder.glob("*.json")):
                numbers = re.findall(r"\d+", p.stem.removesuffix("_keypoints"))
                if numbers:
                    files[int(numbers[-1])] = p
            self._index[camera] = files
        return self._index[camera]


@dataclass
class EasyMocapJsonDetector:
    """Keypoints from EasyMocap's `<folder>/<cam>/%06d.json` annots files."""

    folder: Path
    name: str = "easymocap-json"

    def detect(self, dataset, camera: str, frame: int) -> np.ndarray | None:
        path = _camera_folder(self.folder, camera, "EasyMocap annots") / f"{int(frame):06d}.json"
        return body25_to_layout(read_easymocap_annots(path)) if path.is_file() else None


def _camera_folder(root: Path, camera: str, what: str) -> Path:
    folder = Path(root) / camera
    if not folder.is_dir():
        raise StageError(
            f"no {what} folder for camera '{camera}'", path=folder,
            fix=f"pass --keypoints-dir with one sub-folder per camera (e.g. {Path(root) / camera})",
        )
    return folder


def _load_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise StageError(f"not valid JSON ({e.msg} at line {e.lineno})", path=path,
                         fix="re-export the keypoints, or delete the broken file") from None


def _body25(values, path: Path, key: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float32).reshape(-1)
    if a.size < BODY25_SIZE * 3 or a.size % 3:
        raise StageError(
            f"'{key}' holds {a.size} numbers; BODY_25 needs {BODY25_SIZE} × (x, y, confidence)",
            path=path, fix="export keypoints with the BODY_25 model",
        )
    return a.reshape(-1, 3)[:BODY25_SIZE]


def _most_confident(poses: list[np.ndarray]) -> np.ndarray | None:
    if not poses:
        return None
    return max(poses, key=lambda p: float(p[:, 2].mean()))
