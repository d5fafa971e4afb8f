"""Helpers of the input fuzz suite: the command line run in-process, TOML writing, snapshots.

A plain module (not a conftest), imported by tests/fuzz/test_inputs.py.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dcbrl.cli import main


@dataclass(frozen=True)
class Outcome:
    """What one in-process `dcbrl` call did: its exit status and everything it printed."""

    status: int
    out: str
    err: str


def cli(*argv: str) -> Outcome:
    """`dcbrl.cli.main(argv)` with stdout and stderr captured; argparse's exits become statuses.

    Any other exception escapes, and fails the test: that is the point of the suite.
    """
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main(list(argv))
        except SystemExit as stop:  # argparse's usage errors: status 2
            status = stop.code if isinstance(stop.code, int) else 2
    return Outcome(status, out.getvalue(), err.getvalue())


def assert_clean(result: Outcome) -> None:
    """Exit 0 or 2, no traceback, and a refusal names itself on stderr."""
    assert result.status in (0, 2), result
    assert "Traceback" not in result.err and "Traceback" not in result.out, result
    if result.status == 2:
        assert result.err.strip(), result


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under `folder`, by relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


# ---- TOML writing (tomllib only reads) ----------------------------------------------------------
def toml_value(value: Any) -> str:
    """One TOML value: any int, float (nan, inf), string, bool or list of them."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(value)


def toml_dumps(data: dict[str, Any]) -> str:
    """A mapping as TOML: scalars and lists first, then tables and arrays of tables."""
    lines: list[str] = []
    tables: list[tuple[str, Any]] = []
    for key, value in data.items():
        is_tables = isinstance(value, list) and value and all(isinstance(v, dict) for v in value)
        if isinstance(value, dict) or is_tables:
            tables.append((key, value))
        else:
            lines.append(f"{json.dumps(key)} = {toml_value(value)}")
    for key, value in tables:
        if isinstance(value, dict):
            lines.append(f"[{json.dumps(key)}]")
            lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()]
        else:
            for item in value:
                lines.append(f"[[{json.dumps(key)}]]")
                lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"
