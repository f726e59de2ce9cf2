"""Multi-layer OpenEXR files: the on-disk form of textures (``textures/<frame>.exr``).

A file holds named *layers*, each an [H,W,C] array stored as channels
``<layer>.<channel>`` (``color.R``, ``color.G``, ``color.B``, ``normal.X``, …); a layer
named ``""`` stores bare channel names (``R``, ``G``, ``B``), as plain RGB EXRs do.
EXR sorts channels by name, so the writer records each layer's channel order in the
header attribute ``dyna.channels``; files from elsewhere are read in the order
R, G, B, A, X, Y, Z, then by name.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import OpenEXR
import torch

from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import atomic_path

COMPRESSIONS = {
    "zip": OpenEXR.ZIP_COMPRESSION,
    "dwab": OpenEXR.DWAB_COMPRESSION,
    "none": OpenEXR.NO_COMPRESSION,
}
DEFAULT_CHANNELS = {"color": "RGB", "normal": "XYZ", "position": "XYZ", "": "RGB"}
CHANNEL_ORDER_ATTRIBUTE = "dyna.channels"
_CANONICAL = "RGBAXYZ"
_HALF_MAX = float(np.finfo(np.float16).max)
_RESERVED = {"channels", "compression", "dataWindow", "displayWindow", "lineOrder",
             "pixelAspectRatio", "screenWindowCenter", "screenWindowWidth", "type",
             CHANNEL_ORDER_ATTRIBUTE}

Layer = np.ndarray | tuple[np.ndarray, str | Sequence[str]]


def write_exr(
    path: str | Path,
    layers: Mapping[str, Layer],
    *,
    compression: str = "zip",
    half: bool = True,
    attributes: Mapping[str, str] | None = None,
) -> None:
    """Write layers to one single-part scanline EXR, atomically.

    layers: name → [H,W,C] array, or name → (array, channel names) where the names are a
    string of one-letter channels (``"RGB"``) or a sequence of names. A bare array takes
    :data:`DEFAULT_CHANNELS` for its layer name. All layers share H and W.
    compression: "zip" (lossless), "dwab" (lossy, smaller) or "none".
    half: store float16 (values must fit: |x| ≤ 65504), else float32.
    attributes: extra string attributes for the header.
    """
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression '{compression}' is not one of {sorted(COMPRESSIONS)}")
    channels, order = _channels(layers, np.float16 if half else np.float32)
    header = {
        "compression": COMPRESSIONS[compression],
        "type": OpenEXR.scanlineimage,
        CHANNEL_ORDER_ATTRIBUTE: order,
    }
    for key, value in (attributes or {}).items():
        if key in _RESERVED or not isinstance(value, str):
            raise ValueError(f"attribute '{key}' is reserved or its value is not a string")
        header[key] = value
    with atomic_path(path) as tmp:
        _encode(tmp, header, channels)


def read_exr(path: str | Path, layers: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """Read layers of an EXR as float32 [H,W,C] arrays, channels in their written order.

    layers: names to read (all when None). Raises DynaError naming the file when it is
    missing, unreadable, or lacks a requested layer.
    """
    header, pixels = _read(path, header_only=False)
    available = _layer_channels(pixels, header.get(CHANNEL_ORDER_ATTRIBUTE))
    wanted = list(available) if layers is None else list(layers)
    missing = [name for name in wanted if name not in available]
    if missing:
        raise DynaError(
            f"EXR has no layer(s) {missing}; it holds {sorted(available)}",
            path=path,
            fix="re-run the stage that writes this file, or ask for one of the layers it holds",
        )
    return {
        name: _as_float32(np.stack([pixels[_channel_name(name, c)] for c in available[name]], -1))
        for name in wanted
    }


def read_exr_planes(path: str | Path, layers: Iterable[str]) -> np.ndarray:
    """The channels of `layers`, in order, as one float32 [C, H, W] array.

    The layout texture readers want (channel planes stacked before the one conversion to
    float32), which keeps a texture video's reads near the decoder's speed.
    """
    header, pixels = _read(path, header_only=False)
    available = _layer_channels(pixels, header.get(CHANNEL_ORDER_ATTRIBUTE))
    layers = list(layers)
    missing = [name for name in layers if name not in available]
    if missing:
        raise DynaError(
            f"EXR has no layer(s) {missing}; it holds {sorted(available)}",
            path=path,
            fix="re-run the stage that writes this file, or ask for one of the layers it holds",
        )
    names = [_channel_name(layer, c) for layer in layers for c in available[layer]]
    return _as_float32(np.stack([pixels[name] for name in names]))


def read_exr_attributes(path: str | Path) -> dict[str, str]:
    """The string attributes of an EXR header (reads the header only)."""
    header, _ = _read(path, header_only=True)
    return {k: v for k, v in header.items() if isinstance(v, str) and k not in _RESERVED}


def exr_layers(path: str | Path) -> dict[str, tuple[str, ...]]:
    """Layer name → channel names of an EXR (reads the header only)."""
    header, _ = _read(path, header_only=True)
    names = [ch.name for ch in header["channels"]]
    return _layer_channels(names, header.get(CHANNEL_ORDER_ATTRIBUTE))


def _channels(layers: Mapping[str, Layer], dtype: type) -> tuple[dict[str, np.ndarray], str]:
    """Flatten layers into EXR channel arrays + the ``dyna.channels`` order string."""
    if not layers:
        raise ValueError("no layers to write")
    channels: dict[str, np.ndarray] = {}
    order = []
    size = None
    for name, layer in layers.items():
        array, names = layer if isinstance(layer, tuple) else (layer, DEFAULT_CHANNELS.get(name))
        array = np.asarray(array)
        if names is None:
            raise ValueError(f"layer '{name}' needs channel names: pass (array, 'RGB')")
        names = tuple(names)
        if array.ndim != 3 or array.shape[2] != len(names):
            raise ValueError(
                f"layer '{name}' has shape {array.shape}; expected [H,W,{len(names)}] "
                f"for channels {names}"
            )
        if size is not None and array.shape[:2] != size:
            raise ValueError(f"layer '{name}' is {array.shape[:2]}, other layers are {size}")
        size = array.shape[:2]
        if dtype is np.float16 and np.nanmax(np.abs(array), initial=0.0) > _HALF_MAX:
            raise ValueError(f"layer '{name}' has values beyond ±{_HALF_MAX}: write half=False")
        for k, c in enumerate(names):
            if not c or "." in c or "," in c or ";" in c or "=" in c:
                raise ValueError(f"channel name '{c}' of layer '{name}' is empty or has . , ; =")
            channels[_channel_name(name, c)] = np.ascontiguousarray(array[..., k], dtype)
        order.append(f"{name}={','.join(names)}")
    return channels, ";".join(order)


def _as_float32(array: np.ndarray) -> np.ndarray:
    """float32 copy of decoded pixels; half goes through torch, whose vectorised conversion
    is ~10× numpy's `astype` (the conversion otherwise costs more than the decode)."""
    if array.dtype == np.float16:
        return torch.from_numpy(np.ascontiguousarray(array)).float().numpy()
    return array.astype(np.float32)


