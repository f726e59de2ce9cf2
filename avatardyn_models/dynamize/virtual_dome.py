"""A virtual dome around a static avatar: its cameras and unlit renders of both avatar kinds.

Both renderers return what a capture stores — sRGB uint8 images over a flat backdrop and
uint8 person masks — so a 3DGS avatar and a textured mesh reach the pipeline the same way.

Shading is deliberately *unlit*: the avatar's colours (3DGS colours, a mesh's texture or
vertex colours) already hold whatever lighting its source baked in, and the identity
texture must reproduce the avatar as its own viewer shows it. Adding our studio lights
would bake a second, foreign shading into that texture.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from avatardyn_models.gaussians import Gaussians, render
from dynahuman_tools.camera import Camera
from dynahuman_tools.raster import rasterize
from dynahuman_tools.synth.dome import dome_cameras
from dynahuman_tools.synth.render import AlbedoAtlas
from dynahuman_tools.synth.shading import BACKDROP_SRGB

# dyna synth's backdrop colour, flat: the later stages were tuned on captures over it.
BACKGROUND_SRGB = BACKDROP_SRGB.astype(np.float32)
MASK_ALPHA = 0.5  # a Gaussian render's pixel is "person" where accumulated opacity exceeds this
REFERENCE_HEIGHT = 1.75  # meters; dome_cameras' default distances are sized for such a person


@dataclass
class TexturedMesh:
    """A triangle mesh with one sRGB texture image, ready for the rasterizer.

    Attributes:
        vertices: [V, 3] float64 world positions (meters, +z up).
        faces: [F, 3] int32 vertex indices.
        texture: [H, W, 3] float32 sRGB in [0, 1].
        corner_uv: [F, 3, 2] float32 texel coordinates (x = u·W − 0.5, y = (1 − v)·H − 0.5)
            of each face corner; UVs outside [0, 1] read the border texels (no tiling).
        baked: True when the texture was baked from vertex colours (xatlas unwrap).
    """

    vertices: np.ndarray
    faces: np.ndarray
    texture: np.ndarray
    corner_uv: np.ndarray
    baked: bool = False

    @classmethod
    def from_uv(cls, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                face_uv: np.ndarray, texture: np.ndarray, *, baked: bool = False) -> TexturedMesh:
        """From [T, 2] UVs (origin bottom-left) indexed per face corner by [F, 3] `face_uv`."""
        H, W = texture.shape[:2]
        xy = np.stack([uv[:, 0] * W - 0.5, (1.0 - uv[:, 1]) * H - 0.5], -1)
        return cls(vertices=np.asarray(vertices, np.float64),
                   faces=np.ascontiguousarray(faces, np.int32),
                   texture=np.ascontiguousarray(texture, np.float32),
                   corner_uv=xy[face_uv].astype(np.float32), baked=baked)

    def sample(self, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """[N] triangle ids, [N, 3] barycentrics → [N, 3] bilinear sRGB texture colours."""
        return AlbedoAtlas(self.texture, self.corner_uv).sample(tri, bary)


def avatar_dome(lo: np.ndarray, hi: np.ndarray, n_cameras: int, resolution: int,
                seed: int = 0) -> list[Camera]:
    """Pinhole cameras `cam00`… ringing the avatar's bounding box [lo, hi] (each [3]).

    `dyna synth`'s dome (rings at 2°, 22°, 42° elevation, cam00 in front on −y, 40–52°
    vertical field of view) with its distances scaled to the avatar's height, so a child
    fills the frame like an adult; every camera backs off until the whole box fits.
    """
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    scale = float(hi[2] - lo[2]) / REFERENCE_HEIGHT
    return dome_cameras(corners, n_cameras, resolution, np.random.default_rng(seed),
                        distance=(2.6 * scale, 3.4 * scale))


def render_gaussian_views(gaussians: Gaussians, cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """Gaussians (colours taken as sRGB, as 3DGS trains them) → rgb [C, H, W, 3] uint8
    over the backdrop and masks [C, H, W] uint8 (255 where alpha > `MASK_ALPHA`).

    Rendered with the CPU backend of `avatardyn_models.gaussians.render`.
    """
    W, H = cameras[0].width, cameras[0].height
    with torch.no_grad():
        out = render(gaussians.to("cpu", torch.float32), list(cameras), W, H,
                     background=torch.as_tensor(BACKGROUND_SRGB), backend="cpu")
    rgb = _to_uint8(out.rgb.numpy())
    mask = np.where(out.alpha[..., 0].numpy() > MASK_ALPHA, 255, 0).astype(np.uint8)
    return rgb, mask


def render_mesh_views(mesh: TexturedMesh, cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """A textured mesh → rgb [C, H, W, 3] uint8 (unlit texture colour) over the backdrop
    and masks [C, H, W] uint8 (255 where a face covers the pixel centre).

    Back faces are kept: meshes from the wild are not reliably outward-oriented, and the
    z-buffer already picks the visible surface.
    """
    frags = rasterize(mesh.vertices, mesh.faces, list(cameras))
    covered = frags.mask
    image = np.broadcast_to(BACKGROUND_SRGB, covered.shape + (3,)).copy()
    image[covered] = mesh.sample(frags.tri_id[covered], frags.bary[covered])
    return _to_uint8(image), np.where(covered, 255, 0).astype(np.uint8)


def _to_uint8(srgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(srgb * 255.0), 0, 255).astype(np.uint8)
