"""Files of the deform stage: the body it deforms, chunk results and `deform/cloth.npz`.

`deform/cloth.npz` (float32 arrays, strings as unicode arrays, no pickles):

    frames [F] int64      cloth [F, V, 3] canonical cloth displacement per frame (m)
    hair [V, 3]           static hair displacement (m); the full displacement of frame f is
                          `cloth[f] + hair`, passed to `BodyModel.forward(..., displacement=)`
    topology_id []        body_model [] "anny" | "smplx"     body_model_path [] ("" for Anny)
    body_source [] "track" | "gt"     body_file [] the body parameters it deforms
    error_before [F], error_after [F]  median |point-to-plane| cloud → body (m), NaN without a cloud
    supported [F]         fraction of the free vertices the cloud supports
    frames_without_points [F] uint8   those frames follow their temporal neighbours

`deform/chunks/<first>-<last>.npz`: the same per-frame arrays for one chunk (no hair).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.io import read_npz, write_npz
from dynahuman_tools.track.io import BODY_FILE, read_track_result

CLOTH_FILE = "deform/cloth.npz"
BODY_SOURCES = ("track", "gt")
# The stage rewrites cloth.npz from its chunks on every run; a deleted chunk is recomputed
# (a damaged one that kept its size would pass the stage's check and be kept).
_CLOTH_REDO = "re-run `dyna deform DATASET` (it rewrites deform/cloth.npz)"
_CHUNK_REDO = "delete this file and re-run `dyna deform DATASET` (the chunk is recomputed)"
_GT_BODY_REDO = ("regenerate the capture with `dyna synth` (nothing else writes its gt/), "
                 "or deform the tracked body: --body-source track")
_GT_BODY_KEYS = {"body_model", "topology_id", "shape", "frames", "pose", "transl"}


@dataclass
class BodyMotion:
    """The posed body a deformation refers to: shape [S], frames [F], pose [F, J, 3],
    transl [F, 3], plus which model and where it came from."""

    body_model: str
    body_model_path: str
    topology_id: str
    shape: np.ndarray
    frames: np.ndarray
    pose: np.ndarray
    transl: np.ndarray
    source: str
    path: Path

    def rows(self, frames: list[int]) -> np.ndarray:
        """Row of each frame; StageError naming the file if one is missing."""
        where = {int(f): i for i, f in enumerate(self.frames)}
        missing = [f for f in frames if f not in where]
        if missing:
            raise StageError(f"frames {missing[:8]} have no body ({len(self.frames)} frames, "
                             f"{int(self.frames[0])}..{int(self.frames[-1])})", path=self.path,
                             fix=_BODY_FIX[self.source])
        return np.array([where[f] for f in frames], dtype=int)

    def digest(self) -> str:
        """sha256[:16] of shape, frames, pose and transl (the stage re-runs when it changes)."""
        h = hashlib.sha256()
        for a in (self.shape, self.frames, self.pose, self.transl):
            h.update(np.ascontiguousarray(a, np.float32).tobytes())
        h.update(f"{self.body_model}:{self.body_model_path}".encode())
        return h.hexdigest()[:16]


_BODY_FIX = {
    "track": "run `dyna track DATASET` first (or `dyna deform --body-source gt` on a `dyna synth` capture)",
    "gt": "use a dataset ingested from a `dyna synth` capture (its gt/body.npz), or --body-source track",
}


def read_body_motion(dataset: Dataset, source: str = "track") -> BodyMotion:
    """The body to deform: `track/body.npz`, or with `source="gt"` the ground truth of the
    `dyna synth` capture the dataset was ingested from (`<source path>/gt/body.npz`)."""
    if source not in BODY_SOURCES:
        raise StageError(f"unknown body source {source!r}", fix=f"use one of {', '.join(BODY_SOURCES)}")
    if source == "track":
        path = dataset.root / BODY_FILE
        result = read_track_result(path)
        return BodyMotion(result.body_model, result.body_model_path, result.topology_id,
                          result.shape, result.frames.astype(np.int64), result.pose, result.transl,
                          source, path)
    capture = dataset.source.get("path")
    path = Path(capture) / "gt" / "body.npz" if capture else dataset.root / "dataset.json"
    if not capture or not path.is_file():
        raise StageError("no ground-truth body for this dataset", path=path, fix=_BODY_FIX["gt"])
    arrays = read_npz(path, fix=_GT_BODY_REDO, error=StageError)
    if _GT_BODY_KEYS - set(arrays):
        raise StageError(f"missing arrays {sorted(_GT_BODY_KEYS - set(arrays))}", path=path,
                         fix=_GT_BODY_REDO)
    return BodyMotion(str(arrays["body_model"]), "", str(arrays["topology_id"]), arrays["shape"],
                      arrays["frames"].astype(np.int64), arrays["pose"], arrays["transl"], source, path)


def chunk_name(frames: list[int]) -> str:
    return f"{frames[0]:06d}-{frames[-1]:06d}"


def chunk_path(dataset: Dataset, unit: str) -> Path:
    return dataset.stage_dir("deform") / "chunks" / f"{unit}.npz"


def write_chunk(path: Path, frames: np.ndarray, cloth: np.ndarray, error_before: np.ndarray,
                error_after: np.ndarray, supported: np.ndarray, without_points: np.ndarray) -> None:
    write_npz(path, frames=frames.astype(np.int64), cloth=cloth.astype(np.float32),
              error_before=error_before.astype(np.float32), error_after=error_after.astype(np.float32),
              supported=supported.astype(np.float32), frames_without_points=without_points.astype(np.uint8))


def read_chunk(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise StageError("deform chunk missing although recorded as done", path=path,
                         fix="run `dyna deform` again (the missing chunk is recomputed)")
    return read_npz(path, fix=_CHUNK_REDO, error=StageError)


@dataclass
class ClothResult:
    """The content of `deform/cloth.npz` (module docstring); `flags` holds frames_without_points."""

    frames: np.ndarray
    cloth: np.ndarray
    hair: np.ndarray
    topology_id: str
    body_model: str
    body_model_path: str
    body_source: str
    body_file: str
    error_before: np.ndarray
    error_after: np.ndarray
    supported: np.ndarray
    frames_without_points: np.ndarray

    def displacement(self, frame: int) -> np.ndarray:
        """[V, 3] full canonical displacement (cloth + hair) of `frame`."""
        rows = np.flatnonzero(self.frames == frame)
        if rows.size == 0:
            raise StageError(f"frame {frame} was not deformed", fix="run `dyna deform` over it")
        return self.cloth[rows[0]] + self.hair


def write_cloth(path: Path, result: ClothResult) -> None:
    write_npz(path, frames=result.frames.astype(np.int64), cloth=result.cloth.astype(np.float32),
              hair=result.hair.astype(np.float32), topology_id=np.array(result.topology_id),
              body_model=np.array(result.body_model), body_model_path=np.array(result.body_model_path),
              body_source=np.array(result.body_source), body_file=np.array(result.body_file),
              error_before=result.error_before.astype(np.float32),
              error_after=result.error_after.astype(np.float32),
              supported=result.supported.astype(np.float32),
              frames_without_points=result.frames_without_points.astype(np.uint8))


def read_cloth(path: str | Path) -> ClothResult:
    """Read `deform/cloth.npz`; StageError naming the file if missing, incomplete or damaged."""
    path = Path(path)
    if not path.is_file():
        raise StageError("no deformation result", path=path, fix="run `dyna deform DATASET` first")
    a = read_npz(path, fix=_CLOTH_REDO, error=StageError)
    missing = {"frames", "cloth", "hair", "topology_id"} - set(a)
    if missing:
        raise StageError(f"missing arrays {sorted(missing)}", path=path, fix=_CLOTH_REDO)
    text = {k: str(a.get(k, "")) for k in ("topology_id", "body_model", "body_model_path",
                                           "body_source", "body_file")}
    nan = np.full(len(a["frames"]), np.nan, np.float32)
    return ClothResult(a["frames"], a["cloth"], a["hair"], text["topology_id"], text["body_model"],
                       text["body_model_path"], text["body_source"], text["body_file"],
                       a.get("error_before", nan), a.get("error_after", nan), a.get("supported", nan),
                       a.get("frames_without_points", np.zeros(len(a["frames"]), np.uint8)).astype(bool))
