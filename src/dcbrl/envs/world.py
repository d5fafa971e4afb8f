"""The world interface of the compiled training loop: one set of names, one implementation per
world, chosen by the type of the world's spec.

`dcbrl.experiments.loop.run_world` is written once against these functions; the grid world
(`envs.grid`: an `EnvSpec` and its `WorldState`) and the rover world (`envs.rover.kernels`: a
`RoverSpec` and its `RoverState`) each provide them. In compiled code each name is a numba
``overload`` that picks the world's implementation while typing the caller (so the choice costs
nothing at run time and the implementation is inlined); called from Python, the same name picks
it by ``isinstance``. What the loop reads of a state directly (``at_target``, ``returns``,
``steps``, ``episode``) has the same name in both states, and ``phase_of`` reads only
``phase_starts``, which both specs have.

- `new_state(env)`, `reset(env, s)`: a world's episode state, and an episode's start.
- `observe(env, s, phase, obs, keys)`: o^p as a table row into obs [N] and, when keys [N, D]
  has D > 0, as a vector (float32): the grid's feature vector with ``observation = "features"``
  (`envs.features`), the rover's continuous observation (`envs.rover.kernels`). `key_dim` gives
  D, `key_bounds` each component's range (for `cbr.similarity.range_weights`).
- `sensed_mask(env, s, phase, allowed)`: safety "sensed" (SPEC 6.3; the rover's range finder).
- `draws(env, rng, steps, n_agents)`: the world's own random draws for `steps` steps,
  [steps, N, K] (the rover's slip noise, K = 2; the grid draws nothing, K = 0).
- `step(env, s, actions, phase, moved, noise)`: one step, writing `moved` (`grid.StepOut`);
  returns (success, failure, truncated).
- `positions(env, s)`: the cells [N] the channel's ``range`` measures between.
- `n_actions(env)`.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from numba.core.errors import NumbaIRAssumptionWarning
from numba.extending import overload

from dcbrl._jit import jit_inline
from dcbrl.arrays import F32, Bool, F, I
from dcbrl.envs import grid
from dcbrl.envs.features import N_FEATURES
from dcbrl.envs.grid import EnvSpec, GridWorlds, StepOut, WorldState
from dcbrl.envs.keys import KeySpace
from dcbrl.envs.resolve import AnyScenario
from dcbrl.envs.rover import kernels as rover
from dcbrl.envs.rover.dynamics import N_HEADINGS, OBS_DIM, OBS_HIGH, OBS_LOW
from dcbrl.envs.rover.kernels import RoverSpec, RoverState
from dcbrl.envs.rover.scenario import RoverScenario

#: numba's SSA pass warns that variables of the overload bodies it inlines are "not in scope",
#: an internal pedantic check (it asks for a bug report), not a fault in the compiled code.
warnings.filterwarnings("ignore", r"variable '.*' is not in scope", NumbaIRAssumptionWarning)

Spec = EnvSpec | RoverSpec
State = WorldState | RoverState



def _is_grid(env_type: Any) -> bool:
    """Whether a numba type (or a Python value) is the grid's `EnvSpec`."""
    return getattr(env_type, "instance_class", None) is EnvSpec or isinstance(env_type, EnvSpec)


# ---- what the kernels call ----------------------------------------------------------------------
def new_state(env: Spec) -> State:
    """A world's episode state at its starts (episode 0)."""
    return grid.new_world_state(env) if isinstance(env, EnvSpec) else rover.new_state(env)


def reset(env: Spec, s: State) -> None:
    """Start an episode in one world (its `episode` index set by the caller)."""
    if isinstance(env, EnvSpec) and isinstance(s, WorldState):
        grid.reset_world(env, s)
    elif isinstance(env, RoverSpec) and isinstance(s, RoverState):
        rover.reset_state(env, s)


def observe(env: Spec, s: State, phase: int, obs: I, keys: F32) -> None:
    """o^p of one world's agents: table rows into obs [N], vectors into keys [N, D] if D > 0."""
    if isinstance(env, EnvSpec) and isinstance(s, WorldState):
        grid.observe_keys_world(env, s.pos, phase, obs, keys)
    elif isinstance(env, RoverSpec) and isinstance(s, RoverState):
        rover.observe_state(env, s, phase, obs, keys)


