"""Scenarios: the grid, the agents' starts and targets, the obstacle phases, rewards and options.

A scenario is a TOML file validated into the typed model `Scenario` (SPEC section 1). Cells are
``(row, column)`` with row 0 at the top; a cell's index is ``row * width + column`` (the agent's
physical observation o^p). Presets ship as data files in ``dcbrl/envs/presets``.

Target rules (``[options] targets``) [ours]:

- ``"own"`` (default, the SPEC's rule): agent i must reach its own ``agents[i].target``; arriving
  there gives it the target reward and it stops acting; the episode succeeds when every agent is
  at its own target.
- ``"team"``: the scenario's *target cells* are the distinct cells among all agents' ``target``
  entries (K <= N of them). A target cell is *claimed* by the first agent that moves onto it while
  it is unclaimed: that agent gets the target reward and stops there for the rest of the episode.
  When several agents move onto the same unclaimed cell in one step, the lowest-numbered one claims
  it and the others have made an ordinary move. Moving onto an already claimed target cell is an
  ordinary move (step reward, the agent keeps acting). The episode succeeds as soon as every target
  cell is claimed and no agent hit an obstacle in that step; every agent then stops. Agents that
  claimed nothing get no target reward. Failure (an obstacle hit) and truncation (the step cap) are
  as in ``"own"``. With collisions on, any target cell may be shared. Validation: no agent starts
  on a target cell, and in every phase there is an assignment of distinct agents to the K target
  cells in which each agent reaches its cell by BFS within ``max_steps`` (a bipartite matching,
  which implies that every target is reachable by some agent). `Scenario.shortest_paths` gives,
  in this mode, each agent's distance to its nearest target cell.

A scenario may carry a ``[channel]`` table (`ChannelConfig`: ``delay``, ``drop``, ``range``): the
default channel of experiments on it; an experiment's own ``[channel]`` keys override it key by
key. New optional fields (``channel``, ``options.targets``, ``options.feature_max_distance``) are
left out of the serialized model while at their defaults, so existing scenarios keep their identity
hashes (and stores resume).

Observations (``[options] observation``): ``"cell"`` (default, the paper's o^p),
``"cell+neighbors"``, or ``"features"`` (SPEC 6.5, `dcbrl.envs.features`): what the agent senses,
not where it is, so a case or a Q-table row carries to other cells, other targets and unseen maps.
``feature_max_distance`` (default 8, only with features) clips the distance feature. With
features the agent's own target (``agents[i].target``) gives the direction, also under
``targets = "team"``.
"""

from __future__ import annotations

import math
import tomllib
from collections import deque
from collections.abc import Sequence
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    SerializationInfo,
    SerializerFunctionWrapHandler,
    StrictBool,
    StrictInt,
    ValidationError,
    model_serializer,
    model_validator,
)

from dcbrl.comms.config import ChannelConfig, strict_channel
from dcbrl.envs.features import DEFAULT_MAX_DISTANCE, FeatureLayout
from dcbrl.envs.generate import Generator, generate_obstacles
from dcbrl.errors import InputError
from dcbrl.limits import (
    MAX_AGENT_OBSERVATIONS,
    MAX_AGENTS,
    MAX_EPISODES,
    MAX_PHASES,
    MAX_REWARD,
    MAX_SIDE,
    MAX_STEPS,
    describe,
    read_text_file,
)

Cell = tuple[StrictInt, StrictInt]
PositiveInt = Annotated[StrictInt, Field(gt=0)]


