"""Reading still images of a capture as sRGB uint8: JPEG/PNG/TIFF, OpenEXR and camera RAW.

Every reader returns an [H, W, 3] uint8 RGB array in sRGB. Linear sources (EXR, RAW) are
encoded with the sRGB transfer function (IEC 61966-2-1), not a plain gamma, so a texel
that was 0.5 linear lands where every sRGB viewer expects it. A file that cannot be
decoded raises `IngestError` naming the file and what to do about it. JPEG, PNG, BMP and
TIFF files are decoded by what their first bytes say they are, not by their extension (a
PNG saved as `.jpg` is read as the PNG it is), and a JPEG whose data libjpeg has to patch
up (a cut file, damaged scan data) is an error, not an image with a grey band.

`image_size` and `check_complete` only touch headers and file tails: ingest runs them on
every file before it writes anything, so they must stay cheap.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dynahuman_tools.errors import IngestError

STANDARD_EXTS = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff")
EXR_EXTS = (".exr",)
RAW_EXTS = (".dng", ".cr2", ".cr3", ".nef", ".arw", ".raf", ".orf", ".rw2", ".pef", ".srw", ".iiq")
IMAGE_EXTS = STANDARD_EXTS + EXR_EXTS + RAW_EXTS

# Linear RAW output with a fixed scale: no auto-brightening and no content-dependent
# maximum adjustment (LibRaw's default `adjust_maximum_thr` rescales by the brightest
# pixels), so the same scene radiance gives the same value in every frame and camera.
RAW_LINEAR_PARAMS = {
    "gamma": (1, 1),
    "no_auto_bright": True,
    "output_bps": 16,
    "use_camera_wb": True,
    "use_auto_wb": False,
    "adjust_maximum_thr": 0.0,
}

_FIX_REEXPORT = "re-export or re-copy the file from the capture (it is truncated or corrupt)"

# Magic numbers of the formats `read_standard` decodes; the first 8 bytes tell them apart.
_MAGIC = (
    (b"\xff\xd8\xff", "jpeg"),
    (b"\x89PNG\r\n\x1a\n", "png"),
    (b"BM", "bmp"),
    (b"II*\x00", "tiff"),
    (b"MM\x00*", "tiff"),
)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Encode linear values [...] in [0, 1] with the sRGB transfer; output in [0, 1]."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """Inverse of `linear_to_srgb`, [...] in [0, 1]."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


# 16-bit linear → 8-bit sRGB lookup: RAW frames are 16-bit, and a table lookup is ~10×
# faster than evaluating the power per pixel.
_LUT16 = np.round(linear_to_srgb(np.arange(65536) / 65535.0) * 255).astype(np.uint8)


def linear16_to_srgb8(rgb16: np.ndarray) -> np.ndarray:
    """[H, W, 3] uint16 linear → [H, W, 3] uint8 sRGB."""
    return _LUT16[np.asarray(rgb16, dtype=np.uint16)]


def linear_float_to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """[H, W, 3] float linear (1.0 = white, larger values clip) → [H, W, 3] uint8 sRGB."""
    rgb = np.nan_to_num(np.asarray(rgb, dtype=np.float32), nan=0.0, posinf=1.0, neginf=0.0)
    return np.round(linear_to_srgb(rgb) * 255).astype(np.uint8)


def read_image(path: str | Path, *, raw_white_balance: tuple[float, ...] | None = None) -> np.ndarray:
    """Read any supported still image as [H, W, 3] uint8 sRGB.

    `raw_white_balance` (4 multipliers, R G B G) replaces the camera's as-shot white
    balance for RAW files, to force one balance across cameras.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext in EXR_EXTS:
        return read_exr(path)
    if ext in RAW_EXTS:
        return read_raw(path, white_balance=raw_white_balance)
    if ext in STANDARD_EXTS:
        return read_standard(path)
    raise IngestError(
        f"unsupported image type '{ext}'",
        path=path,
        fix=f"convert it to one of {', '.join(IMAGE_EXTS)}",
    )


def sniff_format(head: bytes) -> str | None:
    """`jpeg`, `png`, `bmp` or `tiff` from a file's first 8 bytes; None for anything else."""
    return next((name for magic, name in _MAGIC if head.startswith(magic)), None)


def file_format(path: str | Path) -> str | None:
    """`sniff_format` of the file at `path` (reads 8 bytes)."""
    with open(path, "rb") as f:
        return sniff_format(f.read(8))


def decode_jpeg(data: bytes | np.ndarray, path: str | Path) -> np.ndarray:
    """A JPEG stream → [H, W, 3] uint8 RGB (gray and CMYK converted, EXIF orientation ignored).

    libjpeg patches damaged data and only prints a warning (a file cut short and ended
    with an end marker decodes with its missing part flat grey, and OpenCV and Pillow
    return that image); simplejpeg's strict mode turns every such warning into an error.
    """
    # Imported here like OpenEXR and rawpy: importing `dynahuman_tools.ingest` (for its
    # video helpers) must not need every decoder.
    import simplejpeg

    try:
        return simplejpeg.decode_jpeg(data, colorspace="RGB", strict=True)
    except ValueError as e:
        raise IngestError(f"damaged JPEG data (libjpeg: {e})", path=path, fix=_FIX_REEXPORT) from e


