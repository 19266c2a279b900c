"""Figures: paper-sized PNG + PDF, maps and animations, redrawn from a folder's files."""

from mavswarm.plots.folder import PlotError, redraw
from mavswarm.plots.style import COLUMN_IN, DOUBLE_IN, PNG_DPI

__all__ = ["COLUMN_IN", "DOUBLE_IN", "PNG_DPI", "PlotError", "redraw"]