def _channel_name(layer: str, channel: str) -> str:
    return f"{layer}.{channel}" if layer else channel


def _layer_channels(names: Iterable[str], order: str | None) -> dict[str, tuple[str, ...]]:
    """Group EXR channel names by layer, in written order (``order``) or canonical order."""
    if order:
        recorded = dict(item.split("=", 1) for item in order.split(";"))
        return {layer: tuple(chs.split(",")) for layer, chs in recorded.items()}
    grouped: dict[str, list[str]] = {}
    for full in names:
        layer, _, channel = full.rpartition(".")
        grouped.setdefault(layer, []).append(channel)

    def rank(channel: str) -> tuple[int, str]:
        return (_CANONICAL.index(channel) if channel in _CANONICAL else len(_CANONICAL), channel)

    return {layer: tuple(sorted(chs, key=rank)) for layer, chs in grouped.items()}


def _read(path: str | Path, *, header_only: bool) -> tuple[dict, dict[str, np.ndarray]]:
    """(header, channel name → pixels) of an EXR; DynaError naming the file on failure."""
    path = Path(path)
    if not path.is_file():
        raise DynaError("EXR file not found", path=path,
                        fix="check the path, or re-run the stage that writes it")
    try:
        exr = OpenEXR.File(str(path), separate_channels=True, header_only=header_only)
        header = exr.header()
        # A truncated file opens, but has no readable part: asking for pixels raises.
        pixels = {} if header_only else {n: ch.pixels for n, ch in exr.channels().items()}
    except (RuntimeError, ValueError) as e:
        raise DynaError(f"not a readable EXR file ({e})", path=path,
                        fix="the file is corrupt or truncated: delete it and re-run the stage "
                        "that writes it") from e
    return header, pixels


def _encode(path: Path, header: dict, channels: dict[str, np.ndarray]) -> None:
    OpenEXR.File(header, channels).write(str(path))
