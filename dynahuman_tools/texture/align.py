"""Texels that stay put: smooth per-frame corrections that register an embedded texture
video to one canonical texture of the sequence (`dyna embed-textures`, on by default
with a tracked body).

Why. Where the tracked surface drifts tangentially from the true one, the photos are
projected onto the wrong texels: the texture slides over the cloth, and the models
learn the sliding as "dynamics". The views cannot see a purely tangential slide (they
all agree on a slid surface); the frames can: the cloth's pattern is the same in every
frame, so what moves between frames in texture space is the drift.

How, per iteration (`align_colors`):

    C      = middle frame at first, then the temporal median of the aligned frames
    F_t    = smooth(flow(C → X_t))        C(p) ≈ X_t(p + F_t(p)); DIS optical flow
    F_t   -= mean over frames of F        the gauge: the sequence's mean registration
    A_t(p) = X_t(p + F_t(p))              bilinear lookup of the frame's texture

- The flow sees the *normalized* luma (local mean and contrast removed over
  `normalize_sigma` texels), so a shading change — the body turning under the lights, a
  fold darkening — is not taken for motion, and stays in the aligned texture.
- Smoothing is a normalized Gaussian convolution inside each UV chart, weighted by the
  texels the frame observed: a chart's correction never leaks over a seam into its
  neighbour in the atlas, and filled (unobserved) texels follow their observed ones.
- Removing the mean over frames keeps the sequence's average registration: only the
  relative drift is corrected. A constant offset of the tracked surface from the true
  one is invisible to the textures (and to the views) and stays.
- The correction is applied to every layer of the frame (colour, normal, weight), so the
  weight layer still marks the texels the photos saw.

Measured on a finished `dyna demo` (60 frames, 16 cameras, built-in detector), embedded
with its tracked and deformed body, against the GT textures (`bench/bench_chain.py
--measure`): texel drift between consecutive frames (`stability.texture_drift`) 0.33 →
0.078 texel/frame median, p90 0.90 → 0.33 (GT 0.025; the exact GT body's embedding 0.057);
fold-band energy over time of a static garment region 22× → 4.4× the GT's (GT body 2.6×);
fold-band correlation with the GT on the folding texels 0.08 → 0.21 (GT body 0.85);
observed-texel PSNR 23.5 → 24.2 dB (GT body 36.4). The PSNR cannot get much further this
way: flows taken against the GT textures themselves, with their temporal mean removed as
here, reach only 23.8 dB (26.4 dB with the mean kept); what costs it is the time-mean
offset of the tracked surface (about a texel), which no texture-only method can see. With the exact GT
body the correction only adds resampling blur (36.4 → 33.9 dB), so `EmbedConfig.align`
leaves it off for `--body-source gt`. Per-view corrections (each camera's samples shifted
by its own smooth field, for depth errors that make the views disagree) did not help, even
with flows taken against the GT texture (−0.4 dB on a frame), so there are none.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from rich.console import Console
from rich.progress import track
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

LUMA = np.array([0.299, 0.587, 0.114], np.float32)
LUMA_SCALE = 40.0  # uint8 grey levels per local standard deviation of the normalized luma
MEDIAN_FRAMES = 64  # frames the canonical median is taken over (evenly spread), bounding its memory
MIN_CONFIDENCE = 1e-3  # smoothed observation weight under which a texel gets no correction


@dataclass(frozen=True)
class AlignConfig:
    """iterations: canonical → flows → aligned rounds; smooth_sigma: Gaussian σ (texels)
    of the flow smoothing inside each chart; normalize_sigma: σ (texels) of the local
    mean/contrast normalization of the luma the flow sees; min_resolution: textures
    smaller than this are left as they are (too few texels per chart for a flow)."""

    iterations: int = 3
    smooth_sigma: float = 2.0
    normalize_sigma: float = 3.0
    min_resolution: int = 64


@dataclass
class Alignment:
    """flows [T, R, R, 2] float32 (x, y) in texels: aligned_t(p) = X_t(p + flow_t(p));
    canonical [R, R, 3] float32: the temporal median of the aligned frames."""

    flows: np.ndarray
    canonical: np.ndarray


def chart_labels(face_uv: np.ndarray, texel_tri: np.ndarray) -> np.ndarray:
    """[R, R] int32 UV chart of each texel (1…K, 0 where `texel_tri` is −1).

    face_uv [F, 3] per-face UV indices: faces sharing a UV index are on one chart (a seam
    splits UV indices); texel_tri [R, R] the triangle of each texel (`TexelMap.tri_id`).
    """
    faces = len(face_uv)
    rows = np.repeat(np.arange(faces), 3)
    cols = faces + np.asarray(face_uv).ravel()
    size = faces + int(np.max(face_uv)) + 1
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(size, size))
    _, label = connected_components(graph, directed=False)
    _, chart = np.unique(label[:faces], return_inverse=True)
    out = np.zeros(texel_tri.shape, np.int32)
    inside = texel_tri >= 0
    out[inside] = chart[texel_tri[inside]] + 1
    return out


def nearest_fill(image: np.ndarray, known: np.ndarray) -> np.ndarray:
    """[R, R, C] copy of `image` whose unknown texels (known [R, R] bool false) take the
    value of the nearest known texel, so a flow sees no edge where the observed area ends."""
    if known.all() or not known.any():
        return image.copy()
    _, nearest = cv2.distanceTransformWithLabels((~known).astype(np.uint8), cv2.DIST_L2, 5,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    # Labels number the known texels (the distance transform's zeros) in row-major order.
    order = np.zeros(int(nearest.max()) + 1, np.int64)
    order[nearest[known]] = np.arange(int(known.sum()))
    out = image.copy()
    out[~known] = image[known][order[nearest[~known]]]
    return out


def normalized_luma(color: np.ndarray, known: np.ndarray, sigma: float) -> np.ndarray:
    """[R, R] uint8 luma of color [R, R, 3] with its local mean and contrast (Gaussian σ
    texels) removed — 128 ± `LUMA_SCALE` per local standard deviation — after filling the
    unknown texels (known [R, R] bool) from the nearest known one."""
    luma = nearest_fill(np.asarray(color, np.float32), known) @ LUMA
    mean = cv2.GaussianBlur(luma, (0, 0), sigma)
    spread = np.sqrt(np.maximum(cv2.GaussianBlur((luma - mean) ** 2, (0, 0), sigma), 1e-8))
    return np.clip(128.0 + LUMA_SCALE * (luma - mean) / spread, 0, 255).astype(np.uint8)


def dis_flow(reference: np.ndarray, image: np.ndarray, *, fine: bool = True) -> np.ndarray:
    """[R, R, 2] float32 DIS optical flow with reference(p) ≈ image(p + flow(p)) between two
    [R, R] uint8 images. `fine`: full-resolution patches every 2 texels with 10 variational
    refinement steps (what the alignment needs: sub-texel drift); else OpenCV's "medium"
    preset (the stability metric's fixed, independent estimator)."""
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    if fine:
        dis.setFinestScale(0)
        dis.setPatchStride(2)
        dis.setVariationalRefinementIterations(10)
        dis.setVariationalRefinementAlpha(10.0)
    return dis.calc(reference, image, None)


def smooth_flow(flow: np.ndarray, confidence: np.ndarray, charts: np.ndarray, sigma: float) -> np.ndarray:
    """[R, R, 2] flow smoothed inside each chart: Σ G·(c·F) / Σ G·c per chart (normalized
    convolution, Gaussian σ texels, confidence c [R, R] ≥ 0); zero outside the charts and
    where the smoothed confidence is under `MIN_CONFIDENCE`."""
    out = np.zeros_like(flow, dtype=np.float32)
    for chart in range(1, int(charts.max()) + 1):
        member = charts == chart
        weight = np.where(member, confidence, 0.0).astype(np.float32)
        if not weight.any():
            continue
        num = cv2.GaussianBlur(flow.astype(np.float32) * weight[..., None], (0, 0), sigma)
        den = cv2.GaussianBlur(weight, (0, 0), sigma)
        ok = member & (den > MIN_CONFIDENCE)
        out[ok] = num[ok] / den[ok, None]
    return out


def warp(texture: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """[R, R, C] float32 texture looked up at p + flow(p) (bilinear, border clamped)."""
    R0, R1 = flow.shape[:2]
    y, x = np.mgrid[0:R0, 0:R1].astype(np.float32)
    src = np.asarray(texture, np.float32)
    out = cv2.remap(src, x + flow[..., 0], y + flow[..., 1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(src.shape)


def median_frames(count: int) -> np.ndarray:
    """Indices of the at most `MEDIAN_FRAMES` evenly spread frames the canonical median uses."""
    return np.unique(np.linspace(0, count - 1, min(count, MEDIAN_FRAMES)).round().astype(int))


def temporal_median(colors: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """[R, R, 3] float32 per-texel median over the frames that observed the texel; zero
    where none did. colors [T, R, R, 3], observed [T, R, R] bool."""
    seen = observed.any(0)
    stack = np.where(observed[:, seen, None], colors[:, seen].astype(np.float32), np.nan)
    out = np.zeros(colors.shape[1:], np.float32)
    out[seen] = np.nanmedian(stack, axis=0)
    return out


def apply_flow(layer: np.ndarray, flow: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[R, R, C] float32 layer looked up at p + flow(p), zero outside valid [R, R]; texels
    outside valid are first filled from the nearest valid one, so a lookup that crosses a
    chart's border reads the chart's own values, not the empty atlas."""
    out = warp(nearest_fill(np.asarray(layer, np.float32), valid), flow)
    return np.where(valid[..., None], out, 0.0).astype(np.float32)


def frame_flows(canonical: np.ndarray, canonical_known: np.ndarray, colors: np.ndarray,
                observed: np.ndarray, valid: np.ndarray, charts: np.ndarray, config: AlignConfig,
                progress: bool = False, description: str = "align textures") -> np.ndarray:
    """[T, R, R, 2] smoothed flows from the canonical texture [R, R, 3] (canonical_known
    [R, R] bool) to each frame of colors [T, R, R, 3] (defined on valid [R, R]; observed
    [T, R, R] bool weights the smoothing), with their observation-weighted mean over
    frames removed (the gauge, module docstring)."""
    reference = normalized_luma(canonical, canonical_known, config.normalize_sigma)
    flows = np.zeros(colors.shape[:3] + (2,), np.float32)
    console = Console(stderr=True)
    frames = track(range(len(colors)), description=description, console=console,
                   disable=not (progress and console.is_terminal))
    for t in frames:
        image = normalized_luma(colors[t], valid, config.normalize_sigma)
        flows[t] = smooth_flow(dis_flow(reference, image), observed[t].astype(np.float32), charts,
                               config.smooth_sigma)
    weight = observed.astype(np.float32)[..., None]
    mean = (flows * weight).sum(0) / np.maximum(weight.sum(0), 1.0)
    return flows - mean[None]


def align_colors(colors: np.ndarray, observed: np.ndarray, valid: np.ndarray, charts: np.ndarray,
                 config: AlignConfig = AlignConfig(), *, progress: bool = False) -> Alignment:
    """Register the frames of a texture video to one canonical texture (module docstring).

    colors [T, R, R, 3] sRGB in [0, 1] (float16 or float32) defined on valid [R, R] bool;
    observed [T, R, R] bool the texels the photos saw (weight > 0); charts [R, R] int32
    (`chart_labels`).
    """
    T = len(colors)
    canonical = np.asarray(colors[T // 2], np.float32)
    known = observed[T // 2]
    flows = np.zeros(colors.shape[:3] + (2,), np.float32)
    pick = median_frames(T)
    for k in range(config.iterations):
        flows = frame_flows(canonical, known, colors, observed, valid, charts, config, progress,
                            f"align textures ({k + 1}/{config.iterations})")
        aligned = np.stack([apply_flow(colors[t], flows[t], valid) for t in pick])
        moved = np.stack([apply_flow(observed[t, ..., None], flows[t], valid)[..., 0] > 0.5
                          for t in pick])
        canonical, known = temporal_median(aligned, moved), moved.any(0)
    return Alignment(flows, canonical)


__all__ = ["AlignConfig", "Alignment", "align_colors", "apply_flow", "chart_labels", "dis_flow",
           "nearest_fill", "normalized_luma", "smooth_flow", "temporal_median", "warp"]