def read_standard(path: str | Path) -> np.ndarray:
    """JPEG/PNG/BMP/TIFF → [H, W, 3] uint8 RGB; 16-bit is scaled, gray is expanded, alpha dropped.

    EXIF orientation is ignored: calibrations describe the sensor's pixel grid, which is
    also what `image_size` reports.
    """
    path = Path(path)
    data = np.fromfile(path, dtype=np.uint8) if path.is_file() else None
    if data is None:
        raise IngestError("image file not found", path=path, fix="check the capture folder")
    if sniff_format(data[:8].tobytes()) == "jpeg":
        return decode_jpeg(data, path)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise IngestError("cannot decode the image", path=path, fix=_FIX_REEXPORT)
    if img.dtype == np.uint16:
        img = np.round(img.astype(np.float32) * (255.0 / 65535.0)).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise IngestError(
            f"unsupported pixel type {img.dtype}", path=path, fix="save it as 8- or 16-bit"
        )
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)


def read_exr(path: str | Path) -> np.ndarray:
    """OpenEXR (linear, any float type) → [H, W, 3] uint8 sRGB.

    Takes the `R G B` channels, or those of the single layer holding `<layer>.R/G/B`,
    or a gray `Y` channel.
    """
    import OpenEXR

    path = Path(path)
    try:
        channels = OpenEXR.File(str(path), separate_channels=True).channels()
    except Exception as e:  # OpenEXR raises plain RuntimeError/OSError on bad files
        raise IngestError(f"cannot read the EXR file ({e})", path=path, fix=_FIX_REEXPORT) from e
    pixels = {name: ch.pixels for name, ch in channels.items()}
    rgb = _exr_rgb(pixels, path)
    return linear_float_to_srgb8(rgb)


def _exr_rgb(pixels: dict[str, np.ndarray], path: Path) -> np.ndarray:
    if all(c in pixels for c in "RGB"):
        return np.stack([pixels[c] for c in "RGB"], axis=-1)
    layers = sorted({n.rsplit(".", 1)[0] for n in pixels if n.endswith((".R", ".G", ".B"))})
    layers = [lay for lay in layers if all(f"{lay}.{c}" in pixels for c in "RGB")]
    if len(layers) == 1:
        return np.stack([pixels[f"{layers[0]}.{c}"] for c in "RGB"], axis=-1)
    if "Y" in pixels:
        return np.repeat(pixels["Y"][:, :, None], 3, axis=2)
    raise IngestError(
        f"no colour channels to read (channels: {', '.join(sorted(pixels))}; "
        f"RGB layers: {', '.join(layers) or 'none'})",
        path=path,
        fix="export the EXR with R, G, B channels (or a single <layer>.R/G/B layer)",
    )


def read_raw(path: str | Path, *, white_balance: tuple[float, ...] | None = None) -> np.ndarray:
    """Camera RAW → [H, W, 3] uint8 sRGB via LibRaw's linear 16-bit output."""
    import rawpy

    path = Path(path)
    try:
        with rawpy.imread(str(path)) as raw:
            rgb16 = raw_to_linear16(raw, white_balance=white_balance)
    except (rawpy.LibRawError, OSError) as e:
        raise IngestError(f"cannot decode the RAW file ({e})", path=path, fix=_FIX_REEXPORT) from e
    return linear16_to_srgb8(rgb16)


def raw_to_linear16(raw, *, white_balance: tuple[float, ...] | None = None) -> np.ndarray:
    """Linear [H, W, 3] uint16 from an open `rawpy.RawPy` with a content-independent scale."""
    params = dict(RAW_LINEAR_PARAMS)
    if white_balance is not None:
        params.update(use_camera_wb=False, user_wb=list(white_balance))
    return raw.postprocess(**params)


def image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) of an image file from its header, without decoding the pixels."""
    path = Path(path)
    ext = path.suffix.lower()
    try:
        if ext in EXR_EXTS:
            return _exr_size(path)
        if ext in RAW_EXTS:
            return _raw_size(path)
        from PIL import Image

        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except IngestError:
        raise
    except FileNotFoundError as e:
        raise IngestError("image file not found", path=path, fix="check the capture folder") from e
    except Exception as e:  # PIL.UnidentifiedImageError, OSError, LibRaw errors
        raise IngestError(f"cannot read the image header ({e})", path=path, fix=_FIX_REEXPORT) from e


def _exr_size(path: Path) -> tuple[int, int]:
    import OpenEXR

    header = OpenEXR.File(str(path), header_only=True).header()
    (x0, y0), (x1, y1) = header["dataWindow"]
    return int(x1 - x0 + 1), int(y1 - y0 + 1)


def _raw_size(path: Path) -> tuple[int, int]:
    import rawpy

    with rawpy.imread(str(path)) as raw:
        s = raw.sizes
        # LibRaw flips 5 and 6 rotate by 90°: postprocess() then swaps width and height.
        return (s.height, s.width) if s.flip in (5, 6) else (s.width, s.height)


def check_complete(path: str | Path) -> None:
    """Raise `IngestError` if a JPEG or PNG file visibly ends early (a cut copy/download).

    Looks only at the file's first and last bytes (the format, then the JPEG end-of-image
    marker or the PNG IEND chunk), so it can run on every frame before ingest writes
    anything; damage inside a file is caught when the frame is decoded.
    """
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        kind = sniff_format(f.read(8))
        f.seek(max(0, size - 12))
        tail = f.read()
    # JPEG writers may pad after EOI; PNG ends with the 12-byte IEND chunk.
    if kind == "jpeg" and b"\xff\xd9" not in tail:
        end = "no JPEG end marker"
    elif kind == "png" and tail[-8:-4] != b"IEND":
        end = "no PNG IEND chunk"
    else:
        return
    raise IngestError(f"the file is truncated ({size} bytes, {end})", path=path, fix=_FIX_REEXPORT)
