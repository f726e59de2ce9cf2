"""Cheap checks that a finished unit's output files are still whole.

A unit recorded in `dataset.json` counts as done only while its files pass `damage`:
they exist, have the size recorded when the unit finished, and open as their format
(the `.npz` zip directory, the `.ply` header and body size, the image signature). A
check reads only the header or the end of a file, so a long capture's tens of
thousands of units are checked in a second or two.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

from dynahuman_tools.errors import StageError
from dynahuman_tools.ply_header import MalformedPlyHeader, ply_shortfall

_HEADER_LIMIT = 1 << 16
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"
_EXR_MAGIC = b"\x76\x2f\x31\x01"


def output_sizes(paths: list[Path]) -> list[int]:
    """Byte sizes of a unit's just-written `paths`; StageError naming the first one missing."""
    sizes = []
    for path in paths:
        try:
            sizes.append(os.stat(path).st_size)
        except FileNotFoundError:
            raise StageError(
                "the unit finished without writing this file",
                path=path,
                fix="this is a bug in the stage's unit function; please report it",
            ) from None
    return sizes


def damage(paths: list[Path], sizes: object, root: Path) -> str | None:
    """Why the outputs `paths` of a unit are not whole, e.g. "recon/000003.ply missing".

    `sizes`: what `output_sizes` gave when the unit finished (None for units recorded
    before sizes were kept: then only existence and the format are checked). Files are
    named relative to `root` (the dataset).
    """
    recorded = sizes if _is_size_list(sizes, len(paths)) else [None] * len(paths)
    for path, size in zip(paths, recorded):
        problem = _file_damage(Path(path), size)
        if problem is not None:
            return f"{_relative(Path(path), root)} {problem}"
    return None


def _relative(path: Path, root: Path) -> str:
    try:
        return str(path.relative_to(root))
    except ValueError:
        return str(path)


def _is_size_list(sizes: object, count: int) -> bool:
    return (
        isinstance(sizes, list)
        and len(sizes) == count
        and all(type(s) is int for s in sizes)
    )


def _file_damage(path: Path, size: int | None) -> str | None:
    try:
        actual = os.stat(path).st_size
    except FileNotFoundError:
        return "missing"
    if actual == 0:
        return "empty"
    if size is not None and actual != size:
        return f"is {actual} bytes, {size} when it was written"
    try:
        return _FORMAT_CHECKS.get(path.suffix.lower(), _no_check)(path, actual)
    except OSError as e:
        return f"unreadable ({e.strerror or e})"


def _no_check(path: Path, size: int) -> str | None:
    return None


def _npz_damage(path: Path, size: int) -> str | None:
    """Opening a zip reads its central directory at the end: a cut file has none."""
    try:
        with zipfile.ZipFile(path):
            return None
    except zipfile.BadZipFile as e:
        return f"is not a readable .npz ({e})"


def _ply_damage(path: Path, size: int) -> str | None:
    """The header parses and the file is at least as long as its elements need."""
    try:
        short = ply_shortfall(path)
    except MalformedPlyHeader as e:
        return f"has an unreadable PLY header ({e})"
    if short is None:
        return None
    _, _, need, have = short
    return f"is cut short ({size} bytes, its header needs at least {size - have + need})"


def _signature_damage(signature: bytes, end: bytes = b""):
    def check(path: Path, size: int) -> str | None:
        with open(path, "rb") as f:
            start = f.read(len(signature))
            tail = b""
            if end:
                f.seek(max(0, size - len(end)))
                tail = f.read(len(end))
        if start != signature:
            return f"does not start like a {path.suffix} file"
        if tail != end:
            return f"is cut short (no {path.suffix} end marker)"
        return None

    return check


_FORMAT_CHECKS = {
    ".npz": _npz_damage,
    ".ply": _ply_damage,
    ".png": _signature_damage(_PNG_SIGNATURE, _PNG_END),
    # No end marker for JPEG: camera files may carry bytes after it; the size catches a cut.
    ".jpg": _signature_damage(b"\xff\xd8"),
    ".jpeg": _signature_damage(b"\xff\xd8"),
    ".exr": _signature_damage(_EXR_MAGIC),
}
