"""`Dataset`: one capture on disk (DESIGN.md, "The dataset on disk").

`dataset.json` is written only by the process that created or opened the `Dataset`,
always atomically and under a lock, merging the stage records other processes wrote
meanwhile, so two stages can run side by side. Each process writes only the records of
the stages it runs, and the stage lock (`dynahuman_tools.run.lock`) keeps a stage to one
process, so the read-merge-write never loses another process's record; `begin_stage`
re-reads its stage's record from disk, as the lock's previous holder may have changed it
after this `Dataset` was opened. A `Dataset` sent to a worker process (pickled) arrives
as a read-only view: workers write their unit files, the owner records them.
"""

from __future__ import annotations

import contextlib
import copy
import fcntl
import json
import logging
import os
import shutil
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path

import numpy as np

from dynahuman_tools import __version__
from dynahuman_tools.calib import read_cameras_json, validate_cameras, write_cameras_json
from dynahuman_tools.camera import Camera
from dynahuman_tools.dataset import images
from dynahuman_tools.dataset import manifest as mf
from dynahuman_tools.errors import CalibrationError, DatasetError
from dynahuman_tools.io import TEMP_PREFIX, write_bytes, write_text

MANIFEST = "dataset.json"
CAMERAS = "cameras.json"
LOCK = ".dataset.lock"
#: The stage locks (`dynahuman_tools.run.lock`): kept when a dataset is replaced, as a
#: lock file deleted while held would let the next process lock a new one beside it.
STAGE_LOCKS = ".locks"
CAMERA_ATOL = 1e-9
_INGEST_FIX = "create the dataset with `dyna ingest` (see `dyna ingest --help`) or `dyna synth`"

log = logging.getLogger(__name__)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _load_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(
            f"not valid JSON ({e})",
            path=path,
            fix="restore the file, or re-create the dataset with --overwrite",
        ) from None


