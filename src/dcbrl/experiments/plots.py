"""Figures from the stored episodes: the paper's Figure 2 and, for sweeps, success vs parameter.

The figures take `GroupData` (the runs of one algorithm and variant, one per seed, as arrays read
from the results store) and compute every plotted number with `dcbrl.experiments.stats`, so a
figure shows exactly what the report tabulates. Matplotlib runs with the Agg backend (no
display needed); each figure is saved as PNG (150 dpi) and SVG, drawn side by side.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib import pyplot as plt
from matplotlib.backends.backend_agg import FigureCanvasAgg
from numpy.typing import NDArray
from PIL import Image
from PIL.PngImagePlugin import PngInfo

from dcbrl.experiments import background, stats
from dcbrl.results import Scalar, format_value, group_label

matplotlib.use("Agg")

DPI = 150
PHASE_LINE: dict[str, Any] = {"color": "red", "linestyle": ":", "linewidth": 1.0}


@dataclass(frozen=True)
class RunData:
    """One stored run (one seed): its per-episode arrays, keyed by `records.COLUMNS`' names."""

    seed: int
    arrays: Mapping[str, NDArray[np.float64]]
    #: its greedy evaluation episodes (SPEC 6.1), keyed by `records.EVAL_COLUMNS`' names; None
    #: when the run was not evaluated
    evaluations: Mapping[str, NDArray[np.float64]] | None = None

    @property
    def n_episodes(self) -> int:
        return int(self.arrays["success"].size)

    def metrics(self, n_phases: int) -> dict[str, float]:
        """The per-seed metrics of `stats.seed_metrics` for this run, with those of its greedy
        evaluations (`stats.greedy_metrics`) and the per-episode means of the counts the
        records hold beyond the paper's (`stats.EXTRA_COUNTS`: obstacle hits, interventions)."""
        a = self.arrays
        out = stats.seed_metrics(
            phase=a["phase"], success=a["success"], team_return=a["team_return"],
            steps=a["steps"], messages=a["messages"], bytes_=a["bytes"], cb_size=a["cb_size"],
            n_phases=n_phases,
        )
        for name in stats.EXTRA_COUNTS:
            if name in a:
                out[f"{name}_per_episode"] = stats.per_episode(a[name])
        if self.evaluations is not None and self.evaluations["success"].size:
            ev = self.evaluations
            out |= stats.greedy_metrics(ev["success"], ev["phase"], n_phases)
        return out