def sensed_mask(env: Spec, s: State, phase: int, allowed: Bool) -> None:
    """Safety "sensed": allowed [N, A] False for the moves sensed to enter a hazard now."""
    if isinstance(env, EnvSpec) and isinstance(s, WorldState):
        grid.sensed_mask_world(env, s.pos, phase, allowed)
    elif isinstance(env, RoverSpec) and isinstance(s, RoverState):
        rover.sensed_mask_state(env, s, phase, allowed)


def draws(env: Spec, rng: np.random.Generator, steps: int, n_agents: int) -> F:
    """The world's own random draws [steps, N, K] for `steps` steps (K = 0: none)."""
    if isinstance(env, EnvSpec):
        return np.zeros((steps, n_agents, 0))
    out: F = rng.standard_normal((steps, n_agents, 2))
    return out


def step(env: Spec, s: State, actions: I, phase: int, moved: StepOut, noise: F
         ) -> tuple[bool, bool, bool]:
    """One step of one world: writes `moved`; returns (success, failure, truncated)."""
    if isinstance(env, EnvSpec) and isinstance(s, WorldState):
        return grid.step_world(env, s, actions, phase, moved)
    assert isinstance(env, RoverSpec) and isinstance(s, RoverState)
    return rover.step_state(env, s, actions, phase, moved.rewards, moved.acting,
                            moved.absorbing, moved.hit, noise)


def positions(env: Spec, s: State) -> I:
    """The cells [N] between which the channel measures its range."""
    return s.pos if isinstance(s, WorldState) else s.cell


@jit_inline
def phase_of(env: Spec, episode: int) -> int:
    """The phase of an episode (obstacles, storm band) [paper: pre-defined schedule]."""
    return int(np.searchsorted(env.phase_starts, episode, side="right")) - 1


def n_actions(env: Spec) -> int:
    """Actions of every agent: the grid's moves, the rover's 8 headings."""
    return int(env.next_cell.shape[1]) if isinstance(env, EnvSpec) else N_HEADINGS


def key_dim(env: Spec) -> int:
    """D of the vector observation keys [N, D]: 11 features, 12 rover components, else 0."""
    if isinstance(env, EnvSpec):
        return N_FEATURES if env.feature_radix.shape[0] > 0 else 0
    return OBS_DIM


@overload(new_state)
def _new_state(env: Any) -> Any:
    if _is_grid(env):
        def grid_state(env: Any) -> Any:
            return grid.new_world_state(env)
        return grid_state

    def rover_state(env: Any) -> Any:
        return rover.new_state(env)
    return rover_state


@overload(reset, inline="always")
def _reset(env: Any, s: Any) -> Any:
    if _is_grid(env):
        def grid_reset(env: Any, s: Any) -> None:
            grid.reset_world(env, s)
        return grid_reset

    def rover_reset(env: Any, s: Any) -> None:
        rover.reset_state(env, s)
    return rover_reset


@overload(observe, inline="always")
def _observe(env: Any, s: Any, phase: Any, obs: Any, keys: Any) -> Any:
    if _is_grid(env):
        def grid_observe(env: Any, s: Any, phase: Any, obs: Any, keys: Any) -> None:
            grid.observe_keys_world(env, s.pos, phase, obs, keys)
        return grid_observe

    def rover_observe(env: Any, s: Any, phase: Any, obs: Any, keys: Any) -> None:
        rover.observe_state(env, s, phase, obs, keys)
    return rover_observe


@overload(sensed_mask, inline="always")
def _sensed_mask(env: Any, s: Any, phase: Any, allowed: Any) -> Any:
    if _is_grid(env):
        def grid_mask(env: Any, s: Any, phase: Any, allowed: Any) -> None:
            grid.sensed_mask_world(env, s.pos, phase, allowed)
        return grid_mask

    def rover_mask(env: Any, s: Any, phase: Any, allowed: Any) -> None:
        rover.sensed_mask_state(env, s, phase, allowed)
    return rover_mask


