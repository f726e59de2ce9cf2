"""From an identity and a motion to per-frame Gaussians: DTG textures → GGD → (head replacement).

    bodies = pose_motion(identity, motion)                   # vertices, transforms, normals
    colors = generate_textures(dtg_backbone, dtg_config, identity, bodies, R)   # [F,3,R,R]
    frames = decode_frames(ggd, texels, inputs, bodies)      # TexelParams + Gaussians per frame

The methods compared by `dyna dynamize` (the paper's baselines):

- ours: the DTG's dynamic texture of each frame, decoded by the GGD;
- static_texture: the identity texture with each frame's normals, decoded by a decoder
  trained that way (VAP-like regression baseline; needs its run);
- static_lbs: the static avatar animated by plain LBS — the identity texture decoded once
  (or the input 3DGS avatar's own Gaussians) whose parameters then ride on the posed body;
- reference: reference dynamic textures + GGD (the upper bound, when the motion has them).

The GGD's normal channels are the frame's *clothed* posed normal map: the body with the
identity's rest displacement, posed (the texture files the GGD was trained on carry the
clothed surface's normals; a generated texture has none).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from avatardyn_models.gaussians import Gaussians
from avatardyn_models.ggd.baseline import static_texture_input
from avatardyn_models.ggd.data import downsample_texture
from avatardyn_models.ggd.texel_gaussians import (
    TexelGaussians,
    TexelParams,
    quat_multiply,
    rotmat_to_quat,
)
from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.body.uv_maps import posed_normal_map

from .identity import Identity

BATCH = 16
HEAD_JOINTS = ("head",)


@dataclass
class PosedMotion:
    """The identity's body along a motion: vertices [F,V,3] (clothed, world), transforms
    [F,J,4,4], bare-body normal maps [F,3,Rt,Rt] (the DTG's condition) and clothed ones
    [F,3,Rt,Rt] (the GGD's normal input), at the identity texture's resolution Rt."""

    frames: list[int]
    vertices: Tensor
    transforms: Tensor
    bare_normals: Tensor
    clothed_normals: Tensor


@torch.no_grad()
def pose_motion(identity: Identity, motion) -> PosedMotion:
    """Pose the identity (its shape and rest displacement) with `motion`'s pose/transl."""
    body = identity.body
    tmap = TexelMap.for_body(body, identity.resolution)
    shape = identity.shape.to(body.dtype)[None]
    verts, transforms, bare, clothed = [], [], [], []
    for s in range(0, len(motion.pose), BATCH):
        pose = torch.as_tensor(motion.pose[s:s + BATCH]).to(body.dtype)
        transl = torch.as_tensor(motion.transl[s:s + BATCH]).to(body.dtype)
        disp = identity.displacement.to(body.dtype)[None].expand(len(pose), -1, -1)
        naked = body(pose, shape.expand(len(pose), -1), transl)
        dressed = body(pose, shape.expand(len(pose), -1), transl, disp)
        root = dressed.transforms[:, 0].float()
        bare.append(posed_normal_map(naked.vertices.float(), body.faces, tmap, naked.transforms[:, 0].float()))
        clothed.append(posed_normal_map(dressed.vertices.float(), body.faces, tmap, root))
        verts.append(dressed.vertices.float())
        transforms.append(dressed.transforms.float())
    return PosedMotion([int(f) for f in motion.frames], torch.cat(verts), torch.cat(transforms),
                       torch.cat(bare), torch.cat(clothed))


def usable_frames(backbone, frames: int) -> int:
    """The longest prefix of `frames` the backbone can generate (Wan: 4k+1 frames)."""
    return frames - (frames - backbone.frame_offset) % backbone.frame_step


@torch.no_grad()
def generate_textures(backbone, config, identity: Identity, posed: PosedMotion, *, steps: int | None = None,
                      window: int = 49, overlap: int = 5, seed: int = 0) -> Tensor:
    """[F,3,Rt,Rt] sRGB texture video of the motion from the DTG (sliding windows), zero
    outside the valid texels. F must suit the backbone (see `usable_frames`). The root's world
    rotation goes with the normals: the captures' lights are fixed in the world, so the DTG
    shades each body part by how it is turned in the world."""
    from avatardyn_models.dtg.sample import generate

    tex = identity.texture[None]
    video = generate(backbone, tex[:, :3], tex[:, 3:6], posed.bare_normals[None],
                     steps=steps or config.sample_steps, shift=config.sample_shift, window=window,
                     overlap=overlap, shared_noise=config.shared_noise,
                     regression=config.objective == "regression", seed=seed,
                     root_rotation=posed.transforms[None, :, 0, :3, :3])[0]
    return video.clamp(0, 1) * identity.valid


def decoder_inputs(kind: str, colors: Tensor, normals: Tensor, identity: Identity, resolution: int) -> Tensor:
    """[F,6,R,R] decoder inputs at the decoder's resolution R.

    kind "dynamic": each frame's colour + clothed normals; "static": the identity's colour
    + the frame's normals (the static-texture decoder's input)."""
    frames = torch.cat([colors, normals], 1)
    small = torch.stack([downsample_texture(x, identity.valid, resolution) for x in frames])
    if kind == "dynamic":
        return small
    ident = downsample_texture(identity.texture, identity.valid, resolution)
    return torch.stack([static_texture_input(ident, x) for x in small])


@torch.no_grad()
def decode_params(model, texels: TexelGaussians, inputs: Tensor) -> TexelParams:
    """GGD parameters of F inputs [F,6,R,R] (decoded `BATCH` at a time)."""
    parts = [model.texel_params(model(x), x, texels) for x in inputs.split(BATCH)]
    return TexelParams(*(torch.cat([getattr(p, f) for p in parts]) for f in TexelParams.__dataclass_fields__))


def params_at(params: TexelParams, index: int | slice) -> TexelParams:
    """The frames `index` of batched params (a single frame keeps its batch dimension)."""
    index = slice(index, index + 1) if isinstance(index, int) else index
    return TexelParams(*(getattr(params, f)[index] for f in TexelParams.__dataclass_fields__))


@torch.no_grad()
def build_frame(texels: TexelGaussians, params: TexelParams, posed: PosedMotion, k: int) -> Gaussians:
    """Gaussians of motion frame position k from one frame of `params`."""
    return texels.build(params, posed.vertices[k:k + 1], posed.transforms[k:k + 1])[0]


def head_texels(texels: TexelGaussians, body) -> Tensor:
    """[N] bool: texels skinned mostly to the head joint or its descendants (eyes, jaw…)."""
    joints = head_joint_ids(body)
    return texels.texel_weights[:, joints].sum(1) > 0.5


def head_joint_ids(body) -> list[int]:
    parents = body.parents.tolist()
    heads = {i for i, n in enumerate(body.joint_names) if n in HEAD_JOINTS}
    changed = True
    while changed:
        grown = heads | {i for i, p in enumerate(parents) if p in heads}
        changed, heads = grown != heads, grown
    return sorted(heads)


def merge(a: Gaussians, keep_a: Tensor, b: Gaussians, keep_b: Tensor) -> Gaussians:
    """The Gaussians of `a` where keep_a plus those of `b` where keep_b (head replacement)."""
    return Gaussians(*(torch.cat([getattr(a, f)[keep_a], getattr(b, f)[keep_b]])
                       for f in ("means", "quats", "scales", "opacities", "colors")))


def nearest_vertex_weights(points: Tensor, vertices: Tensor, lbs_weights: Tensor, chunk: int = 4096) -> Tensor:
    """[N,J] LBS weights of `points` [N,3]: those of the nearest of `vertices` [V,3]."""
    ids = torch.cat([torch.cdist(p, vertices).argmin(1) for p in points.split(chunk)])
    return lbs_weights[ids]


def skin_gaussians(gaussians: Gaussians, weights: Tensor, source: Tensor, target: Tensor) -> Gaussians:
    """Plain LBS of Gaussians from the pose with joint transforms `source` [J,4,4] to
    `target` [J,4,4]: each Gaussian moves with Σ_j w_j T_j S_j⁻¹; its rotation is the blended
    linear part's closest rotation (SVD), its scales are kept."""
    relative = target @ torch.linalg.inv(source)  # [J,4,4]
    A = torch.einsum("nj,jik->nik", weights, relative)
    means = (A[:, :3, :3] @ gaussians.means[..., None])[..., 0] + A[:, :3, 3]
    U, _, Vh = torch.linalg.svd(A[:, :3, :3])
    R = U @ Vh
    flip = torch.linalg.det(R) < 0
    U[flip, :, -1] *= -1
    R = U @ Vh
    quats = quat_multiply(rotmat_to_quat(R), torch.nn.functional.normalize(gaussians.quats, dim=-1))
    return Gaussians(means, quats, gaussians.scales, gaussians.opacities, gaussians.colors)


def texel_color_video(texels: TexelGaussians, params: TexelParams) -> Tensor:
    """[F,3,R,R] decoded Gaussian colours scattered back to texel images (zeros elsewhere;
    texels shared by several list entries keep the last) — for texel-space dynamics metrics."""
    colors = params.color_logit.sigmoid()  # [F,N,3]
    R = texels.resolution
    out = torch.zeros(colors.shape[0], 3, R * R)
    out[:, :, texels.pixels] = colors.transpose(1, 2)
    return out.reshape(-1, 3, R, R)
