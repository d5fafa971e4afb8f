"""Tile coding: indices by hand, their range, the offsets of several tilings, the rover default."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dcbrl.envs.rover.dynamics import OBS_DIM, RoverWorlds
from dcbrl.envs.rover.scenario import load_rover_scenario
from dcbrl.envs.rover.tiles import TileCoder, position_coder


def test_one_tiling_by_hand() -> None:
    coder = TileCoder([0.0, 0.0], [1.0, 2.0], tiles=(4, 2))
    assert coder.n_rows == 8
    # x in quarters, y in halves of [0, 2]; row = i_x * 2 + i_y
    obs = [[0.0, 0.0], [0.3, 1.5], [0.99, 0.1], [1.0, 2.0], [-5.0, 9.0]]
    assert coder.row(obs).tolist() == [0, 3, 6, 7, 1]


def test_several_tilings_by_hand() -> None:
    coder = TileCoder([0.0], [1.0], tiles=(2,), n_tilings=2)
    assert coder.per_dim.tolist() == [3] and coder.n_rows == 6
    assert coder.offsets[:, 0].tolist() == [0.0, 0.5]
    # tiling 0: edges at 0.5; tiling 1 (rows 3..5) shifted by half a tile: edges at 0.25, 0.75
    assert coder.indices([[0.1], [0.3], [0.6], [0.8]]).tolist() == [
        [0, 3], [0, 4], [1, 4], [1, 5]]
    with pytest.raises(ValueError, match="single tiling"):
        coder.row([[0.1]])


@settings(max_examples=60, deadline=None)
@given(
    obs=arrays(np.float64, (5, 3), elements=st.floats(-2, 3)),
    tiles=st.tuples(st.integers(1, 6), st.integers(1, 6)),
    n_tilings=st.integers(1, 4),
)
def test_indices_in_range_and_per_tiling(obs: np.ndarray, tiles: tuple[int, int],
                                         n_tilings: int) -> None:
    coder = TileCoder([0.0, -1.0, 0.0], [1.0, 1.0, 2.0], tiles=tiles, n_tilings=n_tilings,
                      dims=(0, 2))
    idx = coder.indices(obs)
    assert idx.shape == (5, n_tilings)
    per = coder.tiles_per_tiling
    for j in range(n_tilings):
        assert ((idx[:, j] >= j * per) & (idx[:, j] < (j + 1) * per)).all()
    # component 1 is not tiled: changing it changes nothing
    moved = obs.copy()
    moved[:, 1] += 0.7
    assert np.array_equal(coder.indices(moved), idx)


@settings(max_examples=60, deadline=None)
@given(a=st.floats(0, 1), b=st.floats(0, 1))
def test_shared_tiles_fall_with_distance(a: float, b: float) -> None:
    """In 1-D, 8 tilings of tiles 1/4 wide have their edges 1/32 apart in all: two points at
    distance d are split by between floor(32 d) and ceil(32 d) of the tilings."""
    coder = TileCoder([0.0], [1.0], tiles=(4,), n_tilings=8)
    ia, ib = coder.indices([[a]])[0], coder.indices([[b]])[0]
    shared = int((ia == ib).sum())
    d = abs(a - b) * 32
    assert max(8 - int(np.ceil(d + 1e-9)), 0) <= shared <= max(8 - int(np.floor(d - 1e-9)), 0)


def test_rover_position_coder_rows() -> None:
    sc = load_rover_scenario("rover-crater")
    coder = position_coder(sc)
    assert coder.n_rows == 32 * 32
    worlds = RoverWorlds(sc, 1)
    obs = worlds.reset()[0]
    assert obs.shape == (8, OBS_DIM)
    rows = coder.row(obs)
    # rover 0 at (3, 16): tile x 3, tile y 16 -> 3 * 32 + 16
    assert rows[0] == 3 * 32 + 16
    assert ((rows >= 0) & (rows < coder.n_rows)).all()


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="tiles"):
        TileCoder([0.0, 0.0], [1.0, 1.0], tiles=(2,))
    with pytest.raises(ValueError, match="dims"):
        TileCoder([0.0], [1.0], tiles=(2,), dims=(3,))
    with pytest.raises(ValueError, match="low < high"):
        TileCoder([0.0], [0.0], tiles=(2,))
    with pytest.raises(ValueError, match="components"):
        TileCoder([0.0], [1.0], tiles=(2,)).indices([[0.1, 0.2]])
