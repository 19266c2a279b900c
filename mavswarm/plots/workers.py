"""Figures drawn in parallel worker processes that load matplotlib while a live run flies.

    with FigureWorkers() as workers:     # nothing spawned yet
        code = run_mission(...)          # (calls workers.release() once its links are open,
        paths = workers.redraw(folder)   # workers.start(folder) once its rounds are written)

A live run's figures are independent parts (`folder.LIVE_PARTS`: the convergence plot, the
two maps, the animation), each drawn from the folder's files, so two processes draw them at
once. The workers are spawned, and load matplotlib, only when released (the live run
releases them once its links are open and the emulator has started, so they do not compete
with that CPU-bound start; the vehicles' start-up that follows mostly waits), or when the
first drawing starts, and run at a lower priority (`WORKER_NICE`). They ignore SIGINT, so a
Ctrl-C during the flight reaches only the server, which lands the vehicles; `close()` ends
them. Other folders (simulate, experiments) are drawn by one worker, as `folder.redraw`
would. Without worker processes (`processes=0`, or when they cannot start) everything is
drawn in this process.
"""

from __future__ import annotations

import contextlib
import io
import multiprocessing
import os
import signal
from pathlib import Path

from mavswarm.plots.folder import LIVE_PARTS, folder_kind, read_json, redraw

# the workers' niceness increment: their warm-up overlaps the vehicles' start-up and rounds,
# whose hand-offs between server and emulator are latency-bound; the flight comes first (on a
# busy machine the figures wait for CPU, the flight does not)
WORKER_NICE = 10
# how the parts are shared out, longest first (the animation ~3 s, the three PNG + PDF ~4 s)
LIVE_JOBS = (("animation",), ("maps",), ("convergence",))


def _warm() -> None:
    """Worker start-up: deaf to Ctrl-C (the parent lands the vehicles first, then ends the
    workers); import matplotlib and draw a throwaway PNG and PDF, so fonts, backends and the
    PDF's font subsetter are loaded before any real figure."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError):  # not allowed: same priority as the flight
        os.nice(WORKER_NICE)
    from mavswarm.plots.style import figure, paper_style

    with paper_style() as plt:
        fig = figure()
        ax = fig.add_subplot()
        ax.plot([0, 1], [0, 1], label="warm-up")
        ax.set_title("warm-up 0123456789")
        ax.legend()
        for fmt in ("png", "pdf"):
            fig.savefig(io.BytesIO(), format=fmt, dpi=30)
        plt.close(fig)


def _draw(folder: str, animation_frames: int, parts: tuple[str, ...]) -> list[str]:
    return [str(p) for p in redraw(Path(folder), animation_frames, parts)]


class FigureWorkers:
    """A pool of `processes` spawned figure workers (see module docstring), spawned when
    released (or when the first drawing starts)."""

    def __init__(self, processes: int = 2) -> None:
        self.processes = processes
        self.pool = None
        self._pending = None  # (folder, animation_frames, [AsyncResult]) once started

    def release(self) -> None:
        """Spawn the workers now: they load matplotlib and warm up (idempotent)."""
        if self.pool is not None or self.processes <= 0:
            return
        try:
            ctx = multiprocessing.get_context("spawn")  # no fork of a threaded server
            self.pool = ctx.Pool(self.processes, initializer=_warm)
        except OSError:  # no processes here: draw in this one
            self.processes, self.pool = 0, None

    def start(self, folder: Path, animation_frames: int = 120) -> None:
        """Begin drawing `folder` (its files complete) in the background; `redraw` collects."""
        folder = Path(folder)
        self.release()
        if self.pool is None or self._pending is not None:
            return
        jobs: tuple[tuple[str, ...], ...] = (LIVE_PARTS,)
        summary_path = folder / "summary.json"
        if folder.is_dir() and summary_path.is_file() and not (folder / "sweep.json").exists():
            try:
                if folder_kind(read_json(summary_path)) == "live":
                    jobs = LIVE_JOBS
            except ValueError:  # a damaged summary: the one job reports it
                pass
        self._pending = (folder, animation_frames,
                         [self.pool.apply_async(_draw, (str(folder), animation_frames, parts))
                          for parts in jobs])

    def redraw(self, folder: Path, animation_frames: int = 120) -> list[Path]:
        """Every figure of `folder` (as `folder.redraw`), the live parts in parallel (begun by
        `start` already, or now); raises what drawing raised (PlotError, OSError, ValueError)."""
        folder = Path(folder)
        if self._pending is not None and self._pending[:2] != (folder, animation_frames):
            raise ValueError(f"figure workers: drawing {self._pending[0]}, asked for {folder}")
        self.start(folder, animation_frames)
        if self._pending is None:  # no worker processes
            return redraw(folder, animation_frames)
        pending, self._pending = self._pending[2], None
        return [Path(p) for job in pending for p in job.get()]

    def close(self) -> None:
        """End the workers at once (idempotent)."""
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None

    def __enter__(self) -> FigureWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
