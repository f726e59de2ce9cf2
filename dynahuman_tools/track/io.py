"""Files of the track stage: its inputs (markers, point clouds) and `track/body.npz`.

`track/body.npz` (float32 arrays, strings as unicode arrays, no pickles):

    body_model [] "anny" | "smplx"     body_config [] "anny" | "smplx:<sha256[:16] of the file>"
    body_model_path [] the SMPL-X file ("" for Anny)     topology_id []     layout []
    shape [S]     frames [F] int64     pose [F, J, 3] axis-angle (joint 0 global)     transl [F, 3]
    residual_markers_step{1,2,3} [F] mean marker error (m) over observed markers
    residual_points_step{2,3} [F] median |point-to-plane| distance scan → body (m), NaN without a cloud
    markers_interpolated [F, K] uint8     frames_markers_interpolated [F] uint8
    frames_without_points [F] uint8
    frames_step3_resolved [F] uint8  re-solved with less smoothing to keep step 2's fit (guard.py)
    frames_step3_fallback [F] uint8  given step 2's pose instead (neighbours blended)
    frames_flagged [F] uint8  final marker or point residual far above the other frames'
        (evaluate.flagged_frames); `dyna track --overlay --overlay-frames flagged` draws them
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.io import read_npz, write_npz
from dynahuman_tools.recon.ply import read_point_cloud
from dynahuman_tools.track.config import TrackConfig

MARKERS_FILE = "markers/markers3d.npz"
BODY_FILE = "track/body.npz"
_MARKERS_FIX = "run `dyna markers DATASET` first (see `dyna markers --help`)"
# Both stages rewrite these files on every run (from their finished units), so a re-run
# repairs a damaged one.
_MARKERS_REDO = "re-run `dyna markers DATASET` (it rewrites markers/markers3d.npz)"
_TRACK_REDO = "re-run `dyna track DATASET` (it rewrites track/body.npz)"


@dataclass
class MarkerTrack:
    """Markers of the tracked frames after cleaning.

    frames [F] int; positions [F, K, 3]; confidence [F, K] (interpolated markers get
    `config.interpolated_confidence`, markers never seen get 0); interpolated [F, K] bool.
    """

    frames: np.ndarray
    positions: np.ndarray
    confidence: np.ndarray
    interpolated: np.ndarray

    @property
    def frames_interpolated(self) -> np.ndarray:
        """[F] bool: frames with at least one interpolated marker."""
        return self.interpolated.any(1)

    def take(self, rows: np.ndarray) -> MarkerTrack:
        return MarkerTrack(self.frames[rows], self.positions[rows], self.confidence[rows], self.interpolated[rows])


def read_markers(path: Path, frames: list[int], names: list[str], config: TrackConfig) -> MarkerTrack:
    """Read `markers3d.npz`, reorder to `names`, and fill missing or weak markers over time.

    A marker is missing where its confidence is below `config.min_confidence` or not
    finite, or its frame has fewer than `config.min_markers` valid markers, or the frame
    is not in the file. Missing values are linearly interpolated over frame numbers
    (constant beyond the ends) and flagged.
    """
    if not path.is_file():
        raise StageError("markers file not found", path=path, fix=_MARKERS_FIX)
    z = read_npz(path, fix=_MARKERS_REDO, error=StageError)
    missing = {"frames", "markers", "names"} - set(z)
    if missing:
        raise StageError(f"missing arrays {sorted(missing)} (has {sorted(z)})", path=path, fix=_MARKERS_FIX)
    file_frames = z["frames"].astype(np.int64)
    data = z["markers"].astype(np.float64)
    file_names = [str(n) for n in z["names"]]
    if data.ndim != 3 or data.shape[2] != 4 or data.shape[:2] != (len(file_frames), len(file_names)):
        raise StageError(
            f"markers has shape {data.shape}, expected [frames={len(file_frames)}, "
            f"names={len(file_names)}, 4] (x, y, z, confidence)", path=path, fix=_MARKERS_FIX,
        )
    known = [n for n in names if n in file_names]
    if len(known) < 4:
        raise StageError(
            f"the file's marker names {file_names[:6]}... share only {len(known)} names with the "
            f"body model's layout {config.layout!r}", path=path,
            fix=f"write the markers in the {config.layout!r} layout (`dyna markers`)",
        )
    row_of = {int(f): i for i, f in enumerate(file_frames)}
    positions = np.zeros((len(frames), len(names), 3))
    confidence = np.zeros((len(frames), len(names)))
    for i, frame in enumerate(frames):
        if frame in row_of:
            for k, name in enumerate(names):
                if name in file_names:
                    value = data[row_of[frame], file_names.index(name)]
                    positions[i, k], confidence[i, k] = value[:3], value[3]
    return fill_missing_markers(np.asarray(frames), positions, confidence, config, path)


def fill_missing_markers(frames: np.ndarray, positions: np.ndarray, confidence: np.ndarray,
                         config: TrackConfig, path: Path | None = None) -> MarkerTrack:
    """[F] frames, [F, K, 3] positions, [F, K] confidence → a `MarkerTrack` with gaps filled."""
    valid = np.isfinite(positions).all(-1) & np.isfinite(confidence) & (confidence >= config.min_confidence)
    valid &= (valid.sum(1) >= config.min_markers)[:, None]
    if not valid.any(1).any():
        raise StageError(
            f"no frame has {config.min_markers} markers with confidence ≥ {config.min_confidence}",
            path=path, fix="check the markers stage output (`dyna markers`), or lower --min-confidence",
        )
    out_pos = np.where(valid[..., None], positions, 0.0)
    out_conf = np.where(valid, np.clip(confidence, 0.0, 1.0), 0.0)
    for k in range(positions.shape[1]):
        seen = valid[:, k]
        if seen.all() or not seen.any():
            continue
        for axis in range(3):
            out_pos[~seen, k, axis] = np.interp(frames[~seen], frames[seen], positions[seen, k, axis])
        out_conf[~seen, k] = config.interpolated_confidence
    interpolated = ~valid & valid.any(0)[None]
    return MarkerTrack(frames.astype(np.int64), out_pos.astype(np.float32),
                       out_conf.astype(np.float32), interpolated)


@dataclass
class Scan:
    """One frame's point cloud, subsampled: points [P, 3], normals [P, 3] (unit)."""

    points: np.ndarray
    normals: np.ndarray


