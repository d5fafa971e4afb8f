"""Hostile input through the command line's entry point, in-process (issue 12).

Hypothesis generates scenario and experiment TOML (valid, near-valid and hostile), team files and
replay arguments; every case runs `dcbrl.cli.main` and must exit 0 or 2, print no traceback, and,
when it refuses, leave every stored file byte for byte as it was. A table of the issue's own
commands, every path kind against every command that takes a path, and the Ray address check
pin each input class down explicitly. The valid runs are tiny (a few episodes of the paper
preset), so the suite stays in `make test`.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_support import assert_clean, cli, snapshot, toml_dumps
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from dcbrl.limits import MAX_AGENTS, MAX_PHASES

NAN, INF = math.nan, math.inf


def fuzz(examples: int) -> settings:
    """Hypothesis settings of the suite: no deadline (the first run compiles), derandomized so
    that `make test` is reproducible, `examples` cases."""
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))

HOSTILE_INT = st.sampled_from([0, -1, 65, 10**9, 2**63, 10**30, 99999999999999999999999])
HOSTILE_FLOAT = st.sampled_from([NAN, INF, -INF, 1e300, -1e300, 0.5])
HOSTILE = st.one_of(
    HOSTILE_INT, HOSTILE_FLOAT, st.booleans(), st.text(max_size=4), st.just([]), st.just({}),
)


def near(valid: st.SearchStrategy[Any], hostile: st.SearchStrategy[Any] = HOSTILE,
         ) -> st.SearchStrategy[Any]:
    """Mostly `valid` (7 in 8), sometimes `hostile`, so that many whole files stay valid."""
    return st.integers(0, 7).flatmap(lambda i: hostile if i == 7 else valid)


@pytest.fixture(scope="module")
def baseline(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A results folder made by one small valid run (1 seed, 4 episodes, MA-QL), with its team."""
    root = tmp_path_factory.mktemp("baseline")
    (root / "e.toml").write_text(
        'name = "base"\nseeds = 1\nepisodes = 4\n[algorithms.ma-ql]\n', encoding="utf-8"
    )
    result = cli("run", str(root / "e.toml"), "--out", str(root / "o"), "--workers", "1",
                 "--no-progress")
    assert result.status == 0, result
    return root / "o"


# ---- scenario files ---------------------------------------------------------------------------
@st.composite
def scenario_data(draw: st.DrawFn) -> dict[str, Any]:
    """A scenario mapping: valid cells on a small grid, with hostile values mixed in."""
    h = draw(near(st.integers(2, 6)))
    w = draw(near(st.integers(2, 6)))
    hi, wi = (h if isinstance(h, int) and 0 < h < 100 else 5), (w if isinstance(w, int)
                                                                 and 0 < w < 100 else 5)
    cell = st.tuples(st.integers(0, hi - 1), st.integers(0, wi - 1)).map(list)
    top = st.tuples(st.just(0), st.integers(0, wi - 1)).map(list)  # starts on the top row,
    bottom = st.tuples(st.just(hi - 1), st.integers(0, wi - 1)).map(list)  # targets below
    agent = st.fixed_dictionaries({"start": near(top, near(cell)),
                                   "target": near(bottom, near(cell))})
    agents = near(st.lists(agent, min_size=1, max_size=3),
                  st.just([{"start": [0, 0], "target": [1, 1]}] * (MAX_AGENTS + 1)))
    generator = st.fixed_dictionaries({}, optional={
        "seed": near(st.integers(0, 5)), "density": near(st.floats(0, 0.3)),
        "crater_radius": near(st.integers(0, 2))})
    phase = st.fixed_dictionaries({"episodes": near(st.integers(1, 3))}, optional={
        "obstacles": st.lists(near(cell), max_size=2), "generator": generator})
    phases = near(st.lists(phase, min_size=1, max_size=3),
                  st.just([{"episodes": 1}] * (MAX_PHASES + 30)))
    data: dict[str, Any] = {"width": w, "height": h, "agents": draw(agents),
                            "phases": draw(phases)}
    optional = {
        "max_steps": near(st.integers(10, 60)),
        "name": near(st.text(max_size=8)),
        "rewards": st.fixed_dictionaries({}, optional={
            k: near(st.floats(-100, 100), HOSTILE_FLOAT) for k in ("obstacle", "target", "step")}),
        "options": st.fixed_dictionaries({}, optional={
            "stay_action": near(st.booleans()), "collisions": near(st.booleans()),
            "observation": near(st.sampled_from(["cell", "cell+neighbors"]), st.just("other")),
            "targets": near(st.sampled_from(["own", "team"]), st.just("any"))}),
        "channel": st.fixed_dictionaries({}, optional={
            "delay": near(st.integers(0, 3)), "drop": near(st.floats(0, 1)),
            "range": near(st.integers(0, 8))}),
    }
    for key, strategy in optional.items():
        if draw(st.booleans()):
            data[key] = draw(strategy)
    if draw(st.integers(0, 9)) == 9:  # now and then an unknown key, at the top or in a table
        table = draw(st.sampled_from(["", "rewards", "options", "channel"]))
        (data.setdefault(table, {}) if table else data)["surprise"] = draw(st.integers())
    return data


