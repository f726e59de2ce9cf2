"""The content of a report: a title, sections, and the items a section shows.

Items hold sources (paths, arrays, PNG bytes, matplotlib figures); nothing is read or
encoded until `write_report`, which embeds every item into one HTML file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

ImageSource = str | Path | np.ndarray
"""A PNG/JPEG/GIF/WebP/SVG file, or pixels: [H, W], [H, W, 3] RGB or [H, W, 4] RGBA,
uint8 or float in [0, 1] (clipped)."""

VideoSource = str | Path | np.ndarray
"""A video file (any container/codec PyAV reads), or frames [N, H, W, 3] uint8 RGB."""

Cell = str | int | float | None


@dataclass
class Image:
    """One picture with a caption."""

    source: ImageSource
    caption: str = ""


@dataclass
class ImageStrip:
    """A row of same-height thumbnails (e.g. frames of a texture video), scrolling sideways.

    `labels` (one per image, optional) are printed under each thumbnail; `height` is the
    thumbnail height in CSS pixels.
    """

    images: Sequence[ImageSource]
    labels: Sequence[str] = ()
    caption: str = ""
    height: int = 160


@dataclass
class Video:
    """One looping, muted video. `fps` is used only when `source` is an array of frames."""

    source: VideoSource
    caption: str = ""
    fps: int = 30


@dataclass
class VideoRow:
    """Videos side by side, played in sync: the first one's controls drive the others.

    `columns`: videos per line (0: as many as fit, each at least 14rem wide); 1 stacks
    wide videos (e.g. a row of tiles each) under one another at full width.
    """

    videos: Sequence[Video]
    caption: str = ""
    columns: int = 0


@dataclass
class Table:
    """A table of values. Floats are printed with `formats[column]` (a format spec, default
    `.4g`); None and NaN print as an em dash. `best` maps a column to "max" or "min": the
    best numeric value(s) of that column are highlighted."""

    columns: Sequence[str]
    rows: Sequence[Sequence[Cell]]
    caption: str = ""
    best: Mapping[str, Literal["max", "min"]] = field(default_factory=dict)
    formats: Mapping[str, str] = field(default_factory=dict)


@dataclass
class Plot:
    """A chart: a PNG file, PNG bytes, or a matplotlib `Figure` (rendered at `dpi`)."""

    source: str | Path | bytes | Any
    caption: str = ""
    dpi: int = 120


@dataclass
class Html:
    """Raw HTML, e.g. a self-contained viewer page.

    With `iframe=True` (default) `raw` is a whole document shown in a sandboxed
    `<iframe srcdoc>` of `height` CSS pixels (scripts run, the report's CSS and JS do not
    leak in or out); with `iframe=False` it is pasted into the page as a fragment.
    """

    raw: str
    caption: str = ""
    iframe: bool = True
    height: int = 540


Item = Image | ImageStrip | Video | VideoRow | Table | Plot | Html


@dataclass
class Section:
    """A titled part of the report; `text` is plain text, blank lines separate paragraphs."""

    title: str
    text: str = ""
    items: list[Item] = field(default_factory=list)


@dataclass
class Report:
    title: str
    subtitle: str = ""
    sections: list[Section] = field(default_factory=list)
