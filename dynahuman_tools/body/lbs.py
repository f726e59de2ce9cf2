"""Linear blend skinning, step by step, shared by the body backends.

    blend_shapes   → rest vertices (and, for Anny, rest bone heads)
    regress_joints → rest joints (SMPL-X)
    pose_features  → pose-corrective blend shapes (SMPL-X)
    rigid_transforms → posed joints + canonical→posed joint transforms
    skin           → posed points

Notation of `rigid_transforms`, for joint c of parent p, `[X | t]` the map x ↦ X x + t:
`h_c` the rest joint position, `D_c` the local rotation, `A_c` the rotation from the rest
orientation of the joint's frame to its reference orientation (identity for SMPL-X; Anny's
bones have a reference orientation differing slightly from their shape-dependent rest one).
Posed world rotations chain as `G_c = G_p D_c` (`G_0 = D_0`), posed joints as
`w_c = w_p + G_p A_p (h_c - h_p)` (`w_0` = the root position), and the skinning transform is
`T_c = [G_c A_c | w_c - G_c A_c h_c]`.
"""

from __future__ import annotations

import torch
from torch import Tensor


def axis_angle_to_matrix(rotvec: Tensor) -> Tensor:
    """Rodrigues' formula: [..., 3] axis-angle → [..., 3, 3] rotation matrices.

    Uses the series of sin(θ)/θ and (1 - cos θ)/θ² near zero, so gradients stay finite at
    the zero pose (where optimisation usually starts).
    """
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)[..., None]
    theta = theta2.clamp_min(1e-12).sqrt()
    small = theta2 < 1e-8
    sin_c = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    cos_c = torch.where(
        small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.clamp_min(1e-12)
    )
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*rotvec.shape, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)
    return eye + sin_c * skew + cos_c * (skew @ skew)


def blend_shapes(template: Tensor, directions: Tensor, coefficients: Tensor) -> Tensor:
    """template [N, 3] + Σ_k coefficients[b, k] directions[k] ([K, N, 3]) → [B, N, 3]."""
    offsets = (coefficients @ directions.reshape(directions.shape[0], -1)).reshape(
        coefficients.shape[0], *template.shape
    )
    return template + offsets


def regress_joints(regressor: Tensor, vertices: Tensor) -> Tensor:
    """[J, V] regressor, [B, V, 3] vertices → [B, J, 3] joints."""
    return torch.einsum("jv,bvd->bjd", regressor, vertices)


def pose_features(rotations: Tensor) -> Tensor:
    """[B, J, 3, 3] local rotations → [B, (J-1)·9] SMPL pose-corrective features (R - I of
    every non-root joint, zero at the rest pose)."""
    eye = torch.eye(3, dtype=rotations.dtype, device=rotations.device)
    return (rotations[:, 1:] - eye).reshape(rotations.shape[0], -1)


def kinematic_levels(parents: Tensor) -> list[Tensor]:
    """The joints grouped by depth in the tree: [root], its children, theirs, … so a chain
    product takes one batched step per level instead of one per joint."""
    parents = [int(p) for p in parents]
    depth = [0] * len(parents)
    for joint, parent in enumerate(parents):
        if parent >= joint and parent != -1:
            raise ValueError(f"parents must precede their children, joint {joint} has {parent}")
        depth[joint] = 0 if parent < 0 else depth[parent] + 1
    depth = torch.tensor(depth)
    return [torch.nonzero(depth == d).flatten() for d in range(int(depth.max()) + 1)]


def rigid_transforms(
    rotations: Tensor,
    rest_joints: Tensor,
    parents: Tensor,
    root_position: Tensor,
    rest_to_reference: Tensor | None = None,
    levels: list[Tensor] | None = None,
) -> tuple[Tensor, Tensor]:
    """Forward kinematics (see the module docstring for the notation).

    rotations [B, J, 3, 3] local rotations D, rest_joints [B, J, 3] h, parents [J],
    root_position [B, 3] w_0, rest_to_reference [B|1, J, 3, 3] A (None: identity),
    levels from `kinematic_levels(parents)` (computed when None)
    → posed joints [B, J, 3], transforms [B, J, 4, 4].
    """
    batch, num_joints = rotations.shape[:2]
    rest_joints = rest_joints.expand(batch, -1, -1)
    levels = kinematic_levels(parents) if levels is None else levels
    parent_of = parents.clamp_min(0)
    offsets = rest_joints - rest_joints[:, parent_of]
    if rest_to_reference is not None:
        rest_to_reference = rest_to_reference.expand(batch, -1, -1, -1)
        offsets = (rest_to_reference[:, parent_of] @ offsets[..., None])[..., 0]

    world_rotations = torch.empty_like(rotations)
    posed_joints = torch.empty_like(rest_joints)
    root = levels[0]
    world_rotations[:, root] = rotations[:, root]
    posed_joints[:, root] = root_position[:, None]
    for level in levels[1:]:
        parent = parent_of[level]
        parent_rotations = world_rotations[:, parent]
        world_rotations[:, level] = parent_rotations @ rotations[:, level]
        posed_joints[:, level] = (
            posed_joints[:, parent] + (parent_rotations @ offsets[:, level, :, None])[..., 0]
        )

    skin_rotations = world_rotations
    if rest_to_reference is not None:
        skin_rotations = world_rotations @ rest_to_reference
    skin_translations = posed_joints - (skin_rotations @ rest_joints[..., None])[..., 0]
    transforms = torch.zeros(
        batch, num_joints, 4, 4, dtype=rotations.dtype, device=rotations.device
    )
    transforms[..., :3, :3] = skin_rotations
    transforms[..., :3, 3] = skin_translations
    transforms[..., 3, 3] = 1.0
    return posed_joints, transforms


def skin(points: Tensor, weights: Tensor, transforms: Tensor) -> Tensor:
    """Linear blend skinning: [B|1, N, 3] rest points, [N, J] weights, [B, J, 4, 4]
    transforms → [B, N, 3], x = Σ_j w_j T_j x_rest."""
    blended = torch.einsum("nj,bjik->bnik", weights, transforms[:, :, :3, :])
    # Columns times coordinates, not a batched 3×3 matmul: tiny matmuls are ~3× slower on CPU.
    x, y, z = points[..., None, 0], points[..., None, 1], points[..., None, 2]
    return blended[..., 3] + blended[..., 0] * x + blended[..., 1] * y + blended[..., 2] * z