@dataclass(frozen=True)
class GroupData:
    """The runs of one (algorithm, variant): what one line, bar or table row summarises."""

    algorithm: str
    variant: Mapping[str, Scalar] = field(default_factory=dict)
    runs: Sequence[RunData] = ()

    @property
    def label(self) -> str:
        """Display name, e.g. ``DCBRL`` or ``DCBRL p_cb=0.5 channel.delay=2``."""
        return group_label(self.algorithm, self.variant)

    @property
    def seeds(self) -> list[int]:
        return [r.seed for r in self.runs]

    def matrix(self, name: str) -> NDArray[np.float64]:
        """The field `name` of every run as [seeds, episodes], NaN-padded to the longest run."""
        n = max((r.n_episodes for r in self.runs), default=0)
        out = np.full((len(self.runs), n), np.nan)
        for i, r in enumerate(self.runs):
            out[i, : r.n_episodes] = r.arrays[name]
        return out

    def greedy_curve(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(evaluation points, greedy success [seeds, points]) (SPEC 6.1): per seed, the share
        of the evaluation episodes played after each number of training episodes that
        succeeded (NaN where a seed has no evaluation there); None without evaluations."""
        evaluated = [r.evaluations for r in self.runs if r.evaluations is not None]
        if not evaluated:
            return None
        points = np.unique(np.concatenate([ev["episode"] for ev in evaluated]))
        out = np.full((len(evaluated), points.size), np.nan)
        for i, ev in enumerate(evaluated):
            at = np.searchsorted(points, ev["episode"])
            total = np.bincount(at, weights=ev["success"], minlength=points.size)
            count = np.bincount(at, minlength=points.size)
            np.divide(total, count, out=out[i], where=count > 0)
        return points.astype(np.float64), out

    def success_interval(self) -> stats.Interval:
        """Success rate over all episodes: mean over seeds and bootstrap interval."""
        return stats.bootstrap_mean([stats.success_rate(r.arrays["success"]) for r in self.runs])


#: Settings of every figure's drawing: glyphs rasterised from their outlines, not hinted to the
#: pixel grid (a quarter of the PNG's drawing time, which is mostly text; at DPI the difference
#: is a fraction of a pixel).
DRAW: Any = {"text.hinting": "no_hinting"}
#: The SVG's own settings: its text as SVG text (the viewer's sans-serif font), not one path per
#: glyph (which took most of its time and size), and ids hashed with a fixed salt so that the
#: same figure gives the same file (matplotlib's default salt is random per process).
SVG: Any = {"svg.fonttype": "none", "svg.hashsalt": "dcbrl"}
#: Draw the SVG in a forked child while this process draws the PNG (`background.FORK`, Linux:
#: fork is cheap and copies the finished figure; elsewhere, beside other threads
#: (`background.may_fork`), or if the child cannot be started or fails, the SVG is drawn here
#: while the PNG is encoded). The files are the same bytes either way
#: (tests/experiments/test_plots.py). Figure 2 of the paper run: 2.37 -> 1.80 s (medians of 8
#: alternated calls on two cores).
FORK_SVG = background.FORK


def save_figure(fig: Any, out_dir: Path, stem: str) -> list[Path]:
    """Write `fig` as ``stem.png`` (DPI) and ``stem.svg`` into `out_dir`, then close it
    (`start_saving`, then `PendingFigure.wait`)."""
    return start_saving(fig, out_dir, stem).wait()


def start_saving(fig: Any, out_dir: Path, stem: str) -> PendingFigure:
    """Start writing `fig` as ``stem.png`` (DPI) and ``stem.svg`` into `out_dir`; the caller
    may do other work before `PendingFigure.wait`.

    The drawings are independent, so on two cores they run side by side (`FORK_SVG`): the SVG
    in a forked child, the PNG here; this returns once the PNG is drawn, with its encoding
    (zlib, which releases the GIL) running on a thread. The PNG is RGB (the figure is opaque),
    zlib level 1 (a third of the time of the default 6 for a somewhat larger file). Neither
    file has a date in it (`SVG`; the PNG has none), so the same figure writes the same bytes.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    png, svg = out_dir / f"{stem}.png", out_dir / f"{stem}.svg"
    child = (background.start_child(_write_svg, fig, svg)
             if FORK_SVG and background.may_fork() else None)
    try:
        image = _draw_png(fig)
    except BaseException:
        background.stop(child)  # it would write the SVG of a figure that failed to draw
        plt.close(fig)
        raise
    return PendingFigure(fig, png, svg, background.Background(_encode_png, image, png), child)


class PendingFigure:
    """A figure being written by `start_saving`."""

    def __init__(self, fig: Any, png: Path, svg: Path, encoding: background.Background,
                 child: Any) -> None:
        self.fig, self.png, self.svg = fig, png, svg
        self._encoding, self._child = encoding, child

    @property
    def paths(self) -> list[Path]:
        """The files it writes: the PNG, then the SVG."""
        return [self.png, self.svg]

    def wait(self) -> list[Path]:
        """Both files written (the SVG here if its child could not start or failed, while the
        PNG's encoding runs), the figure closed; raises what writing either raised (the SVG's
        error, or an interruption, first: the PNG's is then only waited for)."""
        try:
            if not background.joined(self._child):
                _write_svg(self.fig, self.svg)
        except BaseException:
            background.stop(self._child)
            self._encoding.join()
            plt.close(self.fig)
            raise
        try:
            self._encoding.result()
        finally:
            plt.close(self.fig)
        return self.paths


def _draw_png(fig: Any) -> Image.Image:
    """`fig` drawn at DPI with `DRAW`, as an RGB image of its own (not the canvas's buffer)."""
    dpi = fig.get_dpi()
    fig.set_dpi(DPI)
    canvas: Any = FigureCanvasAgg(fig)
    with matplotlib.rc_context(DRAW):
        canvas.draw()
    rgba = canvas.buffer_rgba()
    # Pillow drops the alpha channel in C: 2.7-6.2x faster than NumPy's strided copy (measured)
    image = Image.frombuffer("RGBA", (rgba.shape[1], rgba.shape[0]), rgba, "raw", "RGBA", 0, 1)
    fig.set_dpi(dpi)
    return image.convert("RGB")


def _encode_png(image: Image.Image, path: Path) -> None:
    """Write `image` as a PNG (zlib level 1, DPI, matplotlib's Software text)."""
    info = PngInfo()
    info.add_text("Software", f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/")
    image.save(path, format="png", compress_level=1, dpi=(DPI, DPI), pnginfo=info)


def _write_svg(fig: Any, path: Path) -> None:
    """Write `fig` as SVG (`DRAW`, `SVG`; no date in its metadata)."""
    with matplotlib.rc_context({**DRAW, **SVG}):
        fig.savefig(path, format="svg", metadata={"Date": None})


def colors(n: int) -> list[Any]:
    """n distinct line colours (tab10, tab20 beyond ten)."""
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def _breaks(groups: Sequence[GroupData]) -> list[int]:
    runs = [r for g in groups for r in g.runs]
    if not runs:
        return []
    longest = max(runs, key=lambda r: r.n_episodes)
    return stats.phase_breaks(longest.arrays["phase"])


def floor_curve(
    phase: NDArray[np.float64], shortest_paths: Sequence[Sequence[int | None]]
) -> NDArray[np.float64]:
    """Per episode, the sum over agents of the BFS shortest paths of its phase (NaN if unknown).

    This is the fewest total steps any successful episode of that phase can take.
    """
    floors = np.array(
        [np.nan if any(d is None for d in ph) else float(sum(d or 0 for d in ph))
         for ph in shortest_paths] or [np.nan]
    )
    p = np.asarray(phase, dtype=np.float64)
    ok = np.isfinite(p) & (p >= 0) & (p < len(shortest_paths))
    out = np.full(p.shape, np.nan)
    out[ok] = floors[p[ok].astype(int)]
    return out


#: Episodes at which a learning curve's bootstrap band is computed, at most: the curves are
#: moving averages over `stats.WINDOW` episodes, so a band at every k-th episode (k = episodes /
#: BAND_POINTS rounded up, and at every phase change) draws the same shape at a fraction of the
#: cost; the mean curve itself is drawn at every episode.
BAND_POINTS = 400


def band_episodes(n: int, breaks: Sequence[int] = (),
                  points: int = BAND_POINTS) -> NDArray[np.intp]:
    """The episodes 0..n-1 at which a band is computed: every k-th, the last, and each phase
    change and the episode before it (so a band never bridges a phase change)."""
    k = max(1, -(-n // points))
    at = {*range(0, n, k), n - 1, *(b for b in breaks if 0 < b < n),
          *(b - 1 for b in breaks if 0 < b < n)}
    return np.array(sorted(at), dtype=np.intp)


#: Artists below this z-order are drawn as one image per axes in the SVG (`_raster`): the dense
#: curves and bands, beneath the vector grid, phase lines, markers and text. Matplotlib
#: rasterises the artists at or below the threshold, and the axes' ticks, tick labels and grid
#: lines sit at 1.5 (``axes.axisbelow = "line"``): at 1.5 they were pixels in the SVG too, drawn
#: by Agg glyph by glyph (a third of the SVG's time).
RASTER_Z = 1.4


def _raster(ax: Any) -> None:
    """Rasterise `ax`'s dense curves (z-order below RASTER_Z) together, as one image."""
    ax.set_rasterization_zorder(RASTER_Z)


@dataclass(frozen=True)
class Band:
    """A curve over episodes: the mean over seeds at every episode, and its 95 % pointwise
    bootstrap band at `episodes` (`band_episodes`)."""

    mean: NDArray[np.float64]
    episodes: NDArray[np.intp]
    low: NDArray[np.float64]
    high: NDArray[np.float64]


def band(curves: NDArray[np.float64], breaks: Sequence[int] = ()) -> Band:
    """The `Band` of `curves` [seeds, episodes]: NaN entries left out of each episode's mean."""
    finite = np.isfinite(curves)
    count = finite.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, np.where(finite, curves, 0.0).sum(axis=0)
                        / np.maximum(count, 1), np.nan)
    at = band_episodes(curves.shape[1], breaks)
    _, lo, hi = stats.bootstrap_band(curves[:, at])
    return Band(mean, at, lo, hi)


def _banded(ax: Any, b: Band, color: Any, label: str | None = None) -> None:
    """Draw `b`: its mean as a line, its band shaded (both rasterised: dense, in the SVG too)."""
    x = np.arange(b.mean.size)
    ax.plot(x, b.mean, color=color, linewidth=1.2, label=label, zorder=RASTER_Z - 0.2)
    ax.fill_between(x[b.episodes], b.low, b.high, color=color, alpha=0.2, linewidth=0,
                    zorder=RASTER_Z - 0.4)


@dataclass(frozen=True)
class Figure2Curves:
    """The numbers Figure 2 draws for one group (`figure2_curves`)."""

    team_return: Band
    steps: Band
    #: training success, moving average, mean over seeds [episodes] (a fraction)
    training: NDArray[np.float64]
    #: (evaluation points, mean, low, high) of greedy success (fractions), or None
    greedy: tuple[NDArray[np.float64], ...] | None
    #: per `stats.EXTRA_COUNTS` name the records hold for every run: moving average, mean
    counts: Mapping[str, NDArray[np.float64]]
    success: stats.Interval


def figure2_curves(g: GroupData, window: int, breaks: Sequence[int]) -> Figure2Curves:
    """Every number Figure 2 draws for `g`: the smoothed curves (moving averages of `window`
    episodes, not crossing `breaks`), their bootstrap bands, and the success interval."""
    def smooth(m: NDArray[np.float64]) -> NDArray[np.float64]:
        return stats.moving_average(m, window, breaks=breaks)

    steps = stats.steps_of_successes(g.matrix("steps"), g.matrix("success") == 1)
    greedy = g.greedy_curve()
    return Figure2Curves(
        team_return=band(smooth(g.matrix("team_return")), breaks),
        steps=band(smooth(steps), breaks),
        training=np.nanmean(smooth(g.matrix("success")), axis=0),
        greedy=None if greedy is None else (greedy[0], *stats.bootstrap_band(greedy[1])),
        counts={name: np.nanmean(smooth(g.matrix(name)), axis=0) for name in stats.EXTRA_COUNTS
                if g.runs and all(name in r.arrays for r in g.runs)},
        success=g.success_interval(),
    )


def _all_curves(groups: Sequence[GroupData], window: int,
                breaks: Sequence[int]) -> list[Figure2Curves]:
    """`figure2_curves` of every group, groups on threads of their own (the work is NumPy's,
    which releases the GIL: on two cores, the second one's share); the same numbers as one
    after another."""
    workers = min(len(groups), os.cpu_count() or 1)
    if workers < 2:
        return [figure2_curves(g, window, breaks) for g in groups]
    with ThreadPoolExecutor(workers, thread_name_prefix="dcbrl-figure") as pool:
        return list(pool.map(lambda g: figure2_curves(g, window, breaks), groups))


#: Figure 2's axes: titles at a fixed height above each panel (matplotlib otherwise measures
#: every axis's tick labels at each draw to clear an offset text: a tenth of the drawing), and
#: tick labels without an offset ("+1e3"), so there is none to clear.
FIXED_TITLES: Any = {"axes.titley": 1.0, "axes.formatter.useoffset": False}


def figure2(
    groups: Sequence[GroupData],
    out_dir: Path,
    *,
    shortest_paths: Sequence[Sequence[int | None]] | None = None,
    paper_rates: Mapping[str, float] | None = None,
    window: int = stats.WINDOW,
    title: str | None = None,
) -> list[Path]:
    """`draw_figure2` written as ``figure2.png`` and ``figure2.svg`` into `out_dir`."""
    fig = draw_figure2(groups, shortest_paths=shortest_paths, paper_rates=paper_rates,
                       window=window, title=title)
    return save_figure(fig, out_dir, "figure2")


#: Tick objects made ahead for each axis of a `Figure2Frame` made ahead (matplotlib makes them
#: during the first draw otherwise, about 3 ms each); Figure 2's locators give 4-9 per axis on
#: the paper run, extra ones are not drawn.
FRAME_TICKS = 10


@dataclass(frozen=True)
class Figure2Frame:
    """Figure 2 before its data: the figure and its five axes (a, b, c, d, e), laid out for
    `groups` groups, with their tick objects made (`figure2_frame`)."""

    groups: int
    fig: Any
    axes: tuple[Any, ...]


def figure2_frame(groups: int, ticks: int = FRAME_TICKS) -> Figure2Frame:
    """The empty Figure 2 for `groups` groups: what it costs to draw that does not depend on
    the data (the report's helper process makes it while the runs train), with `ticks` tick
    objects made on each axis (0: left to the draw, which makes as many as it needs)."""
    # a fixed layout: the constrained one cost more than drawing (0.9 of 2.7 s of CPU, measured
    # with benchmarks/store_report.py); the bottom margin leaves room for the legend's rows
    legend_rows = -(-(groups + 3) // 6)
    fig = plt.figure(figsize=(16, 9.6))
    gs = fig.add_gridspec(2, 3, width_ratios=[2.2, 2.2, max(1.2, 0.35 * groups)],
                          left=0.045, right=0.99, top=0.9, bottom=0.075 + 0.022 * legend_rows,
                          wspace=0.2, hspace=0.32)
    with matplotlib.rc_context(FIXED_TITLES):
        axes = (*(fig.add_subplot(gs[0, i]) for i in range(3)), fig.add_subplot(gs[1, 0]),
                fig.add_subplot(gs[1, 1]))
        for ax in axes:
            ax.xaxis.get_major_ticks(ticks)
            ax.yaxis.get_major_ticks(ticks)
    return Figure2Frame(groups, fig, axes)


def draw_figure2(
    groups: Sequence[GroupData],
    *,
    shortest_paths: Sequence[Sequence[int | None]] | None = None,
    paper_rates: Mapping[str, float] | None = None,
    window: int = stats.WINDOW,
    title: str | None = None,
    frame: Figure2Frame | None = None,
) -> Any:
    """The paper's Figure 2 from the stored runs, as a matplotlib figure (`save_figure` or
    `start_saving` writes it), drawn into `frame` if it is one for as many groups (else into
    a new one).

    (a) team return per episode, smoothed per seed by a trailing moving average of `window`
    episodes (not crossing phase changes), mean over seeds with a 95 % pointwise bootstrap band;
    (b) total steps of successful episodes, smoothed and summarised the same way, with the
    shortest-path floor of each phase; (c) success rate over all episodes, mean over seeds with
    a 95 % bootstrap interval, and the paper's reported rates (`paper_rates`, fractions keyed by
    algorithm) as markers; (d) training success, smoothed the same way (mean over seeds), and
    greedy success (SPEC 6.1) at each evaluation point, mean over seeds with a 95 % bootstrap
    band; (e) obstacle hits and safety-mask interventions per episode (SPEC 6.3), smoothed, mean
    over seeds, when the records hold them. Phase changes are thin dotted red vertical lines.
    """
    breaks = _breaks(groups)
    palette = colors(len(groups))
    if frame is not None and frame.groups != len(groups):
        plt.close(frame.fig)  # made for another number of groups
        frame = None
    if frame is None:  # made now: its ticks are the draw's to make, as many as it needs
        frame = figure2_frame(len(groups), ticks=0)
    fig, (ax_r, ax_s, ax_b, ax_g, ax_h) = frame.fig, frame.axes
    counts = [name for name in stats.EXTRA_COUNTS
              if any(name in r.arrays for g in groups for r in g.runs)]

    curves = _all_curves(groups, window, breaks)
    for g, c, color in zip(groups, curves, palette, strict=True):
        _banded(ax_r, c.team_return, color, label=g.label)
        _banded(ax_s, c.steps, color)
        ax_g.plot(np.arange(c.training.size), 100 * c.training, color=color, linewidth=1.0,
                  alpha=0.6, zorder=RASTER_Z - 0.2)
        if c.greedy is not None:
            gx, m, lo, hi = c.greedy
            ax_g.plot(gx, 100 * m, color=color, linewidth=1.4, linestyle="--", marker=".",
                      markersize=3)
            ax_g.fill_between(gx, 100 * lo, 100 * hi, color=color, alpha=0.15, linewidth=0)
        for name, style in zip(counts, ("-", ":"), strict=False):
            if name in c.counts:
                ax_h.plot(np.arange(c.counts[name].size), c.counts[name], color=color,
                          linewidth=1.1, linestyle=style, zorder=RASTER_Z - 0.2)

    if shortest_paths and groups:
        longest = max((r for g in groups for r in g.runs), key=lambda r: r.n_episodes)
        floor = floor_curve(longest.arrays["phase"], shortest_paths)
        ax_s.plot(np.arange(floor.size), floor, color="black", linewidth=1.0,
                  drawstyle="steps-post", label="shortest-path floor (sum over agents)")

    for ax in (ax_r, ax_s, ax_g, ax_h):
        _raster(ax)
        for i, b in enumerate(breaks):
            ax.axvline(b, **PHASE_LINE, label="phase change" if i == 0 and ax is ax_r else None)
        ax.set_xlabel("episode")
        ax.grid(True, alpha=0.3)
    ax_r.set_ylabel("team return (sum over agents)")
    ax_r.set_title(f"(a) Average team reward, moving average of {window} episodes")
    ax_s.set_ylabel("total steps of successful episodes")
    ax_s.set_title(f"(b) Total steps to success, moving average of {window} episodes")
    ax_g.set_ylabel("success rate (%)")
    ax_g.set_ylim(0, 105)
    ax_g.set_title(f"(d) Training success (solid, moving average of {window}) and greedy "
                   "success (dashed, SPEC 6.1)", fontsize=10)
    ax_h.set_ylabel("per episode")
    if counts:
        ax_h.set_title(f"(e) {' (solid) and '.join(counts)} (dotted) per episode, moving "
                       f"average of {window}", fontsize=10)
    else:
        ax_h.set_title("(e) obstacle hits and interventions: not in these records", fontsize=10)

    xs = np.arange(len(groups))
    paper_drawn = False
    for i, (g, c, color) in enumerate(zip(groups, curves, palette, strict=True)):
        iv = c.success
        ax_b.bar(i, 100 * iv.mean, color=color, alpha=0.85)
        yerr = [[100 * (iv.mean - iv.low)], [100 * (iv.high - iv.mean)]]
        ax_b.errorbar(i, 100 * iv.mean, yerr=yerr, color="black", capsize=4, linewidth=1)
        ax_b.text(i, 2, f"{100 * iv.mean:.1f}", ha="center", va="bottom", fontsize=8,
                  color="white", fontweight="bold")
        if paper_rates and g.algorithm in paper_rates:
            ax_b.plot(i, 100 * paper_rates[g.algorithm], marker="D", color="black",
                      markersize=6, linestyle="none", label=None if paper_drawn else "paper")
            paper_drawn = True
    ax_b.set_xticks(xs, [g.label for g in groups], rotation=30 if len(groups) > 4 else 0,
                    ha="right" if len(groups) > 4 else "center", fontsize=8)
    ax_b.set_ylim(0, 105)
    ax_b.set_ylabel("success rate (%)")
    ax_b.set_title("(c) Success rate, mean over seeds")
    ax_b.grid(True, axis="y", alpha=0.3)
    handles, labels = ax_r.get_legend_handles_labels()
    h2, l2 = ax_s.get_legend_handles_labels()
    h3, l3 = ax_b.get_legend_handles_labels()
    h2, l2 = h2 + h3, l2 + [f"{lab} (reported success rate)" for lab in l3]
    fig.legend(handles + h2, labels + l2, loc="lower center", bbox_to_anchor=(0.5, 0.005),
               ncol=min(6, len(labels + l2)), fontsize=8, frameon=False)
    n_seeds = sorted({len(g.runs) for g in groups})
    caption = (
        f"Bands and error bars: 95 % percentile bootstrap over seeds "
        f"({'/'.join(map(str, n_seeds))} seeds per line; curves {stats.CURVE_RESAMPLES}, "
        f"bars {stats.RESAMPLES} resamples). Smoothing restarts at each phase change."
    )
    fig.suptitle((title + "\n" if title else "") + caption, fontsize=9)
    return fig


def _sortable(v: Scalar) -> tuple[int, float, str]:
    if isinstance(v, int | float) and not isinstance(v, bool):
        return (0, float(v), "")
    return (1, 0.0, json.dumps(v))


def sweep_figure(groups: Sequence[GroupData], out_dir: Path) -> list[Path]:
    """Success rate against each swept parameter's value, one line per algorithm (and the rest
    of its variant), with 95 % bootstrap intervals over seeds; writes ``sweep.png``/``.svg``.

    Groups without any swept value (e.g. the baselines when only DCBRL's ``p_cb`` varies) are
    drawn in every panel as a dashed horizontal line with a shaded interval, for reference.
    """
    keys = sorted({k for g in groups for k in g.variant})
    if not keys:
        raise ValueError("sweep_figure needs groups with swept values (a non-empty variant)")
    algos = list(dict.fromkeys(g.algorithm for g in groups))
    algo_color = dict(zip(algos, colors(len(algos)), strict=True))
    fig, axes = plt.subplots(1, len(keys), figsize=(5.5 * len(keys), 4.6), squeeze=False,
                             layout="constrained")
    for ax, key in zip(axes[0], keys, strict=True):
        values = sorted({g.variant[key] for g in groups if key in g.variant}, key=_sortable)
        numeric = all(_sortable(v)[0] == 0 for v in values)
        pos = {json.dumps(v): (float(v) if numeric else float(i))  # type: ignore[arg-type]
               for i, v in enumerate(values)}
        series: dict[tuple[str, str], list[tuple[float, stats.Interval]]] = {}
        for g in groups:
            if key not in g.variant:
                continue
            rest = {k: v for k, v in g.variant.items() if k != key}
            series.setdefault((g.algorithm, group_label(g.algorithm, rest)), []).append(
                (pos[json.dumps(g.variant[key])], g.success_interval()))
        styles = ["-", "--", "-.", ":"]
        per_algo: dict[str, int] = {}
        for (algo, label), pts in series.items():
            pts.sort(key=lambda p: p[0])
            x = np.array([p[0] for p in pts])
            m = np.array([100 * p[1].mean for p in pts])
            err = np.array([[100 * (p[1].mean - p[1].low) for p in pts],
                            [100 * (p[1].high - p[1].mean) for p in pts]])
            k = per_algo.get(algo, 0)
            per_algo[algo] = k + 1
            ax.errorbar(x, m, yerr=err, color=algo_color[algo], linestyle=styles[k % 4],
                        marker="o", capsize=3, label=label)
        for g in groups:
            if g.variant:
                continue
            iv = g.success_interval()
            ax.axhline(100 * iv.mean, color=algo_color[g.algorithm], linestyle="--",
                       linewidth=1, label=f"{g.label} (not swept)")
            ax.axhspan(100 * iv.low, 100 * iv.high, color=algo_color[g.algorithm], alpha=0.1)
        if not numeric:
            ax.set_xticks(list(pos.values()), [format_value(v) for v in values])
        ax.set_xlabel(key)
        ax.set_ylabel("success rate (%)")
        ax.set_ylim(0, 105)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2,
                  frameon=False)
    fig.suptitle("Success rate vs swept value: mean over seeds, 95 % percentile bootstrap "
                 f"interval ({stats.RESAMPLES} resamples)", fontsize=9)
    return save_figure(fig, out_dir, "sweep")
