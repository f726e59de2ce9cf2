"""The `dataset.json` manifest: schema checks, path rules and a compact JSON layout.

Path rule: `source` (what was ingested, from where) and every stage's `params` (what the
user asked for, e.g. a body-model file) describe things *outside* the dataset and are
stored as given. Everywhere else, a key ending in `path`, `dir`, `file` (or their
plurals) names a file *of the dataset* and must be relative, with no `..`, so a
manifest can never make a tool read or write outside its folder. Camera and stage names
become folder names and must be plain names for the same reason.
"""

from __future__ import annotations

import json
import math
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

import numpy as np

from dynahuman_tools.errors import DatasetError

FORMAT = "dynahuman"
VERSION = 1
STATUSES = ("running", "done", "failed", "interrupted")
UP_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
_PATH_SUFFIXES = ("path", "paths", "dir", "dirs", "file", "files")
_EXTERNAL_KEYS = ("source", "params")
_REQUIRED = {
    "format": str,
    "version": int,
    "subject": str,
    "fps": (int, float),
    "frames": list,
    "cameras": list,
    "up_axis": str,
    "source": dict,
    "stages": dict,
}


def jsonable(value: Any) -> Any:
    """`value` as plain JSON types (numpy scalars/arrays, tuples and Paths converted)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None  # strict JSON has no NaN/inf; a missing value reads back as null
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    raise TypeError(f"{type(value).__name__} value {value!r} cannot be stored in dataset.json")


def dumps(manifest: dict) -> str:
    """Manifest text: top levels indented for reading, each stage-record value on one line.

    Keeping `frames` and `units_done` (27,000 entries for a long capture) on one line
    each keeps the file a few hundred kB and quick to rewrite.
    """
    return _dump(manifest, 0) + "\n"


def _dump(value: Any, depth: int) -> str:
    if not isinstance(value, dict) or not value or depth >= 3:
        return json.dumps(value, ensure_ascii=False)
    pad = "  " * (depth + 1)
    items = [f"{pad}{json.dumps(k)}: {_dump(v, depth + 1)}" for k, v in value.items()]
    return "{\n" + ",\n".join(items) + "\n" + "  " * depth + "}"


def normalize_up_axis(up_axis: str) -> str:
    """'z', 'Z', '+z' → '+z'; '-Y' → '-y'. Raise ValueError for anything else."""
    s = str(up_axis).strip().lower()
    s = s if s[:1] in "+-" else "+" + s
    if s not in UP_AXES:
        raise ValueError(f"up axis {up_axis!r} is not one of {', '.join(UP_AXES)}")
    return s


def check_plain_name(name: Any, what: str, path: Path) -> None:
    """Raise DatasetError unless `name` can be used as one folder name inside the dataset."""
    ok = (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and not name.startswith(".")
        and not any(c in name for c in "/\\\0")
    )
    if not ok:
        raise DatasetError(
            f"{what} {name!r} is not a plain folder name",
            path=path,
            fix=f"use a {what} without '/', '\\', a leading '.' or '..'",
        )


def check_frames(frames: Any, path: Path) -> list[int]:
    """Validate a frame list: non-empty, integers >= 0, strictly increasing."""
    if not isinstance(frames, list) or not frames:
        raise DatasetError(
            "'frames' must be a non-empty list of frame indices",
            path=path,
            fix="re-run `dyna ingest`",
        )
    bad = next((f for f in frames if type(f) is not int), None)
    arr = np.asarray(frames if bad is None else [0])
    if bad is not None or arr.min() < 0:
        raise DatasetError(
            f"frame {bad if bad is not None else int(arr.min())!r} in 'frames' is "
            "not an integer >= 0",
            path=path,
            fix="frames are integer indices from the source",
        )
    steps = np.flatnonzero(np.diff(arr) <= 0)
    if steps.size:
        i = int(steps[0]) + 1
        raise DatasetError(
            f"'frames' is not strictly increasing at position {i} ({frames[i - 1]} then "
            f"{frames[i]})",
            path=path,
            fix="list each frame once, in increasing order",
        )
    return frames


def check_relative_paths(value: Any, key_path: str, path: Path) -> None:
    """Raise DatasetError if a dataset-relative path under `value` is absolute or escapes.

    `key_path` is the dotted location of `value` in the manifest, used in the message;
    the external records (`source`, `params`) are skipped. Iterative and lazy about key
    names because a long capture's manifest holds ~10^5 values.
    """
    stack: list[tuple[Any, tuple]] = [(value, (key_path,))]
    while stack:
        node, where = stack.pop()
        children = node.items() if isinstance(node, dict) else enumerate(node)
        for k, child in children:
            if isinstance(k, str):
                if k in _EXTERNAL_KEYS:
                    continue
                if k.lower().endswith(_PATH_SUFFIXES):
                    for p in child if isinstance(child, list) else [child]:
                        _check_relative(p, where + (k,), path)
            if isinstance(child, (dict, list)):
                stack.append((child, where + (k,)))


def _key_name(where: tuple) -> str:
    """('', 'stages', 'recon', 'files', 0) → 'stages.recon.files[0]'."""
    out = ""
    for k in where:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else k)
    return out


def _check_relative(p: Any, where: tuple, path: Path) -> None:
    if not isinstance(p, str):
        return
    posix, win = PurePosixPath(p), PureWindowsPath(p)
    if (
        posix.is_absolute()
        or win.is_absolute()
        or win.drive
        or ".." in posix.parts
        or ".." in win.parts
    ):
        raise DatasetError(
            f"'{_key_name(where)}' = {p!r} points outside the dataset; it must be a path "
            "relative to the dataset folder, without '..'",
            path=path,
            fix="this manifest was edited or written by another tool; restore it or re-run the "
            "stage that wrote this key",
        )


def validate(manifest: Any, path: Path) -> dict:
    """Check a loaded manifest against the schema; return it, or raise DatasetError."""
    if not isinstance(manifest, dict):
        raise DatasetError("top level is not a JSON object", path=path, fix="re-run `dyna ingest`")
    if manifest.get("format") != FORMAT:
        raise DatasetError(
            f"'format' is {manifest.get('format')!r}, expected {FORMAT!r}: not a dynahuman dataset",
            path=path,
            fix="point at a folder written by `dyna ingest`",
        )
    version = manifest.get("version")
    if not isinstance(version, int) or version < 1:
        raise DatasetError(
            f"'version' = {version!r} is not a schema version",
            path=path,
            fix="re-run `dyna ingest`",
        )
    if version > VERSION:
        raise DatasetError(
            f"schema version {version} is newer than this toolkit supports ({VERSION})",
            path=path,
            fix="upgrade the toolkit (`pip install -U avatardynamizer`)",
        )
    for key, kind in _REQUIRED.items():
        if key not in manifest:
            raise DatasetError(f"missing key '{key}'", path=path, fix="re-run `dyna ingest`")
        value = manifest[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise DatasetError(
                f"'{key}' = {value!r} has the wrong type", path=path, fix="re-run `dyna ingest`"
            )
    if not manifest["cameras"]:
        raise DatasetError("'cameras' is empty", path=path, fix="re-run `dyna ingest`")
    for name in manifest["cameras"]:
        check_plain_name(name, "camera name", path)
    check_frames(manifest["frames"], path)
    try:
        normalize_up_axis(manifest["up_axis"])
    except ValueError as e:
        raise DatasetError(str(e), path=path, fix="re-run `dyna ingest`") from None
    for name, record in manifest["stages"].items():
        _validate_record(name, record, path)
    check_relative_paths(manifest, "", path)
    return manifest


def _validate_record(name: str, record: Any, path: Path) -> None:
    check_plain_name(name, "stage name", path)
    fix = f"re-run the stage `{name}`, or delete its record from dataset.json"
    if not isinstance(record, dict):
        raise DatasetError(f"stage record 'stages.{name}' is not an object", path=path, fix=fix)
    if record.get("status") not in STATUSES:
        raise DatasetError(
            f"'stages.{name}.status' = {record.get('status')!r} is not one of "
            f"{', '.join(STATUSES)}",
            path=path,
            fix=fix,
        )
    units = record.get("units_done", [])
    if not isinstance(units, list) or not all(isinstance(u, str) for u in units):
        raise DatasetError(
            f"'stages.{name}.units_done' is not a list of unit names", path=path, fix=fix
        )
    if not isinstance(record.get("params", {}), dict):
        raise DatasetError(f"'stages.{name}.params' is not an object", path=path, fix=fix)
