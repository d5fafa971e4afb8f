"""The paper preset's three phase properties (SPEC section 1), checked by BFS; scenario validation.

Run with ``-s`` to see the preset's grids and shortest path lengths per phase and agent.
"""

from __future__ import annotations

import re
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from dcbrl.envs.scenario import (
    Scenario,
    ScenarioError,
    bfs_distance,
    load_scenario,
    preset_names,
    shortest_path_cells,
)

Grid = tuple[int, int]


def all_shortest_paths(
    height: int, width: int, obstacles: NDArray[np.bool_], start: Grid, target: Grid
) -> list[tuple[int, ...]]:
    """Every shortest path (as cell indices) from start to target: our own BFS, independent of
    `bfs_distance`, followed by a walk back along the BFS layers."""

    def idx(cell: Grid) -> int:
        return cell[0] * width + cell[1]

    dist = {start: 0}
    queue = deque([start])
    while queue:
        r, c = queue.popleft()
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            inside = 0 <= nr < height and 0 <= nc < width
            if inside and (nr, nc) not in dist and not obstacles[idx((nr, nc))]:
                dist[(nr, nc)] = dist[(r, c)] + 1
                queue.append((nr, nc))
    if target not in dist:
        return []

    def back(cell: Grid) -> list[list[int]]:
        if cell == start:
            return [[idx(cell)]]
        r, c = cell
        out = []
        for prev in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if dist.get(prev) == dist[cell] - 1:
                out += [p + [idx(cell)] for p in back(prev)]
        return out

    return [tuple(p) for p in back(target)]


@pytest.fixture(scope="module")
def paper() -> Scenario:
    return load_scenario("paper")


def test_paper_preset_is_shipped_and_matches_spec_layout(paper: Scenario) -> None:
    assert "paper" in preset_names()
    assert (paper.width, paper.height, paper.n_agents, len(paper.phases)) == (5, 5, 2, 3)
    assert [a.start for a in paper.agents] == [(0, 0), (0, 4)]
    assert [a.target for a in paper.agents] == [(4, 2), (4, 2)]
    assert [p.episodes for p in paper.phases] == [1000, 1000, 1000]
    assert paper.total_episodes == 3000
    assert all(int(m.sum()) == 3 for m in paper.obstacle_masks)  # 3 obstacles [paper]
    assert paper.n_actions == 4 and paper.n_observations == 25
    assert paper.max_steps == 100


def test_paper_preset_shortest_paths(paper: Scenario) -> None:
    """Every phase solvable, and the lengths the SPEC states: 6,6 / 6,6 / 8,6."""
    lengths = paper.shortest_paths()
    for p in range(len(paper.phases)):
        print(f"\nphase {p + 1}: shortest paths (agent 0, agent 1) = {tuple(lengths[p])}")
        print(paper.ascii(p))
    assert lengths == [[6, 6], [6, 6], [8, 6]]
    for p, mask in enumerate(paper.obstacle_masks):  # our own BFS agrees with bfs_distance
        for i, a in enumerate(paper.agents):
            paths = all_shortest_paths(paper.height, paper.width, mask, a.start, a.target)
            assert paths, f"agent {i} cannot reach its target in phase {p + 1}"
            assert {len(path) - 1 for path in paths} == {lengths[p][i]}


def test_paper_phase_2_is_minor(paper: Scenario) -> None:
    """For every agent, some shortest path of phase 1 avoids every phase-2 obstacle."""
    m1, m2 = paper.obstacle_masks[0], paper.obstacle_masks[1]
    assert not np.array_equal(m1, m2)  # something does change
    for i, a in enumerate(paper.agents):
        d1 = bfs_distance(paper.height, paper.width, m1, a.start, a.target)
        d2 = bfs_distance(paper.height, paper.width, m2, a.start, a.target)
        assert d1 is not None and d2 == d1
        paths1 = all_shortest_paths(paper.height, paper.width, m1, a.start, a.target)
        free = [p for p in paths1 if not m2[list(p)].any()]
        assert free, f"agent {i}: every phase-1 shortest path is blocked in phase 2"
        # the same through the library's helper: a free phase-1 shortest path exists iff the
        # distance through cells free in both phases equals phase 1's
        assert bfs_distance(paper.height, paper.width, m1 | m2, a.start, a.target) == d1
        assert set(free[0]) <= shortest_path_cells(paper.height, paper.width, m1, a.start, a.target)


def test_paper_phase_3_is_drastic(paper: Scenario) -> None:
    """For some agent every shortest path of phase 2 is blocked in phase 3, and its path grows."""
    m2, m3 = paper.obstacle_masks[1], paper.obstacle_masks[2]
    drastic = []
    for i, a in enumerate(paper.agents):
        paths2 = all_shortest_paths(paper.height, paper.width, m2, a.start, a.target)
        all_blocked = all(m3[list(p)].any() for p in paths2)
        d2 = bfs_distance(paper.height, paper.width, m2, a.start, a.target)
        d3 = bfs_distance(paper.height, paper.width, m3, a.start, a.target)
        assert d2 is not None and d3 is not None
        if all_blocked:
            assert d3 > d2
            drastic.append(i)
    assert drastic == [0]  # agent 0's corridor down column 0 is closed; agent 1 keeps its path