class Dataset:
    """A capture on disk: cameras, frames, images, masks and stage records.

    Use `Dataset.create` (ingest) or `Dataset.open`; the constructor is internal.
    """

    #: `mark_units_done` rewrites the manifest at most this often (seconds; 0: every
    #: call); a unit finished but not yet recorded when the process dies is recomputed.
    flush_interval_s: float = 2.0

    def __init__(self, root: Path, manifest: dict, *, read_only: bool = False):
        self._root = root
        self._manifest = manifest
        self._read_only = read_only
        self._cameras: dict[str, Camera] | None = None
        self._frame_set = frozenset(manifest["frames"])
        self._done = {n: set(r.get("units_done", [])) for n, r in manifest["stages"].items()}
        self._stage_units: dict[str, frozenset[str]] = {}  # of the stages begun here
        self._dirty: set[str] = set()
        self._last_write = time.monotonic()
        self._write_s = 0.0
        self._written_stat: tuple | None = None

    def __reduce__(self):
        return (_open_read_only, (str(self._root),))

    def __repr__(self) -> str:
        return (
            f"Dataset({str(self._root)!r}, subject={self.subject!r}, "
            f"{len(self.camera_names)} cameras, {len(self._frame_set)} frames)"
        )

    # ---- creating and opening ----------------------------------------------------------
    @classmethod
    def create(
        cls,
        root: str | Path,
        *,
        subject: str,
        fps: float,
        frames: list[int],
        cameras: dict[str, Camera],
        source: dict,
        up_axis: str,
        overwrite: bool = False,
    ) -> Dataset:
        """Write `cameras.json` and `dataset.json` in `root` and return the dataset.

        If `root` already holds the same dataset (subject, fps, frames, up axis, source,
        cameras within 1e-9) it is opened as is, keeping its stage records, so re-running
        an ingest is harmless. A different dataset there is refused unless `overwrite`,
        which deletes it first (all but `.locks/`). A non-empty folder that is not a dataset
        is always refused.
        """
        root = Path(root)
        manifest = _new_manifest(root, subject, fps, frames, cameras, source, up_axis)
        existing = _same_dataset(root, manifest, cameras, overwrite)
        if existing is not None:
            return existing
        if (root / MANIFEST).exists():
            _clear_folder(root)
        root.mkdir(parents=True, exist_ok=True)
        write_cameras_json(cameras, root / CAMERAS)
        dataset = cls(root, manifest)
        dataset._write_manifest()
        return dataset

    @classmethod
    def check_new(
        cls,
        root: str | Path,
        *,
        subject: str,
        fps: float,
        frames: list[int],
        cameras: dict[str, Camera],
        source: dict,
        up_axis: str,
        overwrite: bool = False,
    ) -> None:
        """Raise what `create` would raise before writing (bad values, a folder that may not
        receive a dataset, a different dataset there), touching nothing: for a caller that
        locks the folder, which creates it, between these checks and `create`."""
        root = Path(root)
        manifest = _new_manifest(root, subject, fps, frames, cameras, source, up_axis)
        _same_dataset(root, manifest, cameras, overwrite)

    @classmethod
    def open(cls, root: str | Path) -> Dataset:
        """Open and validate the dataset in `root`; raise DatasetError naming what is wrong."""
        root = Path(root)
        if not root.is_dir():
            raise DatasetError("no such dataset folder", path=root, fix=_INGEST_FIX)
        path = root / MANIFEST
        if not path.is_file():
            raise DatasetError(
                f"not a dataset: no {MANIFEST} in this folder", path=root, fix=_INGEST_FIX
            )
        file_id = _file_id(path)  # before reading: a later replacement then shows as a change
        manifest = mf.validate(_load_json(path), path)
        _check_camera_names(root / CAMERAS, manifest["cameras"])
        dataset = cls(root, manifest)
        dataset._written_stat = file_id
        return dataset

    def _differences(self, manifest: dict, cameras: dict[str, Camera]) -> list[str]:
        """Human-readable list of how `manifest` + `cameras` differ from this dataset."""
        out = []
        for key in ("subject", "fps", "up_axis", "source"):
            if self._manifest[key] != manifest[key]:
                out.append(f"{key}: {self._manifest[key]!r} here, {manifest[key]!r} requested")
        if self._manifest["frames"] != manifest["frames"]:
            here, new = self._manifest["frames"], manifest["frames"]
            out.append(
                f"frames: {len(here)} ({here[0]}..{here[-1]}) here, "
                f"{len(new)} ({new[0]}..{new[-1]}) requested"
            )
        if sorted(self.camera_names) != sorted(cameras):
            out.append(f"cameras: {sorted(self.camera_names)} here, {sorted(cameras)} requested")
        else:
            try:
                mine = self.cameras
            except CalibrationError as e:
                return out + [f"cameras.json is unreadable ({e})"]
            moved = [
                n for n in sorted(cameras) if not mine[n].allclose(cameras[n], atol=CAMERA_ATOL)
            ]
            if moved:
                out.append(f"calibration of camera(s) {', '.join(moved)} differs")
        return out

    # ---- properties ----------------------------------------------------------------------
    @property
    def root(self) -> Path:
        return self._root

    @property
    def manifest(self) -> dict:
        """A copy of the manifest as it is in memory (including unflushed unit records)."""
        return copy.deepcopy(self._manifest)

    @property
    def cameras(self) -> dict[str, Camera]:
        """Cameras by name, read (and validated) from `cameras.json` on first use."""
        if self._cameras is None:
            self._cameras = read_cameras_json(self._root / CAMERAS)
        return dict(self._cameras)

    @property
    def camera_names(self) -> list[str]:
        return list(self._manifest["cameras"])

    @property
    def frames(self) -> list[int]:
        return list(self._manifest["frames"])

    @property
    def fps(self) -> float:
        return float(self._manifest["fps"])

    @property
    def subject(self) -> str:
        return self._manifest["subject"]

    @property
    def up_axis(self) -> str:
        """World up axis of the source, '+x' … '-z'."""
        return mf.normalize_up_axis(self._manifest["up_axis"])

    @property
    def source(self) -> dict:
        return copy.deepcopy(self._manifest["source"])

    # ---- paths ---------------------------------------------------------------------------
    def image_path(self, camera: str, frame: int, ext: str | None = None) -> Path:
        """`images/<camera>/<frame:06d>.jpg|png`.

        Without `ext`, the existing file (DatasetError if there is none); with `ext`
        ('.jpg' or '.png'), the path to write.
        """
        folder = self._root / "images" / self._check_camera(camera)
        stem = f"{self._check_frame(frame):06d}"
        if ext is not None:
            ext = "." + ext.lower().lstrip(".")
            if ext not in images.IMAGE_EXTS:
                raise ValueError(f"image extension {ext!r} is not one of {images.IMAGE_EXTS}")
            return folder / (stem + ext)
        for e in images.IMAGE_EXTS:
            if (folder / (stem + e)).is_file():
                return folder / (stem + e)
        raise DatasetError(
            f"no image of camera '{camera}' frame {frame} ({stem}.jpg or {stem}.png)",
            path=folder,
            fix="re-run `dyna ingest` for this capture (an interrupted ingest leaves gaps)",
        )

    def mask_path(self, camera: str, frame: int) -> Path:
        """`masks/<camera>/<frame:06d>.png`."""
        return (
            self._root
            / "masks"
            / self._check_camera(camera)
            / f"{self._check_frame(frame):06d}.png"
        )

    def stage_dir(self, name: str) -> Path:
        """The folder a stage writes, e.g. `recon`, `markers`, `track`, `deform`, `textures`."""
        mf.check_plain_name(name, "stage name", self._root)
        return self._root / name

    def _check_camera(self, camera: str) -> str:
        if camera not in self._manifest["cameras"]:
            raise DatasetError(
                f"unknown camera {camera!r}; this dataset has {', '.join(self.camera_names)}",
                path=self._root / MANIFEST,
                fix="use one of the listed camera names",
            )
        return camera

    def _check_frame(self, frame: int) -> int:
        if (
            isinstance(frame, (bool, np.bool_))
            or not isinstance(frame, (int, np.integer))
            or int(frame) not in self._frame_set
        ):
            frames = self._manifest["frames"]
            raise DatasetError(
                f"frame {frame!r} is not in this dataset ({len(frames)} frames, "
                f"{frames[0]}..{frames[-1]})",
                path=self._root / MANIFEST,
                fix="use a frame listed in dataset.json 'frames'",
            )
        return int(frame)

    # ---- images and masks ----------------------------------------------------------------
    def read_image(self, camera: str, frame: int) -> np.ndarray:
        """[H, W, 3] uint8 sRGB image of `camera` at `frame`."""
        path = self.image_path(camera, frame)
        rgb = images.read_rgb(path)
        self._check_size(camera, path, rgb.shape)
        return rgb

    def read_mask(self, camera: str, frame: int) -> np.ndarray:
        """[H, W] bool person mask of `camera` at `frame`."""
        path = self.mask_path(camera, frame)
        mask = images.read_mask(path)
        self._check_size(camera, path, mask.shape)
        return mask

    def write_image(
        self,
        camera: str,
        frame: int,
        rgb: np.ndarray,
        quality: int = 95,
        ext: str = ".jpg",
        encoded: bytes | None = None,
    ) -> Path:
        """Atomically write an [H, W, 3] uint8 RGB image; remove the frame's other-format file.

        `encoded`: the file's bytes when `rgb` was decoded from a file already in format
        `ext` and is stored unchanged — copied as they are, so a JPEG is not re-encoded.
        """
        path = self.image_path(camera, frame, ext=ext)
        self._check_size(camera, path, np.shape(rgb))
        if encoded is None:
            images.write_rgb(path, rgb, quality)
        else:
            write_bytes(path, encoded)
        for other in images.IMAGE_EXTS:
            if other != path.suffix:
                path.with_suffix(other).unlink(missing_ok=True)
        return path

    def write_mask(self, camera: str, frame: int, mask: np.ndarray) -> Path:
        """Atomically write an [H, W] bool mask as `masks/<camera>/<frame>.png` (255 = person)."""
        path = self.mask_path(camera, frame)
        self._check_size(camera, path, np.shape(mask))
        images.write_mask(path, mask)
        return path

    def _check_size(self, camera: str, path: Path, shape: tuple) -> None:
        cam = self.cameras[camera]
        if tuple(shape[:2]) != (cam.height, cam.width):
            raise DatasetError(
                f"image is {shape[1]}x{shape[0]} but cameras.json says camera '{camera}' is "
                f"{cam.width}x{cam.height}",
                path=path,
                fix="re-ingest with the matching calibration (or resize the calibration too)",
            )

    # ---- stage records ---------------------------------------------------------------------
    @property
    def stages(self) -> dict[str, dict]:
        """Copies of all stage records by name."""
        return {n: self.stage(n) for n in self._manifest["stages"]}

    def stage(self, name: str) -> dict | None:
        """A copy of the record of stage `name`, or None if it never ran."""
        record = self._manifest["stages"].get(name)
        return None if record is None else copy.deepcopy(record)

    def units_done(self, name: str) -> set[str]:
        return set(self._done.get(name, ()))

    def unit_bytes(self, name: str) -> dict[str, object]:
        """Unit → byte sizes of its output files when it finished (see `mark_units_done`)."""
        record = self._manifest["stages"].get(name) or {}
        sizes = record.get("unit_bytes")
        return dict(sizes) if isinstance(sizes, dict) else {}

    def begin_stage(
        self,
        name: str,
        params: dict,
        *,
        units: list[str] | None = None,
        units_total: int | None = None,
        keep_units: bool = False,
        force: bool = False,
    ) -> str | None:
        """Mark stage `name` running with `params`; return a note if finished units were dropped.

        Finished units of an earlier run are kept when its params are equal, or when the
        caller knows its units are still valid under the new params (`keep_units`), and
        not `force`. `units`: the units this run may record (`mark_units_done` refuses
        others); `units_total` becomes the number of them and of the finished units kept
        (an earlier run over other frames keeps its units), so it is never below the
        units done. Give `units_total` alone where only the count is known.
        """
        mf.check_plain_name(name, "stage name", self._root)
        params = mf.jsonable(params)
        self._reload_record(name)
        previous = self._manifest["stages"].get(name)
        record = {
            "status": "running",
            "params": params,
            "tool_version": __version__,
            "started": _now(),
            "units_total": units_total,
            "units_done": [],
        }
        note = None
        if previous is not None and previous.get("units_done"):
            if force:
                note = f"stage '{name}': forced; {len(previous['units_done'])} finished units will be recomputed"
                log.info(note)
            elif previous.get("params") == params or keep_units:
                record.update(_kept_units(previous))
            else:
                note = (
                    f"stage '{name}': parameters changed "
                    f"({_describe_changes(previous.get('params', {}), params)}); "
                    f"{len(previous['units_done'])} finished units will be recomputed"
                )
                log.warning(note)
        if units is not None:
            record["units_total"] = len(set(units).union(record["units_done"]))
        self._set_record(name, record)
        if units is None:
            self._stage_units.pop(name, None)
        else:
            self._stage_units[name] = frozenset(units)
        self._write_manifest()
        return note

    def mark_units_done(
        self,
        name: str,
        units: list[str],
        info: dict[str, dict] | None = None,
        sizes: dict[str, list[int]] | None = None,
    ) -> None:
        """Record finished `units` of a running stage, with optional small `{unit: info}`
        and `{unit: byte sizes of its output files}` (checked when the stage runs again).

        The manifest is rewritten at most every `flush_interval_s`; `finish_stage`,
        `fail_stage`, `interrupt_stage` and `flush` always write it. A unit outside the
        stage's `units` (see `begin_stage`), or more units than `units_total`, is a bug
        of the caller: ValueError, nothing recorded.
        """
        record = self._running_record(name)
        done = self._done[name]
        new = [u for u in dict.fromkeys(units) if u not in done]
        self._check_unit_count(name, record, new)
        for unit in new:
            done.add(unit)
            record["units_done"].append(unit)
        if info:
            record.setdefault("unit_info", {}).update(mf.jsonable(info))
        if sizes:
            record.setdefault("unit_bytes", {}).update(mf.jsonable(sizes))
        # A long capture's manifest takes tens of ms to rewrite; spacing writes by 20x their
        # cost keeps the bookkeeping under 5% of the run. 0 means write on every call.
        spacing = self.flush_interval_s and max(self.flush_interval_s, 20 * self._write_s)
        if time.monotonic() - self._last_write >= spacing:
            self._write_manifest()

    def drop_units(self, name: str, units: list[str]) -> None:
        """Forget finished `units` of a running stage (their files are gone or damaged)."""
        record = self._running_record(name)
        gone = set(units)
        self._done[name] -= gone
        record["units_done"] = [u for u in record["units_done"] if u not in gone]
        for key in ("unit_info", "unit_bytes"):
            if key in record:
                record[key] = {u: v for u, v in record[key].items() if u not in gone}

    def _check_unit_count(self, name: str, record: dict, new: list[str]) -> None:
        allowed = self._stage_units.get(name)
        outside = [u for u in new if allowed is not None and u not in allowed]
        if outside:
            raise ValueError(f"stage '{name}': unit {outside[0]!r} is not one of the stage's units")
        total = record.get("units_total")
        if total is not None and len(record["units_done"]) + len(new) > total:
            raise ValueError(
                f"stage '{name}': {len(record['units_done']) + len(new)} units done of {total}"
            )

    def finish_stage(self, name: str, summary: dict | None = None) -> None:
        """Mark stage `name` done with an optional `summary` (dataset-relative paths only)."""
        record = self._running_record(name)
        record.update(status="done", finished=_now())
        record.pop("reason", None)
        record.pop("failed_units", None)
        if summary is not None:
            summary = mf.jsonable(summary)
            mf.check_relative_paths(summary, f"stages.{name}.summary", self._root / MANIFEST)
            record["summary"] = summary
        self._write_manifest()

    def fail_stage(self, name: str, reason: str, failed_units: dict[str, str]) -> None:
        """Mark stage `name` failed; `failed_units` maps unit → error message."""
        record = self._running_record(name)
        record.update(
            status="failed",
            finished=_now(),
            reason=str(reason),
            failed_units={str(k): str(v) for k, v in failed_units.items()},
        )
        self._write_manifest()

    def interrupt_stage(self, name: str) -> None:
        """Mark stage `name` interrupted (Ctrl-C), keeping its finished units for a resume."""
        self._running_record(name).update(status="interrupted", finished=_now())
        self._write_manifest()

    def flush(self) -> None:
        """Write unrecorded unit records to `dataset.json` now."""
        if self._dirty:
            self._write_manifest()

    def _running_record(self, name: str) -> dict:
        """The record of running stage `name`, marked as changed for the next write."""
        record = self._manifest["stages"].get(name)
        if record is None or record["status"] != "running":
            raise DatasetError(
                f"stage '{name}' is not running",
                path=self._root / MANIFEST,
                fix="call begin_stage first (or use run_stage)",
            )
        self._dirty.add(name)
        return record

    def _reload_record(self, name: str) -> None:
        """Take stage `name`'s record from disk unless this process has unwritten changes."""
        if self._read_only or name in self._dirty:
            return
        path = self._root / MANIFEST
        with self._locked():
            record = self._records_on_disk(path).get(name)
        if record is not None:
            self._manifest["stages"][name] = record
            self._done[name] = set(record.get("units_done", []))

    def _set_record(self, name: str, record: dict) -> None:
        self._manifest["stages"][name] = record
        self._done[name] = set(record["units_done"])
        self._dirty.add(name)

    def _write_manifest(self) -> None:
        """Atomically rewrite dataset.json, keeping other processes' records of other stages."""
        path = self._root / MANIFEST
        if self._read_only:
            raise DatasetError(
                "this is a read-only copy of the dataset in a worker process",
                path=path,
                fix="return unit results from the unit function; the runner records them",
            )
        start = time.monotonic()
        with self._locked():
            for name, record in self._records_on_disk(path).items():
                if name not in self._dirty:
                    self._manifest["stages"][name] = record
                    self._done[name] = set(record.get("units_done", []))
            for name in self._dirty:
                self._manifest["stages"][name]["units_done"].sort()
            for stray in self._root.glob(f"{TEMP_PREFIX}*{Path(MANIFEST).suffix}"):
                stray.unlink(missing_ok=True)  # left by a killed writer; we hold the lock
            write_text(path, mf.dumps(self._manifest))
            self._written_stat = _file_id(path)
        self._dirty.clear()
        self._last_write = time.monotonic()
        self._write_s = self._last_write - start

    def _records_on_disk(self, path: Path) -> dict:
        """Stage records in dataset.json if another process replaced it since our last write."""
        if not path.exists() or _file_id(path) == self._written_stat:
            return {}
        try:
            return mf.validate(_load_json(path), path)["stages"]
        except DatasetError as e:
            log.warning("replacing an unreadable %s: %s", path, e)
            return {}

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        with open(self._root / LOCK, "a") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    # ---- summary ------------------------------------------------------------------------------
    def disk_usage(self) -> dict[str, int]:
        """Bytes per top-level folder; files at the top level are summed under '.'."""
        usage = {".": 0}
        with os.scandir(self._root) as entries:
            for entry in sorted(entries, key=lambda e: e.name):
                if entry.is_dir(follow_symlinks=False):
                    usage[entry.name] = _tree_bytes(entry.path)
                elif entry.is_file(follow_symlinks=False) and entry.name != LOCK:
                    usage["."] += entry.stat().st_size
        return usage

    def describe(self) -> dict:
        """JSON-ready summary for `dyna info`: cameras, frames, source, stages, disk usage."""
        frames = self._manifest["frames"]
        usage = self.disk_usage()
        stage_names = list(self._manifest["stages"])
        stage_names += [
            n
            for n in usage
            if n not in (".", "images", "masks") and not n.startswith(".") and n not in stage_names
        ]
        return {
            "root": str(self._root),
            "format": self._manifest["format"],
            "version": self._manifest["version"],
            "tool_version": self._manifest.get("tool_version"),
            "created": self._manifest.get("created"),
            "subject": self.subject,
            "fps": self.fps,
            "up_axis": self.up_axis,
            "frames": {
                "count": len(frames),
                "first": frames[0],
                "last": frames[-1],
                "contiguous": frames[-1] - frames[0] + 1 == len(frames),
            },
            "cameras": [
                {
                    "name": c.name,
                    "width": c.width,
                    "height": c.height,
                    "fx": c.fx,
                    "fy": c.fy,
                    "cx": c.cx,
                    "cy": c.cy,
                    "distortion": c.has_distortion,
                }
                for c in (self.cameras[n] for n in self.camera_names)
            ],
            "source": self.source,
            "stages": [self._describe_stage(n, usage) for n in stage_names],
            "disk_usage": usage,
            "disk_total": sum(usage.values()),
        }

    def _describe_stage(self, name: str, usage: dict[str, int]) -> dict:
        record = self._manifest["stages"].get(name) or {}
        return {
            "name": name,
            "status": record.get("status", "no record"),
            "units_done": len(self._done.get(name, ())),
            "units_total": record.get("units_total"),
            "failed": len(record.get("failed_units", {})),
            "started": record.get("started"),
            "finished": record.get("finished"),
            "folder": name in usage,
        }


