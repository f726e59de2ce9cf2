"""Render a `Report` to one self-contained HTML page and write it atomically."""

from __future__ import annotations

import math
from functools import singledispatch
from html import escape
from pathlib import Path

import numpy as np

from avatardyn_models.report import embed
from avatardyn_models.report.model import (
    Cell,
    Html,
    Image,
    ImageStrip,
    Plot,
    Report,
    Section,
    Table,
    Video,
    VideoRow,
)
from avatardyn_models.report.style import CONTENT_SECURITY_POLICY, CSS, JS
from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import write_text

NO_VALUE = "\u2014"
_BEST_ATTR = ' class="best"'


def _figure(body: str, caption: str, kind: str) -> str:
    caption_html = f"<figcaption>{escape(caption)}</figcaption>" if caption else ""
    return f'<figure class="{kind}">{body}{caption_html}</figure>'


def _video_tag(video: Video, *, lead: bool = True) -> str:
    src = embed.video_uri(video.source, video.fps)
    playback = "controls autoplay " if lead else ""
    return f'<video {playback}muted loop playsinline preload="auto" src="{src}"></video>'


@singledispatch
def render_item(item) -> str:
    """HTML of one report item."""
    raise DynaError(
        f"a report section cannot hold a {type(item).__name__}",
        fix="use Image, ImageStrip, Video, VideoRow, Table, Plot or Html items",
    )


@render_item.register
def _(item: Image) -> str:
    img = f'<img src="{embed.image_uri(item.source)}" alt="{escape(item.caption)}">'
    return _figure(img, item.caption, "image")


@render_item.register
def _(item: ImageStrip) -> str:
    if item.labels and len(item.labels) != len(item.images):
        raise DynaError(
            f"an ImageStrip has {len(item.images)} images but {len(item.labels)} labels",
            fix="give one label per image, or none",
        )
    labels = list(item.labels) or [""] * len(item.images)
    thumbs = "".join(
        f'<div><img src="{embed.image_uri(source)}" alt="{escape(label)}">{escape(label)}</div>'
        for source, label in zip(item.images, labels)
    )
    body = f'<div class="strip" style="--thumb-height: {int(item.height)}px">{thumbs}</div>'
    return _figure(body, item.caption, "image-strip")


@render_item.register
def _(item: Video) -> str:
    return _figure(_video_tag(item), item.caption, "video")


@render_item.register
def _(item: VideoRow) -> str:
    cells = "".join(
        f"<div>{_video_tag(video, lead=i == 0)}{escape(video.caption)}</div>"
        for i, video in enumerate(item.videos)
    )
    style = f' style="grid-template-columns: repeat({int(item.columns)}, 1fr)"' if item.columns > 0 else ""
    return _figure(f'<div class="video-row"{style}>{cells}</div>', item.caption, "video-row-figure")


@render_item.register
def _(item: Plot) -> str:
    img = f'<img src="{embed.plot_uri(item.source, item.dpi)}" alt="{escape(item.caption)}">'
    return _figure(img, item.caption, "plot")


@render_item.register
def _(item: Html) -> str:
    if not item.iframe:
        return _figure(item.raw, item.caption, "html")
    frame = (
        f'<iframe sandbox="allow-scripts" style="height: {int(item.height)}px" '
        f'srcdoc="{escape(item.raw, quote=True)}"></iframe>'
    )
    return _figure(frame, item.caption, "html")


def _number(value: Cell) -> float | None:
    """The value as a finite float, or None when it is not a number to rank."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def format_cell(value: Cell, spec: str | None = None) -> str:
    """Text of a table cell: ints as is, floats with `spec` (default 4 significant digits,
    no exponent from 10⁴ on), None/NaN as an em dash."""
    if value is None or (isinstance(value, (float, np.floating)) and math.isnan(value)):
        return NO_VALUE
    if isinstance(value, (float, np.floating)):
        return format(float(value), spec or (",.0f" if abs(value) >= 1e4 else ".4g"))
    return str(value)


def _best_rows(table: Table, column: int, mode: str) -> set[int]:
    values = {r: _number(row[column]) for r, row in enumerate(table.rows)}
    ranked = {r: v for r, v in values.items() if v is not None}
    if not ranked:
        return set()
    target = max(ranked.values()) if mode == "max" else min(ranked.values())
    return {r for r, v in ranked.items() if v == target}


def _check_table(table: Table) -> None:
    for r, row in enumerate(table.rows):
        if len(row) != len(table.columns):
            raise DynaError(
                f"table row {r} has {len(row)} cells but the table has {len(table.columns)} "
                f"columns ({', '.join(table.columns)})", fix="give every row one cell per column",
            )
    for name, mode in table.best.items():
        if name not in table.columns:
            raise DynaError(
                f"Table.best names column '{name}' that the table does not have",
                fix=f"use one of: {', '.join(table.columns)}",
            )
        if mode not in ("max", "min"):
            raise DynaError(f"Table.best['{name}'] is '{mode}'", fix="use 'max' or 'min'")


@render_item.register
def _(item: Table) -> str:
    _check_table(item)
    columns = list(item.columns)
    best = {columns.index(n): _best_rows(item, columns.index(n), m) for n, m in item.best.items()}
    head = "".join(f'<th scope="col">{escape(c)}</th>' for c in columns)
    rows = []
    for r, row in enumerate(item.rows):
        cells = "".join(
            f"<td{_BEST_ATTR if r in best.get(c, ()) else ''}>"
            f"{escape(format_cell(value, item.formats.get(columns[c])))}</td>"
            for c, value in enumerate(row)
        )
        rows.append(f"<tr>{cells}</tr>")
    table = f'<table><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>'
    return _figure(f'<div class="table-wrap">{table}</div>', item.caption, "table")


def _paragraphs(text: str) -> str:
    blocks = [b.strip() for b in text.split("\n\n") if b.strip()]
    return "".join(f"<p>{escape(b)}</p>" for b in blocks)


def _section(section: Section, anchor: str) -> str:
    items = "".join(render_item(item) for item in section.items)
    return (
        f'<section id="{anchor}"><h2>{escape(section.title)}</h2>'
        f"{_paragraphs(section.text)}{items}</section>"
    )


def render_html(report: Report) -> str:
    """The whole page as a string: every image, video and plot inlined as a data: URI."""
    anchors = [f"section-{i + 1}" for i in range(len(report.sections))]
    nav = "".join(
        f'<a href="#{a}">{escape(s.title)}</a>' for a, s in zip(anchors, report.sections)
    )
    subtitle = f'<p class="subtitle">{escape(report.subtitle)}</p>' if report.subtitle else ""
    body = "".join(_section(s, a) for s, a in zip(report.sections, anchors))
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f'<meta http-equiv="Content-Security-Policy" content="{CONTENT_SECURITY_POLICY}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        '<meta name="color-scheme" content="light dark">'
        f'<link rel="icon" href="data:,"><title>{escape(report.title)}</title>'
        f"<style>{CSS}</style></head>\n<body><header><div><h1>{escape(report.title)}</h1>"
        f"{subtitle}<nav>{nav}</nav></div></header>\n<main>{body}</main>\n"
        f"<script>{JS}</script></body></html>\n"
    )


def write_report(path: str | Path, report: Report) -> Path:
    """Write `report` as one self-contained HTML file at `path` (atomically); return the path.

    The page loads nothing else: images, plots and videos are data: URIs (videos a browser
    may not play are transcoded to H.264 MP4, see `embed`), and its Content-Security-Policy
    blocks every network request, including from embedded `Html` items.
    """
    path = Path(path)
    write_text(path, render_html(report))
    return path
