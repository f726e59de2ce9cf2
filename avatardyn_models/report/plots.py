"""Line charts of metric series (losses, tracking errors) as report `Plot`s."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from avatardyn_models.report.embed import figure_png
from avatardyn_models.report.model import Plot

Series = Sequence[float] | tuple[Sequence[float], Sequence[float]]


def _xy(values: Series) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(values, tuple) and len(values) == 2 and np.ndim(values[0]) == 1:
        return np.asarray(values[0], np.float64), np.asarray(values[1], np.float64)
    y = np.asarray(values, np.float64)
    return np.arange(len(y), dtype=np.float64), y


def series_plot(
    series: Mapping[str, Series],
    *,
    title: str = "",
    xlabel: str = "step",
    ylabel: str = "",
    log_y: bool = False,
    caption: str = "",
    size: tuple[float, float] = (6.4, 3.4),
    dpi: int = 120,
) -> Plot:
    """A `Plot` of named series, one line each.

    Each value is either y [N] (plotted against 0..N-1) or a tuple (x [N], y [N]).
    The PNG is rendered now, so the returned Plot holds bytes, not a live figure.
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=size, layout="constrained")
    axes = figure.add_subplot()
    for name, values in series.items():
        x, y = _xy(values)
        axes.plot(x, y, label=name, linewidth=1.6)
    if log_y:
        axes.set_yscale("log")
    axes.set(title=title, xlabel=xlabel, ylabel=ylabel)
    axes.grid(alpha=0.3)
    if len(series) > 1:
        axes.legend(frameon=False)
    return Plot(figure_png(figure, dpi), caption=caption, dpi=dpi)
