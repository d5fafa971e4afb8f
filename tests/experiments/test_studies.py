"""`dcbrl study channel` and `dcbrl study team-size` end to end through the CLI, tiny: outputs,
resume (a second invocation stores nothing new) and refusal of bad options (exit 2)."""

from __future__ import annotations

import json
import math
import sqlite3
import tomllib
from pathlib import Path

import pytest

from dcbrl.cli import main
from dcbrl.envs.scenario import parse_scenario
from dcbrl.experiments.store import episodes_sql

FAST = ["--workers", "1", "--no-progress"]


def runs(store: Path) -> list[tuple[str, str, str]]:
    con = sqlite3.connect(store)
    try:
        rows = con.execute("SELECT run_id, variant, finished_at FROM runs ORDER BY run_id")
        return [(str(a), str(b), str(c)) for a, b, c in rows.fetchall()]
    finally:
        con.close()


def test_channel_study_runs_reports_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ch"
    argv = ["study", "channel", "--seeds", "2", "--episodes", "12", "--delays", "0,3",
            "--drops", "0,0.5", "--out", str(out), *FAST]
    assert main(argv) == 0
    first = runs(out / "results.sqlite")
    assert len(first) == 4 * 2 * 2 * 2  # algorithms x delays x drops x seeds
    variants = {v for _, v, _ in first}
    assert variants == {f'{{"channel.delay": {d}, "channel.drop": {p}}}'
                        for d in (0, 3) for p in (0.0, 0.5)}
    for name in ("channel.png", "channel.svg", "study.md", "study.json", "report.md",
                 "figure2.png"):
        assert (out / name).is_file(), name
    md = (out / "study.md").read_text()
    for label in ("DCBRL", "MA-QL", "MA-LQL", "MA-HQL"):
        assert f"### {label}" in md
    assert "bytes / successful ep." in md and "messages / successful ep." in md
    assert md.count("| MA-HQL | 3 | 0.5 | 2 |") == 1  # one row per (algorithm, delay, drop)
    check_study_json(out, "channel", {"delay", "drop"}, 4 * 2 * 2, seeds=2, n_agents=2)
    capsys.readouterr()
    assert main(argv) == 0
    assert "0 runs stored, 32 already" in capsys.readouterr().err
    assert runs(out / "results.sqlite") == first


KEYS = {"variant", "algorithm", "success", "greedy_success", "success_ci", "hits_per_episode",
        "messages_per_agent_episode", "seconds_per_agent_step", "seeds", "success_last"}


def check_study_json(out: Path, name: str, axes: set[str], n_rows: int, *, seeds: int,
                     n_agents: int) -> list[dict[str, object]]:
    """study.json has one row per (algorithm, axis value), each recomputed here from SQL."""
    doc = json.loads((out / "study.json").read_text())
    assert doc["study"] == name and len(doc["rows"]) == n_rows
    for row in doc["rows"]:
        assert set(row) == KEYS | axes
        assert row["variant"] == {} and row["seeds"] == seeds
        folder = out / f"n{row['agents']}" if "agents" in row else out
        variant = {f"channel.{k}": row[k] for k in axes if k != "agents"}
        with episodes_sql(folder / "results.sqlite") as con:
            per_run = con.execute(
                "SELECT AVG(e.success), AVG(e.messages), SUM(e.steps), r.wall_seconds "
                "FROM episodes e JOIN runs r USING (run_id) WHERE r.algorithm = ? AND "
                "r.variant = ? GROUP BY run_id",
                (row["algorithm"], json.dumps(variant, sort_keys=True))).fetchall()
            greedy = con.execute(
                "SELECT AVG(e.success) FROM evaluations e JOIN runs r USING (run_id) WHERE "
                "r.algorithm = ? AND r.variant = ? GROUP BY run_id",
                (row["algorithm"], json.dumps(variant, sort_keys=True))).fetchall()
            columns = {c[1] for c in con.execute("PRAGMA table_info(episodes)")}
        assert len(per_run) == seeds
        if greedy:
            assert math.isclose(row["greedy_success"], sum(r[0] for r in greedy) / len(greedy))
        else:
            assert row["greedy_success"] is None
        assert (row["hits_per_episode"] is None) == ("hits" not in columns)
        n = int(row.get("agents", n_agents))  # type: ignore[call-overload]
        assert math.isclose(row["success"], sum(r[0] for r in per_run) / seeds)
        low, high = row["success_ci"]
        assert low <= row["success"] <= high
        assert math.isclose(row["messages_per_agent_episode"],
                            sum(r[1] / n for r in per_run) / seeds)
        assert math.isclose(row["seconds_per_agent_step"],
                            sum(r[3] / max(r[2], 1) for r in per_run) / seeds)
    return list(doc["rows"])


def test_team_size_study_one_store_per_size_then_aggregated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ts"
    argv = ["study", "team-size", "--sizes", "1,3", "--seeds", "2", "--episodes", "6",
            "--out", str(out), *FAST]
    assert main(argv) == 0
    for n in (1, 3):
        sc = parse_scenario(tomllib.loads((out / f"n{n}" / "scenario.toml").read_text()))
        assert sc.n_agents == n and (sc.width, sc.height) == (32, 32)
        assert sc.total_episodes == 6
        assert len(runs(out / f"n{n}" / "results.sqlite")) == 4 * 2
    for name in ("team-size.png", "team-size.svg", "study.md", "study.json"):
        assert (out / name).is_file(), name
    md = (out / "study.md").read_text()
    assert "| MA-QL | 3 | 2 |" in md and "| DCBRL | 1 | 2 |" in md
    assert "messages / agent / episode" in md and "µs / agent-step" in md
    rows = check_study_json(out, "team-size", {"agents"}, 4 * 2, seeds=2, n_agents=0)
    assert sorted({r["agents"] for r in rows}) == [1, 3]  # type: ignore[type-var]
    before = {n: runs(out / f"n{n}" / "results.sqlite") for n in (1, 3)}
    capsys.readouterr()
    assert main(argv) == 0
    assert capsys.readouterr().err.count("0 runs stored, 8 already") == 2
    assert {n: runs(out / f"n{n}" / "results.sqlite") for n in (1, 3)} == before


