"""The deformed body per frame: vertices for other stages, PLY meshes for `dyna export-mesh`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynahuman_tools.body import BodyModel
from dynahuman_tools.body.uv_maps import vertex_normals
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.deform.io import CLOTH_FILE, read_body_motion, read_cloth
from dynahuman_tools.deform.stage import load_motion_body, pose_frames
from dynahuman_tools.errors import StageError
from dynahuman_tools.track.export import split_uv_seams, write_uv_mesh

_BATCH = 20


def deformed_vertices(dataset: Dataset, frames: list[int] | None = None,
                      body_model_path: str | Path | None = None) -> tuple[BodyModel, list[int], np.ndarray]:
    """(body model, frames, [F, V, 3] posed vertices with cloth + hair) of `deform/cloth.npz`,
    posed with the body it was fitted on (track or GT, as recorded in the file)."""
    cloth = read_cloth(dataset.root / CLOTH_FILE)
    motion = read_body_motion(dataset, cloth.body_source or "track")
    body = load_motion_body(motion, body_model_path)
    if body.topology_id != cloth.topology_id:
        raise StageError(f"the cloth was fitted on topology {cloth.topology_id}, the body is "
                         f"{body.topology_id}", path=dataset.root / CLOTH_FILE,
                         fix="re-run `dyna deform DATASET` after re-tracking")
    where = {int(f): i for i, f in enumerate(cloth.frames)}
    frames = [int(f) for f in cloth.frames] if frames is None else list(frames)
    missing = [f for f in frames if f not in where]
    if missing:
        raise StageError(f"frames {missing[:8]} were not deformed", path=dataset.root / CLOTH_FILE,
                         fix="run `dyna deform` over them or choose deformed frames")
    rows = np.array([where[f] for f in frames], dtype=int)
    vertices = np.zeros((len(frames), body.num_vertices, 3), np.float32)
    for start in range(0, len(frames), _BATCH):
        part = slice(start, start + _BATCH)
        displacement = cloth.cloth[rows[part]] + cloth.hair[None]
        vertices[part] = pose_frames(body, motion, motion.rows(frames[part]), displacement).vertices.numpy()
    return body, frames, vertices


def export_deform_meshes(dataset: Dataset, out: str | Path, *, frames: list[int] | None = None,
                         body_model_path: str | Path | None = None) -> list[Path]:
    """Write `out/<frame:06d>.ply` (x y z nx ny nz s t, seams split) of the deformed body."""
    import torch

    body, frames, vertices = deformed_vertices(dataset, frames, body_model_path)
    source, uv_index, faces = split_uv_seams(body.faces.numpy(), body.face_uv.numpy())
    uv = body.uv.numpy()[uv_index]
    written = []
    for frame, verts in zip(frames, vertices):
        normals = vertex_normals(torch.as_tensor(verts)[None], body.faces)[0].numpy()
        target = Path(out) / f"{frame:06d}.ply"
        write_uv_mesh(target, verts[source], normals[source], uv, faces)
        written.append(target)
    return written
