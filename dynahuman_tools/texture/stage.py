"""The `embed-textures` stage: one EXR texture per frame (stage unit), then the index,
the identity texture and an optional preview.

Per frame the posed body (`posed.posed_vertices`: deform if present, else track, or the
synthetic GT) is rasterized into an evenly spread subset of the cameras and its texture
solved from the photos (`embed`). `textures/%06d.exr` holds `color` (sRGB), `normal`
(posed, root-normalized) and `weight` (per-texel sample weight, 0 where the colour was
filled), half float.

Alignment (`texture.align`, `texture.finalize`): once every frame is embedded, the frames
are registered to one canonical texture of the sequence, so texels stay put on the cloth
where the tracked body drifts; the frame units then write `textures/raw/%06d.exr` and the
last step the aligned `textures/%06d.exr`. On by default with a tracked body (it removes
most of the drift: 0.33 → 0.078 texel/frame on the demo), off with the exact GT body
(nothing to remove, and the lookup costs 2.5 dB of resampling blur) and under 64² texels.
Either way the stage summary records the texture's temporal drift (`texture.stability`).

Identity texture: there are no photos of the A-pose, so `textures/identity.exr` is the
texture of a chosen frame (`identity_frame`), by default the first embedded frame — its
colour is the subject as lit in that frame, its normal layer that frame's pose.
"""

from __future__ import annotations

import functools
import logging
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.io import atomic_path
from dynahuman_tools.run import StageReport, run_stage, stage_lock
from dynahuman_tools.texture.align import AlignConfig, chart_labels
from dynahuman_tools.texture.embed import SolveConfig, embed_body_frame
from dynahuman_tools.texture.exr import COMPRESSIONS, write_exr
from dynahuman_tools.texture.finalize import RAW, finish_texture_video, frame_file
from dynahuman_tools.texture.posed import load_body_sequence, resolve_source
from dynahuman_tools.texture.video import (
    IDENTITY,
    TextureIndex,
    write_texture_index,
    write_valid_mask,
)
from dynahuman_tools.texture.views import corner_texel_coords, select_views

log = logging.getLogger(__name__)

STAGE = "textures"


@dataclass(frozen=True)
class EmbedConfig:
    """Options of `dyna embed-textures`.

    resolution: texture size R; views: cameras used per frame (evenly spread subset);
    body_source: auto | track | deform | gt (see `texture.posed`); gt_path: the synthetic
    capture's gt/ folder for "gt" (default: the ingest source's gt/); compression: zip
    (lossless) | dwab (lossy); identity_frame: frame of the identity texture (None: the
    first embedded frame); solve: damping, CG iterations and pixel weights; align: register
    the frames to a canonical texture (None: on unless the body is the exact GT, see the
    module docstring); alignment: its settings.
    """

    resolution: int = 256
    views: int = 32
    body_source: str = "auto"
    gt_path: str | None = None
    compression: str = "zip"
    identity_frame: int | None = None
    solve: SolveConfig = field(default_factory=SolveConfig)
    align: bool | None = None
    alignment: AlignConfig = field(default_factory=AlignConfig)

    def aligned(self, source: str) -> bool:
        """Whether the frames get aligned, for the resolved body `source` (by default not
        with the GT body, nor under `alignment.min_resolution` texels)."""
        if self.align is None:
            return source != "gt" and self.resolution >= self.alignment.min_resolution
        return self.align

    def unit_params(self, source: str) -> dict:
        """What the frame files depend on (the identity choice and the alignment's settings
        do not: the aligned video is always made again from the raw frames)."""
        params = asdict(self)
        params.pop("identity_frame")
        params.pop("alignment")
        params["body_source"] = source
        params["align"] = self.aligned(source)
        return params


@dataclass(frozen=True)
class EmbedResult:
    report: StageReport
    folder: Path
    frames: list[int]
    identity: Path | None
    preview: list[Path]


