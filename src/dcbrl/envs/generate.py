"""Seeded obstacle generators for large maps [ours]: crater fields and a sweeping dust-storm band,
and helpers that build large scenarios (agents at a lander, any team size) and write them as TOML.

The generator is data in the scenario (`Generator`, a phase's ``[phases.generator]`` table), so a
map is the same on every machine. Solvability is not guaranteed here: the scenario validator
checks it with BFS and refuses a layout in which some agent cannot reach its target.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt

from dcbrl.limits import MAX_SEED, MAX_SIDE


class Generator(BaseModel):
    """A seeded obstacle generator for a phase: crater fields and a sweeping dust-storm band [ours].

    Craters are discs of ``crater_radius`` cells placed at random until ``density`` of the grid is
    covered; the storm is a band of ``storm_width`` columns (or rows) starting at ``storm_offset``.
    Cells of starts and targets, and their 4-neighbours, are always kept free. Sizes are at most
    the largest grid side (`dcbrl.limits.MAX_SIDE`), the seed a SQLite INTEGER.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    seed: Annotated[StrictInt, Field(ge=0, le=MAX_SEED)] = 0
    density: Annotated[StrictFloat | StrictInt, Field(ge=0, lt=1)] = 0.0
    crater_radius: Annotated[StrictInt, Field(ge=0, le=MAX_SIDE)] = 1
    storm_width: Annotated[StrictInt, Field(ge=0, le=MAX_SIDE)] = 0
    storm_offset: Annotated[StrictInt, Field(ge=0, le=MAX_SIDE)] = 0
    storm_axis: Literal["column", "row"] = "column"
    storm_gap: Annotated[StrictInt, Field(ge=0, le=8)] = 2


def generate_obstacles(
    height: int, width: int, gen: Generator, keep: set[tuple[int, int]]
) -> NDArray[np.bool_]:
    """Obstacle mask [H*W] of craters (discs until `density` is covered) plus the storm band.

    Cells in `keep` (starts, targets) and their 4-neighbours stay free. The storm band leaves a
    gap of `storm_gap` cells every 8 cells so that it can be crossed.
    """
    rng = np.random.default_rng(gen.seed)
    grid = np.zeros((height, width), dtype=bool)
    rows, cols = np.mgrid[0:height, 0:width]
    target_cells = int(gen.density * height * width)
    rad = gen.crater_radius
    covered = 0  # grid.sum(), kept up to date (only the crater's bounding box is touched)
    for _ in range(100 * height * width):
        if covered >= target_cells:
            break
        r, c = int(rng.integers(height)), int(rng.integers(width))
        box = np.s_[max(r - rad, 0) : r + rad + 1, max(c - rad, 0) : c + rad + 1]
        disc = (rows[box] - r) ** 2 + (cols[box] - c) ** 2 <= rad**2
        covered += int((disc & ~grid[box]).sum())
        grid[box] |= disc
    if gen.storm_width > 0:
        lo, hi = gen.storm_offset, gen.storm_offset + gen.storm_width
        across, along = (cols, rows) if gen.storm_axis == "column" else (rows, cols)
        band = (across >= lo) & (across < hi)
        band &= (along % 8) >= gen.storm_gap
        grid |= band
    for r, c in keep:
        for dr, dc in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
            if 0 <= r + dr < height and 0 <= c + dc < width:
                grid[r + dr, c + dc] = False
    return grid.reshape(-1)


# ---- building large scenarios ------------------------------------------------------------------


def lander_cells(
    height: int, width: int, centre: tuple[int, int], n: int
) -> list[tuple[int, int]]:
    """`n` distinct cells clustered around `centre` (a lander): the cells of the grid ordered by
    Manhattan distance to `centre`, then by row and column, so that agent 0 starts on the centre
    and each further agent on the nearest cell still free. Raises ValueError if the grid has
    fewer than `n` cells."""
    if n > height * width:
        raise ValueError(f"{n} agents do not fit on a {height} x {width} grid")
    cells = [(r, c) for r in range(height) for c in range(width)]
    cells.sort(key=lambda rc: (abs(rc[0] - centre[0]) + abs(rc[1] - centre[1]), rc))
    return cells[:n]


def with_team_size(base: dict[str, Any], n_agents: int, lander: tuple[int, int]) -> dict[str, Any]:
    """A copy of the scenario mapping `base` with `n_agents` agents started at a lander.

    Agents start on `lander_cells` around `lander`; the targets are the distinct targets of
    `base`, assigned round-robin (agent i gets target i mod K), so with N < K only the first N
    targets are used. Everything else (grid, phases, generators, rewards, options, channel) is
    kept; the generator keeps the new starts and their 4-neighbours free. The result is a mapping
    for `dcbrl.envs.scenario.parse_scenario`, which validates it (BFS).
    """
    targets = list(dict.fromkeys(tuple(a["target"]) for a in base["agents"]))
    starts = lander_cells(int(base["height"]), int(base["width"]), lander, n_agents)
    out = dict(base)
    out["agents"] = [
        {"start": list(s), "target": list(targets[i % len(targets)])} for i, s in enumerate(starts)
    ]
    return out


def scenario_toml(data: dict[str, Any]) -> str:
    """A scenario mapping (e.g. ``Scenario.model_dump(mode="json")``) as TOML text.

    Only the shapes a scenario has are written: scalars, lists of cells, the tables `rewards`,
    `options` and `channel`, and the arrays of tables `agents` and `phases` (each phase with an
    optional `generator` table). None values are left out (TOML has no null).
    """
    lines: list[str] = []
    for key, value in data.items():
        table_like = isinstance(value, dict) or (
            isinstance(value, list) and bool(value) and isinstance(value[0], dict)
        )
        if not table_like and value is not None:
            lines.append(f"{key} = {_toml_value(value)}")
    for key in ("rewards", "options", "channel"):
        if isinstance(data.get(key), dict):
            lines += ["", f"[{key}]", *_toml_table(data[key])]
    for key in ("agents", "phases"):
        for item in data.get(key) or []:
            lines += ["", f"[[{key}]]", *_toml_table({k: v for k, v in item.items()
                                                       if not isinstance(v, dict)})]
            for sub, table in item.items():
                if isinstance(table, dict):
                    lines += [f"[{key}.{sub}]", *_toml_table(table)]
    return "\n".join(lines) + "\n"


def _toml_table(table: dict[str, Any]) -> list[str]:
    return [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as a scenario TOML value")
