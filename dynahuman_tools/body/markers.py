"""Named marker (keypoint) layouts and how each body model regresses them.

"coco17_feet": the 17 COCO body keypoints, then left/right big toe, small toe and heel (the
OpenPose BODY_25 foot points) — 23 markers, in the order of `COCO17_FEET`.
"""

from __future__ import annotations

import torch
from torch import Tensor

COCO17 = [
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
]  # fmt: skip
FEET = [
    "left_big_toe",
    "right_big_toe",
    "left_small_toe",
    "right_small_toe",
    "left_heel",
    "right_heel",
]
COCO17_FEET = COCO17 + FEET

# SMPL-X: the body markers are its joints, the face and feet markers single vertices. These
# are the vertex ids of the official SMPL-X topology (10,475 vertices) used by the `smplx`
# package's vertex-joint selector and by OpenPose-fitting tools (SMPLify-X).
SMPLX_JOINT_MARKERS = {
    "left_shoulder": "left_shoulder", "right_shoulder": "right_shoulder",
    "left_elbow": "left_elbow", "right_elbow": "right_elbow",
    "left_wrist": "left_wrist", "right_wrist": "right_wrist",
    "left_hip": "left_hip", "right_hip": "right_hip",
    "left_knee": "left_knee", "right_knee": "right_knee",
    "left_ankle": "left_ankle", "right_ankle": "right_ankle",
}  # fmt: skip
SMPLX_VERTEX_MARKERS = {
    "nose": 9120, "left_eye": 9448, "right_eye": 9929, "left_ear": 6, "right_ear": 616,
    "left_big_toe": 5770, "right_big_toe": 8463, "left_small_toe": 5780,
    "right_small_toe": 8474, "left_heel": 8846, "right_heel": 8635,
}  # fmt: skip


def joint_vertex_regressor(
    names: list[str],
    joint_markers: dict[str, str],
    vertex_markers: dict[str, int],
    joint_names: list[str],
    joint_regressor: Tensor,
) -> Tensor:
    """[K, V] regressor mixing joints and vertices: a joint marker takes its joint's row of
    the model's joint regressor (exact at rest; applied to posed vertices it approximates
    the posed joint, the common practice for SMPL-family markers), a vertex marker is
    one-hot on its vertex."""
    rows = []
    for name in names:
        if name in joint_markers:
            rows.append(joint_regressor[joint_names.index(joint_markers[name])])
        else:
            row = torch.zeros_like(joint_regressor[0])
            row[vertex_markers[name]] = 1.0
            rows.append(row)
    return torch.stack(rows)