@lru_cache(maxsize=8)
def _open_read_only(root: str) -> Dataset:
    """Unpickled datasets in a worker: opened once per process, never writing the manifest."""
    dataset = Dataset.open(root)
    dataset._read_only = True
    return dataset


def _new_manifest(root: Path, subject, fps, frames, cameras, source, up_axis) -> dict:
    path = root / MANIFEST
    if not isinstance(cameras, dict) or not cameras:
        raise DatasetError("no cameras given", path=path, fix="ingest a calibration with cameras")
    for name in cameras:
        mf.check_plain_name(name, "camera name", path)
    validate_cameras(cameras, root / CAMERAS)  # before anything on disk is touched
    try:
        up = mf.normalize_up_axis(up_axis)
        fps = float(fps)
        source = mf.jsonable(source)
    except (TypeError, ValueError) as e:
        raise DatasetError(
            str(e),
            path=path,
            fix="pass fps as a number, up axis as e.g. '+z' and source as JSON values",
        ) from None
    if not fps > 0:
        raise DatasetError(f"fps = {fps} must be > 0", path=path, fix="give the capture frame rate")
    return {
        "format": mf.FORMAT,
        "version": mf.VERSION,
        "subject": str(subject),
        "fps": fps,
        "frames": mf.check_frames(
            [f.item() if isinstance(f, np.integer) else f for f in frames], path
        ),
        "cameras": list(cameras),
        "up_axis": up,
        "source": source,
        "stages": {},
        "tool_version": __version__,
        "created": _now(),
    }


