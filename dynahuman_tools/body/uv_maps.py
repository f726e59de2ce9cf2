"""Posed normal and position maps in UV space (the GGD and DTG conditioning inputs).

Both maps are *root-normalized*: the body's global rotation and translation are factored
out, so the same pose seen anywhere in the world gives the same map. The root transform
is ``BodyOutput.transforms[:, 0]``, the root joint's canonical → posed rigid transform
(``x_posed = T_0 @ x_rest`` for points skinned to the root only):

- rotation: the global rotation ``pose[:, 0]`` (Anny: composed with the root bone's
  small shape-dependent rest → reference rotation);
- translation: whatever carries the rest root joint onto the posed root joint (Anny:
  ``transl`` is the posed root; SMPL-X: ``rest_joints[:, 0] + transl``).

A global rigid motion G maps the vertices (x → G x) and the root transform (T → G T)
alike, so T⁻¹ x is unchanged. The maps live in the model's canonical frame with the
root joint at its rest place (Anny: Z up, facing −Y; SMPL-X: Y up, facing +Z).
"""

from __future__ import annotations

import torch

from dynahuman_tools.body.texel_map import TexelMap


def vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals.

    vertices: [B,V,3]; faces: [F,3] long (counter-clockwise seen from outside).
    Returns [B,V,3]; a vertex with no incident area gets a zero normal.
    """
    faces = torch.as_tensor(faces, device=vertices.device, dtype=torch.long)
    # Vertex-major [V,B,3]: gathers and scatters then move contiguous rows (fast backward).
    rows = vertices.transpose(0, 1)
    p0, p1, p2 = (rows.index_select(0, faces[:, k]) for k in range(3))
    # The cross product's length is twice the triangle area: summing it weights by area.
    face_n = torch.linalg.cross(p1 - p0, p2 - p0, dim=-1)
    normals = torch.zeros_like(rows)
    for k in range(3):
        normals = normals.index_add(0, faces[:, k], face_n)
    return _safe_normalize(normals).transpose(0, 1)


def root_normalize(
    x: torch.Tensor, root_transform: torch.Tensor, *, is_direction: bool
) -> torch.Tensor:
    """Express world points or directions in the root joint's frame.

    x: [B,...,3]; root_transform: [B,4,4], ``BodyOutput.transforms[:, 0]`` (module doc).
    Points: x' = Rᵀ (x − t); directions (normals): x' = Rᵀ x.
    """
    batch = x.shape[0]
    rot = root_transform[:, :3, :3]
    flat = x.reshape(batch, -1, 3)
    if not is_direction:
        flat = flat - root_transform[:, None, :3, 3]
    return (flat @ rot).reshape(x.shape)


def posed_normal_map(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    texel_map: TexelMap,
    root_transform: torch.Tensor,
) -> torch.Tensor:
    """Root-normalized unit surface normals per texel.

    vertices: [B,V,3] posed world vertices (``BodyOutput.vertices``); faces: [F,3];
    root_transform: [B,4,4]. Returns [B,3,R,R], zeros outside ``texel_map.valid``.
    """
    _check_topology(faces, texel_map)
    # Normals of the root-frame mesh: rotating them is the same as rotating world normals,
    # and the cross products then work on coordinates near the origin.
    local = root_normalize(vertices, root_transform, is_direction=False)
    normals = vertex_normals(local, faces)
    image = _safe_normalize(texel_map.interpolate(normals))
    return image.permute(0, 3, 1, 2)


def posed_position_map(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    texel_map: TexelMap,
    root_transform: torch.Tensor,
) -> torch.Tensor:
    """Root-normalized surface positions (meters) per texel.

    Same arguments as :func:`posed_normal_map`. Returns [B,3,R,R], zeros outside
    ``texel_map.valid``.
    """
    _check_topology(faces, texel_map)
    points = root_normalize(vertices, root_transform, is_direction=False)
    return texel_map.interpolate(points).permute(0, 3, 1, 2)


def _check_topology(faces: torch.Tensor, texel_map: TexelMap) -> None:
    """The texel map must have been built for these faces (its barycentrics index them)."""
    if tuple(faces.shape) != texel_map.faces.shape:
        raise ValueError(
            f"faces {tuple(faces.shape)} do not match the texel map of topology "
            f"'{texel_map.topology_id}' ({texel_map.faces.shape[0]} faces); build the texel "
            "map from the same body model"
        )


def _safe_normalize(v: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """v / |v| along the last axis; zero vectors stay zero (with zero gradient)."""
    norm = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return torch.where(norm > 0, v / norm.clamp_min(eps), 0.0)
