"""Render a trained decoder (`dyna render-ggd`): frames × cameras → PNGs, mp4s and per-frame .ply.

    result = render_ggd("runs/ggd", "data/s01", "out/s01", frames=[0, 10], cameras=["cam00"])

Writes under `out/`:

    <camera>/%06d.png     the decoded Gaussians rendered into each camera (full, undistorted
                          frame, resized by `scale`), over `background`
    <camera>.mp4          those frames as H.264 (with `video`)
    ply/%06d.ply          each frame's Gaussians in the INRIA 3DGS layout (with `ply`)
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from avatardyn_models.gaussians import render, write_ply
from dynahuman_tools.errors import DynaError
from dynahuman_tools.imaging import write_rgb_png

from .data import GGDSource
from .model import CONFIG_NAME, GGDecoder, check_config
from .texel_gaussians import TexelGaussians
from .train import decode


@dataclass
class RenderGGDResult:
    out: Path
    frames: list[int]
    cameras: list[str]
    images: int = 0
    videos: list[Path] = field(default_factory=list)
    plys: list[Path] = field(default_factory=list)
    seconds_per_frame: float = 0.0


def resolve_checkpoint(run: str | Path) -> Path:
    """A checkpoint folder: `run` itself if it holds config.json, else `run/final`, else the
    checkpoint `run/latest.json` names. DynaError when none is there."""
    run = Path(run)
    if (run / CONFIG_NAME).is_file():
        return run
    if (run / "final" / CONFIG_NAME).is_file():
        return run / "final"
    latest = run / "latest.json"
    if latest.is_file():
        return run / json.loads(latest.read_text(encoding="utf-8"))["path"]
    raise DynaError("no decoder checkpoint here (no config.json, final/ or latest.json)", path=run,
                    fix="pass a run folder of `dyna train ggd` (runs/<name>) or a checkpoint folder")


def render_ggd(run: str | Path, dataset: str | Path, out: str | Path, *,
               frames: list[int] | None = None, cameras: list[str] | None = None,
               textures: str | Path | None = None, body_source: str = "auto",
               gt_path: str | Path | None = None, body_model_path: str | Path | None = None,
               scale: float = 1.0,
               background: tuple[float, float, float] = (0.0, 0.0, 0.0), video: bool = True,
               ply: bool = True, backend: str = "auto", progress=None) -> RenderGGDResult:
    """Decode and render `frames` × `cameras` of `dataset` with the decoder in `run`.

    The decoder's input follows its config ("dynamic": the frame's texture; "static": the
    identity texture + the frame's normals). `body_model_path`: the SMPL-X model file given
    in this run (default: the one tracked with, if an .npz). `progress(done, total)` is
    called per frame.
    """
    checkpoint = resolve_checkpoint(run)
    model = GGDecoder.from_pretrained(checkpoint).eval()
    source = GGDSource.open(dataset, textures=textures, body_source=body_source, gt_path=gt_path,
                            frames=frames, body_model_path=body_model_path)
    body = source.body
    check_config(model.config, {"topology_id": body.topology_id}, checkpoint / CONFIG_NAME)
    R = model.config.resolution
    if source.texture_resolution % R:
        raise DynaError(f"textures are {source.texture_resolution}², the decoder {R}²",
                        path=source.textures.folder, fix=f"embed textures at {R}² (or a multiple)")
    names = cameras or source.dataset.camera_names
    unknown = sorted(set(names) - set(source.dataset.camera_names))
    if unknown:
        raise DynaError(f"camera(s) {unknown} are not in the dataset",
                        path=source.dataset.root / "cameras.json",
                        fix=f"choose from {', '.join(source.dataset.camera_names)}")
    cams = [_render_camera(source.dataset.cameras[n], scale) for n in names]
    texels = TexelGaussians.for_body(body, R)
    out = Path(out)
    bg = torch.tensor(background, dtype=torch.float32)
    result = RenderGGDResult(out, list(source.frames), list(names))
    movies: dict[str, list[np.ndarray]] = {n: [] for n in names}
    t0 = time.perf_counter()
    with torch.no_grad():
        for k, frame in enumerate(source.frames):
            gaussians = _frame_gaussians(model, texels, source, frame)
            if ply:
                path = out / "ply" / f"{frame:06d}.ply"
                write_ply(gaussians, path)
                result.plys.append(path)
            for name, cam in zip(names, cams):
                rgb = render(gaussians, [cam], cam.width, cam.height, background=bg, backend=backend).rgb[0]
                image = (rgb.clamp(0, 1) * 255 + 0.5).to(torch.uint8).numpy()
                write_rgb_png(out / name / f"{frame:06d}.png", image)
                result.images += 1
                if video:
                    movies[name].append(image)
            if progress is not None:
                progress(k + 1, len(source.frames))
    result.seconds_per_frame = (time.perf_counter() - t0) / max(len(source.frames), 1)
    if video:
        from dynahuman_tools.ingest.video import write_video

        fps = max(1, round(source.dataset.fps))
        for name, images in movies.items():
            stack = np.stack(images)
            h, w = stack.shape[1] - stack.shape[1] % 2, stack.shape[2] - stack.shape[2] % 2
            path = out / f"{name}.mp4"
            write_video(path, np.ascontiguousarray(stack[:, :h, :w]), fps=fps)
            result.videos.append(path)
    return result


def _frame_gaussians(model: GGDecoder, texels: TexelGaussians, source: GGDSource, frame: int):
    vertices, transforms = source.posed(frame)
    x = source.decoder_input(frame, model.config.resolution, model.config.input)
    return decode(model, texels, x[None], vertices[None], transforms[None])[1][0]


def _render_camera(camera, scale: float):
    cam = camera.undistorted()
    if scale != 1.0:
        cam = cam.resized(max(1, round(cam.width * scale)), max(1, round(cam.height * scale)))
    return cam


