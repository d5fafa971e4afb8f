"""Experiment configs: TOML files validated into `ExperimentConfig`, and their expansion into runs.

Any algorithm parameter, and any channel field, may be a list of values: the experiment is then
the cartesian product of those values (a sweep), each combination a *variant*. A run is one
(algorithm, variant, seed); runs are grouped into jobs of `chunk` seeds, each run in one process.
See `docs/experiments.md` for the format.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    ValidationError,
    field_validator,
)

from dcbrl.comms.config import ChannelConfig, strict_channel
from dcbrl.envs.resolve import AnyScenario, load_any_scenario
from dcbrl.envs.rover.scenario import RoverScenario
from dcbrl.envs.scenario import ScenarioError
from dcbrl.errors import InputError
from dcbrl.experiments.faults import FaultSpec, check_faults, fault_triples
from dcbrl.experiments.records import EvalSchedule
from dcbrl.learners import ALGORITHMS, make_params
from dcbrl.learners.params import LearnerParams
from dcbrl.limits import (
    MAX_EPISODES,
    MAX_RUNS,
    MAX_SEED,
    MAX_SEEDS,
    MAX_VARIANTS,
    check_path_text,
    describe,
    read_text_file,
)

Scalar = bool | int | float | str | None
#: Greedy evaluation episodes after each `eval_every` training episodes (SPEC 6.1), at most; and
#: all evaluation episodes of a run, at most (their records take 25 bytes each, per world).
MAX_EVAL_EPISODES = 1_000
MAX_EVALUATIONS = MAX_EPISODES


class ConfigError(InputError):
    """An experiment config that cannot be read or is invalid; the message names the problem."""


def _seeds(value: Any) -> int | list[int]:
    """`seeds`: a count 1..MAX_SEEDS, or a list of 1..MAX_SEEDS distinct seeds in 0..MAX_SEED.

    One message for every wrong shape (not pydantic's one per union member); a count is kept as a
    count, so ``seeds = 10**9`` is refused without building a list.
    """
    shape = (f"a count 1..{MAX_SEEDS} or a list of at most {MAX_SEEDS} distinct whole numbers "
             f"in 0..2**63-1")
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= MAX_SEEDS:
            raise ValueError(f"must be {shape}; the count {value} is out of range")
        return value
    if not isinstance(value, list):
        raise ValueError(f"must be {shape}, got {value!r}"[:200])
    if not value:
        raise ValueError("an empty list of seeds")
    if len(value) > MAX_SEEDS:
        raise ValueError(f"{len(value)} seeds, more than the {MAX_SEEDS} allowed")
    for i, s in enumerate(value):
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SEED:
            raise ValueError(f"must be {shape}; seeds[{i}] is {s!r}"[:200])
    if len(set(value)) != len(value):
        raise ValueError("a seed is repeated")
    return list(value)


def _out(value: Any) -> str:
    """`out`: a folder path (no NUL, names of at most 255 bytes)."""
    if not isinstance(value, str):
        raise ValueError(f"must be a folder path (a string), got {value!r}"[:200])
    try:
        check_path_text(value, "folder")
    except InputError as err:
        raise ValueError(str(err)) from None
    return value


Count = Annotated[int, Field(gt=0, le=MAX_SEEDS)]


class ExperimentConfig(BaseModel):
    """An experiment: a scenario, algorithms with parameters (lists sweep), seeds and episodes.

    Strict types (``seeds = true`` or ``chunk = "5"`` are refused) and the limits of
    `dcbrl.limits` for every number.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    name: Annotated[str, Field(max_length=200)] = "experiment"
    scenario: str = Field(
        "paper", description="preset name (grid or rover) or path to a scenario TOML"
    )
    seeds: Annotated[int | list[int], PlainValidator(_seeds)] = Field(
        30, description="a count N (seeds 0..N-1) or an explicit list of seeds"
    )
    episodes: Annotated[int, Field(gt=0, le=MAX_EPISODES)] | None = Field(
        None, description="episodes per run; default: the scenario's phases summed"
    )
    out: Annotated[str, PlainValidator(_out)] = Field(
        "results/experiment", description="output folder"
    )
    chunk: Count = Field(
        5, description="seeds per job; a job runs its seeds one after another in one process"
    )
    eval_every: Annotated[int, Field(gt=0, le=MAX_EPISODES)] = Field(
        100, description="greedy evaluation (SPEC 6.1) after every k training episodes"
    )
    eval_episodes: Annotated[int, Field(ge=0, le=MAX_EVAL_EPISODES)] = Field(
        5, description="greedy evaluation episodes each time (0: no evaluation)"
    )
    save_teams: Annotated[int, Field(ge=0, le=MAX_SEEDS)] = Field(
        1, description="save the trained teams of the first k seeds of each variant (rover "
        "scenarios: 0, the only value allowed yet)"
    )
    channel: dict[str, Scalar | list[Scalar]] = Field(default_factory=dict)
    faults: list[FaultSpec] = Field(default_factory=list, description="faulty senders [SPEC 6.4]")
    algorithms: dict[str, dict[str, Scalar | list[Scalar]]] = Field(
        default_factory=lambda: {name: dict[str, Scalar | list[Scalar]]() for name in ALGORITHMS}
    )

    @field_validator("algorithms")
    @classmethod
    def _known_algorithms(
        cls, v: dict[str, dict[str, Scalar | list[Scalar]]]
    ) -> dict[str, dict[str, Scalar | list[Scalar]]]:
        if not v:
            raise ValueError("no algorithm given")
        for name in v:
            if name not in ALGORITHMS:
                raise ValueError(f"unknown algorithm {name!r} (known: {', '.join(ALGORITHMS)})")
        return v

    #: Every channel value (each element of a sweep list) strictly within its limits.
    _strict_channel = strict_channel(sweep=True, unknown="unknown parameter")

    @property
    def evaluation(self) -> EvalSchedule | None:
        """The greedy evaluation schedule (SPEC 6.1), None when `eval_episodes` is 0."""
        if self.eval_episodes == 0:
            return None
        return EvalSchedule(self.eval_every, self.eval_episodes)

    @property
    def seed_list(self) -> list[int]:
        return list(range(self.seeds)) if isinstance(self.seeds, int) else list(self.seeds)


@dataclass(frozen=True)
class Variant:
    """One point of a sweep for one algorithm: validated parameters and channel."""

    algorithm: str
    params: LearnerParams
    channel: ChannelConfig
    values: dict[str, Scalar]  # the swept values, e.g. {"p_cb": 0.5, "channel.delay": 2}

    def label(self) -> str:
        return json.dumps(self.values, sort_keys=True)


@dataclass(frozen=True)
class Run:
    """One (variant, seed): the unit the store keeps."""

    variant: Variant
    seed: int
    run_id: str


@dataclass(frozen=True)
class Plan:
    """A validated experiment, resolved: its scenario, variants, runs and identity hash."""

    config: ExperimentConfig
    scenario: AnyScenario
    episodes: int
    evaluation: EvalSchedule | None
    variants: list[Variant]
    runs: list[Run]
    config_json: str
    config_hash: str


def _product(values: dict[str, Scalar | list[Scalar]], prefix: str) -> list[dict[str, Scalar]]:
    """Cartesian product of the list-valued entries; each dict maps name -> one value."""
    keys = list(values)
    choices = [v if isinstance(v, list) else [v] for v in values.values()]
    size = 1
    for c in choices:
        size *= len(c)
        if size > MAX_VARIANTS:
            raise ConfigError(
                f"{prefix.rstrip('.')}: the lists sweep more than {MAX_VARIANTS} combinations "
                f"({' x '.join(str(len(x)) for x in choices)})"
            )
    for k, c in zip(keys, choices, strict=True):
        if not c:
            raise ConfigError(f"{prefix}{k}: an empty list of values")
        if len({json.dumps(x) for x in c}) != len(c):
            raise ConfigError(f"{prefix}{k}: a value is repeated in the list")
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*choices)]


