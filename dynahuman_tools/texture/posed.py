"""The posed (clothed) body mesh of a frame: where texture embedding gets its geometry.

Sources:
- "track": `track/body.npz` (shape, pose, translation per frame), no cloth;
- "deform": `track/body.npz` + `deform/cloth.npz` (`cloth` [F, V, 3] canonical
  displacements per frame, `frames` [F], optional static `hair` [V, 3]);
- "auto": "deform" if `deform/cloth.npz` exists, else "track";
- "gt": a synthetic capture's exact `gt/body.npz` + `gt/cloth.npz` (the capture folder
  is the dataset's ingest source; `gt_path` overrides it), to measure texture quality
  independently of tracking errors.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dynahuman_tools.body import BodyModel, load_body_model
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.io import read_npz

BODY_FILE = "track/body.npz"
CLOTH_FILE = "deform/cloth.npz"
SOURCES = ("auto", "track", "deform", "gt")
POSE_BATCH = 16
_CLOTH_REDO = "re-run `dyna deform DATASET` (it rewrites deform/cloth.npz)"
_GT_FIX = "point --gt-path at the gt/ folder of a `dyna synth` capture"
_GT_REDO = ("regenerate the capture with `dyna synth` (nothing else writes its gt/), or point "
            "--gt-path at a whole gt/ folder")


@dataclass
class PosedBody:
    """One frame's posed mesh: vertices [V, 3] float32 (world), root_transform [4, 4]
    float32 (canonical → posed transform of the root joint, for root-normalized maps)."""

    body: BodyModel
    vertices: np.ndarray
    root_transform: np.ndarray


@dataclass
class BodySequence:
    """Per-frame body parameters of one source (arrays as in the files); `cloth` rows
    follow `cloth_frames`, `static` is added to every frame's displacement."""

    source: str
    path: Path
    body: BodyModel
    frames: np.ndarray
    shape: np.ndarray
    pose: np.ndarray
    transl: np.ndarray
    cloth: np.ndarray | None = None
    static: np.ndarray | None = None
    cloth_frames: np.ndarray | None = None
    cloth_path: Path | None = None
    _posed: dict = field(default_factory=dict, repr=False)

    def index(self, frame: int) -> int:
        rows = np.flatnonzero(self.frames == frame)
        if rows.size == 0:
            raise StageError(
                f"frame {frame} has no body in the '{self.source}' source "
                f"({len(self.frames)} frames, {self.frames.min()}..{self.frames.max()})",
                path=self.path, fix="re-run the stage that writes this file over all frames, "
                "or embed only the frames it has (--frames)")
        return int(rows[0])

    def posed(self, frame: int) -> PosedBody:
        """Pose the body (with cloth displacements when the source has them).

        Frames are posed `POSE_BATCH` at a time (this one and the next ones of the
        sequence), which costs about as much as posing one, and kept for later calls.
        """
        if frame not in self._posed:
            k = self.index(frame)
            batch = [int(f) for f in self.frames[k : k + POSE_BATCH]]
            self._posed = dict(zip(batch, self._pose_frames(batch)))
        return self._posed[frame]

    def _pose_frames(self, frames: list[int]) -> list[PosedBody]:
        rows = [self.index(f) for f in frames]
        displacement = None
        if self.cloth is not None:
            displacement = self.cloth[[self._cloth_row(f) for f in frames]]
            if self.static is not None:
                displacement = displacement + self.static
        with torch.no_grad():
            out = self.body(
                torch.as_tensor(self.pose[rows], dtype=torch.float32),
                torch.as_tensor(self.shape, dtype=torch.float32).reshape(1, -1),
                torch.as_tensor(self.transl[rows], dtype=torch.float32),
                None if displacement is None else torch.as_tensor(displacement, dtype=torch.float32),
            )
        vertices = out.vertices.numpy().astype(np.float32)
        roots = out.transforms[:, 0].numpy().astype(np.float32)
        return [PosedBody(self.body, vertices[i], roots[i]) for i in range(len(frames))]

    def _cloth_row(self, frame: int) -> int:
        rows = np.flatnonzero(self.cloth_frames == frame)
        if rows.size == 0:
            raise StageError(f"frame {frame} has no cloth displacements", path=self.cloth_path,
                             fix="re-run `dyna deform DATASET` over all frames")
        return int(rows[0])


def resolve_source(dataset: Dataset, source: str) -> str:
    """"auto" → "deform" when `deform/cloth.npz` exists, else "track"; others unchanged."""
    if source not in SOURCES:
        raise StageError(f"unknown body source '{source}'", fix=f"use one of {', '.join(SOURCES)}")
    if source != "auto":
        return source
    return "deform" if (dataset.root / CLOTH_FILE).is_file() else "track"


