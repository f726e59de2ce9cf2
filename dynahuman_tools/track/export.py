"""`dyna export-mesh --stage track`: the tracked body per frame as a PLY mesh with UVs.

PLY carries one UV per vertex (`s`, `t`, what Blender's importer reads), so vertices on a
UV seam are split: one output vertex per distinct (vertex, UV) corner pair.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from dynahuman_tools.body import load_body_model
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.io import atomic_path
from dynahuman_tools.track.evaluate import posed_bodies
from dynahuman_tools.track.io import BODY_FILE, read_track_result
from dynahuman_tools.track.kinematics import vertex_normals


def split_uv_seams(faces: np.ndarray, face_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[F, 3] faces, [F, 3] UV indices → (source vertex [N], UV index [N], new faces [F, 3])."""
    pairs = np.stack([faces.ravel(), face_uv.ravel()], 1)
    unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
    return unique[:, 0], unique[:, 1], inverse.reshape(faces.shape)


def write_uv_mesh(path: Path, vertices: np.ndarray, normals: np.ndarray, uv: np.ndarray,
                  faces: np.ndarray) -> None:
    """Binary PLY: x y z nx ny nz s t per vertex (float32), vertex_indices per face."""
    fields = [(n, "f4") for n in ("x", "y", "z", "nx", "ny", "nz", "s", "t")]
    vertex = np.empty(len(vertices), dtype=fields)
    for i, n in enumerate("xyz"):
        vertex[n] = vertices[:, i]
        vertex["n" + n] = normals[:, i]
    vertex["s"], vertex["t"] = uv[:, 0], uv[:, 1]
    face = np.empty(len(faces), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = faces
    with atomic_path(path) as tmp:
        PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(face, "face")],
                byte_order="<").write(str(tmp))


def export_meshes(dataset: Dataset, out: str | Path, *, stage: str = "track",
                  frames: list[int] | None = None, body_model_path: str | Path | None = None) -> list[Path]:
    """Write `out/<frame:06d>.ply` for `frames` (default: all tracked) of `stage`'s result.

    SMPL-X results need the model file: `body_model_path` (given by the user), else the
    `.npz` one recorded in `track/body.npz` (a recorded `.pkl` is refused: it could run code).
    """
    if stage == "deform":
        from dynahuman_tools.deform import export_deform_meshes

        return export_deform_meshes(dataset, out, frames=frames, body_model_path=body_model_path)
    if stage != "track":
        raise StageError(f"unknown stage {stage!r} for mesh export", fix="use --stage track or deform")
    result = read_track_result(dataset.root / BODY_FILE)
    body = load_body_model(result.body_model, body_model_path or None,
                           recorded_path=result.body_model_path, recorded_in=dataset.root / BODY_FILE)
    if body.topology_id != result.topology_id:
        raise StageError(
            f"the body model's topology {body.topology_id} differs from the tracked one "
            f"{result.topology_id}", path=dataset.root / BODY_FILE,
            fix="pass the --body-model-path used for tracking",
        )
    rows = np.arange(len(result.frames)) if frames is None else np.array([result.frame_index(f) for f in frames])
    source, uv_index, faces = split_uv_seams(body.faces.numpy(), body.face_uv.numpy())
    uv = body.uv.numpy()[uv_index]
    out = Path(out)
    written = []
    for batch_rows, output in posed_bodies(body, result.shape, result.pose[rows], result.transl[rows]):
        for offset, row in enumerate(rows[batch_rows]):
            vertices = output.vertices[offset]
            normals = vertex_normals(vertices, body.faces).numpy()
            target = out / f"{int(result.frames[row]):06d}.ply"
            write_uv_mesh(target, vertices.numpy()[source], normals[source], uv, faces)
            written.append(target)
    return written
