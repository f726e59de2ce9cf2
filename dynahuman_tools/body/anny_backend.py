"""The Anny body model (pip `anny`, Apache-2.0, assets included) behind `BodyModel`.

Canonical frame: meters, Z up, the body faces −Y, its left side at +X; the rest mesh is
centred near the pelvis. 13,718 vertices, 27,420 triangles (counter-clockwise seen from
outside), 104 bones. UVs: Anny's `texture_coordinates` (origin bottom-left) with
`face_texture_coordinate_indices`.

Mapping onto the `BodyModel` conventions:

- shape: Anny's phenotype parameters, in `shape_names` order (gender, age, muscle, weight,
  height, proportions), each in [0, 1], 0.5 the average.
- pose: per-bone axis-angle, turned into rotation-only `local-ref` delta transforms, i.e.
  rotations in world-aligned axes about each bone's head. The zero pose is Anny's reference
  pose, an A-pose (arms ~47° below horizontal), so `a_pose()` is zero.
- transl: the posed position of the root bone's head (the pelvis centre): Anny's own
  convention, the root delta's translation. It does not move when the shape changes.
- LBS is computed here from Anny's data (blend shapes, bone heads and rest orientations),
  so displacements and `skin_points` act on the same rest mesh; the tests check it equals
  `anny.Anny`'s own forward.
"""

from __future__ import annotations

import roma
import torch
from torch import Tensor

from .lbs import axis_angle_to_matrix, blend_shapes, kinematic_levels, rigid_transforms, skin
from .markers import COCO17_FEET
from .model import BodyModel, BodyOutput, topology_id


def build_anny():
    """Anny's default full-body model in float32 (the first call builds its cache, ~5 min)."""
    import warp

    # Anny initialises warp on import; without this every `dyna` command starts with its
    # multi-line device banner.
    warp.config.log_level = 40
    import anny

    return anny.Anny().float()


class AnnyBodyModel(BodyModel):
    """`BodyModel` over an `anny.Anny` instance (kept as `self.anny`, the reference)."""

    name = "anny"
    up_axis = "z"
    facing = "-y"

    def __init__(self, anny_model=None):
        super().__init__()
        import anny
        from anny.skinning.skinning import dense_bone_weights

        model = build_anny() if anny_model is None else anny_model.float()
        self.anny = model
        self.joint_names = list(model.bone_labels)
        self.shape_names = list(model.phenotype_labels)
        self.register_buffer("faces", model.faces.long().clone(), persistent=False)
        self.register_buffer("uv", model.texture_coordinates.float().clone(), persistent=False)
        self.register_buffer(
            "face_uv", model.face_texture_coordinate_indices.long().clone(), persistent=False
        )
        self.register_buffer(
            "parents", torch.tensor([int(p) for p in model.bone_parents]), persistent=False
        )
        self.register_buffer(
            "lbs_weights",
            dense_bone_weights(
                model.vertex_bone_weights, model.vertex_bone_indices, len(self.joint_names)
            ),
            persistent=False,
        )
        coco = anny.KeypointsRegressor.coco(model)
        if list(coco.labels) != COCO17_FEET:
            raise RuntimeError(f"anny's COCO keypoints changed: {coco.labels}")
        self.register_buffer("coco_regressor", coco.regression_weights.clone(), persistent=False)
        self.topology_id = topology_id(self.name, self.faces, self.uv, self.face_uv)
        self._levels = kinematic_levels(self.parents)

    def default_shape(self) -> Tensor:
        return torch.full((self.shape_dim,), 0.5, dtype=self.dtype, device=self.device)

    def phenotype_coefficients(self, shape: Tensor) -> Tensor:
        """[B, S] phenotypes → [B, C] Anny blend-shape coefficients (its compact basis)."""
        empty = shape.new_zeros(shape.shape[0], 0)
        return self.anny._get_phenotype_blendshape_coefficients(shape, empty, empty)

    def rest_vertices(self, shape: Tensor) -> Tensor:
        coefficients = self.phenotype_coefficients(_batched(shape))
        return blend_shapes(self.anny.template_vertices, self.anny.blendshapes, coefficients)

    def rest_joints(self, shape: Tensor) -> Tensor:
        coefficients = self.phenotype_coefficients(_batched(shape))
        return self._rest_bone_heads(coefficients)

    def _rest_bone_heads(self, coefficients: Tensor) -> Tensor:
        return blend_shapes(
            self.anny.template_bone_heads, self.anny.bone_heads_blendshapes, coefficients
        )

    def rest_bone_orientations(self, coefficients: Tensor) -> Tensor:
        """[B, C] → [B, J, 3, 3] rest orientations: Anny's "cached" bone frames, the nearest
        rotation to a cross-covariance that is linear in the blend-shape coefficients."""
        covariance = self.anny.bone_template_orientation_matrices + torch.einsum(
            "bc,cjkl->bjkl", coefficients, self.anny.bone_orientation_blendshapes
        )
        return roma.special_procrustes(covariance)

    def a_pose(self) -> Tensor:
        return torch.zeros(self.num_joints, 3, dtype=self.dtype, device=self.device)

    def forward(
        self,
        pose: Tensor,
        shape: Tensor,
        transl: Tensor,
        displacement: Tensor | None = None,
    ) -> BodyOutput:
        coefficients = self.phenotype_coefficients(_batched(shape))
        rest = blend_shapes(self.anny.template_vertices, self.anny.blendshapes, coefficients)
        if displacement is not None:
            rest = rest + displacement
        heads = self._rest_bone_heads(coefficients)
        rest_to_reference = self.anny.reference_bone_orientations @ self.rest_bone_orientations(
            coefficients
        ).transpose(-1, -2)
        joints, transforms = rigid_transforms(
            axis_angle_to_matrix(pose), heads, self.parents, transl, rest_to_reference, self._levels
        )
        vertices = skin(rest, self.lbs_weights, transforms)
        return BodyOutput(vertices=vertices, joints=joints, transforms=transforms)

    def anny_pose_parameters(self, pose: Tensor, transl: Tensor) -> Tensor:
        """[B, J, 3], [B, 3] → [B, J, 4, 4] the same pose as Anny `local-ref` delta
        transforms (for calling `anny.Anny` directly)."""
        deltas = torch.zeros(*pose.shape[:2], 4, 4, dtype=pose.dtype, device=pose.device)
        deltas[..., :3, :3] = axis_angle_to_matrix(pose)
        deltas[..., 3, 3] = 1.0
        deltas[:, 0, :3, 3] = transl
        return deltas

    def marker_layouts(self) -> dict[str, list[str]]:
        return {"coco17_feet": list(COCO17_FEET)}

    def marker_regressor(self, layout: str) -> Tensor:
        if layout != "coco17_feet":
            raise KeyError(
                f"unknown marker layout '{layout}'; anny has {list(self.marker_layouts())}"
            )
        return self.coco_regressor


def _batched(shape: Tensor) -> Tensor:
    return shape[None] if shape.dim() == 1 else shape
