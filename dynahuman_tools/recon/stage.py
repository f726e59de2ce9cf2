"""`dyna reconstruct`: one unit per frame, `recon/%06d.ply` (+ `recon/mesh/%06d.ply`)."""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import numpy as np

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.io import atomic_path
from dynahuman_tools.recon.frame import ReconConfig, reconstruct_frame
from dynahuman_tools.recon.ply import write_point_cloud
from dynahuman_tools.run import StageReport, run_stage

STAGE = "recon"
log = logging.getLogger(__name__)


def cloud_path(dataset: Dataset, frame: int) -> Path:
    return dataset.stage_dir(STAGE) / f"{frame:06d}.ply"


def mesh_path(dataset: Dataset, frame: int) -> Path:
    return dataset.stage_dir(STAGE) / "mesh" / f"{frame:06d}.ply"


def poisson_mesh(points: np.ndarray, normals: np.ndarray, depth: int = 8):
    """Screened Poisson surface of oriented points (pymeshlab, single thread), largest part kept."""
    import pymeshlab
    import trimesh

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points.astype(np.float64), v_normals_matrix=normals.astype(np.float64)))
    ms.generate_surface_reconstruction_screened_poisson(depth=depth, threads=1)
    ms.meshing_remove_connected_component_by_diameter()
    m = ms.current_mesh()
    return trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=True)


def unit_outputs(root: str, poisson_mesh: bool, unit: str) -> list[Path]:
    """The files `reconstruct_unit` writes for frame `unit`."""
    folder = Path(root) / STAGE
    return [folder / f"{unit}.ply"] + ([folder / "mesh" / f"{unit}.ply"] if poisson_mesh else [])


def reconstruct_unit(root: str, config: dict, unit: str) -> dict:
    """Reconstruct frame `unit` of the dataset at `root` and write its files atomically."""
    dataset = Dataset.open(root)
    frame = int(unit)
    cfg = ReconConfig(**config)
    names = dataset.camera_names
    cameras = [dataset.cameras[n] for n in names]
    images = [dataset.read_image(n, frame) for n in names]
    masks = [dataset.read_mask(n, frame) for n in names]
    cloud, hull, info = reconstruct_frame(cameras, images, masks, cfg)
    write_point_cloud(cloud_path(dataset, frame), cloud)
    if cfg.poisson_mesh:
        mesh = poisson_mesh(cloud.points, cloud.normals)
        with atomic_path(mesh_path(dataset, frame)) as tmp:
            mesh.export(tmp, file_type="ply")
    return info


def mask_agreement_summary(dataset: Dataset, margin: float = 0.1) -> dict:
    """Per-camera median mask/hull IoU over the frames, and warnings for outlier cameras.

    A camera whose masks agree with the hull clearly less than the others' typical value
    has offset masks or a bad calibration; it is named so the user can check it.
    """
    infos = (dataset.stage(STAGE) or {}).get("unit_info", {})
    per_camera: dict[str, list[float]] = {}
    for info in infos.values():
        for cam, iou in info.get("mask_iou", {}).items():
            per_camera.setdefault(cam, []).append(iou)
    medians = {cam: float(np.median(v)) for cam, v in per_camera.items()}
    if not medians:
        return {}
    typical = float(np.median(list(medians.values())))
    warnings = [
        f"camera '{cam}': its masks overlap the hull only {iou:.0%} (typical {typical:.0%}); "
        "check its masks and calibration, or pass --max-misses 1"
        for cam, iou in sorted(medians.items())
        if iou < typical - margin
    ]
    for w in warnings:
        log.warning(w)
    return {"mask_iou_median": medians, "warnings": warnings}


def reconstruct(
    dataset: Dataset,
    config: ReconConfig = ReconConfig(),
    *,
    frames: list[int] | None = None,
    workers: int = 1,
    executor=None,
    progress: bool = True,
    force: bool = False,
    wait: bool = False,
) -> StageReport:
    """Run the reconstruct stage over `frames` (default: all), skipping finished frames
    whose files are whole (`force`: recompute them too; `wait`: for another process
    running this stage, instead of failing)."""
    if not dataset.camera_names:
        raise StageError("dataset has no cameras", path=dataset.root, fix="re-run `dyna ingest`")
    frames = dataset.frames if frames is None else frames
    fn = functools.partial(reconstruct_unit, str(dataset.root), config.to_dict())
    return run_stage(
        dataset,
        STAGE,
        [f"{f:06d}" for f in frames],
        fn,
        params=config.to_dict(),
        executor=executor,
        workers=workers,
        description="reconstruct",
        progress=progress,
        finalize=mask_agreement_summary,
        outputs=functools.partial(unit_outputs, str(dataset.root), config.poisson_mesh),
        force=force,
        wait=wait,
    )
