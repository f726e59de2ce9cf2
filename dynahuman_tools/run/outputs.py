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

_HEADER_LIMIT = 1 << 16
_PLY_SIZES = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2,
    "uint16": 2, "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4,
    "double": 8, "float64": 8,
}  # fmt: skip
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
    with open(path, "rb") as f:
        head = f.read(_HEADER_LIMIT)
    end = head.find(b"end_header\n")
    if not head.startswith(b"ply") or end < 0:
        return "has no PLY header"
    header_bytes = end + len(b"end_header\n")
    try:
        binary, needed = _ply_body_bytes(head[:end].decode("ascii").splitlines())
    except (UnicodeDecodeError, ValueError, KeyError, IndexError):
        return "has a malformed PLY header"
    if binary and size < header_bytes + needed:
        return f"is cut short ({size} bytes, its header needs at least {header_bytes + needed})"
    return None


def _ply_body_bytes(lines: list[str]) -> tuple[bool, int]:
    """(binary?, bytes the body needs at least: fixed-size rows, list lengths as empty)."""
    binary = False
    total = 0
    count = 0
    for line in lines:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            binary = words[1] != "ascii"
        elif words[0] == "element":
            count = int(words[2])
        elif words[0] == "property":
            # "property list <count type> <item type> name": at least the count per row
            total += count * _PLY_SIZES[words[2] if words[1] == "list" else words[1]]
    return binary, total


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
