"""Charts (learning curves, TR against fine-tuning steps, ...) drawn with matplotlib's Agg
backend: ticks, axis labels and a legend box, as a PNG and a PDF beside it so that a figure
can go into a paper. Map pictures and video overlays stay OpenCV's (``sim.pictures.plot2d``,
``sim.simulator.render``); matplotlib is imported only when a chart is drawn."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.pictures.plot2d import PATH_COLORS

DPI = 100


def _figure(series: dict, title: str, xlabel: str, ylim, size, ylabel: str):
    from matplotlib.figure import Figure  # no pyplot: no global backend, no GUI

    w, h = size
    fig = Figure(figsize=(w / DPI, h / DPI), dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    y0, y1 = ylim
    for k, (name, (x, y)) in enumerate(series.items()):
        col = tuple(c / 255 for c in PATH_COLORS[k % len(PATH_COLORS)])
        yv = np.clip(np.asarray(y, float), y0, y1)  # off-range values sit on the edge
        ax.plot(np.asarray(x, float), yv, color=col, linewidth=2.5, marker="o",
                markersize=5, label=name, antialiased=False)
    ax.set_ylim(y0 - 0.02 * (y1 - y0), y1 + 0.02 * (y1 - y0))
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, alpha=0.3)
    if series:
        ax.legend(fontsize=7, frameon=True)
    return fig


def line_chart(series: dict, title: str = "", xlabel: str = "", ylim=(0.0, 1.0),
               size=(480, 320), ylabel: str = "") -> np.ndarray:
    """An ``(h, w, 3)`` uint8 RGB chart of ``{name: (x, y)}`` lines, y clipped to ``ylim``
    (series in ``PATH_COLORS`` order)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = _figure(series, title, xlabel, ylim, size, ylabel)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])


def save_chart(path, series: dict, title: str = "", xlabel: str = "", ylim=(0.0, 1.0),
               size=(480, 320), ylabel: str = "") -> Path:
    """``line_chart`` written to ``path`` (a ``.png``) and the same figure as a PDF beside
    it, each atomically (temporary file, then rename). Returns the PNG's path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = _figure(series, title, xlabel, ylim, size, ylabel)
    for out in (path, path.with_suffix(".pdf")):
        tmp = out.with_name(f".{out.name}.tmp")
        fig.savefig(tmp, format=out.suffix.lstrip(".") or "png", dpi=DPI)
        tmp.replace(out)
    return path
