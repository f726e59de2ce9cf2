"""Unpickling that rebuilds plain data only, for the few formats that ship as pickles.

A pickle names the functions it calls to rebuild its objects, so `pickle.load` on a file
from a capture can run anything (`os.system`, `builtins.exec`). `load_npy` reads a
`.npy` file, and `restricted_load` a pickle stream, rebuilding only what pickle builds
without a global (dicts, lists, tuples, str, bytes, numbers, None) plus numpy arrays,
dtypes and scalars; any other global is refused with a DynaError naming the file and it.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy._core.multiarray import _reconstruct, scalar
from numpy._core.numeric import _frombuffer
from numpy.lib import format as npy_format

from dynahuman_tools.errors import DynaError


def _latin1_bytes(text: str, encoding: str = "latin1") -> bytes:
    """`_codecs.encode` as protocol-2 pickles of Python 3 use it: bytes spelled as latin-1
    text. Only that codec is allowed, not the whole codec registry."""
    if encoding != "latin1":
        raise pickle.UnpicklingError(f"_codecs.encode with codec {encoding!r}")
    return text.encode("latin1")


# The globals numpy's array pickles name (numpy 1.x spells the module numpy.core, 2.x
# numpy._core; protocol 5 uses _frombuffer), all mapped to the functions they denote.
ALLOWED_GLOBALS = {
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    **{(f"numpy.{core}.multiarray", "_reconstruct"): _reconstruct for core in ("core", "_core")},
    **{(f"numpy.{core}.multiarray", "scalar"): scalar for core in ("core", "_core")},
    **{(f"numpy.{core}.numeric", "_frombuffer"): _frombuffer for core in ("core", "_core")},
    ("_codecs", "encode"): _latin1_bytes,
}

_FIX = "a data file may hold only arrays, dicts, lists and strings: re-download it from its source"


class _Refused(pickle.UnpicklingError):
    """A global outside `ALLOWED_GLOBALS`; carries its dotted name."""


class _DataUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        try:
            return ALLOWED_GLOBALS[(module, name)]
        except KeyError:
            raise _Refused(f"{module}.{name}") from None

    def persistent_load(self, pid):
        raise _Refused(f"persistent id {pid!r}")


def restricted_load(handle: BinaryIO, *, path: str | Path) -> object:
    """Unpickle one object from `handle` (read from `path`) with only `ALLOWED_GLOBALS`.

    Strings of Python 2 pickles are decoded as latin-1, as numpy does for their arrays.
    """
    try:
        return _DataUnpickler(handle, encoding="latin1").load()
    except _Refused as e:
        raise DynaError(f"refused to unpickle {e}: data files may not run code",
                        path=path, fix=_FIX) from None
    except Exception as e:  # any failure on untrusted bytes means "not readable data"
        raise DynaError(f"not a readable pickle ({type(e).__name__}: {e})", path=path,
                        fix="check the file for truncation; re-copy it from the source") from None


def load_npy(path: str | Path) -> np.ndarray:
    """The array of a `.npy` file; an object array is unpickled by `restricted_load`."""
    path = Path(path)
    try:
        data = path.read_bytes()
        handle = io.BytesIO(data)
        if not _header_dtype(handle).hasobject:
            return np.load(io.BytesIO(data), allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise DynaError(f"not a readable .npy file ({e})", path=path,
                        fix="check the file for truncation; re-copy it from the source") from None
    array = restricted_load(handle, path=path)
    if not isinstance(array, np.ndarray):
        raise DynaError(f"the pickle holds a {type(array).__name__}, not an array", path=path, fix=_FIX)
    return array


def _header_dtype(handle: BinaryIO) -> np.dtype:
    """The dtype in the `.npy` header, leaving `handle` at the start of the data."""
    version = npy_format.read_magic(handle)
    read_header = {(1, 0): npy_format.read_array_header_1_0,
                   (2, 0): npy_format.read_array_header_2_0}.get(version)
    if read_header is None:
        raise ValueError(f"unsupported .npy format version {version}")
    return read_header(handle)[2]
