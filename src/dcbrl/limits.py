"""The limits on every user-facing number, path and file kind, and the one error type for bad input.

Every file a user gives (scenario, experiment, team) and every command-line value is checked here,
or against the constants here, before anything runs or is created. The limits are chosen so that
what passes fits in memory and in the integer types the code stores it in (``docs/experiments.md``
lists them): the largest value of each count fits a signed 16-bit integer (the records store
them in wider types, `dcbrl.experiments.records`), a seed fits SQLite's signed 64-bit INTEGER and
NumPy's `SeedSequence`.

This module imports only the standard library and pydantic, so that the command line stays fast.
"""

from __future__ import annotations

import math
import os
import stat
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from dcbrl.errors import InputError

#: Grid side (width and height), cells: the 64 x 64 of the README.
MAX_SIDE = 64
#: Agents per team (the README's 64).
MAX_AGENTS = 64
#: Agents x observations (the rows of the learners' tables): about 110 bytes each for DCBRL
#: (Q, the three case stores), so a world stays near 115 MB. 64 agents on 64 x 64 cells (262 144)
#: pass; neighbour observations (x 256) on a 64 x 64 grid do not.
MAX_AGENT_OBSERVATIONS = 2**20
#: Obstacle phases of a scenario (`EpisodeRecords.phase` is int32).
MAX_PHASES = 100
#: Step cap of an episode; steps summed over agents (<= 640 000) fit `EpisodeRecords.steps`.
MAX_STEPS = 10_000
#: Episodes per run (and the phases' episodes summed): 34 bytes of records each, per world.
MAX_EPISODES = 100_000
#: Seeds per experiment (a count, or the length of a list); also bounds `chunk` and `save_teams`.
MAX_SEEDS = 10_000
#: Largest seed value: SQLite's INTEGER is signed 64-bit (NumPy's SeedSequence takes any >= 0).
MAX_SEED = 2**63 - 1
#: Channel delay, steps: the ring holds delay + 1 slots of [N, N] flags and [N, F] payloads.
MAX_DELAY = 1_000
#: Channel range, cells (Manhattan); 2 x MAX_SIDE already reaches every cell of the largest grid.
MAX_RANGE = 2 * MAX_SIDE
#: Variants of a sweep (the product of the lists' lengths) and runs (variants x seeds).
MAX_VARIANTS = 10_000
MAX_RUNS = 100_000
#: Largest reward magnitude (every reward must also be finite).
MAX_REWARD = 1e6
#: Largest value of an unbounded learner parameter (temperatures, leniency K).
MAX_PARAMETER = 1e6
#: Size of a user's TOML file, and of a team file's JSON meta.
MAX_TEXT_BYTES = 16 * 2**20
MAX_META_BYTES = 16 * 2**20
#: A path component (file or folder name), bytes: the usual NAME_MAX of Linux and macOS.
MAX_NAME_BYTES = 255
#: A whole path, bytes (PATH_MAX of Linux).
MAX_PATH_BYTES = 4096


def check_path_text(path: str | Path, what: str) -> Path:
    """The path as a `Path`, or InputError when it holds a NUL character or is too long."""
    text = os.fspath(path)
    if "\x00" in text:
        raise InputError(f"{what} {text!r}: a path cannot contain a NUL character")
    encoded = os.fsencode(text)
    if len(encoded) > MAX_PATH_BYTES:
        raise InputError(
            f"{what}: the path is {len(encoded)} bytes long (at most {MAX_PATH_BYTES})"
        )
    for part in Path(text).parts:
        if len(os.fsencode(part)) > MAX_NAME_BYTES:
            raise InputError(
                f"{what} {_short(text)}: the name {_short(part)} is {len(os.fsencode(part))} "
                f"bytes long (at most {MAX_NAME_BYTES} per file or folder name)"
            )
    return Path(text)


def check_input_file(path: str | Path, what: str, max_bytes: int = MAX_TEXT_BYTES) -> Path:
    """A readable regular file of at most `max_bytes`, or InputError saying what it is instead."""
    p = check_path_text(path, what)
    try:
        info = p.stat()
    except FileNotFoundError:
        raise InputError(f"{_short(str(p))}: no such {what}") from None
    except OSError as err:
        raise InputError(f"{_short(str(p))}: cannot read the {what} ({err.strerror})") from None
    if stat.S_ISDIR(info.st_mode):
        raise InputError(f"{_short(str(p))}: a directory, not a {what}")
    if not stat.S_ISREG(info.st_mode):
        raise InputError(
            f"{_short(str(p))}: not a regular file (a device, pipe or socket), not a {what}"
        )
    if info.st_size > max_bytes:
        raise InputError(
            f"{_short(str(p))}: {info.st_size} bytes, larger than the {max_bytes} allowed for a "
            f"{what}"
        )
    return p