def _same_dataset(root: Path, manifest: dict, cameras: dict[str, Camera], overwrite: bool) -> Dataset | None:
    """The dataset already in `root` if it is the one `manifest` + `cameras` describe, None
    if `create` is to write one (no dataset there, or `overwrite`); DatasetError for a
    folder that may not receive it or a different dataset without `overwrite`."""
    _check_destination(root)
    if overwrite or not (root / MANIFEST).exists():
        return None
    existing = _open_existing(root)
    differences = existing._differences(manifest, cameras)
    if differences:
        raise DatasetError(
            f"the folder already holds a different dataset ({'; '.join(differences)})",
            path=root,
            fix="choose another output folder, or pass --overwrite to replace it",
        )
    return existing


def _check_destination(root: Path) -> None:
    """Raise unless `root` may receive a dataset: it does not exist, is empty (but for what
    an interrupted `Dataset.create` or a stage lock leaves) or holds a dynahuman dataset
    (`Dataset.create` then compares it with the new one)."""
    if (root / MANIFEST).exists():
        _check_ours(root)
    elif root.exists() and not root.is_dir():
        raise DatasetError("exists and is not a folder", path=root, fix="choose another output folder")
    elif root.exists() and _user_entries(root):
        raise DatasetError(
            f"the folder is not empty ({', '.join(_user_entries(root)[:3])}, ...) and is not a "
            "dataset; refusing to mix the dataset with other files",
            path=root,
            fix="choose a new or empty output folder",
        )


