"""Paper-ready figure style: IEEE column widths, readable fonts, PNG + PDF, plain log ticks."""

from __future__ import annotations

import contextlib
import math
import types
from collections.abc import Iterator
from pathlib import Path

COLUMN_IN = 3.5  # one IEEE column
DOUBLE_IN = 7.16  # both IEEE columns
PNG_DPI = 300
PNG_COMPRESS_LEVEL = 1
FORMATS = ("png", "pdf")

RC = {
    "font.size": 8.0,
    "axes.titlesize": 8.0,
    "axes.labelsize": 8.0,
    "legend.fontsize": 7.0,
    "xtick.labelsize": 7.0,
    "ytick.labelsize": 7.0,
    "figure.titlesize": 8.5,
    "lines.linewidth": 1.2,
    "lines.markersize": 4.0,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.5,
    "legend.frameon": False,
    "legend.handlelength": 1.8,
    "savefig.dpi": PNG_DPI,
    "pdf.fonttype": 42,  # TrueType in the PDF: editable text, accepted by IEEE PDF eXpress
    "ps.fonttype": 42,
}


def pyplot() -> types.ModuleType:
    """matplotlib's pyplot on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@contextlib.contextmanager
def paper_style() -> Iterator[types.ModuleType]:
    """pyplot with the paper rcParams applied for the duration of the block."""
    plt = pyplot()
    with plt.rc_context(RC):
        yield plt


def figure(width_in: float = COLUMN_IN, height_in: float = 2.6, **kw: object):
    """A figure of a paper width with constrained layout (legends placed outside fit)."""
    plt = pyplot()
    return plt.figure(figsize=(width_in, height_in), layout="constrained", **kw)


class FigureLayoutWarning(UserWarning):
    """A figure breaks the paper rules (width, legend on the data, tiny fonts, log ticks)."""


MIN_FONT_PT = 6.0


def layout_problems(fig) -> list[str]:
    """What breaks the paper rules in `fig`: a width other than one or two IEEE columns, a
    legend over a data area, text below MIN_FONT_PT, a log axis with < 2 plain tick labels."""
    from matplotlib.text import Text

    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    out = []
    width = fig.get_figwidth()
    if not any(abs(width - w) < 0.01 for w in (COLUMN_IN, DOUBLE_IN)):
        out.append(f"width {width:.2f} in is neither {COLUMN_IN} nor {DOUBLE_IN} in")
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    for leg in legends:
        box = leg.get_window_extent(renderer)
        for ax in fig.axes:
            if box.overlaps(ax.bbox):
                out.append(f"legend over the data of axes {ax.get_title()!r}")
    for t in fig.findobj(Text):
        if t.get_visible() and t.get_text() and t.get_fontsize() < MIN_FONT_PT:
            out.append(f"text {t.get_text()!r} at {t.get_fontsize():.1f} pt")
    for ax in fig.axes:
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            if axis.get_scale() != "log":
                continue
            lo, hi = sorted(axis.get_view_interval())
            locs = [v for v in axis.get_majorticklocs() if lo <= v <= hi]
            labels = [s for s in axis.get_major_formatter().format_ticks(locs) if s]
            if len(labels) < 2 or any("$" in s for s in labels):
                out.append(f"log {name} axis of {ax.get_title()!r}: tick labels {labels}")
    return out


def save(fig, folder: Path, stem: str) -> list[Path]:
    """Write `stem`.png (PNG_DPI) and `stem`.pdf into `folder`, close the figure.

    With MAVSWARM_CHECK_FIGURES=1 in the environment (the tests set it), warns
    (FigureLayoutWarning) about anything `layout_problems` finds.
    """
    import os
    import warnings

    if os.environ.get("MAVSWARM_CHECK_FIGURES") == "1":
        for problem in layout_problems(fig):
            warnings.warn(f"{stem}: {problem}", FigureLayoutWarning, stacklevel=2)
    paths = []
    for ext in FORMATS:
        path = Path(folder) / f"{stem}.{ext}"
        # PNG: zlib level 1, a few % larger files and less CPU than the default 6
        kw = {"dpi": PNG_DPI, "pil_kwargs": {"compress_level": PNG_COMPRESS_LEVEL}} \
            if ext == "png" else {"metadata": {"Creator": "mavswarm"}} if ext == "pdf" else {}
        fig.savefig(path, **kw)
        fig.set_layout_engine("none")  # laid out once: the next format reuses the positions
        paths.append(path)
    pyplot().close(fig)
    return paths


def si(value: float) -> str:
    """A tick label without exponents: 1, 20, 500, 1k, 20k, 1M."""
    if value == 0 or not math.isfinite(value):
        return "0" if value == 0 else ""
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(value) >= scale:
            return f"{value / scale:g}{suffix}"
    return f"{value:g}"


def plain_log(ax, axis: str = "y") -> None:
    """Log axis ticks as plain numbers (1, 10, 100, 1k); 1-2-5 steps on short ranges."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    lo, hi = ax.get_ylim() if axis == "y" else ax.get_xlim()
    decades = math.log10(hi / lo) if lo > 0 and hi > lo else 3.0
    subs = (1.0,) if decades > 3.5 else (1.0, 2.0, 5.0) if decades > 1.2 else (1.0, 1.5, 2, 3, 5, 7)
    target = ax.yaxis if axis == "y" else ax.xaxis
    target.set_major_locator(LogLocator(base=10.0, subs=subs))
    target.set_major_formatter(FuncFormatter(lambda v, _pos: si(v)))
    target.set_minor_locator(LogLocator(base=10.0, subs=tuple(range(2, 10))))
    target.set_minor_formatter(NullFormatter())


def legend_outside(ax_or_fig, where: str = "right", ncol: int = 1, **kw: object):
    """A legend placed outside the data area (right of an axes, or above a figure)."""
    if hasattr(ax_or_fig, "get_axes") and not hasattr(ax_or_fig, "plot"):  # a figure
        return ax_or_fig.legend(loc="outside upper center", ncol=ncol, **kw)
    if where == "above":
        return ax_or_fig.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=ncol,
                                borderaxespad=0.2, **kw)
    return ax_or_fig.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), ncol=ncol,
                            borderaxespad=0.2, **kw)