def read_text_file(path: str | Path, what: str) -> str:
    """The UTF-8 text of a user's file (a leading byte-order mark is dropped), or InputError."""
    p = check_input_file(path, what)
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise InputError(f"{_short(str(p))}: cannot read the {what} ({err.strerror})") from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise InputError(
            f"{_short(str(p))}: not UTF-8 text, not a {what} (byte {err.start} is "
            f"{raw[err.start]:#04x})"
        ) from None


def check_output_dir(path: str | Path, what: str) -> Path:
    """A path usable as an output folder: valid text, and not an existing non-folder."""
    p = check_path_text(path, what)
    try:
        info = p.stat()
    except FileNotFoundError:
        return p
    except OSError as err:
        raise InputError(f"{_short(str(p))}: cannot be used as {what} ({err.strerror})") from None
    if not stat.S_ISDIR(info.st_mode):
        raise InputError(f"{_short(str(p))}: exists and is not a folder, so not usable as {what}")
    return p


def check_number(
    value: Any, what: str, lo: float, hi: float, integer: bool = False
) -> int | float:
    """`value` if it is a number (an int when `integer`) in [lo, hi], finite; else InputError."""
    kind = "a whole number" if integer else "a number"
    if isinstance(value, bool) or not isinstance(value, int | float) or (
        integer and not isinstance(value, int)
    ):
        raise InputError(f"{what} must be {kind} in {_range(lo, hi)}, got {_show(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"{what} must be a finite number in {_range(lo, hi)}, got {_show(value)}")
    if not lo <= value <= hi:
        raise InputError(f"{what} must be in {_range(lo, hi)}, got {_show(value)}")
    return value


def check_channel(values: Any, sweep: bool = False, unknown: str = "unknown key") -> None:
    """A scenario's or experiment's ``[channel]`` table, strictly: `delay` a whole number
    0..MAX_DELAY, `drop` a number in [0, 1], `range` 0..MAX_RANGE; with `sweep`, a value may be
    a list of such values. Raises ValueError naming ``channel.<field>`` (for a model validator)."""
    if not isinstance(values, dict):
        return  # the model's own type check reports it
    for key, value in values.items():
        where = f"channel.{key}"
        for x in value if sweep and isinstance(value, list) else [value]:
            try:
                if key == "delay":
                    check_number(x, where, 0, MAX_DELAY, integer=True)
                elif key == "drop":
                    check_number(x, where, 0, 1)
                elif key == "range":
                    if x is not None:
                        check_number(x, where, 0, MAX_RANGE, integer=True)
                else:
                    raise InputError(f"{where}: {unknown} (known: delay, drop, range)")
            except InputError as err:
                raise ValueError(str(err)) from None


def describe(err: ValidationError, prefix: str = "", unknown: str = "unknown key") -> str:
    """A pydantic error as one line per problem, ``<prefix><field path>: <message>``.

    The one formatter for every user file: unknown keys are named as such (`unknown`), a wrong
    value is shown (NaN by name), and a union's alternatives are reported once, not once per
    member. A whole-model check names its fields itself and is shown as it is.
    """
    lines: list[str] = []
    seen: set[str] = set()
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"] if not _is_union_tag(x))
        if loc in seen:  # a union: the first member's complaint is enough
            continue
        seen.add(loc)
        if e["type"] == "extra_forbidden":
            msg = unknown
        else:
            msg = str(e["msg"]).removeprefix("Value error, ")
            shown = e.get("input")
            scalar = shown is None or isinstance(shown, bool | int | float | str)
            if scalar and e["type"] not in ("value_error", "assertion_error", "missing"):
                msg += f", got {_show(shown)}"
        lines.append(f"{prefix}{loc}: {msg}" if loc else f"{prefix}{msg}")
    return "\n".join(lines)


def _is_union_tag(part: object) -> bool:
    """A loc element that names a union member (``int``, ``list[int]``, ``function-plain[...]``)."""
    return isinstance(part, str) and (
        part in ("int", "float", "str", "bool", "none", "tuple[int, int]")
        or part.startswith(("list[", "function-", "tuple[", "dict[", "constrained-"))
        or part.endswith("]")
    )


def _show(value: Any) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "NaN (not a number)"
    if isinstance(value, float) and math.isinf(value):
        return "infinity" if value > 0 else "-infinity"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _short(text: str) -> str:
    return repr(text) if len(text) <= 80 else repr(text[:40] + "..." + text[-20:])


def _range(lo: float, hi: float) -> str:
    def fmt(x: float) -> str:
        if isinstance(x, int) and x >= 10**6:
            return "2**63-1" if x == MAX_SEED else f"{x:_}"
        return f"{x:g}" if isinstance(x, float) else str(x)

    return f"{fmt(lo)}..{fmt(hi)}"
