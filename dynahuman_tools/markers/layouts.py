"""Keypoint layouts and the index maps from detector layouts into them.

The one layout markers are written in is `coco17_feet`: COCO-17 followed by the six foot
points, in exactly the order of `anny.KeypointsRegressor.coco(model).labels`, so the
markers and the body model's regressed keypoints line up index for index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Layout:
    """Named keypoints plus the bones drawn between them in overlays."""

    name: str
    names: tuple[str, ...]
    skeleton: tuple[tuple[str, str], ...]

    @property
    def size(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def bones(self) -> np.ndarray:
        """[B, 2] index pairs of `skeleton`."""
        return np.array([(self.index(a), self.index(b)) for a, b in self.skeleton], dtype=np.int64)


COCO17_FEET = Layout(
    name="coco17_feet",
    names=(
        "nose", "left_eye", "right_eye", "left_ear", "right_ear",
        "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
        "left_wrist", "right_wrist", "left_hip", "right_hip",
        "left_knee", "right_knee", "left_ankle", "right_ankle",
        "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe",
        "left_heel", "right_heel",
    ),
    skeleton=(
        ("nose", "left_eye"), ("nose", "right_eye"),
        ("left_eye", "left_ear"), ("right_eye", "right_ear"),
        ("left_shoulder", "right_shoulder"),
        ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
        ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
        ("left_shoulder", "left_hip"), ("right_shoulder", "right_hip"),
        ("left_hip", "right_hip"),
        ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
        ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
        ("left_ankle", "left_heel"), ("left_heel", "left_big_toe"),
        ("left_big_toe", "left_small_toe"), ("left_ankle", "left_big_toe"),
        ("right_ankle", "right_heel"), ("right_heel", "right_big_toe"),
        ("right_big_toe", "right_small_toe"), ("right_ankle", "right_big_toe"),
    ),
)

LAYOUTS = {COCO17_FEET.name: COCO17_FEET}

# OpenPose BODY_25 order (also EasyMocap's annots): 0 nose, 1 neck, 2-4 right arm,
# 5-7 left arm, 8 mid hip, 9-11 right leg, 12-14 left leg, 15/16 right/left eye,
# 17/18 right/left ear, 19-21 left big toe/small toe/heel, 22-24 the same on the right.
BODY25_TO_COCO17_FEET = np.array(
    [0, 16, 15, 18, 17, 5, 2, 6, 3, 7, 4, 12, 9, 13, 10, 14, 11, 19, 22, 20, 23, 21, 24],
    dtype=np.int64,
)

# BlazePose-33 (mediapipe) indices; -1: BlazePose has no small toe, so it gets confidence 0.
# Its "foot index" is the tip of the foot, the closest point it has to the big toe.
BLAZEPOSE33_TO_COCO17_FEET = np.array(
    [0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28, 31, 32, -1, -1, 29, 30],
    dtype=np.int64,
)


def remap_keypoints(keypoints: np.ndarray, mapping: np.ndarray) -> np.ndarray:
    """[..., N, D] keypoints of a source layout → [..., K, D] in the target layout.

    `mapping[k]` is the source index of target keypoint k, or -1 when the source has no
    such point (that keypoint gets zeros: coordinates 0 and confidence 0).
    """
    keypoints = np.asarray(keypoints, dtype=np.float32)
    out = keypoints[..., np.maximum(mapping, 0), :].copy()
    out[..., mapping < 0, :] = 0.0
    return out


def mapping_by_name(names: list[str] | tuple[str, ...], layout: Layout) -> np.ndarray:
    """[K] source indices of `layout`'s keypoints among `names` (-1 where absent)."""
    lookup = {str(n): i for i, n in enumerate(names)}
    return np.array([lookup.get(n, -1) for n in layout.names], dtype=np.int64)