def mangle(text: str, how: int, where: int) -> str:
    """A text mutation: none, a BOM, a truncation, a stray character, or not TOML at all."""
    cut = where % (len(text) + 1)
    return [text, "\ufeff" + text, text[:cut], text[:cut] + "\x00]" + text[cut:],
            "[" * 5000 + text][how]


@fuzz(120)
@given(data=scenario_data(), how=st.sampled_from([0, 0, 0, 1, 2, 3, 4]), where=st.integers(0, 400))
def test_scenario_files(tmp_path_factory: pytest.TempPathFactory, data: dict[str, Any],
                        how: int, where: int) -> None:
    path = tmp_path_factory.mktemp("sc") / "s.toml"
    path.write_text(mangle(toml_dumps(data), how, where), encoding="utf-8")
    for command in ("check", "show"):
        result = cli("scenario", command, str(path))
        assert_clean(result)
        event(f"scenario {command}: exit {result.status}")


# ---- experiment files -------------------------------------------------------------------------
PARAM = near(st.floats(0.0, 1.0), st.one_of(HOSTILE, st.just([0.1, 0.1])))
SWEEP = st.just([round(0.01 * i, 2) for i in range(100)])  # 100 values: five of them is 100^5


@st.composite
def experiment_data(draw: st.DrawFn, scenario_path: str) -> dict[str, Any]:
    algorithms: dict[str, Any] = {}
    for name in draw(st.lists(st.sampled_from(["dcbrl", "ma-ql", "ma-lql", "ma-hql", "ppo"]),
                              min_size=1, max_size=2, unique=True)):
        keys = draw(st.lists(st.sampled_from(["alpha", "gamma", "epsilon", "alpha1", "share",
                                              "p_cb", "t0", "greed"]), max_size=5, unique=True))
        algorithms[name] = {k: draw(st.one_of(PARAM, SWEEP)) for k in keys}
    data: dict[str, Any] = {"algorithms": algorithms}
    optional = {
        "seeds": near(st.one_of(st.integers(1, 2), st.lists(st.integers(0, 3), min_size=1,
                                                            max_size=2)),
                      st.one_of(HOSTILE, st.just([2**63]), st.just([1, 1]))),
        "episodes": near(st.integers(1, 3)),
        "chunk": near(st.integers(1, 3)),
        "save_teams": near(st.integers(0, 1)),
        "scenario": st.sampled_from(["paper", scenario_path, "x" * 300, "a\x00b", "/dev/null",
                                     "/tmp", "nope.toml"]),
        "out": st.sampled_from(["o", "a\x00b", "y" * 300]),
        "channel": st.fixed_dictionaries({}, optional={
            "delay": near(st.integers(0, 2), st.one_of(HOSTILE, st.just(10**9))),
            "drop": near(st.floats(0, 1)), "range": near(st.integers(0, 8))}),
        "name": near(st.text(max_size=6)),
    }
    for key, strategy in optional.items():
        if draw(st.booleans()):
            data[key] = draw(strategy)
    return data


