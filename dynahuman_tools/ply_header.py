"""A PLY header's promises checked against the file, before plyfile allocates for them.

plyfile allocates the arrays a header declares before it reads a row: an ASCII header
declaring 4e9 vertices asks for 253 GiB. `check_ply_size` runs first in every PLY reader.
"""

from __future__ import annotations

import os
from pathlib import Path

from dynahuman_tools.errors import DynaError

# Bytes of a PLY scalar type, by plyfile's names and numpy's codes.
_SCALAR_BYTES = {**dict.fromkeys(("char", "uchar", "int8", "uint8", "i1", "u1", "b1"), 1),
                 **dict.fromkeys(("short", "ushort", "int16", "uint16", "i2", "u2"), 2),
                 **dict.fromkeys(("int", "uint", "int32", "uint32", "float", "float32", "i4", "u4",
                                  "f4"), 4),
                 **dict.fromkeys(("double", "float64", "f8"), 8)}
_MAX_HEADER = 1 << 20


class MalformedPlyHeader(ValueError):
    """A header that starts like a PLY but whose element or property lines do not parse."""


def ply_shortfall(path: str | Path) -> tuple[str, int, int, int] | None:
    """(element, its row count, bytes needed up to it, bytes after the header) for the
    first element whose rows cannot fit in the file, or None when all fit. An ASCII row needs at least 2 bytes per property (a digit and a
    separator), a binary row its scalars' sizes (a list at least its length field).
    Raises MalformedPlyHeader without a PLY header or for lines that do not parse."""
    with open(path, "rb") as f:
        head = f.read(_MAX_HEADER)
        size = os.fstat(f.fileno()).st_size
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise MalformedPlyHeader("no PLY header")
    newline = head.find(b"\n", end)
    have = size - (len(head) if newline < 0 else newline + 1)
    lines = [line.split() for line in head[:end].decode("ascii", "replace").splitlines()]
    ascii_format = any(w[:2] == ["format", "ascii"] for w in lines)
    need = 0
    for name, count, row_bytes in _element_rows(lines, ascii_format):
        need += count * row_bytes
        if need > have:
            return name, count, need, have
    return None


def _element_rows(lines: list[list[str]], ascii_format: bool) -> list[tuple[str, int, int]]:
    """[(element, row count, least bytes per row)] of a header's split lines."""
    rows: list[list] = []
    for words in lines:
        if words[:1] == ["element"]:
            if len(words) != 3 or not words[2].isdigit():
                raise MalformedPlyHeader(f"bad element line {' '.join(words)!r}")
            rows.append([words[1], int(words[2]), 0])
        elif words[:1] == ["property"]:
            if not rows or len(words) < 3:
                raise MalformedPlyHeader(f"bad property line {' '.join(words)!r}")
            scalar = words[2] if words[1] == "list" else words[1]
            rows[-1][2] += 2 if ascii_format else _SCALAR_BYTES.get(scalar, 1)
    return [tuple(r) for r in rows]


def check_ply_size(path: str | Path, fix: str) -> None:
    """DynaError when the header's element counts need more bytes than the file has after
    it (`ply_shortfall`). A missing file or a header this cannot parse is left to the
    reader's own error."""
    try:
        short = ply_shortfall(path)
    except (OSError, MalformedPlyHeader):
        return
    if short is not None:
        name, count, need, have = short
        raise DynaError(f"the header declares {count} '{name}' rows, which need at least {need} "
                        f"bytes, but {have} follow the header", path=Path(path), fix=fix)
