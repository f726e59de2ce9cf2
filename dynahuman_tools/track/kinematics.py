"""Posing only what the fit looks at: markers and a subsampled surface, not the whole mesh.

`BodyModel.forward` skins all V vertices with dense [V, J] weights; a tracker evaluating
hundreds of iterations over a whole sequence needs only the joint transforms, the markers
and ~1–2k surface samples. `FitBody` computes, for a given shape:

- the rest state of the skeleton (joint heads, Anny's rest→reference bone rotations),
- `marker_anchors`: the marker regressor folded into the skinning weights, so markers are
  `Σ_j T_j q_kj` with `q_kj = Σ_v R_kv w_vj [x_v; 1]` — exact for linear blend skinning,
- the sampled surface points with their few nonzero skinning weights.

Forward kinematics gathers parents level by level (a parent is always on the previous
level) instead of writing into one [B, J] tensor in place, which costs autograd a copy of
the whole tensor per level. SMPL-X pose correctives are not applied here (they are a few
millimetres); the residuals written to files use the full `forward`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from dynahuman_tools.body import BodyModel
from dynahuman_tools.body.lbs import kinematic_levels


@dataclass
class RestState:
    """Shape-dependent quantities for one shape (batch 1).

    heads:          [1, J, 3] rest joint positions.
    bone_offsets:   [1, J, 3] child − parent rest offsets in the parent's reference frame.
    rest_to_ref:    [1, J, 3, 3] or None (identity).
    root_offset:    [1, 3] posed root position minus `transl` (0 for Anny, the rest root
                    joint for SMPL-X).
    marker_anchors: [K, J, 4] regressor × skinning weights × homogeneous rest vertices.
    samples:        [1, N, 3] rest positions of the sampled surface vertices.
    sample_normals: [1, N, 3] their rest normals (of the average shape).
    """

    heads: Tensor
    bone_offsets: Tensor
    rest_to_ref: Tensor | None
    root_offset: Tensor
    marker_anchors: Tensor
    samples: Tensor
    sample_normals: Tensor


class FitBody:
    """A body model prepared for fitting markers of `layout` and `sample_ids` surface points.

    body: any `BodyModel`; sample_ids: [N] vertex ids of the surface subsample.
    """

    def __init__(self, body: BodyModel, layout: str, sample_ids: Tensor):
        self.body = body
        self.layout = layout
        self.parents = body.parents.cpu()
        self.levels = kinematic_levels(self.parents)
        self._level_parent_slot = _parent_slots(self.parents, self.levels)
        self._joint_order = torch.argsort(torch.cat(self.levels))
        # The nonzeros of R_kv w_vj (~40k for Anny's 23 markers) as (k·J + j, v, value).
        regressor = body.marker_regressor(layout)
        self.num_markers = regressor.shape[0]
        marker, vertex = torch.nonzero(regressor, as_tuple=True)
        weights = body.lbs_weights[vertex]  # [nnz(R), J]
        pair, joint = torch.nonzero(weights, as_tuple=True)
        self._anchor_rows = marker[pair] * body.num_joints + joint
        self._anchor_vertices = vertex[pair]
        self._anchor_values = regressor[marker[pair], vertex[pair]] * weights[pair, joint]
        self.sample_ids = sample_ids
        self.sample_weights = body.lbs_weights[sample_ids]
        # Normals only orient the point-to-plane terms: the average shape's are close enough.
        with torch.no_grad():
            rest = body.rest_vertices(body.default_shape()[None])[0]
            self.sample_normals = vertex_normals(rest, body.faces)[sample_ids][None]

    @property
    def num_joints(self) -> int:
        return self.body.num_joints

    def rest_state(self, shape: Tensor) -> RestState:
        """[1, S] shape → its `RestState` (differentiable in `shape`)."""
        body = self.body
        vertices = body.rest_vertices(shape)
        heads = body.rest_joints(shape)
        rest_to_ref = _rest_to_reference(body, shape)
        parent = self.parents.clamp_min(0)
        offsets = heads - heads[:, parent]
        if rest_to_ref is not None:
            offsets = (rest_to_ref[:, parent] @ offsets[..., None])[..., 0]
        root_offset = heads[:, 0] if body.name == "smplx" else torch.zeros_like(heads[:, 0])
        rest_h = torch.cat([vertices[0], torch.ones_like(vertices[0, :, :1])], 1)
        contributions = self._anchor_values[:, None] * rest_h.index_select(0, self._anchor_vertices)
        anchors = torch.zeros(self.num_markers * body.num_joints, 4, dtype=rest_h.dtype)
        anchors = anchors.index_add(0, self._anchor_rows, contributions).reshape(self.num_markers, -1, 4)
        return RestState(heads, offsets, rest_to_ref, root_offset, anchors,
                         vertices[:, self.sample_ids], self.sample_normals)

    def transforms(self, rotations: Tensor, rest: RestState, transl: Tensor) -> tuple[Tensor, Tensor]:
        """Forward kinematics: rotations [B, J, 3, 3] (joint 0: the global rotation),
        transl [B, 3] → posed joints [B, J, 3], transforms [B, J, 3, 4] (canonical → posed)."""
        root = transl + rest.root_offset
        # index_select, not `x[:, ids]`: advanced indexing is orders of magnitude slower on CPU.
        world = [rotations.index_select(1, self.levels[0])]
        posed = [root[:, None]]
        for level, slots in zip(self.levels[1:], self._level_parent_slot):
            parent_rot = world[-1].index_select(1, slots)
            world.append(parent_rot @ rotations.index_select(1, level))
            offsets = rest.bone_offsets.index_select(1, level)[..., None]
            posed.append(posed[-1].index_select(1, slots) + (parent_rot @ offsets)[..., 0])
        world_rot = torch.cat(world, 1).index_select(1, self._joint_order)
        joints = torch.cat(posed, 1).index_select(1, self._joint_order)
        skin_rot = world_rot if rest.rest_to_ref is None else world_rot @ rest.rest_to_ref
        skin_t = joints - (skin_rot @ rest.heads[..., None])[..., 0]
        return joints, torch.cat([skin_rot, skin_t[..., None]], -1)

    def markers(self, transforms: Tensor, rest: RestState) -> Tensor:
        """[B, J, 3, 4] transforms → [B, K, 3] markers (equal to `body.markers` of LBS)."""
        return torch.einsum("bjde,kje->bkd", transforms, rest.marker_anchors)

    def surface(self, transforms: Tensor, rest: RestState) -> tuple[Tensor, Tensor]:
        """[B, J, 3, 4] transforms → posed samples [B, N, 3] and their normals [B, N, 3]
        (normals rotated by the blended rotation, without gradient)."""
        # One dense GEMM [N, J] @ [J, B·12]: BLAS beats gathering each vertex's few bones
        # (whose backward is a scatter) by far on CPU. Kept vertex-major until the end.
        batch, joints = transforms.shape[:2]
        flat = transforms.reshape(batch, joints, 12).transpose(0, 1).reshape(joints, -1)
        blended = (self.sample_weights @ flat).reshape(-1, batch, 3, 4)
        rest_points = rest.samples[0][:, None, None, :]
        points = (blended[..., :3] * rest_points).sum(-1) + blended[..., 3]
        with torch.no_grad():
            normals = (blended[..., :3] * rest.sample_normals[0][:, None, None, :]).sum(-1)
            normals = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        return points.transpose(0, 1), normals.transpose(0, 1)


def _rest_to_reference(body: BodyModel, shape: Tensor) -> Tensor | None:
    """Anny's bones have a reference orientation differing slightly from their rest one."""
    if body.name != "anny":
        return None
    coefficients = body.phenotype_coefficients(shape)
    rest = body.rest_bone_orientations(coefficients)
    return body.anny.reference_bone_orientations @ rest.transpose(-1, -2)


