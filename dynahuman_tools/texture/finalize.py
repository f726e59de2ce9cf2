"""The `embed-textures` stage's last step, once every frame is embedded: align the texture
video (`texture.align`) and measure its temporal stability (`texture.stability`).

With alignment the frame units write `textures/raw/%06d.exr`, and this step writes the
aligned `textures/%06d.exr` of every embedded frame from them (all layers moved by the
frame's correction, normals renormalized). It always starts again from the raw frames, so
a resumed or extended run never aligns a frame twice. Without alignment the units write
`textures/%06d.exr` themselves and this step only measures.

The stage summary (`dataset.json`, shown by `dyna info`) gets `texture_drift` (median /
p90 texel motion per frame of the final video, `stability.Drift`), `texture_drift_raw`
(the same before alignment), `aligned`, the alignment's settings and the size of its
corrections, and a warning when the drift is above `stability.DRIFT_WARN_TEXELS`.
"""

from __future__ import annotations

import logging
from dataclasses import asdict
from pathlib import Path

import numpy as np

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.texture.align import AlignConfig, align_colors, apply_flow
from dynahuman_tools.texture.exr import read_exr, write_exr
from dynahuman_tools.texture.stability import texture_drift

log = logging.getLogger(__name__)

RAW = "raw"


def frame_file(folder: Path, frame: int, raw: bool) -> Path:
    """Where a frame unit writes: `raw/%06d.exr` when the video is aligned afterwards."""
    return (folder / RAW if raw else folder) / f"{int(frame):06d}.exr"


def read_colors(folder: Path, frames: list[int], raw: bool) -> tuple[np.ndarray, np.ndarray]:
    """colors [T, R, R, 3] float16 and observed [T, R, R] bool (weight > 0) of the frames."""
    colors, observed = [], []
    for frame in frames:
        layers = read_exr(frame_file(folder, frame, raw), ("color", "weight"))
        colors.append(layers["color"].astype(np.float16))
        observed.append(layers["weight"][..., 0] > 0)
    return np.stack(colors), np.stack(observed)


def write_aligned(folder: Path, frame: int, flow: np.ndarray, valid: np.ndarray, compression: str) -> None:
    """`textures/%06d.exr`: every layer of the raw frame looked up at p + flow(p) [R, R, 2]."""
    layers = read_exr(frame_file(folder, frame, raw=True))
    color = np.clip(apply_flow(layers["color"], flow, valid), 0.0, 1.0)
    normal = apply_flow(layers["normal"], flow, valid)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    weight = apply_flow(layers["weight"], flow, valid)
    write_exr(frame_file(folder, frame, raw=False),
              {"color": color, "normal": normal, "weight": (weight, "Y")}, compression=compression)


def finish_texture_video(stage: str, folder: Path, valid: np.ndarray, charts: np.ndarray,
                         align: bool, config: AlignConfig, compression: str, progress: bool,
                         dataset: Dataset) -> dict:
    """Align (if `align`) and measure the embedded frames (units done) of `dataset`'s
    `stage`, whose files are in `folder`; returns the stage summary's entries (module
    docstring). valid, charts: [R, R] texel mask and UV chart labels (`align.chart_labels`)."""
    frames = sorted(int(u) for u in dataset.units_done(stage))
    if not frames:
        return {"aligned": False, "texture_drift": None}
    if valid.shape[0] < config.min_resolution:  # never aligned (`EmbedConfig.aligned`)
        return {"aligned": False, "texture_drift": None,
                "texture_drift_note": f"not measured under {config.min_resolution}² texels"}
    colors, observed = read_colors(folder, frames, raw=align)
    summary: dict = {"aligned": align}
    if align:
        summary["texture_drift_raw"] = texture_drift(colors, observed, valid, charts, frames).as_dict()
        flows = align_colors(colors, observed, valid, charts, config, progress=progress).flows
        for k, frame in enumerate(frames):
            write_aligned(folder, frame, flows[k], valid, compression)
        size = np.linalg.norm(flows[observed], axis=-1)
        summary["alignment"] = {**asdict(config),
                                "correction_median_texels": round(float(np.median(size)), 4),
                                "correction_p90_texels": round(float(np.percentile(size, 90)), 4)}
        colors, observed = read_colors(folder, frames, raw=False)
    drift = texture_drift(colors, observed, valid, charts, frames)
    summary["texture_drift"] = drift.as_dict()
    warning = drift.warning(align)
    summary["warnings"] = [] if warning is None else [warning]
    if warning is not None:
        log.warning(warning)
    return summary
