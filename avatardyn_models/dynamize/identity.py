"""Identity fitting: a static avatar → body shape, static cloth/hair displacement, identity texture.

The paper's recipe: render the static avatar from a virtual dome, then fit it with the same
stages as a capture. Here that is literally `dyna run` (ingest → reconstruct → markers →
track → deform → embed-textures) on

- a multi-view capture of the person standing still (used as it is), or
- the virtual-dome renders of a 3DGS `.ply` / textured mesh (`avatar.render_avatar_capture`),

so the identity comes from exactly the code that produced the training data. From the
processed dataset:

- shape β: `track/body.npz` (one shape per sequence);
- displacement [V,3], canonical: the mean over frames of the per-frame cloth displacement
  plus the static hair displacement (`deform/cloth.npz`) — a still capture's cloth barely
  moves, so the mean is its rest drape;
- identity texture [6,R,R]: `textures/identity.exr` (colour + root-normalized normals);
- the tracked pose of the identity frame (for the static avatar's LBS baseline).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DynaError
from dynahuman_tools.texture.posed import load_body_sequence
from dynahuman_tools.texture.video import INDEX, TextureVideo

DATASET_FILE = "dataset.json"


@dataclass
class Identity:
    """What dynamize needs of the avatar (module docstring).

    body: the BodyModel; shape [S]; displacement [V,3] canonical; texture [6,R,R] colour +
    normals; valid [R,R] bool; pose [J,3] and transl [3] of the identity frame; dataset:
    the processed identity dataset.
    """

    body: object
    shape: Tensor
    displacement: Tensor
    texture: Tensor
    valid: Tensor
    pose: Tensor
    transl: Tensor
    dataset: Path

    @property
    def resolution(self) -> int:
        return int(self.texture.shape[-1])


def load_identity(dataset: str | Path, body_model_path: str | Path | None = None) -> Identity:
    """Read the identity of a processed (tracked, deformed, embedded) dataset.

    `body_model_path`: the SMPL-X model file given in this run (default: the one tracked
    with, if an .npz)."""
    ds = Dataset.open(dataset)
    folder = ds.root / "textures"
    if not (folder / INDEX).is_file():
        raise DynaError("the identity dataset has no texture video", path=folder / INDEX,
                        fix=f"run `dyna run {ds.root}` to finish its identity fitting")
    seq = load_body_sequence(ds, "auto", body_model_path=body_model_path)
    video = TextureVideo(folder, seq.body, layers=("color", "normal"))
    frame = _identity_frame(video, seq)
    row = seq.index(frame)
    return Identity(
        body=seq.body,
        shape=torch.as_tensor(seq.shape, dtype=torch.float32).reshape(-1),
        displacement=_rest_displacement(seq),
        texture=video.identity(),
        valid=video.valid(),
        pose=torch.as_tensor(seq.pose[row], dtype=torch.float32),
        transl=torch.as_tensor(seq.transl[row], dtype=torch.float32),
        dataset=ds.root,
    )


def _identity_frame(video: TextureVideo, seq) -> int:
    """The frame the identity texture was taken from (its index note), else the first."""
    found = re.search(r"frame (\d+)", video.index.identity_note or "")
    if found and int(found.group(1)) in video.frames:
        return int(found.group(1))
    return int(seq.frames[0])


def _rest_displacement(seq) -> Tensor:
    """[V,3] mean cloth displacement over frames + static hair (zeros without deform)."""
    V = seq.body.num_vertices
    disp = np.zeros((V, 3), np.float32)
    if seq.cloth is not None:
        disp += seq.cloth.mean(0).astype(np.float32)
    if seq.static is not None:
        disp += seq.static.astype(np.float32)
    return torch.from_numpy(disp)


def fit_identity(avatar: str | Path, work: str | Path, *, options=None, console=None,
                 render_capture=None) -> Identity:
    """Fit the identity of `avatar` (capture, dataset, 3DGS .ply or mesh) under `work/`.

    A finished dataset is read as it is; a capture is processed into `work/identity`;
    an avatar file is first rendered into `work/identity_capture` (render_capture(avatar,
    out) → capture folder, default `avatar.render_avatar_capture`). `options`: the
    `PipelineOptions` of `dyna run`. Re-running reuses every finished stage.
    """
    from dynahuman_tools.run.pipeline import PipelineOptions, run_pipeline

    avatar, work = Path(avatar), Path(work)
    options = options or PipelineOptions()
    if (avatar / DATASET_FILE).is_file() and (avatar / "textures" / INDEX).is_file():
        return load_identity(avatar, options.body_model_path)
    if avatar.is_dir():
        capture = avatar
    else:
        capture = work / "identity_capture"
        if render_capture is None:
            from .avatar import render_avatar_capture as render_capture
        if not (capture / "avatar.json").is_file():
            render_capture(avatar, capture)
    dataset = avatar if (avatar / DATASET_FILE).is_file() else work / "identity"
    report = run_pipeline(capture, dataset, options, console=console)
    if not report.ok:
        stage, failures = next(iter(report.failed.items()))
        unit, why = next(iter(failures.items()))
        raise DynaError(f"identity fitting failed in stage {stage} ({len(failures)} unit(s); "
                        f"{unit}: {why})", path=dataset,
                        fix="check the avatar renders in the capture folder; fix and re-run")
    return load_identity(dataset, options.body_model_path)