def gt_folder(dataset: Dataset, gt_path: str | Path | None = None) -> Path:
    """The synthetic capture's `gt/` folder: `gt_path`, else `<ingest source>/gt`."""
    if gt_path is not None:
        return Path(gt_path)
    source = dataset.source.get("path")
    if not source:
        raise StageError("the dataset records no source folder, so its GT cannot be found",
                         path=dataset.root / "dataset.json",
                         fix="pass --gt-path to the synthetic capture's gt/ folder")
    return Path(source) / "gt"


def load_body_sequence(dataset: Dataset, source: str = "auto", gt_path: str | Path | None = None,
                       body_model_path: str | Path | None = None) -> BodySequence:
    """Read the body parameters of `source` (see the module docstring); StageError naming
    the missing file and the command that writes it.

    `body_model_path`: the SMPL-X model file given in this run (it may be the official
    `.pkl`); without it, the one `track/body.npz` records (an `.npz` only).
    """
    source = resolve_source(dataset, source)
    if source == "gt":
        folder = gt_folder(dataset, gt_path)
        return _gt_sequence(folder / "body.npz", folder / "cloth.npz")
    from dynahuman_tools.track.io import read_track_result  # the track stage's file format

    track_path = dataset.root / BODY_FILE
    track = read_track_result(track_path)
    body = load_body_model(track.body_model, body_model_path, recorded_path=track.body_model_path,
                           recorded_in=track_path)
    seq = BodySequence("track", track_path, body, np.asarray(track.frames), track.shape,
                       track.pose, track.transl)
    if source == "deform":
        cloth_path = dataset.root / CLOTH_FILE
        arrays = _load(cloth_path, ("cloth", "frames"), "run `dyna deform DATASET` first", _CLOTH_REDO)
        seq.source, seq.cloth = "deform", arrays["cloth"]
        seq.cloth_frames, seq.cloth_path = arrays["frames"], cloth_path
        seq.static = arrays.get("hair")
    return seq


@functools.lru_cache(maxsize=4)
def _cached_sequence(root: str, source: str, gt_path: str | None, stamp: tuple) -> BodySequence:
    return load_body_sequence(Dataset.open(root), source, gt_path)


def posed_vertices(dataset: Dataset, frame: int, *, source: str = "auto",
                   gt_path: str | Path | None = None) -> PosedBody:
    """The posed, clothed body mesh of `frame`: deform if present, else track (or "gt").

    The source files are read once per process (re-read when they change on disk).
    """
    resolved = resolve_source(dataset, source)
    files = ([gt_folder(dataset, gt_path) / "body.npz", gt_folder(dataset, gt_path) / "cloth.npz"]
             if resolved == "gt" else [dataset.root / BODY_FILE, dataset.root / CLOTH_FILE])
    stamp = tuple(p.stat().st_mtime_ns if p.is_file() else None for p in files)
    seq = _cached_sequence(str(dataset.root), resolved, None if gt_path is None else str(gt_path),
                           stamp)
    return seq.posed(frame)


def _load(path: Path, required: tuple[str, ...], fix: str, redo: str) -> dict[str, np.ndarray]:
    """The arrays of `path`; StageError with `fix` when it is missing, `redo` when it is
    damaged or lacks one of `required`."""
    if not path.is_file():
        raise StageError("file not found", path=path, fix=fix)
    arrays = read_npz(path, fix=redo, error=StageError)
    missing = sorted(set(required) - set(arrays))
    if missing:
        raise StageError(f"missing arrays {missing}", path=path, fix=redo)
    return arrays


def _gt_sequence(body_path: Path, cloth_path: Path) -> BodySequence:
    arrays = _load(body_path, ("body_model", "shape", "pose", "transl", "frames"), _GT_FIX, _GT_REDO)
    cloth = _load(cloth_path, ("cloth", "frames"), _GT_FIX, _GT_REDO)
    body = load_body_model(str(arrays["body_model"]))
    if "topology_id" in arrays and str(arrays["topology_id"]) != body.topology_id:
        raise StageError(f"GT topology '{arrays['topology_id']}' differs from the body model's "
                         f"'{body.topology_id}'", path=body_path, fix=_GT_FIX)
    return BodySequence("gt", body_path, body, arrays["frames"], arrays["shape"], arrays["pose"],
                        arrays["transl"], cloth["cloth"], None, cloth["frames"], cloth_path)
