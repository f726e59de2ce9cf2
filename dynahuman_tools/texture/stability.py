"""Temporal texture stability: how far the texels move on the body between frames.

On the true body a texel stays on one point of the cloth, so consecutive frames of a
texture video differ by shading only; where the tracked body drifts over the surface the
texture slides. `texture_drift` measures the slide: the optical flow between each pair of
consecutive frames (DIS, OpenCV's "medium" preset, on the luma with its local mean and
contrast removed over `NORMALIZE_SIGMA` texels so that shading is not taken for motion),
smoothed inside each UV chart over `SMOOTH_SIGMA` texels, and its length over the texels
both frames observed, pooled over all pairs: median and 90th percentile, in texels per
frame. The estimator is fixed and independent of the alignment's (`texture.align` uses
finer flows), so the numbers compare across runs.

Measured on a 60-frame demo capture at 256² (`bench/bench_chain.py --measure`): the GT
textures read 0.025 texel median (p90 0.11), textures embedded with the exact GT body
0.057 (0.20), with the tracked body 0.33 (0.90) unaligned and 0.078 (0.33) aligned.
`DRIFT_WARN_TEXELS` sits between: above it the texture visibly slides, and the models
learn the sliding as dynamics (folds need texels that stay put to about a millimetre).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from dynahuman_tools.texture.align import dis_flow, normalized_luma, smooth_flow

NORMALIZE_SIGMA = 6.0
SMOOTH_SIGMA = 4.0
DRIFT_WARN_TEXELS = 0.15  # median texel motion per frame above which the summary warns


@dataclass(frozen=True)
class Drift:
    """median, p90: texel motion between consecutive frames (texels per frame, pooled over
    pairs and texels); pairs: frame pairs measured; worst_frame: the later frame of the
    pair with the largest median motion (None without pairs), worst_median its value."""

    median: float
    p90: float
    pairs: int
    worst_frame: int | None
    worst_median: float

    def as_dict(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}

    def warning(self, aligned: bool) -> str | None:
        """The summary's warning when the texture slides more than `DRIFT_WARN_TEXELS`
        (`aligned`: whether the video was already aligned, which changes the advice)."""
        if self.median <= DRIFT_WARN_TEXELS:
            return None
        fix = ("even after alignment: check the tracking (track/residuals.png)" if aligned else
               "re-run `dyna embed-textures --align` and check the tracking "
               "(track/residuals.png)")
        return (f"texels move {self.median:.2f} texel/frame (median; p90 {self.p90:.2f}) between "
                f"consecutive frames, above {DRIFT_WARN_TEXELS}: the texture slides over the body "
                f"(worst at frame {self.worst_frame}) and the models would learn the sliding as "
                f"dynamics; {fix}")


def pair_motion(first: np.ndarray, second: np.ndarray, observed: np.ndarray, valid: np.ndarray,
                charts: np.ndarray) -> np.ndarray:
    """[N] texel motion (texels) from frame `first` to `second` ([R, R, 3] sRGB on valid
    [R, R]) at the N texels both observed (observed [R, R] bool)."""
    flow = dis_flow(normalized_luma(first, valid, NORMALIZE_SIGMA),
                    normalized_luma(second, valid, NORMALIZE_SIGMA), fine=False)
    flow = smooth_flow(flow, observed.astype(np.float32), charts, SMOOTH_SIGMA)
    return np.linalg.norm(flow[observed], axis=-1)


def texture_drift(colors: np.ndarray, observed: np.ndarray, valid: np.ndarray, charts: np.ndarray,
                  frames: list[int] | None = None) -> Drift:
    """Texel motion between consecutive frames (module docstring).

    colors [T, R, R, 3] sRGB in [0, 1]; observed [T, R, R] bool (weight > 0); valid [R, R]
    bool; charts [R, R] int32 (`align.chart_labels`); frames: the T frame numbers (for
    `worst_frame`; default 0…T−1). Consecutive means consecutive in this list.
    """
    frames = list(range(len(colors))) if frames is None else list(frames)
    motions, worst = [], (None, 0.0)
    for t in range(len(colors) - 1):
        both = observed[t] & observed[t + 1]
        if not both.any():
            continue
        m = pair_motion(colors[t], colors[t + 1], both, valid, charts)
        motions.append(m)
        if float(np.median(m)) > worst[1]:
            worst = (frames[t + 1], float(np.median(m)))
    if not motions:
        return Drift(0.0, 0.0, 0, None, 0.0)
    pooled = np.concatenate(motions)
    return Drift(float(np.median(pooled)), float(np.percentile(pooled, 90)), len(motions), *worst)


__all__ = ["DRIFT_WARN_TEXELS", "Drift", "texture_drift"]
