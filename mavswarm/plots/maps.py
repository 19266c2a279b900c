"""Maps of one swarm flight: the scenario (bounds, spill, starts), trajectories, animation."""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavswarm.plots.style import COLUMN_IN, figure, pyplot, save

RASTER_POINTS = 100_000  # more path points than this are rasterized in the PDF (size)
SCHEME_NAMES = {"dt": "DT", "bs": "BS", "d2d": "D2D"}
SPILL_STYLE = {"marker": "*", "s": 90, "c": "crimson", "edgecolors": "k", "linewidths": 0.5,
               "zorder": 5}


@dataclass(frozen=True)
class Scene:
    """One flight: map (w, h) m, spill (x, y) m, arrival radius, positions per round.

    traj_m (T+1, N, 2): index 0 the start, NaN where unknown; within (T+1,) fraction of agents
    within the radius and tx_cum (T+1,) transmissions spent up to each round.
    """

    size_m: tuple[float, float]
    spill_m: tuple[float, float]
    radius_m: float
    traj_m: np.ndarray
    within: np.ndarray
    tx_cum: np.ndarray
    scheme: str
    label: str = ""

    @property
    def n(self) -> int:
        """Number of agents."""
        return int(self.traj_m.shape[1])

    def title(self, what: str, extra: str = "") -> str:
        """`what`, scheme and N (and `extra`), then the label (mission name, run) below."""
        head = f"{what}: {SCHEME_NAMES.get(self.scheme, self.scheme)}, N = {self.n}{extra}"
        return f"{head}\n{self.label}" if self.label else head


def _map_axes(ax, scene: Scene, labels: bool = True) -> None:
    w, h = scene.size_m
    ax.add_patch(pyplot().Rectangle((0, 0), w, h, fill=False, lw=0.8, ec="0.3"))
    pad = 0.03 * max(w, h)
    ax.set_xlim(-pad, w + pad)
    ax.set_ylim(-pad, h + pad)
    ax.set_aspect("equal")
    if labels:
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")


def _spill(ax, scene: Scene, legend: bool = True) -> None:
    from matplotlib.lines import Line2D

    ax.scatter(*scene.spill_m, label="spill" if legend else None, **SPILL_STYLE)
    ax.add_patch(pyplot().Circle(scene.spill_m, scene.radius_m, fill=False, ec="crimson",
                                 lw=0.8, ls="--", zorder=4))
    if legend:  # a circle-shaped legend entry for the radius
        ax.add_line(Line2D([], [], ls="none", marker="o", ms=7, mfc="none", mec="crimson",
                           mew=0.8, label=f"arrival radius {scene.radius_m:g} m"))


def _height(scene: Scene, width_in: float) -> float:
    w, h = scene.size_m
    return width_in * h / w + 1.05  # the map, plus title and legend rows


def _legend_below(fig, ax, ncol: int = 3) -> None:
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=ncol, columnspacing=1.0)


def scenario_figure(scene: Scene):
    """The paper's scenario map: bounds, spill and its radius, agents' start positions."""
    fig = figure(COLUMN_IN, _height(scene, 2.9))
    ax = fig.add_subplot()
    _map_axes(ax, scene)
    start = scene.traj_m[0]
    ax.scatter(start[:, 0], start[:, 1], s=marker_size(scene.n, 10), c="tab:blue",
               edgecolors="none",
               label="UAV start")
    _spill(ax, scene)
    w, h = scene.size_m
    ax.set_title(scene.title("Scenario", f", {w:g} m x {h:g} m"))
    _legend_below(fig, ax)
    return fig


MAX_PATHS = 200  # a map of more agents draws the paths and starts of this many


def marker_size(n: int, base: float) -> float:
    """Marker area for n agents: `base` up to MAX_PATHS agents, smaller above."""
    return max(1.0, base * min(1.0, MAX_PATHS / max(n, 1)) ** 0.5)


def _paths(ax, xy: np.ndarray, legend: bool) -> None:
    from matplotlib.collections import LineCollection

    n = xy.shape[1]
    shown = np.unique(np.linspace(0, n - 1, min(n, MAX_PATHS)).round().astype(int))
    sub = xy[:, shown]
    of = f" ({shown.size} of {n})" if shown.size < n else ""
    segs = [sub[:, i][np.isfinite(sub[:, i, 0])] for i in range(sub.shape[1])]
    ax.add_collection(LineCollection(segs, lw=0.5, alpha=0.55, colors="tab:blue", zorder=2,
                                     label=f"path{of}" if legend else None,
                                     rasterized=sub[..., 0].size > RASTER_POINTS))
    ends = _last_known(xy)
    ax.scatter(sub[0, :, 0], sub[0, :, 1], s=9, facecolors="none", edgecolors="tab:blue",
               lw=0.6, label=f"start{of}" if legend else None, zorder=3)
    ax.scatter(ends[:, 0], ends[:, 1], s=marker_size(n, 6), c="k", edgecolors="none",
               label="end" if legend else None, zorder=3)


