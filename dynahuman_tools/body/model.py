"""The `BodyModel` interface every parametric body backend implements.

Conventions shared by all backends:

- Pose: `pose[B, J, 3]`, one axis-angle per joint, each a LOCAL rotation about the joint,
  expressed in world-aligned axes of the model's reference skeleton (the SMPL convention):
  with all ancestors at zero, joint j's rotation turns its subtree in world axes. Joint 0 is
  the root; its rotation is the global rotation, pivoting about the root joint.
- Translation: `transl[B, 3]` in meters; how it relates to the root joint is documented by
  each backend (Anny: it *is* the posed root joint; SMPL-X: the official offset convention,
  root at `rest_joints[:, 0] + transl`). Either way `output.joints[:, 0]` is the posed root,
  so a tracker initialises `transl` by shifting a zero-`transl` forward pass.
- Zero pose: the model's reference pose (Anny: an A-pose; SMPL-X: the T-pose); `a_pose()`
  is an A-pose for every model. For Anny the zero-pose mesh is not exactly the rest mesh
  (its bones' reference orientations differ a little from the rest ones).
- Shape: `shape[B, S]` (or `[1, S]`, shared by the whole batch, which is cheaper).
- Canonical space: the rest mesh `rest_vertices(shape)`; `displacement[B, V, 3]` is added
  there, before skinning. `transforms[b, j]` maps canonical points to posed world points,
  `x_posed = T_j @ x_rest` (inverse bind already included), so
  `skin_points(rest_points, weights, transforms)` poses anything attached to the body.
- Faces are counter-clockwise seen from outside: `cross(v1 - v0, v2 - v0)` points outward.
- UVs lie in [0, 1] with the origin at the BOTTOM-left (OBJ convention): texel row
  `(1 - v) * R` counts from the top of an image.
"""

from __future__ import annotations

import abc
import hashlib
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .lbs import skin


@dataclass
class BodyOutput:
    """One batched forward pass of a body model.

    vertices:   [B, V, 3] posed vertices (world, meters).
    joints:     [B, J, 3] posed joint positions.
    transforms: [B, J, 4, 4] canonical → posed rigid transforms of the joints.
    """

    vertices: Tensor
    joints: Tensor
    transforms: Tensor


def topology_id(name: str, faces: Tensor, uv: Tensor, face_uv: Tensor) -> str:
    """A stable id of a mesh topology: `<name>-<V>-<hash8>`, hashing faces and UV layout.

    Textures and texel maps are keyed by it, so two models with the same triangles and UVs
    share them whatever their shape space.
    """
    digest = hashlib.sha256()
    for array, dtype in ((faces, np.int64), (face_uv, np.int64), (uv, np.float32)):
        digest.update(np.ascontiguousarray(array.detach().cpu().numpy(), dtype=dtype).tobytes())
    num_vertices = int(faces.max()) + 1
    return f"{name}-{num_vertices}-{digest.hexdigest()[:8]}"


class BodyModel(torch.nn.Module, metaclass=abc.ABCMeta):
    """A skinned parametric body: topology, skeleton, shape space, LBS and markers.

    Subclasses set the attributes below in `__init__` (tensors as buffers, so `.to(device)`
    moves them) and implement the shape-dependent rest state and `forward`.

    name:         "anny" | "smplx".
    topology_id:  stable id of (faces, uv, face_uv), see `topology_id`.
    up_axis:      canonical up axis ("z" for Anny, "y" for SMPL-X).
    facing:       canonical direction the body faces ("-y" for Anny, "+z" for SMPL-X).
    faces:        [F, 3] long, counter-clockwise seen from outside.
    uv:           [T, 2] float in [0, 1], origin bottom-left.
    face_uv:      [F, 3] long indices into `uv` (a vertex on a seam has several UVs).
    joint_names:  J names; parents: [J] long, -1 for the root.
    lbs_weights:  [V, J] float, rows sum to 1.
    shape_names:  S names of the shape parameters, in tensor order.
    """

    name: str
    topology_id: str
    up_axis: str
    facing: str
    joint_names: list[str]
    shape_names: list[str]
    faces: Tensor
    uv: Tensor
    face_uv: Tensor
    parents: Tensor
    lbs_weights: Tensor

    @property
    def shape_dim(self) -> int:
        return len(self.shape_names)

    @property
    def num_vertices(self) -> int:
        return self.lbs_weights.shape[0]

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def dtype(self) -> torch.dtype:
        return self.lbs_weights.dtype

    @property
    def device(self) -> torch.device:
        return self.lbs_weights.device

    def joint_index(self, name: str) -> int:
        """The index of a joint by name; raises `KeyError` listing the valid names."""
        if name not in self.joint_names:
            raise KeyError(f"no joint '{name}' in {self.name}; joints: {self.joint_names}")
        return self.joint_names.index(name)

    @abc.abstractmethod
    def default_shape(self) -> Tensor:
        """[S] the model's average shape."""

    @abc.abstractmethod
    def rest_vertices(self, shape: Tensor) -> Tensor:
        """[B, S] → [B, V, 3] canonical rest-pose vertices (before displacement)."""

    @abc.abstractmethod
    def rest_joints(self, shape: Tensor) -> Tensor:
        """[B, S] → [B, J, 3] rest-pose joint positions (canonical space)."""

    @abc.abstractmethod
    def a_pose(self) -> Tensor:
        """[J, 3] axis-angle pose of the model's A-pose (arms ~45° below horizontal)."""

    @abc.abstractmethod
    def forward(
        self,
        pose: Tensor,
        shape: Tensor,
        transl: Tensor,
        displacement: Tensor | None = None,
    ) -> BodyOutput:
        """Pose the body.

        pose [B, J, 3] local axis-angle, shape [B|1, S], transl [B, 3],
        displacement [B|1, V, 3] canonical offsets (or None) → `BodyOutput`.
        """

    def skin_points(self, points: Tensor, weights: Tensor, transforms: Tensor) -> Tensor:
        """Pose canonical points: [B|1, N, 3] rest points, [N, J] weights, [B, J, 4, 4]
        transforms (from `forward`) → [B, N, 3] posed points."""
        return skin(points, weights, transforms)

    @abc.abstractmethod
    def marker_layouts(self) -> dict[str, list[str]]:
        """Named keypoint layouts this model regresses, e.g. {"coco17_feet": [23 names]}."""

    @abc.abstractmethod
    def marker_regressor(self, layout: str) -> Tensor:
        """[K, V] linear regressor of the layout's markers from posed vertices."""

    def markers(self, layout: str, output: BodyOutput) -> Tensor:
        """[B, K, 3] markers of `layout` for a forward output: the regressor applied to the
        posed vertices (so fitting markers and fitting the regressor agree exactly)."""
        regressor = self.marker_regressor(layout)
        return torch.einsum("kv,bvd->bkd", regressor, output.vertices)
