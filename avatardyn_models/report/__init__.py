"""Self-contained HTML reports: one file, every asset embedded, nothing loaded from the network.

    from avatardyn_models.report import Report, Section, Image, VideoRow, Video, Table, write_report

    write_report(out / "report.html", Report("Dynamize", sections=[
        Section("Renders", items=[VideoRow([Video(a, "static LBS"), Video(b, "ours")])]),
        Section("Metrics", items=[Table(["method", "PSNR"], [["ours", 28.1]], best={"PSNR": "max"})]),
    ]))
"""

from avatardyn_models.report.model import (
    Html,
    Image,
    ImageStrip,
    Item,
    Plot,
    Report,
    Section,
    Table,
    Video,
    VideoRow,
)
from avatardyn_models.report.page import render_html, write_report
from avatardyn_models.report.plots import series_plot

__all__ = [
    "Html", "Image", "ImageStrip", "Item", "Plot", "Report", "Section", "Table", "Video",
    "VideoRow", "render_html", "series_plot", "write_report",
]