def zoom_half_width_m(scene: Scene) -> float:
    """Half-width of the zoom panel: the radius and most agents' last positions fit."""
    ends = _last_known(scene.traj_m)
    d = np.hypot(ends[:, 0] - scene.spill_m[0], ends[:, 1] - scene.spill_m[1])
    d = d[np.isfinite(d)]
    far = float(np.percentile(d, 80)) if d.size else 0.0
    return max(2.0 * scene.radius_m, 1.15 * far)


def trajectory_figure(scene: Scene):
    """Every agent's path, start and end marked, with the spill; a zoom panel beside the map
    shows the arrival radius and where the agents ended."""
    fig = figure(COLUMN_IN, _height(scene, 1.85))
    ax, zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [2.25, 1.0]})
    xy = scene.traj_m
    _map_axes(ax, scene)
    _paths(ax, xy, legend=True)
    _spill(ax, scene)
    half = zoom_half_width_m(scene)
    (sx, sy) = scene.spill_m
    _paths(zoom, xy, legend=False)
    _spill(zoom, scene, legend=False)
    zoom.set_xlim(sx - half, sx + half)
    zoom.set_ylim(sy - half, sy + half)
    zoom.set_aspect("equal")
    zoom.set_title(f"zoom, \u00b1{half:.0f} m")
    zoom.tick_params(labelsize=6)
    ax.indicate_inset((sx - half, sy - half, 2 * half, 2 * half), zoom, edgecolor="0.4", lw=0.6)
    rounds = xy.shape[0] - 1
    fig.suptitle(scene.title("Trajectories", f", {rounds} rounds"))
    _legend_below(fig, ax, ncol=3)
    return fig


def _last_known(xy: np.ndarray) -> np.ndarray:
    """(N, 2) each agent's last finite position."""
    ok = np.isfinite(xy[..., 0])
    idx = np.where(ok.any(axis=0), xy.shape[0] - 1 - np.argmax(ok[::-1], axis=0), 0)
    return xy[idx, np.arange(xy.shape[1])]


def frame_rounds(rounds: int, max_frames: int) -> np.ndarray:
    """Rounds 0..rounds drawn in an animation: all, or evenly spaced with the last one kept."""
    if rounds + 1 <= max_frames:
        return np.arange(rounds + 1)
    return np.unique(np.linspace(0, rounds, max_frames).round().astype(int))


def animate(scene: Scene, folder: Path, stem: str = "animation", max_frames: int = 120,
            fps: int = 6, dpi: int = 150) -> list[Path]:
    """An animated GIF (matplotlib's Pillow writer) of the swarm, plus MP4 where ffmpeg exists.

    Each frame shows the round, the fraction within the arrival radius and the transmissions
    spent so far; a short tail shows where each agent came from. The map, labels and legend
    are rendered once; each frame blits only the moving artists onto them, and the frame's
    line of text is drawn by Pillow in the title's font and place (matplotlib's Agg text costs
    ~30 ms per line, most of a frame).
    """
    from matplotlib import animation
    from matplotlib.collections import LineCollection

    plt = pyplot()
    fig = figure(COLUMN_IN, _height(scene, 2.9))
    ax = fig.add_subplot()
    _map_axes(ax, scene)
    _spill(ax, scene)
    fig.suptitle(scene.title("Swarm"))
    xy = scene.traj_m
    dots = ax.scatter(xy[0, :, 0], xy[0, :, 1], s=marker_size(scene.n, 10), c="tab:blue",
                      edgecolors="none",
                      label="UAV", zorder=3)
    tails = LineCollection([], lw=0.5, alpha=0.5, colors="tab:blue")  # the last 5 rounds
    ax.add_collection(tails)
    _legend_below(fig, ax)
    # the frame's state above the map, off the data
    text = ax.set_title("round 0", fontsize=7.5, color="0.1")
    moving = [tails, dots]
    fig.canvas.draw()  # lay out once with every artist, then freeze the layout
    fig.set_layout_engine("none")
    for a in moving:
        a.set_animated(True)
    fig.set_dpi(dpi)
    label = _FrameLabel(fig, text)

    def draw(t: int) -> None:
        dots.set_offsets(xy[t])
        tails.set_segments(list(np.swapaxes(xy[max(0, t - 5):t + 1], 0, 1)))
        label.text = (f"round {t}   within {scene.radius_m:g} m: {scene.within[t]:.0%}   "
                      f"transmissions: {int(round(scene.tx_cum[t])):,}")

    frames = [int(t) for t in frame_rounds(xy.shape[0] - 1, max_frames)]
    pillow_frames, ffmpeg_frames = _frame_writers()
    writers: list[tuple[Path, animation.AbstractMovieWriter]] = [
        (Path(folder) / f"{stem}.gif", pillow_frames(fps=fps))]
    if animation.writers.is_available("ffmpeg"):
        writers.append((Path(folder) / f"{stem}.mp4", ffmpeg_frames(fps=fps)))
    with contextlib.ExitStack() as stack:
        for path, writer in writers:
            stack.enter_context(writer.saving(fig, str(path), dpi))
        blit = _Blitter(fig, moving, dpi, label)
        for t in frames:
            draw(t)
            rgba, size = blit.frame()
            for _, writer in writers:
                writer.add_frame(rgba, size)
    plt.close(fig)
    return [p for p, _ in writers]


