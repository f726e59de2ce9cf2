"""Embed one frame: photos of a posed mesh → its R×R texture (+ normal map, + weights).

    samples = gather_samples(...)            # visibility, weights, pixel → texel point
    eq = normal_equations(samples, R)        # 9-point stencil AᵀWA, AᵀW·I
    color = solve_texture(eq)                # CG from the splat, held near it ∝ evidence
    color = fill_unobserved(color, eq.weight > 0, valid)

Colours are solved in linear light and stored as sRGB (`texture.color`). `embed_mesh`
works on any UV-mapped mesh (tests use a sphere); the stage calls
`embed_body_frame`, which adds the body's root-normalized normal map.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.body.uv_maps import posed_normal_map
from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import StageError
from dynahuman_tools.texture.color import linear_to_srgb
from dynahuman_tools.texture.fill import fill_unobserved
from dynahuman_tools.texture.solve import Samples, normal_equations, solve_texture
from dynahuman_tools.texture.views import SampleWeights, gather_samples, pinhole_view


@dataclass(frozen=True)
class SolveConfig:
    """prior: μ, pull toward the splat relative to each texel's sample weight; damping: λ,
    absolute pull (keeps unobserved texels determined); iterations: CG steps from the
    splat (see `texture.solve`); weights: per-pixel weight parameters; min_views: views
    with samples a frame needs."""

    damping: float = 0.005
    iterations: int = 4
    prior: float = 1.0
    weights: SampleWeights = field(default_factory=SampleWeights)
    min_views: int = 1


@dataclass
class FrameTexture:
    """color [R, R, 3] float32 sRGB in [0, 1] (filled inside `valid`, zero outside);
    weight [R, R] float32 Σ w·bilinear of the samples per texel (0 = unobserved, filled);
    normal [R, R, 3] float32 root-normalized unit normals (None from `embed_mesh`);
    views_used: views that contributed samples; samples: their count; seconds: timings."""

    color: np.ndarray
    weight: np.ndarray
    normal: np.ndarray | None
    views_used: int
    samples: int
    seconds: dict[str, float]


def embed_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    corner_xy: np.ndarray,
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray],
    masks: Sequence[np.ndarray | None],
    valid: np.ndarray,
    config: SolveConfig = SolveConfig(),
    *,
    frame: int | None = None,
) -> FrameTexture:
    """The texture of a UV-mapped mesh seen by `cameras` (see the module docstring).

    vertices [V, 3] world; faces [F, 3]; corner_xy [F, 3, 2] texel coordinates of the face
    corners (`views.corner_texel_coords`); images [H, W, 3] uint8 sRGB and masks [H, W]
    bool (or None) per camera; valid [R, R] bool texels the texture is defined on.
    Raises StageError when fewer than `config.min_views` views see the mesh (`frame`
    names the frame in the message).
    """
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    samples, views_used = _all_samples(vertices, faces, corner_xy, cameras, images, masks,
                                       config.weights)
    seconds["samples"] = time.perf_counter() - t0
    if views_used < config.min_views:
        what = "the frame" if frame is None else f"frame {frame}"
        raise StageError(
            f"{what} has {views_used} usable view(s) of {len(cameras)} (needs {config.min_views}): "
            "the posed body projects onto no person pixel of the chosen cameras",
            fix="check that the body (track/deform) matches the images of this frame, that "
            "its masks are not empty, and that --views selects cameras that see the person")
    R = valid.shape[0]
    t0 = time.perf_counter()
    eq = normal_equations(samples, R)
    seconds["normal_equations"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    color = solve_texture(eq, prior=config.prior, damping=config.damping,
                          iterations=config.iterations)
    seconds["solve"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    color = linear_to_srgb(fill_unobserved(np.clip(color, 0.0, 1.0), eq.weight > 0, valid))
    seconds["fill"] = time.perf_counter() - t0
    weight = np.where(valid, eq.weight, 0.0).astype(np.float32)
    return FrameTexture(color, weight, None, views_used, len(samples), seconds)


def embed_body_frame(
    posed,
    texel_map: TexelMap,
    corner_xy: np.ndarray,
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray],
    masks: Sequence[np.ndarray | None],
    config: SolveConfig = SolveConfig(),
    *,
    frame: int | None = None,
) -> FrameTexture:
    """`embed_mesh` for a `posed.PosedBody`, plus its root-normalized normal map."""
    faces = posed.body.faces.numpy()
    out = embed_mesh(posed.vertices, faces, corner_xy, cameras, images, masks, texel_map.valid,
                     config, frame=frame)
    t0 = time.perf_counter()
    normal = posed_normal_map(torch.as_tensor(posed.vertices)[None], posed.body.faces, texel_map,
                              torch.as_tensor(posed.root_transform)[None])
    out.normal = normal[0].permute(1, 2, 0).numpy().astype(np.float32)
    out.seconds["normal_map"] = time.perf_counter() - t0
    return out


def _all_samples(vertices, faces, corner_xy, cameras, images, masks,
                 weights: SampleWeights) -> tuple[Samples, int]:
    """Samples of all views (grouped by image size for the rasterizer), views with samples."""
    views = [pinhole_view(c, i, m) for c, i, m in zip(cameras, images, masks)]
    groups: dict[tuple[int, int], list[int]] = {}
    for k, (cam, _, _) in enumerate(views):
        groups.setdefault((cam.width, cam.height), []).append(k)
    parts = []
    for members in groups.values():
        s, _ = gather_samples(vertices, faces, corner_xy, [views[k][0] for k in members],
                              [views[k][1] for k in members], [views[k][2] for k in members],
                              weights)
        s.view = np.asarray(members, np.int16)[s.view]
        parts.append(s)
    samples = Samples(*(np.concatenate([getattr(p, name) for p in parts])
                        for name in ("x", "y", "weight", "color", "view")))
    used = len(np.unique(samples.view)) if len(samples) else 0
    return samples, used


__all__ = ["FrameTexture", "SolveConfig", "embed_body_frame", "embed_mesh"]