def read_scan(dataset: Dataset, frame: int, count: int, seed: int) -> Scan | None:
    """`recon/<frame>.ply` subsampled to `count` points, or None when the frame has none."""
    path = dataset.stage_dir("recon") / f"{frame:06d}.ply"
    if not path.is_file():
        return None
    cloud = read_point_cloud(path)
    if len(cloud.points) == 0:
        return None
    rng = np.random.default_rng(seed + frame)
    pick = rng.choice(len(cloud.points), size=min(count, len(cloud.points)), replace=False)
    normals = cloud.normals[pick].astype(np.float64)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-9)
    return Scan(cloud.points[pick].astype(np.float32), normals.astype(np.float32))


@dataclass
class TrackResult:
    """The content of `track/body.npz` (see the module docstring)."""

    body_model: str
    body_config: str
    topology_id: str
    layout: str
    shape: np.ndarray
    frames: np.ndarray
    pose: np.ndarray
    transl: np.ndarray
    residuals: dict[str, np.ndarray] = field(default_factory=dict)
    flags: dict[str, np.ndarray] = field(default_factory=dict)
    body_model_path: str = ""

    def frame_index(self, frame: int) -> int:
        rows = np.flatnonzero(self.frames == frame)
        if rows.size == 0:
            raise StageError(f"frame {frame} was not tracked ({len(self.frames)} frames, "
                             f"{self.frames[0]}..{self.frames[-1]})", fix="track it with `dyna track`")
        return int(rows[0])


def write_track_result(path: Path, result: TrackResult) -> None:
    """Write `result` as `track/body.npz`, atomically."""
    write_npz(
        path,
        body_model=np.array(result.body_model), body_config=np.array(result.body_config),
        body_model_path=np.array(result.body_model_path), topology_id=np.array(result.topology_id),
        layout=np.array(result.layout), shape=result.shape.astype(np.float32),
        frames=result.frames.astype(np.int64), pose=result.pose.astype(np.float32),
        transl=result.transl.astype(np.float32),
        **{k: v.astype(np.float32) for k, v in result.residuals.items()},
        **{k: v.astype(np.uint8) for k, v in result.flags.items()},
    )


def read_track_result(path: str | Path) -> TrackResult:
    """Read `track/body.npz`; StageError naming the file if it is missing, incomplete or damaged."""
    path = Path(path)
    if not path.is_file():
        raise StageError("no tracking result", path=path, fix="run `dyna track DATASET` first")
    arrays = read_npz(path, fix=_TRACK_REDO, error=StageError)
    required = {"body_model", "body_config", "topology_id", "shape", "frames", "pose", "transl"}
    if required - set(arrays):
        raise StageError(f"missing arrays {sorted(required - set(arrays))}", path=path, fix=_TRACK_REDO)
    text = {k: str(arrays.pop(k)) for k in ("body_model", "body_config", "topology_id", "layout",
                                            "body_model_path") if k in arrays}
    return TrackResult(
        body_model=text["body_model"], body_config=text["body_config"],
        topology_id=text["topology_id"], layout=text.get("layout", ""),
        shape=arrays.pop("shape"), frames=arrays.pop("frames"), pose=arrays.pop("pose"),
        transl=arrays.pop("transl"),
        residuals={k: v for k, v in arrays.items() if k.startswith("residual_")},
        flags={k: v.astype(bool) for k, v in arrays.items() if not k.startswith("residual_")},
        body_model_path=text.get("body_model_path", ""),
    )


def write_motion(path: Path, frames: np.ndarray, pose: np.ndarray, transl: np.ndarray, **extra) -> None:
    """An intermediate step result: frames [F], pose [F, J, 3], transl [F, 3] (+ extra arrays)."""
    write_npz(path, frames=frames.astype(np.int64), pose=pose.astype(np.float32),
              transl=transl.astype(np.float32), **{k: np.asarray(v, np.float32) for k, v in extra.items()})


def read_motion(path: Path, fix: str) -> dict[str, np.ndarray]:
    """Arrays of an intermediate step file; StageError with `fix` when it is missing."""
    if not path.is_file():
        raise StageError("intermediate tracking result missing", path=path, fix=fix)
    return read_npz(path, fix=fix, error=StageError)
