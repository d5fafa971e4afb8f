"""`dcbrl.experiments.plots.save_figure`: the PNG and SVG, drawn side by side or one after the
other, are the same bytes; a failed child leaves the SVG to this process."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest

from dcbrl.experiments import background, plots


def _figure(layout: str | None) -> Any:
    """A small figure with a rasterised dense curve, text and a constrained layout (or none)."""
    fig, ax = plt.subplots(figsize=(4, 3), layout=layout)
    x = np.linspace(0, 10, 2000)
    ax.plot(x, np.sin(x), zorder=plots.RASTER_Z - 0.2)
    ax.fill_between(x, np.sin(x) - 0.2, np.sin(x) + 0.2, alpha=0.2, zorder=plots.RASTER_Z - 0.4)
    plots._raster(ax)
    ax.set_xlabel("episode")
    ax.set_title("a title")
    return fig


def _files(out: Path, stem: str) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(out.glob(f"{stem}.*"))}


@pytest.fixture
def children(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """The SVG children `save_figure` starts, forking allowed though the test process may run
    other threads (pytest-xdist's): the child only draws and writes a file."""
    if not plots.FORK_SVG:
        pytest.skip("the SVG is not drawn in a child on this platform")
    started: list[Any] = []
    start_child = background.start_child

    def counted(*args: Any) -> Any:
        child = start_child(*args)
        started.append(child)
        return child

    monkeypatch.setattr(background, "may_fork", lambda: True)
    monkeypatch.setattr(background, "start_child", counted)
    return started


@pytest.mark.parametrize("layout", [None, "constrained"])
def test_side_by_side_and_in_turn_write_the_same_bytes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, children: list[Any],
        layout: str | None) -> None:
    written: dict[str, dict[str, bytes]] = {}
    for fork in (True, False, True):
        monkeypatch.setattr(plots, "FORK_SVG", fork)
        out = tmp_path / f"fork-{fork}-{len(written)}"
        paths = plots.save_figure(_figure(layout), out, "fig")
        assert [p.name for p in paths] == ["fig.png", "fig.svg"]
        written[out.name] = _files(out, "fig")
    assert len(children) == 2 and all(c is not None and c.exitcode == 0 for c in children)
    first, *rest = written.values()
    assert set(first) == {"fig.png", "fig.svg"}
    assert first["fig.png"].startswith(b"\x89PNG")
    svg = first["fig.svg"].decode()
    assert "<dc:date>" not in svg and "<text" in svg and svg.count("<image") == 1
    assert all(r == first for r in rest)


def test_a_failed_child_leaves_the_svg_to_this_process(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, children: list[Any]) -> None:
    parent = os.getpid()
    drawn_here: list[Path] = []
    write_svg = plots._write_svg

    def failing_in_child(fig: Any, path: Path) -> None:
        if os.getpid() != parent:
            path.write_text("half an SVG")
            raise RuntimeError("the child fails")
        drawn_here.append(path)
        write_svg(fig, path)

    monkeypatch.setattr(plots, "_write_svg", failing_in_child)
    plots.save_figure(_figure(None), tmp_path / "failed", "fig")
    assert len(children) == 1 and children[0].exitcode == 1  # it started, and failed
    assert drawn_here == [tmp_path / "failed" / "fig.svg"]
    monkeypatch.setattr(plots, "_write_svg", write_svg)
    monkeypatch.setattr(plots, "FORK_SVG", False)
    plots.save_figure(_figure(None), tmp_path / "in-turn", "fig")
    assert _files(tmp_path / "failed", "fig") == _files(tmp_path / "in-turn", "fig")


def _groups(n: int = 3) -> list[plots.GroupData]:
    """n groups of 4 synthetic runs of 300 episodes in 3 phases, with evaluations and hits."""
    rng = np.random.default_rng(3)
    groups = []
    for k, algorithm in enumerate(("dcbrl", "ma-ql", "ma-lql", "ma-hql")[:n]):
        runs = []
        for seed in range(4):
            success = (rng.random(300) < 0.3 + 0.2 * k).astype(np.float64)
            arrays = {"phase": np.repeat([0.0, 1.0, 2.0], 100), "success": success,
                      "team_return": rng.normal(size=300), "steps": rng.integers(2, 40, 300)
                      .astype(np.float64), "hits": rng.integers(0, 3, 300).astype(np.float64)}
            evals = {"episode": np.repeat([100.0, 200.0, 300.0], 2),
                     "success": (rng.random(6) < 0.5).astype(np.float64)}
            runs.append(plots.RunData(seed, arrays, evals))
        groups.append(plots.GroupData(algorithm, {}, runs))
    return groups


def test_figure2_curves_on_threads_are_the_curves_one_after_another() -> None:
    """`_all_curves` (groups on threads) gives every number `figure2_curves` gives alone."""
    from dcbrl.experiments.stats import WINDOW

    groups = _groups()
    breaks = plots._breaks(groups)
    assert breaks == [100, 200]
    together = plots._all_curves(groups, WINDOW, breaks)
    for g, c in zip(groups, together, strict=True):
        alone = plots.figure2_curves(g, WINDOW, breaks)
        for a, b in ((c.team_return, alone.team_return), (c.steps, alone.steps)):
            for name in ("mean", "episodes", "low", "high"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        np.testing.assert_array_equal(c.training, alone.training)
        assert c.greedy is not None and alone.greedy is not None
        for x, y in zip(c.greedy, alone.greedy, strict=True):
            np.testing.assert_array_equal(x, y)
        assert list(c.counts) == ["hits"]
        np.testing.assert_array_equal(c.counts["hits"], alone.counts["hits"])
        assert c.success == alone.success
    # and the curves are the groups' own: different groups, different numbers
    assert not np.array_equal(together[0].training, together[2].training)


@pytest.mark.parametrize("blocked", ["fig.png", "fig.svg"])
def test_a_file_that_cannot_be_written_is_raised_by_wait(
        tmp_path: Path, children: list[Any], blocked: str) -> None:
    """The PNG's encoding (on a thread) and the SVG (in a child, then here) raise their
    OSError from `PendingFigure.wait`, in the caller's thread, and the other file is written."""
    (tmp_path / blocked).mkdir()  # a folder where the file should go
    pending = plots.start_saving(_figure(None), tmp_path, "fig")
    assert pending.paths == [tmp_path / "fig.png", tmp_path / "fig.svg"]
    with pytest.raises(IsADirectoryError):
        pending.wait()
    other = ({"fig.png", "fig.svg"} - {blocked}).pop()
    assert (tmp_path / other).stat().st_size > 0


@pytest.mark.parametrize("frame_groups", [None, 3, 2])
def test_figure2_drawn_into_a_frame_made_ahead_is_the_same_figure(
        tmp_path: Path, frame_groups: int | None) -> None:
    """A `figure2_frame` made before the data (the report helper's) gives the same PNG and
    SVG bytes as none; one for another number of groups is closed and not used."""
    groups = _groups(3)
    plots.figure2(groups, tmp_path / "fresh")
    frame = None if frame_groups is None else plots.figure2_frame(frame_groups)
    fig = plots.draw_figure2(groups, frame=frame)
    if frame is not None:
        assert (fig is frame.fig) == (frame_groups == 3)
    if frame is not None and frame_groups != 3:  # closed: no longer among pyplot's figures
        assert all(plt.figure(n) is not frame.fig for n in plt.get_fignums())
    plots.save_figure(fig, tmp_path / "framed", "figure2")
    assert _files(tmp_path / "framed", "figure2") == _files(tmp_path / "fresh", "figure2")