class _FrameLabel:
    """A line of text that changes every frame, drawn with Pillow where matplotlib laid out
    `text` (same font file, size and colour, centred on it); `text` itself is hidden."""

    def __init__(self, fig, text) -> None:
        from matplotlib import colors, font_manager
        from PIL import ImageFont

        box = text.get_window_extent(fig.canvas.get_renderer())
        self.xy = (0.5 * (box.x0 + box.x1), fig.bbox.height - box.y0)  # centre, bottom
        size_px = text.get_fontsize() * fig.dpi / 72.0
        self.font = ImageFont.truetype(font_manager.findfont(text.get_fontproperties()),
                                       max(1, round(size_px)))
        self.fill = tuple(round(255 * c) for c in colors.to_rgba(text.get_color()))
        self.text = text.get_text()
        text.set_visible(False)

    def draw(self, rgba: np.ndarray) -> bytes:
        """The RGBA frame `rgba` (H, W, 4) with the label on it, as bytes."""
        from PIL import Image, ImageDraw

        im = Image.fromarray(rgba, "RGBA")
        ImageDraw.Draw(im).text(self.xy, self.text, font=self.font, fill=self.fill,
                                anchor="md")
        return im.tobytes()


class _Blitter:
    """Frames of `fig` as RGBA bytes at `dpi`: everything but the moving artists rendered
    once, the moving artists drawn onto a copy of that background for each frame, then the
    frame's label (if any)."""

    def __init__(self, fig, moving: list, dpi: float, label: _FrameLabel | None = None) -> None:
        self.fig, self.moving, self.label = fig, moving, label
        fig.set_dpi(dpi)
        fig.canvas.draw()  # animated artists are left out of a full draw
        self.background = fig.canvas.copy_from_bbox(fig.bbox)

    def frame(self) -> tuple[bytes, tuple[int, int]]:
        """The current frame and its (width, height) in pixels."""
        self.fig.canvas.restore_region(self.background)
        for a in self.moving:
            a.axes.draw_artist(a)
        buf = np.asarray(self.fig.canvas.buffer_rgba())
        data = self.label.draw(buf) if self.label is not None else buf.tobytes()
        return data, (buf.shape[1], buf.shape[0])


@functools.cache
def _frame_writers() -> tuple[type, type]:
    """(GIF, MP4) writers fed ready frames; defined on first use, so that importing the
    plots (e.g. for the CLI's argument parser) does not load matplotlib."""
    from matplotlib import animation

    class _PillowFrames(animation.PillowWriter):
        """matplotlib's Pillow (GIF) writer, fed ready frames; a fast 64-colour octree palette
        per frame (the map has few colours)."""

        def add_frame(self, rgba: bytes, size: tuple[int, int]) -> None:
            from PIL import Image

            im = Image.frombuffer("RGBA", size, rgba, "raw", "RGBA", 0, 1).convert("RGB")
            self._frames.append(im.quantize(colors=64, method=Image.Quantize.FASTOCTREE,
                                            dither=Image.Dither.NONE))

        def finish(self) -> None:
            # disposal 1 ("do not dispose", what viewers do by default): the same frames and
            # size, and Pillow skips a per-frame comparison (0.8 -> 0.4 s of CPU for 74)
            self._frames[0].save(self.outfile, save_all=True, append_images=self._frames[1:],
                                 duration=int(1000 / self.fps), loop=0, disposal=1)

    class _FFMpegFrames(animation.FFMpegWriter):
        """matplotlib's ffmpeg pipe writer (MP4, H.264), fed ready RGBA frames."""

        def __init__(self, **kw: object) -> None:
            # h264 wants even frame sizes: pad by one pixel where the figure's size is odd
            super().__init__(codec="h264", extra_args=["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2"],
                             **kw)
            self.frame_format = "rgba"

        def add_frame(self, rgba: bytes, size: tuple[int, int]) -> None:
            self._proc.stdin.write(rgba)

    return _PillowFrames, _FFMpegFrames


def save_maps(scene: Scene, folder: Path, animation_frames: int = 120,
              maps: bool = True) -> list[Path]:
    """scenario_map, trajectory_map (PNG + PDF; unless `maps` is False) and the animation
    (unless `animation_frames` is 0) of `scene` into `folder`."""
    paths: list[Path] = []
    if maps:
        paths += save(scenario_figure(scene), folder, "scenario_map")
        paths += save(trajectory_figure(scene), folder, "trajectory_map")
    if animation_frames > 0:
        paths += animate(scene, folder, max_frames=animation_frames)
    return paths
