"""The grid's side of the loop's world interface (`dcbrl.envs.world`): keys with features."""

from __future__ import annotations

import numpy as np
import pytest

from dcbrl.envs.features import N_FEATURES
from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.scenario import load_scenario, parse_scenario, read_scenario_toml
from dcbrl.envs.world import key_bounds, key_dim, new_state, observe, world_spec


def features_scenario():  # type: ignore[no-untyped-def]
    data = read_scenario_toml("mars-crater")
    data.setdefault("options", {})["observation"] = "features"
    return parse_scenario(data)


def test_keys_are_the_feature_vectors_and_obs_their_index() -> None:
    """With observation = "features": keys [N, 11] float32 are each agent's feature vector
    (FeatureLayout.encode), obs its exact index; the bounds are the features' ranges."""
    sc = features_scenario()
    spec = world_spec(sc)
    assert key_dim(spec) == N_FEATURES
    worlds = GridWorlds(sc, 1)
    layout = sc.feature_layout
    assert layout is not None
    rng = np.random.default_rng(1)
    s = new_state(spec)
    n = sc.n_agents
    obs, keys = np.empty(n, np.int64), np.zeros((n, N_FEATURES), np.float32)
    low, high = key_bounds(sc)
    for phase in range(len(sc.phases)):
        s.pos[:] = rng.integers(0, sc.n_cells, n)
        observe(spec, s, phase, obs, keys)
        vec = layout.encode(s.pos, worlds.targets, worlds.obstacles, phase)
        assert np.array_equal(keys, vec.astype(np.float32))
        assert np.array_equal(obs, layout.index(vec))
        assert (keys >= low).all() and (keys <= high).all()


def test_cells_give_no_keys() -> None:
    sc = load_scenario("paper")
    spec = world_spec(sc)
    assert key_dim(spec) == 0
    low, high = key_bounds(sc)
    assert low.shape == high.shape == (0,)


@pytest.mark.parametrize("name", ["paper", "rover-crater"])
def test_the_inlined_observation_compiles_without_numba_warnings(name: str) -> None:
    """The world's observe and sensed mask, each inlined twice into a kernel with a reset
    between (as the training loop does), compile without numba's IR warnings: the grid's
    observe_world (an early return, a conditional expression) and the rover's tile row and
    sensed mask (variables bound again in loops, `and` / `or` expressions) made its SSA check
    print a definition "not in scope" (and "please report") at every compile of the training
    kernel, the first thing a new user saw."""
    import warnings

    import numba

    from dcbrl.envs.resolve import load_any_scenario
    from dcbrl.envs.world import n_actions, reset, sensed_mask
    from dcbrl.experiments.loop import new_work

    env = world_spec(load_any_scenario(name))
    work, n = new_work(env, 4), env.starts.shape[0]

    @numba.njit
    def twice(env, s, obs, keys, allowed):  # type: ignore[no-untyped-def]
        total = 0
        for phase in range(3):
            observe(env, s, phase, obs, keys)
            sensed_mask(env, s, phase, allowed)
            total += obs[0]
            reset(env, s)
            observe(env, s, phase, obs, keys)
            sensed_mask(env, s, phase, allowed)
        return total

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        twice(env, work.s, np.zeros(n, np.int64), np.zeros((n, key_dim(env)), np.float32),
              np.ones((n, int(n_actions(env))), np.bool_))
    assert not [w for w in caught if issubclass(w.category, numba.NumbaWarning)]