def _reward(value: Any) -> float | int:
    """A finite reward in [-MAX_REWARD, MAX_REWARD]; ints stay ints (stable scenario hashes)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"a reward must be a number, got {value!r}")
    if isinstance(value, float) and math.isnan(value):
        raise ValueError("a reward must be a finite number, got NaN (not a number)")
    if isinstance(value, float) and math.isinf(value):
        raise ValueError(f"a reward must be a finite number, got {value}")
    if not -MAX_REWARD <= value <= MAX_REWARD:
        raise ValueError(f"a reward must be in -{MAX_REWARD:g}..{MAX_REWARD:g}, got {value!r}")
    return value


Reward = Annotated[float | int, PlainValidator(_reward)]

#: Largest `feature_max_distance`: the longest Manhattan distance on the largest grid.
MAX_FEATURE_DISTANCE = 2 * (MAX_SIDE - 1)

#: Action codes of Discrete(4) (+ optional "stay"): (row delta, column delta).
MOVES: tuple[tuple[int, int], ...] = ((-1, 0), (1, 0), (0, -1), (0, 1), (0, 0))
ACTION_NAMES: tuple[str, ...] = ("up", "down", "left", "right", "stay")


class ScenarioError(InputError):
    """A scenario file that cannot be read or is not a valid scenario; the message says why."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Agent(_Model):
    """One agent: where it starts and the target cell it must reach [ours: per-agent targets]."""

    start: Cell
    target: Cell


class Phase(_Model):
    """A phase of the obstacle schedule: how many episodes it lasts, its obstacle cells [paper]."""

    episodes: Annotated[StrictInt, Field(gt=0, le=MAX_EPISODES)]
    obstacles: Annotated[list[Cell], Field(max_length=4 * MAX_SIDE**2)] = Field(
        default_factory=list
    )
    generator: Generator | None = None


class Rewards(_Model):
    """Per-agent rewards [paper]: hitting an obstacle, reaching the target, any other move."""

    obstacle: Reward = -100.0
    target: Reward = 100.0
    step: Reward = -1.0


class Options(_Model):
    """Scenario options [ours], all off / simplest in the paper preset."""

    stay_action: StrictBool = False
    collisions: StrictBool = False
    #: o^p: ``"cell"`` (the paper's cell index), ``"cell+neighbors"`` (times the 8-bit
    #: neighbour code) or ``"features"`` (SPEC 6.5, `dcbrl.envs.features`: the 8 neighbour
    #: obstacle bits, the signs of the target's row and column offsets and the Manhattan distance
    #: clipped to `feature_max_distance`; o^p is the vector's exact index, whatever the grid).
    observation: Literal["cell", "cell+neighbors", "features"] = "cell"
    #: The clip of the distance feature (``observation = "features"`` only; SPEC 6.5's
    #: scenario-level maximum).
    feature_max_distance: Annotated[StrictInt, Field(ge=0, le=MAX_FEATURE_DISTANCE)] = (
        DEFAULT_MAX_DISTANCE
    )
    #: ``"own"``: each agent must reach its own target; ``"team"``: every target cell must be
    #: claimed by some agent (the module docstring gives the exact rule).
    targets: Literal["own", "team"] = "own"

    @model_validator(mode="after")
    def _distance_needs_features(self) -> Options:
        """A distance clip is a feature setting: refused with the cell observations."""
        if self.feature_max_distance != DEFAULT_MAX_DISTANCE and self.observation != "features":
            raise ValueError(
                f"feature_max_distance = {self.feature_max_distance} applies only with "
                f'observation = "features" (observation is {self.observation!r})'
            )
        return self

    @model_serializer(mode="wrap")
    def _drop_defaults(
        self, handler: SerializerFunctionWrapHandler, info: SerializationInfo
    ) -> dict[str, Any]:
        """Leave `targets` out while it is "own" and `feature_max_distance` while it is the
        default, so that scenarios written before the options existed serialize (and hash)
        exactly as before."""
        data: dict[str, Any] = handler(self)
        if data.get("targets") == "own":
            del data["targets"]
        if data.get("feature_max_distance") == DEFAULT_MAX_DISTANCE:
            del data["feature_max_distance"]
        return data