@fuzz(60)
@given(data=st.data())
def test_experiment_files(baseline: Path, tmp_path_factory: pytest.TempPathFactory,
                          data: st.DataObject) -> None:
    """Every experiment, valid or not, run into a copy of the baseline store: a refusal (a bad
    value, or a valid but different experiment) leaves every stored byte as it was."""
    root = tmp_path_factory.mktemp("ex")
    (root / "s.toml").write_text(toml_dumps(data.draw(scenario_data())), encoding="utf-8")
    (root / "e.toml").write_text(toml_dumps(data.draw(experiment_data("s.toml"))),
                                 encoding="utf-8")
    out = root / "o"
    shutil.copytree(baseline, out)
    before = snapshot(out)
    result = cli("run", str(root / "e.toml"), "--out", str(out), "--workers", "1",
                 "--no-progress")
    assert_clean(result)
    event(f"run: exit {result.status}")
    if result.status == 2:
        assert snapshot(out) == before


# ---- team files and replay ---------------------------------------------------------------------
def read_team(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def meta_bytes(meta: Any) -> np.ndarray:
    return np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)


TEAM_EDITS = st.one_of(
    st.just(("none", None, None)),
    st.just(("none", None, None)),
    st.tuples(st.just("meta"), st.sampled_from(["seed", "episodes_trained", "algorithm",
                                                "format_version", "params", "scenario"]),
              st.one_of(HOSTILE, st.just(None))),
    st.tuples(st.just("scenario"), st.sampled_from(["width", "height", "max_steps", "agents",
                                                    "phases", "rewards"]),
              st.one_of(HOSTILE, st.just(10**12), st.just(10**30),
                        st.just([{"start": [0, 0], "target": [4, 4]}] * (MAX_AGENTS + 1)))),
    st.tuples(st.just("params"), st.sampled_from(["alpha", "epsilon", "share", "consensus"]),
              HOSTILE),
    st.tuples(st.just("raw-meta"), st.sampled_from([b"[" * 100_000 + b"]" * 100_000,
                                                    b"{not json", b"\xff\xfe", b"[]", b"1"]),
              st.none()),
    st.tuples(st.just("q"), st.sampled_from(["nan", "shape", "dtype", "huge", "gone"]),
              st.none()),
    st.tuples(st.just("bytes"), st.sampled_from(["truncate", "flip", "text", "empty"]),
              st.integers(0, 10_000)),
)


def edit_team(src: Path, dst: Path, edit: tuple[str, Any, Any]) -> None:
    kind, key, value = edit
    if kind == "none":
        shutil.copyfile(src, dst)
        return
    if kind == "bytes":
        raw = src.read_bytes()
        cut = value % max(len(raw), 1)
        dst.write_bytes({"truncate": raw[:cut], "flip": raw[:cut] + bytes([raw[cut] ^ 0xFF])
                         + raw[cut + 1:], "text": b"hello, not a team\n", "empty": b""}[key])
        return
    e = read_team(src)
    meta = json.loads(e["meta"].tobytes())
    if kind == "meta":
        meta[key] = value
    elif kind in ("scenario", "params"):
        meta[kind][key] = value
    elif kind == "q":
        q = e["q"]
        e["q"] = {"nan": np.full_like(q, np.nan), "shape": q[:, :3], "dtype": q.astype(np.int8),
                  "huge": np.zeros((q.shape[0], q.shape[1], 4000)), "gone": None}[key]
        if e["q"] is None:
            del e["q"]
    e["meta"] = np.frombuffer(key, dtype=np.uint8) if kind == "raw-meta" else meta_bytes(meta)
    with open(dst, "wb") as f:
        np.savez_compressed(f, allow_pickle=False, **e)


@fuzz(60)
@given(edit=TEAM_EDITS,
       phase=st.one_of(st.none(), st.none(), st.sampled_from(["1", "3", "4", "0", str(10**30)])),
       gif=st.sampled_from([None, None, None, "ok.gif", "x.png", "missing/x.gif",
                            "z" * 300 + ".gif"]),
       delay=st.sampled_from(["0", "0", "0", "0", "inf", "nan", "-1", "1e9", "abc"]))
