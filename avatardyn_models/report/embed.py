"""Turn item sources into `data:` URIs so the report is one file that loads nothing else.

Videos: chromium (Debian's build included) decodes H.264 in MP4, which is what
`dynahuman_tools.ingest.video.write_video` writes by default, so such files are embedded
byte for byte. Anything a browser may not play — another container (.mkv, .mov, .avi),
another codec (ffv1, png, HEVC) or a non-4:2:0 pixel format (libx264rgb, 4:4:4) — is
transcoded to H.264 yuv420p MP4 first, as are arrays of frames.
"""

from __future__ import annotations

import base64
import io
import tempfile
from pathlib import Path

import numpy as np

from dynahuman_tools.errors import DynaError

IMAGE_MIME = {
    ".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".gif": "image/gif",
    ".webp": "image/webp", ".svg": "image/svg+xml",
}
# container suffix → (mime, codecs every chromium build plays in it)
VIDEO_PLAYABLE = {
    ".mp4": ("video/mp4", {"h264", "av1", "vp9"}),
    ".m4v": ("video/mp4", {"h264", "av1", "vp9"}),
    ".webm": ("video/webm", {"vp8", "vp9", "av1"}),
}
PLAYABLE_PIX_FMTS = {"yuv420p", "yuvj420p"}


def data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _read(path: Path, what: str) -> bytes:
    _require_file(path, what)
    return path.read_bytes()


def _require_file(path: Path, what: str) -> None:
    if not path.is_file():
        raise DynaError(f"{what} file not found", path=path, fix="write it before the report")


def png_bytes(pixels: np.ndarray) -> bytes:
    """PNG of [H, W], [H, W, 3] RGB or [H, W, 4] RGBA pixels (uint8, or float in [0, 1])."""
    from PIL import Image as PILImage

    a = np.asarray(pixels)
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3, 4)):
        raise DynaError(
            f"an image array must be [H, W], [H, W, 3] or [H, W, 4], not {list(a.shape)}",
            fix="pass one image (take frames of a video one by one)",
        )
    if a.dtype != np.uint8:
        a = (np.clip(np.nan_to_num(a.astype(np.float32)), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    buf = io.BytesIO()
    PILImage.fromarray(a[..., 0] if a.ndim == 3 and a.shape[2] == 1 else a).save(buf, "PNG")
    return buf.getvalue()


def image_uri(source) -> str:
    """`data:` URI of an image file (embedded as is) or of pixels (as PNG)."""
    if isinstance(source, np.ndarray):
        return data_uri(png_bytes(source), "image/png")
    path = Path(source)
    mime = IMAGE_MIME.get(path.suffix.lower())
    if mime is None:
        raise DynaError(
            f"images must be {', '.join(IMAGE_MIME)} files, not '{path.suffix}'",
            path=path, fix="convert it to PNG (or pass the pixels as an array)",
        )
    return data_uri(_read(path, "image"), mime)


def figure_png(figure, dpi: int) -> bytes:
    """PNG of a matplotlib Figure (no pyplot state involved)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(figure)
    buf = io.BytesIO()
    figure.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def plot_uri(source, dpi: int) -> str:
    if isinstance(source, bytes):
        return data_uri(source, "image/png")
    if isinstance(source, (str, Path)):
        return image_uri(source)
    return data_uri(figure_png(source, dpi), "image/png")


def _is_playable(path: Path) -> bool:
    import av

    kind = VIDEO_PLAYABLE.get(path.suffix.lower())
    if kind is None:
        return False
    try:
        with av.open(str(path)) as container:
            ctx = container.streams.video[0].codec_context
            return ctx.name in kind[1] and ctx.pix_fmt in PLAYABLE_PIX_FMTS
    except (av.FFmpegError, IndexError, OSError) as e:
        raise DynaError(
            f"cannot read the video ({e})", path=path, fix="re-render it or re-encode it to H.264 MP4"
        ) from e


def _even(frames: np.ndarray) -> np.ndarray:
    """Pad [N, H, W, 3] by edge repetition to even H and W (4:2:0 needs them)."""
    _, h, w, _ = frames.shape
    return np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def h264_mp4(frames: np.ndarray, fps: float) -> bytes:
    """H.264 yuv420p MP4 bytes of [N, H, W, 3] uint8 RGB frames."""
    from dynahuman_tools.ingest.video import write_video

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[3] != 3 or frames.dtype != np.uint8 or len(frames) == 0:
        raise DynaError(
            f"video frames must be a non-empty [N, H, W, 3] uint8 array, not {list(frames.shape)} "
            f"{frames.dtype}", fix="stack RGB uint8 frames with np.stack",
        )
    with tempfile.TemporaryDirectory(prefix="dyna-report-") as tmp:
        out = Path(tmp) / "video.mp4"
        write_video(out, _even(frames), fps=fps, options={"crf": "18"})
        return out.read_bytes()


def _transcode(path: Path) -> bytes:
    from dynahuman_tools.ingest.video import VideoFile

    with VideoFile(path) as video:
        frames = np.stack([rgb for _, rgb in video.frames()])
        return h264_mp4(frames, video.fps)


def video_uri(source, fps: float) -> str:
    """`data:` URI of a video a browser plays (module docstring: when it is transcoded)."""
    if isinstance(source, np.ndarray):
        return data_uri(h264_mp4(source, fps), "video/mp4")
    path = Path(source)
    _require_file(path, "video")
    if _is_playable(path):
        return data_uri(path.read_bytes(), VIDEO_PLAYABLE[path.suffix.lower()][0])
    return data_uri(_transcode(path), "video/mp4")