@overload(draws)
def _draws(env: Any, rng: Any, steps: Any, n_agents: Any) -> Any:
    if _is_grid(env):
        def grid_draws(env: Any, rng: Any, steps: Any, n_agents: Any) -> Any:
            return np.zeros((steps, n_agents, 0))
        return grid_draws

    def rover_draws(env: Any, rng: Any, steps: Any, n_agents: Any) -> Any:
        return rng.standard_normal((steps, n_agents, 2))
    return rover_draws


@overload(step, inline="always")
def _step(env: Any, s: Any, actions: Any, phase: Any, moved: Any, noise: Any) -> Any:
    if _is_grid(env):
        def grid_step(env: Any, s: Any, actions: Any, phase: Any, moved: Any, noise: Any
                      ) -> tuple[bool, bool, bool]:
            return grid.step_world(env, s, actions, phase, moved)
        return grid_step

    def rover_step(env: Any, s: Any, actions: Any, phase: Any, moved: Any, noise: Any
                   ) -> tuple[bool, bool, bool]:
        return rover.step_state(env, s, actions, phase, moved.rewards,
                                moved.acting, moved.absorbing, moved.hit, noise)
    return rover_step


@overload(positions, inline="always")
def _positions(env: Any, s: Any) -> Any:
    if _is_grid(env):
        def grid_positions(env: Any, s: Any) -> Any:
            return s.pos
        return grid_positions

    def rover_positions(env: Any, s: Any) -> Any:
        return s.cell
    return rover_positions


@overload(n_actions, inline="always")
def _n_actions(env: Any) -> Any:
    if _is_grid(env):
        def grid_actions(env: Any) -> Any:
            return env.next_cell.shape[1]
        return grid_actions

    def rover_actions(env: Any) -> Any:
        return N_HEADINGS
    return rover_actions


@overload(key_dim, inline="always")
def _key_dim(env: Any) -> Any:
    if _is_grid(env):
        def grid_keys(env: Any) -> Any:
            return N_FEATURES if env.feature_radix.shape[0] > 0 else 0
        return grid_keys

    def rover_keys(env: Any) -> Any:
        return OBS_DIM
    return rover_keys


# ---- what `train` asks of a scenario ------------------------------------------------------------
def world_spec(scenario: AnyScenario) -> Spec:
    """The kernels' arrays of a grid or rover scenario."""
    if isinstance(scenario, RoverScenario):
        return rover.rover_spec(scenario)
    return GridWorlds(scenario, 1).spec


def n_observations(scenario: AnyScenario) -> int:
    """Rows of the Q-tables: the grid's observations, the rover's tiles (`rover.n_rows`)."""
    if isinstance(scenario, RoverScenario):
        return rover.n_rows(scenario)
    return scenario.n_observations


def channel_width(scenario: AnyScenario) -> int:
    """The row length of the cells `positions` gives (the channel link's ``width``)."""
    return math.ceil(scenario.width) if isinstance(scenario, RoverScenario) else scenario.width


def key_bounds(scenario: AnyScenario) -> tuple[F, F]:
    """(low, high) [D] of the vector observation keys: the feature ranges on the grid (empty
    unless ``observation = "features"``), the Box bounds of the rover's o^p."""
    if isinstance(scenario, RoverScenario):
        return OBS_LOW.copy(), OBS_HIGH.copy()
    layout = scenario.feature_layout
    if layout is None:
        return np.zeros(0), np.zeros(0)
    start = layout.start.astype(np.float64)
    return start, start + layout.nvec - 1


def key_space(scenario: AnyScenario) -> KeySpace | None:
    """The vector form of o^p DCBRL's similarity retrieval reads (SPEC 6.5): the grid's feature
    ``MultiDiscrete`` with ``observation = "features"`` (discrete: the row is its code), the
    rover's continuous ``Box`` (`key_bounds`); None for the grid's cells (exact slots only)."""
    if isinstance(scenario, RoverScenario):
        low, high = key_bounds(scenario)
        return KeySpace(low, high)
    layout = scenario.feature_layout
    return None if layout is None else KeySpace.of_space(layout.space())


def share_targets(env: Spec, share_scope: str) -> I | None:
    """The targets that define the sharing scope (SPEC 2, `comms.channel.scope_peers`): each
    agent's own target under "same-target" (a rover's target index), else None (everyone)."""
    if isinstance(env, EnvSpec):
        return grid.share_targets(env, share_scope)
    return env.target_index if share_scope == "same-target" else None
