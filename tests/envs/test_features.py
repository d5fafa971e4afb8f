"""The feature observation (SPEC 6.5): the compiled encoder against a plain reading of the SPEC,
and the exact index as a bijection between the MultiDiscrete space and range(size)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dcbrl.envs.features import DEFAULT_MAX_DISTANCE, N_FEATURES, FeatureLayout, observe
from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.scenario import parse_scenario


def reference(r: int, c: int, tr: int, tc: int, blocked: set[tuple[int, int]], h: int, w: int,
              max_distance: int) -> list[int]:
    """SPEC 6.5 read plainly: 8 neighbour obstacle bits (row-major, off-grid blocked), the signs
    of the target's row and column offsets, the clipped Manhattan distance."""
    bits = []
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if (dr, dc) == (0, 0):
                continue
            nr, nc = r + dr, c + dc
            off_grid = not (0 <= nr < h and 0 <= nc < w)
            bits.append(1 if off_grid or (nr, nc) in blocked else 0)

    def sign(x: int) -> int:
        return 1 if x > 0 else (-1 if x < 0 else 0)

    return [*bits, sign(tr - r), sign(tc - c), min(abs(tr - r) + abs(tc - c), max_distance)]


@st.composite
def worlds(draw: st.DrawFn) -> tuple[int, int, np.ndarray, int, np.ndarray, np.ndarray, int]:
    h = draw(st.integers(1, 7))
    w = draw(st.integers(1, 7))
    n_phases = draw(st.integers(1, 3))
    flat = draw(st.lists(st.booleans(), min_size=n_phases * h * w, max_size=n_phases * h * w))
    obstacles = np.array(flat, dtype=bool).reshape(n_phases, h * w)
    phase = draw(st.integers(0, n_phases - 1))
    n = draw(st.integers(1, 5))
    pos = np.array(draw(st.lists(st.integers(0, h * w - 1), min_size=n, max_size=n)))
    targets = np.array(draw(st.lists(st.integers(0, h * w - 1), min_size=n, max_size=n)))
    max_distance = draw(st.integers(0, 12))
    return h, w, obstacles, phase, pos, targets, max_distance


@given(worlds())
@settings(max_examples=200, deadline=None)
def test_encoder_matches_the_spec_reference(
    world: tuple[int, int, np.ndarray, int, np.ndarray, np.ndarray, int],
) -> None:
    h, w, obstacles, phase, pos, targets, max_distance = world
    layout = FeatureLayout(h, w, max_distance)
    got = layout.encode(pos, targets, obstacles, phase)
    blocked = {divmod(int(s), w) for s in np.flatnonzero(obstacles[phase])}
    for n in range(pos.size):
        r, c = divmod(int(pos[n]), w)
        tr, tc = divmod(int(targets[n]), w)
        assert got[n].tolist() == reference(r, c, tr, tc, blocked, h, w, max_distance)
    assert layout.space().contains(got[0])


def test_hand_worked_vector() -> None:
    """3 x 3 grid, agent in the centre, obstacle above-left and right, target at the bottom-left
    corner: bits 1 and 5 of the row-major offsets, direction (+1, -1), distance 2."""
    layout = FeatureLayout(3, 3, DEFAULT_MAX_DISTANCE)
    obstacles = np.zeros((1, 9), dtype=bool)
    obstacles[0, [0, 5]] = True
    vec = layout.encode(np.array([4]), np.array([6]), obstacles, 0)[0]
    assert vec.tolist() == [1, 0, 0, 0, 1, 0, 0, 0, 1, -1, 2]
    # at the top-left corner, off-grid neighbours are blocked; the agent at its own target
    vec = layout.encode(np.array([0]), np.array([0]), obstacles, 0)[0]
    assert vec.tolist() == [1, 1, 1, 1, 0, 1, 0, 0, 0, 0, 0]


