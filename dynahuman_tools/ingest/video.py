"""Frame-accurate reading of per-camera video files with PyAV.

Frame `i` of a video is the frame shown at time `start + i / fps` (constant frame rate,
as capture rigs record). Reading a run of consecutive frames decodes sequentially —
the fast path ingest uses — and reading one frame seeks to the keyframe before it and
decodes forward to the exact presentation timestamp, so B-frames and long GOPs give
the same pixels as a sequential decode.
"""

from __future__ import annotations

from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Self

import numpy as np

from dynahuman_tools.errors import IngestError

VIDEO_EXTS = (".mp4", ".mov", ".mkv", ".avi", ".webm", ".m4v", ".mts")

_FIX_VIDEO = "re-copy the video from the capture or re-encode it (e.g. ffmpeg -i in.mp4 -c:v libx264 out.mp4)"


class VideoFile:
    """An open video file; use as a context manager.

    Attributes:
        path: the file.
        width, height: frame size in pixels.
        fps: frames per second (the stream's average rate).
        frame_count: number of frames, from the container or, if it does not say, by
            counting packets (no decoding).
    """

    def __init__(self, path: str | Path):
        import av

        self.path = Path(path)
        if not self.path.is_file():
            raise IngestError("video file not found", path=self.path, fix="check the capture folder")
        try:
            self._container = av.open(str(self.path))
            self._stream = self._container.streams.video[0]
        except (av.FFmpegError, IndexError, OSError) as e:
            raise IngestError(f"cannot open the video ({e})", path=self.path, fix=_FIX_VIDEO) from e
        s = self._stream
        s.thread_type = "AUTO"
        rate = s.average_rate or s.guessed_rate or s.base_rate
        if not rate or s.time_base is None:
            self.close()
            raise IngestError("the video has no frame rate", path=self.path, fix=_FIX_VIDEO)
        self.fps = Fraction(rate)
        self._time_base = Fraction(s.time_base)
        self._start = s.start_time or 0
        self.width, self.height = int(s.codec_context.width), int(s.codec_context.height)
        self.frame_count = int(s.frames) or self._count_packets()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._container.close()

    def _count_packets(self) -> int:
        import av

        try:
            n = sum(1 for p in self._container.demux(self._stream) if p.size)
        except av.FFmpegError as e:
            raise IngestError(f"cannot read the video ({e})", path=self.path, fix=_FIX_VIDEO) from e
        self._container.seek(0)
        return n

    def _index_of(self, pts: int) -> int:
        return round((pts - self._start) * self._time_base * self.fps)

    def _pts_of(self, index: int) -> int:
        return self._start + round(index / self.fps / self._time_base)

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (frame index, [H, W, 3] uint8 RGB) for frames start ≤ i < stop, in order."""
        import av

        stop = self.frame_count if stop is None else min(stop, self.frame_count)
        if start >= stop:
            return
        if start > 0:
            self._container.seek(self._pts_of(start), stream=self._stream, backward=True)
        else:
            self._container.seek(0)
        expected = start
        try:
            for frame in self._container.decode(self._stream):
                index = self._index_of(frame.pts) if frame.pts is not None else expected
                if index < start:
                    continue
                if index != expected:
                    raise IngestError(
                        f"frame {expected} is missing from the stream (next frame is {index})",
                        path=self.path,
                        fix="re-encode the video at a constant frame rate (ffmpeg -vsync cfr)",
                    )
                yield index, frame.to_ndarray(format="rgb24")
                expected += 1
                if expected >= stop:
                    return
        except av.FFmpegError as e:
            raise IngestError(
                f"cannot decode frame {expected} ({e})", path=self.path, fix=_FIX_VIDEO
            ) from e
        raise IngestError(
            f"the video ends after frame {expected - 1} but should have {stop} frames",
            path=self.path,
            fix=_FIX_VIDEO,
        )

    def frame(self, index: int) -> np.ndarray:
        """[H, W, 3] uint8 RGB of frame `index` (seek + decode forward)."""
        if not 0 <= index < self.frame_count:
            raise IngestError(
                f"frame {index} is outside the video's {self.frame_count} frames",
                path=self.path,
                fix=f"choose frames in 0:{self.frame_count}",
            )
        return next(self.frames(index, index + 1))[1]


def read_video_frame(path: str | Path, index: int) -> np.ndarray:
    """[H, W, 3] uint8 RGB of frame `index` of a video file (random access)."""
    with VideoFile(path) as v:
        return v.frame(index)


def write_video(
    path: str | Path,
    frames: list[np.ndarray] | np.ndarray,
    *,
    fps: int = 30,
    codec: str = "libx264",
    options: dict[str, str] | None = None,
    pix_fmt: str | None = None,
) -> None:
    """Encode [N, H, W, 3] uint8 RGB frames to a video file (atomically).

    `codec="ffv1"` (in .mkv) or `"libx264rgb"` with `options={"qp": "0"}` is lossless.
    """
    import av

    from dynahuman_tools.io import atomic_path

    frames = np.asarray(frames)
    default_fmt = {"ffv1": "bgr0", "libx264rgb": "rgb24", "png": "rgb24"}.get(codec, "yuv420p")
    with atomic_path(path) as tmp, av.open(str(tmp), "w") as out:
        stream = out.add_stream(codec, rate=fps, options=options or {})
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = pix_fmt or default_fmt
        for rgb in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