def _parent_slots(parents: Tensor, levels: list[Tensor]) -> list[Tensor]:
    """For each level after the root's, the position of each joint's parent in the previous level."""
    slots = []
    for previous, level in zip(levels[:-1], levels[1:]):
        position = {int(j): i for i, j in enumerate(previous)}
        slots.append(torch.tensor([position[int(parents[j])] for j in level]))
    return slots


def vertex_normals(vertices: Tensor, faces: Tensor) -> Tensor:
    """[V, 3] vertices, [F, 3] counter-clockwise faces → [V, 3] area-weighted unit normals."""
    v0, v1, v2 = (vertices[faces[:, i]] for i in range(3))
    face_normals = torch.cross(v1 - v0, v2 - v0, dim=-1)
    normals = torch.zeros_like(vertices).index_add_(0, faces.reshape(-1), face_normals.repeat_interleave(3, 0))
    return normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def voxel_subsample(points: np.ndarray, spacing: float) -> np.ndarray:
    """[N, 3] points → sorted ids of one point per `spacing`-metre voxel (the one nearest
    its centre): an even sampling of a surface whatever its vertex density."""
    scaled = np.asarray(points, dtype=np.float64) / spacing
    cells = np.floor(scaled)
    centre_distance = ((scaled - cells - 0.5) ** 2).sum(1)
    _, cell_id = np.unique(cells, axis=0, return_inverse=True)
    order = np.lexsort((centre_distance, cell_id.ravel()))
    _, first = np.unique(cell_id.ravel()[order], return_index=True)
    return np.sort(order[first])