def plan(config: ExperimentConfig, base_dir: Path | None = None) -> Plan:
    """Resolve the scenario, validate every variant's parameters and list the runs."""
    scenario_ref: str | Path = config.scenario
    try:
        check_path_text(config.scenario, "scenario")
        if base_dir is not None and (base_dir / config.scenario).exists():
            scenario_ref = base_dir / config.scenario
        scenario = load_any_scenario(scenario_ref)
    except ScenarioError as err:
        raise ConfigError(f"scenario: {err}") from None
    if isinstance(scenario, RoverScenario):  # no team files for rovers yet: default 0
        if "save_teams" in config.model_fields_set and config.save_teams > 0:
            raise ConfigError(
                f"save_teams = {config.save_teams}: team files of rover scenarios "
                f"({scenario.name!r}) are not supported yet; set save_teams = 0 or leave it out"
            )
        config = config.model_copy(update={"save_teams": 0})
    episodes = config.episodes or scenario.total_episodes
    try:
        check_faults(config.faults, scenario.n_agents)
    except ValueError as err:
        raise ConfigError(f"faults: {err}") from None
    faults = fault_triples(config.faults)
    evaluation = config.evaluation
    if evaluation is not None and evaluation.count(episodes) > MAX_EVALUATIONS:
        raise ConfigError(
            f"eval_every = {config.eval_every}, eval_episodes = {config.eval_episodes}: "
            f"{evaluation.count(episodes)} evaluation episodes per run of {episodes} episodes, "
            f"more than the {MAX_EVALUATIONS} allowed"
        )
    eval_identity = None if evaluation is None else [evaluation.every, evaluation.episodes]
    # The scenario's [channel] is the default; the experiment's [channel] keys override it.
    channel_values: dict[str, Scalar | list[Scalar]] = {}
    if scenario.channel is not None:
        channel_values.update(scenario.channel.model_dump(mode="json"))
    channel_values.update(config.channel)
    channels = _product(channel_values, "channel.")
    n_variants = len(channels) * sum(
        math.prod(len(v) if isinstance(v, list) else 1 for v in raw.values())
        for raw in config.algorithms.values()
    )
    n_runs = n_variants * len(config.seed_list)
    if n_variants > MAX_VARIANTS or n_runs > MAX_RUNS:
        raise ConfigError(
            f"{n_variants} variants x {len(config.seed_list)} seeds = {n_runs} runs; at most "
            f"{MAX_VARIANTS} variants and {MAX_RUNS} runs are allowed"
        )
    variants: list[Variant] = []
    for algorithm, raw in config.algorithms.items():
        swept = {k for k, v in raw.items() if isinstance(v, list)}
        swept_ch = {k for k, v in channel_values.items() if isinstance(v, list)}
        for values in _product(raw, f"algorithms.{algorithm}."):
            try:
                params = make_params(algorithm, values)
            except ValidationError as err:
                raise ConfigError(
                    describe(err, f"algorithms.{algorithm}.", "unknown parameter")
                ) from None
            for ch in channels:
                try:
                    channel = ChannelConfig.model_validate(ch)
                except ValidationError as err:
                    raise ConfigError(describe(err, "channel.", "unknown parameter")) from None
                label = {k: values[k] for k in sorted(swept)}
                label |= {f"channel.{k}": ch[k] for k in sorted(swept_ch)}
                variants.append(Variant(algorithm, params, channel, label))
    identity = {
        "scenario": scenario.model_dump(mode="json"),
        "episodes": episodes,
        "evaluation": eval_identity,
        "seeds": config.seed_list,
        "variants": [
            {"algorithm": v.algorithm, "params": v.params.model_dump(mode="json"),
             "channel": v.channel.model_dump(mode="json"), "values": v.values}
            for v in variants
        ],
    }
    if faults:  # SPEC 6.4: part of the identity, which stays as it was without faults
        identity["faults"] = faults
    config_json = json.dumps(identity, sort_keys=True)
    runs = [
        Run(v, seed, _run_id(v, seed, episodes, scenario, eval_identity, faults))
        for v in variants
        for seed in config.seed_list
    ]
    return Plan(
        config, scenario, episodes, evaluation, variants, runs, config_json,
        hashlib.sha256(config_json.encode()).hexdigest(),
    )


def _run_id(v: Variant, seed: int, episodes: int, scenario: AnyScenario,
            evaluation: list[int] | None, faults: tuple[Any, ...] = ()) -> str:
    """A stable hash of everything that determines the run's records (its evaluations too;
    the faults, SPEC 6.4, only when there are any, so run ids without faults are unchanged)."""
    key = json.dumps(
        [v.algorithm, v.params.model_dump(mode="json"), v.channel.model_dump(mode="json"),
         seed, episodes, scenario.model_dump(mode="json"), evaluation]
        + ([faults] if faults else []),
        sort_keys=True,
    )
    return hashlib.sha256(key.encode()).hexdigest()[:20]


def parse_config(data: dict[str, Any], source: str = "config") -> ExperimentConfig:
    """Validate a mapping (as read from TOML) into an ExperimentConfig, or raise ConfigError."""
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(
            f"{source}: invalid experiment\n" + describe(err, "  ", "unknown key")
        ) from None


def load_config(path: str | Path) -> ExperimentConfig:
    """Read and validate an experiment TOML file."""
    try:
        text = read_text_file(path, "experiment file")
    except InputError as err:
        raise ConfigError(str(err)) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML ({err})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML (nested too deeply)") from None
    return parse_config(data, str(path))