@dataclass
class EmbedFrame:
    """Stage unit: embed one frame → `textures/%06d.exr`."""

    dataset: Dataset
    config: EmbedConfig
    source: str
    cameras: list[str]
    body_model_path: str | None = None
    _state: dict = field(default_factory=dict, repr=False)

    def __call__(self, unit: str) -> dict:
        frame = int(unit)
        seq, tmap, corner_xy = self._prepare()
        posed = seq.posed(frame)
        cams = [self.dataset.cameras[c] for c in self.cameras]
        images = [self.dataset.read_image(c, frame) for c in self.cameras]
        masks = [self._mask(c, frame) for c in self.cameras]
        out = embed_body_frame(posed, tmap, corner_xy, cams, images, masks, self.config.solve,
                               frame=frame)
        write_exr(frame_file(self.dataset.stage_dir(STAGE), frame, self.config.aligned(self.source)),
                  {"color": out.color, "normal": out.normal, "weight": (out.weight[..., None], "Y")},
                  compression=self.config.compression)
        observed = out.weight[tmap.valid] > 0
        return {"views": out.views_used, "samples": out.samples,
                "observed": round(float(observed.mean()), 4)}

    def _prepare(self):
        if not self._state:
            seq = load_body_sequence(self.dataset, self.source, self.config.gt_path,
                                     self.body_model_path)
            R = self.config.resolution
            self._state.update(
                seq=seq, tmap=TexelMap.for_body(seq.body, R),
                corner_xy=corner_texel_coords(seq.body.uv.numpy(), seq.body.face_uv.numpy(), R))
        return self._state["seq"], self._state["tmap"], self._state["corner_xy"]

    def _mask(self, camera: str, frame: int) -> np.ndarray | None:
        return self.dataset.read_mask(camera, frame) if self.dataset.mask_path(camera, frame).is_file() else None

    def __getstate__(self):
        return {"dataset": self.dataset, "config": self.config, "source": self.source,
                "cameras": self.cameras, "body_model_path": self.body_model_path, "_state": {}}


def run_embed_textures(
    dataset: Dataset,
    config: EmbedConfig = EmbedConfig(),
    *,
    frames: list[int] | None = None,
    body_model_path: str | Path | None = None,
    workers: int = 1,
    executor=None,
    preview: bool = False,
    progress: bool = True,
    force: bool = False,
    wait: bool = False,
) -> EmbedResult:
    """Embed the texture video of `dataset` (see the module docstring).

    `body_model_path`: the SMPL-X model file given in this run (default: the one tracked
    with, if an .npz); `force`: embed frames already done again; `wait`: for another
    process running this stage, instead of failing.
    """
    _check_config(dataset, config)
    source = resolve_source(dataset, config.body_source)
    model_path = None if body_model_path is None else str(body_model_path)
    seq = load_body_sequence(dataset, source, config.gt_path, model_path)  # fails early naming the file
    frames = list(dataset.frames if frames is None else frames)
    names = dataset.camera_names
    cameras = [names[k] for k in select_views([dataset.cameras[n] for n in names], config.views)]
    folder = dataset.stage_dir(STAGE)
    tmap = TexelMap.for_body(seq.body, config.resolution)
    unit = EmbedFrame(dataset, config, source, cameras, model_path)
    params = {**config.unit_params(source), "cameras": cameras}
    aligned = config.aligned(source)
    finalize = functools.partial(finish_texture_video, STAGE, folder, tmap.valid,
                                 chart_labels(seq.body.face_uv.numpy(), tmap.tri_id), aligned,
                                 config.alignment, config.compression, progress)
    with stage_lock(dataset, STAGE, wait=wait):
        write_valid_mask(folder, tmap.valid)
        if aligned:
            (folder / RAW).mkdir(exist_ok=True)
        else:
            shutil.rmtree(folder / RAW, ignore_errors=True)  # an earlier aligned run's inputs
        report = run_stage(dataset, STAGE, [f"{f:06d}" for f in frames], unit, params=params,
                           executor=executor, workers=workers, progress=progress,
                           description=f"embed-textures ({source})",
                           output_dirs=[folder, folder / RAW], finalize=finalize,
                           outputs=functools.partial(unit_outputs, str(dataset.root), aligned),
                           force=force)
        done = sorted(int(u) for u in dataset.units_done(STAGE)
                      if (folder / f"{u}.exr").is_file())
        identity = _write_identity(folder, done, config.identity_frame)
        index = TextureIndex(
            resolution=config.resolution, body_model=seq.body.name, topology_id=seq.body.topology_id,
            frames=done, compression=config.compression, identity=None if identity is None else IDENTITY,
            identity_note=_identity_note(identity, done, config.identity_frame),
            valid_texels=int(tmap.valid.sum()))
        write_texture_index(folder, index)
        previews = []
        if preview and done:
            from dynahuman_tools.texture.preview import write_previews

            previews = write_previews(folder, done, dataset.fps)
    return EmbedResult(report, folder, done, None if identity is None else folder / IDENTITY,
                       previews)