def test_team_files_and_replay(baseline: Path, tmp_path_factory: pytest.TempPathFactory,
                               edit: tuple[str, Any, Any], phase: str | None, gif: str | None,
                               delay: str) -> None:
    root = tmp_path_factory.mktemp("team")
    team = root / "team.npz"
    edit_team(next((baseline / "teams").glob("*.npz")), team, edit)
    argv = ["replay", str(team), "--delay", delay]
    argv += ["--phase", phase] if phase else []
    argv += ["--gif", str(root / gif)] if gif else []
    before = team.read_bytes()
    result = cli(*argv)
    assert_clean(result)
    event(f"replay: exit {result.status}")
    assert team.read_bytes() == before
    if delay != "0" or (gif is not None and gif != "ok.gif"):
        assert result.status == 2  # a bad delay or GIF name is refused, before the team is read


# ---- every path kind against every command that takes a path -----------------------------------
PATH_KINDS = ["long", "nul", "directory", "devnull", "missing", "text", "empty"]


def hostile_path(kind: str, root: Path) -> str:
    if kind == "text":
        (root / "notes.txt").write_text("just some notes\n", encoding="utf-8")
    if kind == "empty":
        (root / "empty.npz").write_bytes(b"")
    return {"long": str(root / ("n" * 300 + ".toml")), "nul": str(root / "a\x00b.toml"),
            "directory": str(root), "devnull": "/dev/null", "missing": str(root / "nope.toml"),
            "text": str(root / "notes.txt"), "empty": str(root / "empty.npz")}[kind]


@pytest.mark.parametrize("kind", PATH_KINDS)
@pytest.mark.parametrize("command", ["check", "show", "report", "replay", "run", "run --out"])
def test_hostile_paths_exit_2(tmp_path: Path, baseline: Path, kind: str, command: str) -> None:
    path = hostile_path(kind, tmp_path)
    argv = {
        "check": ["scenario", "check", path], "show": ["scenario", "show", path],
        "report": ["report", path], "replay": ["replay", path, "--delay", "0"],
        "run": ["run", path, "--out", str(tmp_path / "o"), "--workers", "1"],
        "run --out": ["run", str(baseline.parent / "e.toml"), "--out", path, "--workers", "1",
                      "--no-progress"],
    }[command]
    if command == "run --out" and kind in ("directory", "missing"):
        pytest.skip("a folder, or a name not yet taken, is a valid output folder")
    if command == "run" and kind == "empty":
        pytest.skip("an empty experiment file is valid: the paper's experiment, all defaults")
    result = cli(*argv)
    assert_clean(result)
    assert result.status == 2, result
    assert not (tmp_path / "o").exists()


# ---- the issue's commands, one per input class -------------------------------------------------
def scenario_text(**change: Any) -> str:
    data: dict[str, Any] = {"width": 5, "height": 5, "agents": [{"start": [0, 0],
                                                                 "target": [4, 4]}],
                            "phases": [{"episodes": 2}]}
    data.update(change)
    return toml_dumps(data)