def test_team_size_on_another_scenario(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    assert main(["study", "team-size", "--scenario", "paper", "--sizes", "3", "--seeds", "1",
                 "--episodes", "4", "--out", str(out), *FAST]) == 0
    sc = parse_scenario(tomllib.loads((out / "n3" / "scenario.toml").read_text()))
    assert sc.n_agents == 3 and sc.width == 5 and sc.agents[0].start == (0, 0)


@pytest.mark.parametrize("argv", [
    ["study", "channel", "--seeds", "0"],
    ["study", "channel", "--delays", "-1"],
    ["study", "channel", "--delays", "1,x"],
    ["study", "channel", "--delays", "1,1"],
    ["study", "channel", "--drops", "1.5"],
    ["study", "channel", "--drops", "nan"],
    ["study", "team-size", "--sizes", "0"],
    ["study", "team-size", "--sizes", "65"],
    ["study", "team-size", "--episodes", "-3"],
    ["study", "unknown"],
])
def test_bad_options_exit_2(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Refused by argparse (SystemExit 2) or by the study's settings model (ConfigError, exit 2)."""
    try:
        code = main([*argv, "--out", str(tmp_path / "out")] if argv[1] != "unknown" else argv)
    except SystemExit as exc:
        code = exc.code  # type: ignore[assignment]
    assert code == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv", [
    ["study", "channel", "--scenario", "no-such-scenario"],
    ["study", "team-size", "--scenario", "no-such-scenario"],
    ["study", "team-size", "--scenario", "paper", "--sizes", "30"],  # 30 > 25 cells
])
def test_bad_scenarios_exit_2_before_anything_is_written(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    assert main([*argv, "--out", str(out), *FAST]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dcbrl: error:") and "Traceback" not in err
    assert not (out / "results.sqlite").exists()


def test_greedy_success_is_read_from_an_evaluations_table(tmp_path: Path) -> None:
    """When a store gains the `evaluations` table (SPEC 6.1), study.json's greedy_success fills."""
    from dcbrl.experiments.studies.common import greedy_success

    store = tmp_path / "s.sqlite"
    with sqlite3.connect(store) as con:
        con.execute("CREATE TABLE evaluations (run_id TEXT, episode INTEGER, success INTEGER)")
        con.executemany("INSERT INTO evaluations VALUES (?, ?, ?)",
                        [("a", 0, 1), ("a", 100, 0), ("b", 0, 1), ("c", 0, 0)])
    assert greedy_success(store, ["a", "b"]) == 0.75
    assert greedy_success(store, ["zzz"]) is None
    plain = tmp_path / "plain.sqlite"
    sqlite3.connect(plain).close()
    assert greedy_success(plain, ["a"]) is None


def test_the_help_states_the_studies_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    from dcbrl.experiments.studies.channel import ChannelStudy
    from dcbrl.experiments.studies.team_size import MAX_AGENTS, TeamSizeStudy

    c, t = ChannelStudy(), TeamSizeStudy()
    for argv, expected in [
        (["study", "channel", "--help"],
         [f"default {','.join(f'{d:g}' for d in c.delays)}",
          f"default {','.join(f'{p:g}' for p in c.drops)}", f"default {c.seeds}",
          f"default {c.scenario}", f"default {c.out}"]),
        (["study", "team-size", "--help"],
         [f"default {','.join(map(str, t.sizes))}", f"1..{MAX_AGENTS}", f"default {t.seeds}",
          f"default {t.out}"]),
    ]:
        with pytest.raises(SystemExit):
            main(argv)
        text = " ".join(capsys.readouterr().out.split())
        for needle in expected:
            assert needle in text, needle


def test_study_settings_are_pydantic_models_with_clear_errors() -> None:
    """Every study's settings: frozen, strict, unknown names refused; `parse` (the command
    line's way in) names the field of each problem in a ConfigError."""
    from pydantic import ValidationError

    from dcbrl.experiments.config import ConfigError
    from dcbrl.experiments.studies.channel import ChannelStudy
    from dcbrl.experiments.studies.faults import FaultsStudy
    from dcbrl.experiments.studies.team_size import TeamSizeStudy

    study = ChannelStudy.parse({"delays": (0, 3), "drops": (0, 0.5), "out": "x"})
    assert study.drops == (0.0, 0.5) and study.out == Path("x")
    with pytest.raises(ValidationError):
        study.seeds = 3  # type: ignore[misc]
    for cls, values, message in [
        (ChannelStudy, {"seeds": True}, "seeds: Input should be a valid integer, got True"),
        (ChannelStudy, {"delays": (1, 1)}, "delays: a value is repeated (1, 1)"),
        (ChannelStudy, {"delays": ()}, "delays: give at least one value"),
        (ChannelStudy, {"delay": (1,)}, "delay: unknown setting"),
        (TeamSizeStudy, {"sizes": (2, 2)}, "sizes: a team size is repeated (2, 2)"),
        (FaultsStudy, {"fractions": (0.25,)}, "fractions must include 0"),
        (FaultsStudy, {"outcome": "mine"}, "outcome: Input should be 'team' or 'own'"),
        (FaultsStudy, {"forget": 0.0}, "forget: Input should be greater than 0"),
    ]:
        with pytest.raises(ConfigError) as err:
            cls.parse(values)
        assert str(err.value).startswith(message), str(err.value)