def unit_outputs(root: str, aligned: bool, unit: str) -> list[Path]:
    """The file `EmbedFrame` writes for frame `unit` (under raw/ when `aligned`)."""
    return [frame_file(Path(root) / STAGE, int(unit), aligned)]


def _check_config(dataset: Dataset, config: EmbedConfig) -> None:
    if config.resolution < 8 or config.resolution > 4096:
        raise StageError(f"--resolution {config.resolution} is outside 8..4096",
                         fix="use e.g. --resolution 256")
    if config.views < 1:
        raise StageError(f"--views {config.views} must be at least 1", fix="use e.g. --views 32")
    if config.compression not in COMPRESSIONS:
        raise StageError(f"--compression '{config.compression}' is not one of {sorted(COMPRESSIONS)}",
                         fix="use --compression zip (lossless) or dwab (lossy)")
    a = config.alignment
    if a.iterations < 1 or a.smooth_sigma <= 0 or a.normalize_sigma <= 0:
        raise StageError(f"alignment settings {a} need iterations ≥ 1 and σ > 0",
                         fix="use e.g. --align-sigma 2 (texels)")
    if config.align and config.resolution < a.min_resolution:
        raise StageError(f"--align needs textures of at least {a.min_resolution}² texels "
                         f"(--resolution {config.resolution}): smaller charts hold too few texels "
                         "for a flow", fix=f"use --resolution {a.min_resolution} or more, or --no-align")
    if config.identity_frame is not None and config.identity_frame not in dataset.frames:
        raise StageError(f"--identity-frame {config.identity_frame} is not a frame of the dataset",
                         path=dataset.root / "dataset.json", fix="choose one of its frames")


def _write_identity(folder: Path, done: list[int], identity_frame: int | None) -> Path | None:
    """Copy the identity frame's EXR to `identity.exr` (atomically); None (and no stale
    file left) if that frame was not embedded."""
    frame = identity_frame if identity_frame is not None else (done[0] if done else None)
    if frame is None or frame not in done:
        if frame is not None:
            log.warning("identity frame %d was not embedded; identity.exr not written", frame)
        (folder / IDENTITY).unlink(missing_ok=True)
        return None
    with atomic_path(folder / IDENTITY) as tmp:
        shutil.copyfile(folder / f"{frame:06d}.exr", tmp)
    return folder / IDENTITY


def _identity_note(identity: Path | None, done: list[int], identity_frame: int | None) -> str:
    if identity is None:
        return "no identity texture (its frame was not embedded)"
    frame = done[0] if identity_frame is None else identity_frame
    how = "the first embedded frame" if identity_frame is None else "chosen with --identity-frame"
    return f"texture of frame {frame} ({how}); the A-pose has no photos"