def _check_ours(root: Path) -> None:
    """Raise unless `root/dataset.json` is a dynahuman manifest: never delete others' data."""
    try:
        data = json.loads((root / MANIFEST).read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        data = None
    if not (isinstance(data, dict) and data.get("format") == mf.FORMAT):
        raise DatasetError(
            f"holds a {MANIFEST} that is not a dynahuman manifest; refusing to touch it",
            path=root,
            fix="choose another output folder",
        )


def _open_existing(root: Path) -> Dataset:
    try:
        return Dataset.open(root)
    except (DatasetError, CalibrationError) as e:
        raise DatasetError(
            f"holds a damaged dataset ({e})",
            path=root,
            fix="choose another output folder, or pass --overwrite to replace it",
        ) from None


def _clear_folder(root: Path) -> None:
    for entry in root.iterdir():
        if entry.name == STAGE_LOCKS:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def _user_entries(root: Path) -> list[str]:
    """Entries of `root` other than what an interrupted `create` leaves behind."""
    return sorted(
        e.name
        for e in root.iterdir()
        if e.name not in (CAMERAS, LOCK, STAGE_LOCKS) and not e.name.startswith(TEMP_PREFIX)
    )


def _check_camera_names(path: Path, names: list[str]) -> None:
    if not path.is_file():
        raise DatasetError("cameras.json is missing", path=path, fix="re-run `dyna ingest`")
    data = _load_json(path)
    stored = sorted(data) if isinstance(data, dict) else []
    if stored != sorted(names):
        raise DatasetError(
            f"cameras.json holds {stored} but dataset.json lists {sorted(names)}",
            path=path,
            fix="restore the cameras.json written with this dataset, or re-run `dyna ingest`",
        )


def _kept_units(previous: dict) -> dict:
    """The finished units of record `previous`, with their info and output sizes."""
    kept = {"units_done": list(previous["units_done"])}
    for key in ("unit_info", "unit_bytes"):
        if isinstance(previous.get(key), dict):
            kept[key] = previous[key]
    return kept


def _describe_changes(old: dict, new: dict) -> str:
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    return ", ".join(f"{k}: {old.get(k)!r} → {new.get(k)!r}" for k in keys)


def _file_id(path: Path) -> tuple[int, int, int]:
    st = path.stat()
    return st.st_ino, st.st_size, st.st_mtime_ns


def _tree_bytes(folder: str) -> int:
    total = 0
    with os.scandir(folder) as entries:
        for entry in entries:
            if entry.is_dir(follow_symlinks=False):
                total += _tree_bytes(entry.path)
            elif entry.is_file(follow_symlinks=False):
                total += entry.stat(follow_symlinks=False).st_size
    return total
