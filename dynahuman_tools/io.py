"""Atomic file writes: write to a temporary name in the same folder, then rename.

A crash (or kill -9) mid-write leaves either the old file or the new one, never a
half-written file under the final name. Temp names start with `.tmp-` so a cleanup
can find strays. `read_npz` is the reading side of `write_npz`: no pickles, and a damaged
file is a DynaError naming it, not a zipfile traceback.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from dynahuman_tools.errors import DynaError

TEMP_PREFIX = ".tmp-"


def _file_mode() -> int:
    """The mode `open()` would give a new file (0666 less the umask); mkstemp uses 0600."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


_FILE_MODE = _file_mode()


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` if the block succeeds.

    The temporary file keeps `path`'s suffix so libraries that pick a format from the
    extension (cv2.imwrite, np.savez) write the right thing.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TEMP_PREFIX, suffix=path.suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, _FILE_MODE)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes(path: str | Path, data: bytes) -> None:
    """Atomically write `data` to `path`, flushed to disk before the rename."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def write_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """Atomically write an uncompressed `.npz` that loads with `allow_pickle=False`."""
    for name, a in arrays.items():
        if np.asarray(a).dtype == object:
            raise TypeError(f"array '{name}' has dtype object; it would need pickle to load")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())


def remove_stray_temps(folder: str | Path) -> int:
    """Delete `.tmp-*` files left by a killed process under `folder`; return how many."""
    n = 0
    for p in Path(folder).rglob(f"{TEMP_PREFIX}*"):
        if p.is_file():
            p.unlink()
            n += 1
    return n


def read_npz(path: str | Path, *, fix: str, keys: set[str] | None = None,
             error: type[DynaError] = DynaError) -> dict[str, np.ndarray]:
    """The arrays of the `.npz` at `path` (only those in `keys`, when given), never unpickled.

    A missing file, a file that is not a complete `.npz` (truncated, not a zip, a corrupt
    member) or an array stored as Python objects (a pickle) raises `error` naming the
    file, the array and `fix`.
    """
    path = Path(path)
    if not path.is_file():
        raise error("file not found", path=path, fix=fix)
    key = None
    try:
        loaded = np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise error("a single array (.npy), not an .npz archive of named arrays", path=path, fix=fix)
        with loaded as z:
            arrays = {}
            for key in z.files:
                if keys is None or key in keys:
                    arrays[key] = z[key]
                    if not isinstance(arrays[key], np.ndarray):  # a member not in .npy format
                        raise error(f"member '{key}' is not a .npy array", path=path, fix=fix)
            return arrays
    except ValueError as e:
        if key is not None and "allow_pickle" in str(e):
            raise error(f"array '{key}' holds Python objects (a pickle), which are never loaded "
                        "from data files", path=path, fix=fix) from None
        if key is None:  # np.load found neither a zip nor a .npy header
            raise error("not an .npz archive (no zip header)", path=path, fix=fix) from None
        raise _damaged(path, key, e, fix, error) from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        raise _damaged(path, key, e, fix, error) from None


def _damaged(path: Path, key: str | None, e: Exception, fix: str, error: type[DynaError]) -> DynaError:
    where = "" if key is None else f" (array '{key}')"
    kind = "zlib.error" if isinstance(e, zlib.error) else type(e).__name__
    return error(f"damaged or truncated .npz archive{where}: {kind}: {e}", path=path, fix=fix)