# ---- validation: bad scenarios are refused with a message naming the field ---------------------

GOOD = """
width = 4
height = 3
max_steps = 20
[[agents]]
start = [0, 0]
target = [2, 3]
[[agents]]
start = [0, 3]
target = [2, 3]
[[phases]]
episodes = 2
obstacles = [[1, 1]]
[[phases]]
episodes = 2
obstacles = [[1, 2]]
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_good_scenario_loads(tmp_path: Path) -> None:
    sc = load_scenario(write(tmp_path, GOOD))
    assert (sc.width, sc.height, sc.n_agents, sc.phase_starts) == (4, 3, 2, [0, 2])
    assert sc.shortest_paths() == [[5, 2], [5, 2]]
    assert load_scenario(str(write(tmp_path, GOOD))) == sc  # a str path works too


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        # start / target on an obstacle or off the grid
        ("start = [0, 0]", "start = [1, 1]", "agents[0].start"),
        ("obstacles = [[1, 2]]", "obstacles = [[2, 3]]", "agents[0].target"),
        ("start = [0, 0]", "start = [3, 0]", "agents[0].start"),
        ("start = [0, 0]", "start = [0, -1]", "agents[0].start"),
        ("target = [2, 3]\n[[agents]]", "target = [2, 4]\n[[agents]]", "agents[0].target"),
        ("obstacles = [[1, 1]]", "obstacles = [[5, 1]]", "phases[0].obstacles"),
        # target unreachable in some phase (phase 2 walls off column 3's bottom corner)
        ("obstacles = [[1, 2]]", "obstacles = [[1, 3], [2, 2]]", "phases[1]"),
        # max_steps shorter than a shortest path
        ("max_steps = 20", "max_steps = 4", "max_steps"),
        # non-positive sizes and counts
        ("width = 4", "width = 0", "width"),
        ("height = 3", "height = -2", "height"),
        ("max_steps = 20", "max_steps = 0", "max_steps"),
        ("episodes = 2\nobstacles = [[1, 1]]", "episodes = 0\nobstacles = [[1, 1]]", "episodes"),
        # unknown keys, at the top and nested
        ("width = 4", "width = 4\ncolour = 'red'", "colour"),
        ("episodes = 2\nobstacles = [[1, 1]]", "episodes = 2\nobstacle = [[1, 1]]", "obstacle"),
        # wrong types
        ("width = 4", "width = '4'", "width"),
        ("width = 4", "width = 4.0", "width"),
        ("start = [0, 0]", "start = [0, 0.5]", "start"),
        ("start = [0, 0]", "start = 'top-left'", "start"),
        ("max_steps = 20", "max_steps = true", "max_steps"),
    ],
)
def test_bad_scenario_names_the_field(tmp_path: Path, old: str, new: str, field: str) -> None:
    assert old in GOOD
    with pytest.raises(ScenarioError) as err:
        load_scenario(write(tmp_path, GOOD.replace(old, new, 1)))
    assert field in str(err.value), str(err.value)


def test_overlapping_starts_refused_only_with_collisions(tmp_path: Path) -> None:
    shared = GOOD.replace("start = [0, 3]", "start = [0, 0]")
    assert load_scenario(write(tmp_path, shared)).n_agents == 2  # agents may share a cell
    with pytest.raises(ScenarioError, match="agents") as err:
        load_scenario(write(tmp_path, shared + "[options]\ncollisions = true\n"))
    assert "start" in str(err.value)


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (GOOD.replace("[[agents]]\nstart = [0, 3]\ntarget = [2, 3]\n", ""), None),
        ("width = 4\nheight = 3\nphases = [{episodes = 1}]\n", "agents"),
        (GOOD.split("[[agents]]")[0] + "phases = [{episodes = 1}]\nagents = []\n", "agents"),
        (GOOD.split("[[phases]]")[0], "phases"),
        (GOOD + "[options]\nobservation = 'pixels'\n", "options.observation"),
        (GOOD + "[rewards]\nstep = 'minus one'\n", "rewards.step"),
    ],
)
def test_missing_or_bad_sections(tmp_path: Path, text: str, field: str | None) -> None:
    if field is None:  # control: one agent fewer is still a valid scenario
        assert load_scenario(write(tmp_path, text)).n_agents == 1
        return
    with pytest.raises(ScenarioError) as err:
        load_scenario(write(tmp_path, text))
    assert field in str(err.value), str(err.value)


def test_corrupt_toml_refused(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write(tmp_path, GOOD + "\nwidth = = 3\n"))


def test_missing_file_refused(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such scenario file") as err:
        load_scenario(tmp_path / "nope.toml")
    assert "paper" in str(err.value)  # the message lists the presets
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario("no-such-preset")


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ("width = 65", "width: Input should be less than or equal to 64"),
        ("width = 1000000000000", "width"),
        ("max_steps = 10001", "max_steps"),
        ("[rewards]\nstep = nan", "rewards.step: a reward must be a finite number, got NaN"),
        ("[rewards]\ntarget = inf", "rewards.target: a reward must be a finite number"),
        ("[rewards]\nobstacle = 1e9", "rewards.obstacle"),
        ("[channel]\ndelay = 1000000000", "channel.delay must be in 0..1000"),
        ("[options]\nstay_action = 1", "options.stay_action"),
    ],
)
def test_limits_are_enforced(tmp_path: Path, change: str, words: str) -> None:
    """docs/experiments.md, "Limits": each is refused before any mask or BFS is computed."""
    head, _, rest = GOOD.partition("[[agents]]")
    key = change.split(" ")[0]
    if change.startswith("["):
        text = GOOD + "\n" + change + "\n"
    else:
        lines = [ln for ln in head.splitlines() if not ln.startswith(key + " ")]
        text = "\n".join([*lines, change, ""]) + "[[agents]]" + rest
    with pytest.raises(ScenarioError, match=re.escape(words)):
        load_scenario(write(tmp_path, text))


def test_phase_and_agent_counts_are_limited(tmp_path: Path) -> None:
    phases = "[[phases]]\nepisodes = 1\n" * 101
    with pytest.raises(ScenarioError, match="phases: List should have at most 100 items"):
        load_scenario(write(tmp_path, GOOD.split("[[phases]]")[0] + phases))
    agents = "".join(f"[[agents]]\nstart = [0, {c}]\ntarget = [63, {c}]\n" for c in range(65))
    text = f"width = 64\nheight = 64\n{agents}[[phases]]\nepisodes = 1\n"
    with pytest.raises(ScenarioError, match="agents: List should have at most 64 items"):
        load_scenario(write(tmp_path, text))


def test_file_kinds_are_named(tmp_path: Path) -> None:
    path = write(tmp_path, GOOD)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())  # a UTF-8 byte-order mark
    assert load_scenario(path).width == 4
    with pytest.raises(ScenarioError, match="a directory, not a scenario file"):
        load_scenario(tmp_path)
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario("/dev/null")
    with pytest.raises(ScenarioError, match="is 305 bytes long"):
        load_scenario(tmp_path / ("x" * 300 + ".toml"))
    with pytest.raises(ScenarioError, match="NUL"):
        load_scenario(str(tmp_path / "a\x00b.toml"))
    path.write_bytes(b"width = 4\xff\n")
    with pytest.raises(ScenarioError, match="not UTF-8 text"):
        load_scenario(path)


def test_distance_maps_agree_with_the_plain_bfs() -> None:
    """The all-sources NumPy BFS that validation uses gives `_bfs_all`'s distances."""
    from dcbrl.envs.scenario import _bfs_all, distance_maps

    rng = np.random.default_rng(3)
    for _ in range(20):
        h, w = (int(x) for x in rng.integers(1, 12, size=2))
        mask = rng.random(h * w) < 0.3
        sources = [(int(rng.integers(h)), int(rng.integers(w))) for _ in range(3)]
        maps = distance_maps(h, w, mask, sources)
        for k, src in enumerate(sources):
            plain = _bfs_all(h, w, mask, src)
            want = [plain.get((c // w, c % w), -1) for c in range(h * w)]
            assert maps[k].tolist() == want


def test_the_largest_allowed_scenario_validates_in_seconds(tmp_path: Path) -> None:
    """64 x 64, 64 agents, 100 phases: one BFS per distinct layout (it took minutes before)."""
    import time

    agents = "".join(f"[[agents]]\nstart = [0, {c}]\ntarget = [63, {c}]\n" for c in range(64))
    text = ("width = 64\nheight = 64\nmax_steps = 10000\n" + agents
            + "[[phases]]\nepisodes = 1\n[phases.generator]\ndensity = 0.2\n" * 100)
    start = time.monotonic()
    sc = load_scenario(write(tmp_path, text))
    assert sc.shortest_paths()[99] == sc.shortest_paths()[0]
    assert time.monotonic() - start < 30


def test_table_size_is_limited(tmp_path: Path) -> None:
    """Neighbour observations on a 64 x 64 grid would need gigabytes of tables per world."""
    text = ("width = 64\nheight = 64\nmax_steps = 200\n"
            "[[agents]]\nstart = [0, 0]\ntarget = [63, 63]\n"
            "[[agents]]\nstart = [0, 1]\ntarget = [63, 62]\n[[phases]]\nepisodes = 1\n"
            "[options]\nobservation = \"cell+neighbors\"\n")
    with pytest.raises(ScenarioError, match="2 agents x 1048576 observations"):
        load_scenario(write(tmp_path, text))
    assert load_scenario(write(tmp_path, text.replace("cell+neighbors", "cell"))).n_agents == 2