CLASSES: list[tuple[str, dict[str, str], list[str], str]] = [
    ("130 phases", {"s.toml": scenario_text(phases=[{"episodes": 1}] * 130)},
     ["scenario", "check", "s.toml"], "at most 100"),
    ("NaN reward", {"s.toml": scenario_text(rewards={"obstacle": NAN})},
     ["scenario", "check", "s.toml"], "NaN"),
    ("infinite reward", {"s.toml": scenario_text(rewards={"step": -INF})},
     ["scenario", "check", "s.toml"], "finite"),
    ("max_steps 10**29", {"s.toml": scenario_text(max_steps=10**29)},
     ["scenario", "check", "s.toml"], "max_steps"),
    ("3000 x 3000 grid", {"s.toml": scenario_text(width=3000, height=3000)},
     ["scenario", "check", "s.toml"], "less than or equal to 64"),
    ("width 10**12", {"s.toml": scenario_text(width=10**12, height=1)},
     ["scenario", "check", "s.toml"], "width"),
    ("65 agents", {"s.toml": scenario_text(
        width=64, height=64,
        agents=[{"start": [0, c % 64], "target": [63, 63]} for c in range(65)])},
     ["scenario", "check", "s.toml"], "agents"),
    ("UTF-8 BOM", {"s.toml": "\ufeff" + scenario_text(phases=[{"episodes": 0}])},
     ["scenario", "check", "s.toml"], "phases.0.episodes"),
    ("scenario delay 10**9", {"s.toml": scenario_text(channel={"delay": 10**9})},
     ["scenario", "check", "s.toml"], "channel.delay"),
    ("experiment delay 10**9", {"e.toml": "seeds = 1\nepisodes = 2\n[channel]\ndelay = "
                                "1000000000\n[algorithms.ma-ql]\n"},
     ["run", "e.toml", "--out", "o"], "channel.delay"),
    ("episodes 10**9", {"e.toml": "seeds = 1\nepisodes = 1000000000\n[algorithms.ma-ql]\n"},
     ["run", "e.toml", "--out", "o"], "episodes"),
    ("seeds 10**9", {"e.toml": "seeds = 1000000000\nepisodes = 2\n[algorithms.ma-ql]\n"},
     ["run", "e.toml", "--out", "o"], "the count 1000000000 is out of range"),
    ("seeds [2**63]", {"e.toml": "seeds = [9223372036854775808]\n[algorithms.ma-ql]\n"},
     ["run", "e.toml", "--out", "o"], "seeds[0]"),
    ("seeds = true", {"e.toml": "seeds = true\n[algorithms.ma-ql]\n"},
     ["run", "e.toml", "--out", "o"], "got True"),
    ("seeds union noise", {"e.toml": 'seeds = "many"\n[algorithms.ma-ql]\n'},
     ["run", "e.toml", "--out", "o"], "seeds: must be a count"),
    ("epsilon = nan", {"e.toml": "seeds = 1\n[algorithms.ma-ql]\nepsilon = nan\n"},
     ["run", "e.toml", "--out", "o"], "NaN"),
    ('share = "yes"', {"e.toml": 'seeds = 1\n[algorithms.ma-ql]\nshare = "yes"\n'},
     ["run", "e.toml", "--out", "o"], "share"),
    ("sweep of 100^5", {"e.toml": "seeds = 1\n[algorithms.ma-ql]\n" + "".join(
        f"{k} = {[round(0.01 * i, 2) for i in range(100)]}\n"
        for k in ("alpha", "gamma", "epsilon", "alpha1", "alpha2"))},
     ["run", "e.toml", "--out", "o"], "variants"),
    ("--seeds 99999999999999999999999", {},
     ["reproduce", "--seeds", "99999999999999999999999", "--out", "o"], "seeds"),
    ("out with NUL", {"e.toml": 'out = "a\\u0000b"\nseeds = 1\n[algorithms.ma-ql]\n'},
     ["run", "e.toml"], "NUL"),
    ("nested TOML", {"s.toml": "x = " + "[" * 100_000 + "]" * 100_000 + "\n"},
     ["scenario", "check", "s.toml"], "TOML"),
]


@pytest.mark.parametrize(("files", "argv", "words"), [c[1:] for c in CLASSES],
                         ids=[c[0] for c in CLASSES])
def test_each_input_class_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                     files: dict[str, str], argv: list[str], words: str) -> None:
    monkeypatch.chdir(tmp_path)
    for name, text in files.items():
        (tmp_path / name).write_text(text, encoding="utf-8")
    before = snapshot(tmp_path)
    result = cli(*argv, *(["--workers", "1", "--no-progress"] if argv[0] in ("run", "reproduce")
                          else []))
    assert_clean(result)
    assert result.status == 2 and words in result.err, result
    assert snapshot(tmp_path) == before  # nothing created, nothing changed


def test_ray_address_fails_fast(tmp_path: Path, baseline: Path) -> None:
    pytest.importorskip("ray")
    start = time.monotonic()
    result = cli("run", str(baseline.parent / "e.toml"), "--out", str(tmp_path / "o"),
                 "--backend", "ray", "--address", "127.0.0.1:1", "--no-progress")
    assert_clean(result)
    assert result.status == 2 and "127.0.0.1:1" in result.err
    assert time.monotonic() - start < 20
    assert not (tmp_path / "o").exists()
