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


def check_ply_size(path: str | Path, fix: str) -> None:
    """DynaError when the header's element counts need more bytes than the file has after
    it: an ASCII row at least 2 bytes per property (a digit and a separator), a binary row
    its scalars' sizes (a list at least its length field). A header this cannot parse is
    left to plyfile's own error."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(_MAX_HEADER)
            size = os.fstat(f.fileno()).st_size
    except OSError:
        return  # the reader names the missing or unreadable file
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return
    newline = head.find(b"\n", end)
    have = size - (len(head) if newline < 0 else newline + 1)
    lines = [line.split() for line in head[:end].decode("ascii", "replace").splitlines()]
    ascii_format = any(w[:2] == ["format", "ascii"] for w in lines)
    need, rows = 0, []
    for words in lines:
        if words[:1] == ["element"] and len(words) == 3 and words[2].isdigit():
            rows.append([words[1], int(words[2]), 0])
        elif words[:1] == ["property"] and rows and len(words) >= 3:
            scalar = words[2] if words[1] == "list" else words[1]
            rows[-1][2] += 2 if ascii_format else _SCALAR_BYTES.get(scalar, 1)
    for name, count, row_bytes in rows:
        need += count * row_bytes
        if need > have:
            raise DynaError(f"the header declares {count} '{name}' rows, which need at least {need} "
                            f"bytes, but {have} follow the header", path=path, fix=fix)