class Scenario(_Model):
    """A validated scenario; see SPEC section 1 for every rule and its source."""

    name: str = "custom"
    description: str = ""
    width: Annotated[StrictInt, Field(gt=0, le=MAX_SIDE)]
    height: Annotated[StrictInt, Field(gt=0, le=MAX_SIDE)]
    max_steps: Annotated[StrictInt, Field(gt=0, le=MAX_STEPS)] = 100
    agents: Annotated[list[Agent], Field(min_length=1, max_length=MAX_AGENTS)]
    phases: Annotated[list[Phase], Field(min_length=1, max_length=MAX_PHASES)]
    rewards: Rewards = Rewards()
    options: Options = Options()
    #: Default channel of experiments on this scenario (None: no faults); an experiment's
    #: ``[channel]`` keys override it.
    channel: ChannelConfig | None = None

    #: The channel table strictly within its limits, before pydantic's own checks.
    _strict_channel = strict_channel()

    @model_serializer(mode="wrap")
    def _drop_defaults(
        self, handler: SerializerFunctionWrapHandler, info: SerializationInfo
    ) -> dict[str, Any]:
        """Leave `channel` out while it is None (see the module docstring: stable hashes)."""
        data: dict[str, Any] = handler(self)
        if data.get("channel") is None:
            data.pop("channel", None)
        return data

    def __eq__(self, other: object) -> bool:
        """Equal when every field is; the cached obstacle masks (NumPy arrays) are not compared,
        they would make pydantic's default comparison raise."""
        if not isinstance(other, Scenario):
            return NotImplemented
        return self.model_dump() == other.model_dump()

    # ---- derived quantities (cached; the model is frozen) -------------------------------------
    @property
    def n_agents(self) -> int:
        return len(self.agents)

    @property
    def n_cells(self) -> int:
        return self.width * self.height

    @property
    def n_actions(self) -> int:
        return 5 if self.options.stay_action else 4

    @property
    def feature_layout(self) -> FeatureLayout | None:
        """The feature space (SPEC 6.5) when the scenario observes features, else None."""
        if self.options.observation != "features":
            return None
        return FeatureLayout(self.height, self.width, self.options.feature_max_distance)

    @property
    def n_observations(self) -> int:
        """Size of the observation space: cells, times 2^8 neighbour patterns if enabled; with
        features the number of distinct feature vectors (`FeatureLayout.size`, 2^8 x 9 x (M+1)
        for the clip M), whatever the grid's size."""
        layout = self.feature_layout
        if layout is not None:
            return layout.size
        return self.n_cells * (256 if self.options.observation == "cell+neighbors" else 1)

    @property
    def total_episodes(self) -> int:
        return sum(p.episodes for p in self.phases)

    @property
    def phase_starts(self) -> list[int]:
        """First episode index (0-based) of each phase."""
        starts, acc = [], 0
        for p in self.phases:
            starts.append(acc)
            acc += p.episodes
        return starts

    def index(self, cell: tuple[int, int]) -> int:
        return cell[0] * self.width + cell[1]

    @property
    def team_targets(self) -> bool:
        """True in the "team" target mode (any agent may claim any target cell)."""
        return self.options.targets == "team"

    @property
    def target_cells(self) -> list[tuple[int, int]]:
        """The distinct target cells of the scenario, ordered by cell index."""
        return sorted({(a.target[0], a.target[1]) for a in self.agents}, key=self.index)

    @cached_property
    def obstacle_masks(self) -> NDArray[np.bool_]:
        """Obstacles of every phase as a boolean array [P, W*H]."""
        masks = np.zeros((len(self.phases), self.n_cells), dtype=bool)
        keep = {a.start for a in self.agents} | {a.target for a in self.agents}
        generated: dict[Generator, NDArray[np.bool_]] = {}  # phases sharing a generator share it
        for i, phase in enumerate(self.phases):
            for cell in phase.obstacles:
                masks[i, self.index(cell)] = True
            if phase.generator is not None:
                if phase.generator not in generated:
                    generated[phase.generator] = generate_obstacles(
                        self.height, self.width, phase.generator, keep
                    )
                masks[i] |= generated[phase.generator]
        return masks

    @cached_property
    def target_distances(self) -> NDArray[np.int32]:
        """BFS distance (moves) from each agent's start to each target cell, per phase [P, N, K]
        (-1: unreachable); K indexes `target_cells`.

        One breadth-first search from all starts at once per distinct obstacle mask (phases that
        share a layout share the work), so that validating the largest allowed scenario takes
        seconds, not minutes.
        """
        masks = self.obstacle_masks
        cells = [self.index(c) for c in self.target_cells]
        starts = [a.start for a in self.agents]
        out = np.empty((len(self.phases), self.n_agents, len(cells)), dtype=np.int32)
        done: dict[bytes, NDArray[np.int32]] = {}
        for p, mask in enumerate(masks):
            key = mask.tobytes()
            if key not in done:
                done[key] = distance_maps(self.height, self.width, mask, starts)[:, cells]
            out[p] = done[key]
        return out

    def _own_distance(self, p: int, i: int) -> int | None:
        """Agent i's distance to its own target in phase p, or None if unreachable."""
        k = self.target_cells.index((self.agents[i].target[0], self.agents[i].target[1]))
        d = int(self.target_distances[p, i, k])
        return None if d < 0 else d

    def shortest_paths(self) -> list[list[int | None]]:
        """BFS shortest path length (moves) of each agent to its target, per phase [P][N].

        In the "team" mode: each agent's distance to its nearest target cell (None if it can
        reach none).
        """
        if not self.team_targets:
            return [[self._own_distance(p, i) for i in range(self.n_agents)]
                    for p in range(len(self.phases))]
        out: list[list[int | None]] = []
        for dist in self.target_distances:
            row: list[int | None] = []
            for d in dist:
                found = d[d >= 0]
                row.append(int(found.min()) if found.size else None)
            out.append(row)
        return out

    # ---- validation that needs the whole model -----------------------------------------------
    @model_validator(mode="after")
    def _check_layout(self) -> Scenario:
        if self.n_agents * self.n_observations > MAX_AGENT_OBSERVATIONS:
            raise ValueError(
                f"{self.n_agents} agents x {self.n_observations} observations = "
                f"{self.n_agents * self.n_observations} table rows, more than the "
                f"{MAX_AGENT_OBSERVATIONS} allowed (about 110 bytes each per world); use fewer "
                "agents, a smaller grid, or observation = \"cell\""
            )
        if self.total_episodes > MAX_EPISODES:
            raise ValueError(
                f"phases: {self.total_episodes} episodes in all, more than the {MAX_EPISODES} "
                "allowed"
            )

        def on_grid(cell: tuple[int, int]) -> bool:
            return 0 <= cell[0] < self.height and 0 <= cell[1] < self.width

        for i, agent in enumerate(self.agents):
            for what in ("start", "target"):
                cell = getattr(agent, what)
                if not on_grid(cell):
                    raise ValueError(
                        f"agents[{i}].{what} {list(cell)} is off the {self.height} x {self.width} "
                        "grid (rows 0..height-1, columns 0..width-1)"
                    )
        for i, agent in enumerate(self.agents):
            if agent.start == agent.target:
                raise ValueError(f"agents[{i}].start {list(agent.start)} is its own target")
        for p, phase in enumerate(self.phases):
            for cell in phase.obstacles:
                if not on_grid(cell):
                    raise ValueError(f"phases[{p}].obstacles: cell {list(cell)} is off the grid")
        if self.options.collisions:
            starts = [a.start for a in self.agents]
            if len(set(starts)) != len(starts):
                raise ValueError("agents: two agents share a start cell while collisions are on")
        masks = self.obstacle_masks
        for p in range(len(self.phases)):
            for i, agent in enumerate(self.agents):
                for what in ("start", "target"):
                    cell = getattr(agent, what)
                    if masks[p, self.index(cell)]:
                        raise ValueError(
                            f"agents[{i}].{what} {list(cell)} is on an obstacle in phases[{p}]"
                        )
        if self.team_targets:
            self._check_team(masks)
            return self
        for p in range(len(self.phases)):
            for i, agent in enumerate(self.agents):
                d = self._own_distance(p, i)
                if d is None:
                    raise ValueError(
                        f"agents[{i}].target {list(agent.target)} is unreachable from its start "
                        f"{list(agent.start)} in phases[{p}]"
                    )
                if d > self.max_steps:
                    raise ValueError(
                        f"max_steps {self.max_steps} is shorter than agents[{i}]'s shortest path "
                        f"({d}) in phases[{p}]"
                    )
        return self

    def _check_team(self, masks: NDArray[np.bool_]) -> None:
        """The "team" mode's layout rules (module docstring): no start on a target cell; in every
        phase a matching of distinct agents to all target cells, each agent reaching its cell
        within `max_steps` (starts and targets are already checked to be off obstacles)."""
        cells = self.target_cells
        for i, agent in enumerate(self.agents):
            if agent.start in cells:
                raise ValueError(
                    f"agents[{i}].start {list(agent.start)} is a target cell; with "
                    "options.targets = \"team\" no agent may start on a target"
                )
        for p in range(len(self.phases)):
            dist = self.target_distances[p]  # [N, K]
            in_time = (dist >= 0) & (dist <= self.max_steps)
            # agents reaching target k in time
            reach = [np.flatnonzero(in_time[:, k]).tolist() for k in range(len(cells))]
            for k, cell in enumerate(cells):
                if not reach[k]:
                    raise ValueError(
                        f"target cell {list(cell)} is reachable by no agent within max_steps "
                        f"{self.max_steps} in phases[{p}]"
                    )
            unmatched = _unmatched_targets(reach, self.n_agents)
            if unmatched:
                shown = ", ".join(str(list(cells[k])) for k in unmatched)
                raise ValueError(
                    f"in phases[{p}] the target cells cannot all be claimed: no assignment of "
                    f"distinct agents covers {shown} (options.targets = \"team\")"
                )

    # ---- rendering ---------------------------------------------------------------------------
    def ascii(self, phase: int, positions: list[int] | None = None) -> str:
        """The grid of a phase as text: ``#`` obstacle, ``T`` target, digits agents (or starts)."""
        rows = [["." for _ in range(self.width)] for _ in range(self.height)]
        for obstacle in np.flatnonzero(self.obstacle_masks[phase]):
            rows[obstacle // self.width][obstacle % self.width] = "#"
        for a in self.agents:
            rows[a.target[0]][a.target[1]] = "T"
        cells = positions if positions is not None else [self.index(a.start) for a in self.agents]
        for i, cell in enumerate(cells):
            rows[cell // self.width][cell % self.width] = str(i % 10) if len(cells) <= 10 else "a"
        return "\n".join(" ".join(r) for r in rows)


def bfs_distance(
    height: int,
    width: int,
    obstacles: NDArray[np.bool_],
    start: tuple[int, int],
    target: tuple[int, int],
) -> int | None:
    """Length of the shortest 4-connected obstacle-free path from start to target, or None."""
    if obstacles[start[0] * width + start[1]]:
        return None
    return _bfs_all(height, width, obstacles, start).get(target)


def shortest_path_cells(
    height: int,
    width: int,
    obstacles: NDArray[np.bool_],
    start: tuple[int, int],
    target: tuple[int, int],
) -> set[int]:
    """Indices of every cell that lies on at least one shortest path from start to target."""
    from_start = _bfs_all(height, width, obstacles, start)
    from_target = _bfs_all(height, width, obstacles, target)
    total = from_start.get(target)
    if total is None:
        return set()
    return {
        r * width + c
        for (r, c), d in from_start.items()
        if from_target.get((r, c)) is not None and d + from_target[(r, c)] == total
    }


def distance_maps(
    height: int, width: int, obstacles: NDArray[np.bool_], sources: list[tuple[int, int]]
) -> NDArray[np.int32]:
    """BFS distances [S, H*W] from each source over obstacle-free 4-neighbours (-1: unreachable),
    all sources at once, one NumPy step per distance (the same distances as `_bfs_all`)."""
    free = ~obstacles.reshape(height, width)
    dist = np.full((len(sources), height, width), -1, dtype=np.int32)
    frontier = np.zeros((len(sources), height, width), dtype=bool)
    for k, (r, c) in enumerate(sources):
        frontier[k, r, c] = True
    dist[frontier] = 0
    seen = frontier.copy()
    d = 0
    while frontier.any():
        d += 1
        nxt = np.zeros_like(frontier)
        nxt[:, 1:, :] |= frontier[:, :-1, :]
        nxt[:, :-1, :] |= frontier[:, 1:, :]
        nxt[:, :, 1:] |= frontier[:, :, :-1]
        nxt[:, :, :-1] |= frontier[:, :, 1:]
        nxt &= free & ~seen
        dist[nxt] = d
        seen |= nxt
        frontier = nxt
    return dist.reshape(len(sources), height * width)


def _bfs_all(
    height: int, width: int, obstacles: NDArray[np.bool_], source: tuple[int, int]
) -> dict[tuple[int, int], int]:
    dist = {source: 0}
    queue = deque([source])
    while queue:
        r, c = queue.popleft()
        for dr, dc in MOVES[:4]:
            nr, nc = r + dr, c + dc
            inside = 0 <= nr < height and 0 <= nc < width
            if inside and (nr, nc) not in dist and not obstacles[nr * width + nc]:
                dist[(nr, nc)] = dist[(r, c)] + 1
                queue.append((nr, nc))
    return dist


def _unmatched_targets(reach: list[list[int]], n_agents: int) -> list[int]:
    """Targets left without an agent by a maximum bipartite matching (Kuhn's augmenting paths).

    `reach[k]` lists the agents that can reach target k. Returns the indices of the targets not
    matched; empty when every target can get its own distinct agent.
    """
    owner: list[int | None] = [None] * n_agents  # owner[i]: target matched to agent i

    def augment(k: int, seen: set[int]) -> bool:
        for i in reach[k]:
            if i in seen:
                continue
            seen.add(i)
            held = owner[i]
            if held is None or augment(held, seen):
                owner[i] = k
                return True
        return False

    return [k for k in range(len(reach)) if not augment(k, set())]


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line per problem, naming the field path: what a user needs to fix the file."""
    return f"{source}: invalid scenario\n" + describe(err, "  ")


def parse_scenario(data: dict[str, Any], source: str = "scenario") -> Scenario:
    """Validate a mapping (as read from TOML) into a Scenario, or raise ScenarioError."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(format_validation_error(err, source)) from None


def preset_names(package: str = "dcbrl.envs") -> list[str]:
    """Names of the scenarios shipped with the package (`package`'s ``presets`` folder)."""
    folder = resources.files(package) / "presets"
    names = (p.name for p in folder.iterdir())
    return sorted(n.removesuffix(".toml") for n in names if n.endswith(".toml"))


def read_scenario_toml(
    name_or_path: str | Path, package: str = "dcbrl.envs",
    error: type[InputError] = ScenarioError, what: str = "scenario file",
    also: Sequence[str] = (),
) -> dict[str, Any]:
    """The TOML mapping of a preset of `package` by name, or of a scenario file by path (checked
    by `dcbrl.limits.read_text_file`); `error` with a message naming the problem otherwise
    (`also`: more preset names for its hint, another world's)."""
    source = str(name_or_path)
    presets = preset_names(package)
    if isinstance(name_or_path, str) and name_or_path in presets:
        text = (resources.files(package) / "presets" / f"{name_or_path}.toml").read_text()
    else:
        try:
            text = read_text_file(name_or_path, what)
        except InputError as err:
            hint = f", and not a preset (presets: {', '.join([*presets, *also])})"
            missing = str(err).endswith(f"no such {what}")
            raise error(f"{err}{hint if missing else ''}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{source}: not valid TOML ({err})") from None
    except RecursionError:
        raise error(f"{source}: not valid TOML (nested too deeply)") from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a preset by name (``"paper"``) or a scenario TOML file by path."""
    return parse_scenario(read_scenario_toml(name_or_path), str(name_or_path))