def test_low_bits_are_the_neighbour_code_of_cell_plus_neighbors() -> None:
    """The index's low 8 bits equal GridWorlds' "cell+neighbors" code on the same cells."""
    sc = parse_scenario({
        "width": 5, "height": 4, "agents": [{"start": [0, 0], "target": [3, 4]}],
        "phases": [{"episodes": 1, "obstacles": [[1, 1], [2, 3], [0, 4]]}],
        "options": {"observation": "cell+neighbors"},
    })
    env = GridWorlds(sc, 1)
    layout = FeatureLayout(sc.height, sc.width)
    cells = np.arange(sc.n_cells)
    vecs = layout.encode(cells, np.full(cells.size, sc.index((3, 4))), env.obstacles, 0)
    assert env.neighbour_code is not None
    np.testing.assert_array_equal(layout.index(vecs) % 256, env.neighbour_code[0])


def test_index_is_a_bijection_onto_range_size() -> None:
    """Every vector of the space (enumerated) has a distinct index, and they fill range(size)."""
    layout = FeatureLayout(4, 4, max_distance=2)
    ranges = [range(s, s + k) for s, k in zip(layout.start, layout.nvec, strict=True)]
    vecs = np.array(list(itertools.product(*ranges)), dtype=np.int64)
    assert vecs.shape == (layout.size, N_FEATURES)
    codes = layout.index(vecs)
    assert sorted(codes.tolist()) == list(range(layout.size))
    np.testing.assert_array_equal(layout.decode(codes), vecs)


@given(st.integers(0, 30), st.data())
@settings(max_examples=100, deadline=None)
def test_index_and_decode_are_inverse(max_distance: int, data: st.DataObject) -> None:
    layout = FeatureLayout(3, 3, max_distance)
    code = data.draw(st.integers(0, layout.size - 1))
    vec = layout.decode(np.array([code]))
    assert layout.space().contains(vec[0])
    assert int(layout.index(vec)[0]) == code
    sample = layout.space().sample()
    assert layout.decode(layout.index(sample[None]))[0].tolist() == sample.tolist()


def test_size_and_space() -> None:
    layout = FeatureLayout(32, 32, max_distance=8)
    assert layout.size == 2**8 * 3 * 3 * 9
    assert layout.space().nvec.tolist() == [2] * 8 + [3, 3, 9]


def test_bad_layout_and_codes_are_refused() -> None:
    with pytest.raises(ValueError, match="feature_max_distance"):
        FeatureLayout(3, 3, -1)
    with pytest.raises(ValueError, match="out of range"):
        FeatureLayout(3, 3, 1).decode(np.array([FeatureLayout(3, 3, 1).size]))


def test_observe_grid_worlds_in_their_own_phase() -> None:
    """`observe` encodes each world's agents in that world's phase, towards their own targets."""
    sc = parse_scenario({
        "width": 4, "height": 3,
        "agents": [{"start": [1, 1], "target": [2, 3]}, {"start": [0, 0], "target": [0, 3]}],
        "phases": [{"episodes": 1, "obstacles": [[0, 1]]}, {"episodes": 1, "obstacles": [[1, 2]]}],
    })
    env = GridWorlds(sc, 2)
    env.reset()
    env.episode[1] = 1  # world 1 in phase 1
    layout = FeatureLayout.of(env, max_distance=2)
    got = observe(env, layout)
    assert got.shape == (2, 2, N_FEATURES)
    for w in range(2):
        expected = layout.encode(env.pos[w], env.targets, env.obstacles, int(env.phase[w]))
        np.testing.assert_array_equal(got[w], expected)
    # agent 0 at (1, 1): the obstacle (0, 1) is above it in phase 0, (1, 2) right of it in 1
    assert got[0, 0, :8].tolist() == [0, 1, 0, 0, 0, 0, 0, 0]
    assert got[1, 0, :8].tolist() == [0, 0, 0, 0, 1, 0, 0, 0]
    assert got[0, 0, 8:].tolist() == [1, 1, 2]  # (2, 3) is 3 away, clipped to 2
