"""The command line: help everywhere, scenario commands, bad input -> exit 2 without traceback."""

from __future__ import annotations

import argparse
import signal
import sqlite3
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from dcbrl import cli
from dcbrl.cli import build_parser, main

COMMANDS = [
    [], ["reproduce"], ["run"], ["report"], ["replay"], ["scenario"], ["scenario", "show"],
    ["scenario", "check"], ["scenario", "list"], ["params"],
]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    assert exit_.value.code == 0
    assert "usage: dcbrl" in capsys.readouterr().out


STUDIES = ("channel", "team-size", "safety", "transfer", "faults")


def test_study_commands_have_help(capsys: pytest.CaptureFixture[str]) -> None:
    """Each study has its help, and `dcbrl study --help` and `dcbrl --help` name every one."""
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert "study" in sub.choices  # type: ignore[operator]
    study_sub = next(a for a in sub.choices["study"]._actions  # type: ignore[index]
                     if a.dest == "study_command")
    assert sorted(study_sub.choices) == sorted(STUDIES)  # type: ignore[arg-type]
    for command in (["study"], []):
        with pytest.raises(SystemExit) as exit_:
            main([*command, "--help"])
        assert exit_.value.code == 0
        text = " ".join(capsys.readouterr().out.split())  # (argparse wraps the lines)
        assert all(study in text for study in STUDIES), text
    for study in STUDIES:
        with pytest.raises(SystemExit) as exit_:
            main(["study", study, "--help"])
        assert exit_.value.code == 0
        assert f"usage: dcbrl study {study}" in capsys.readouterr().out


def test_scenario_show_prints_grids_and_shortest_paths(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "show", "paper"]) == 0
    out = capsys.readouterr().out
    assert "phase 3 (episodes 2000...2999), shortest paths: agent 0: 8, agent 1: 6" in out
    assert "# # # . ." in out  # phase 3's obstacles on row 2


def test_scenario_check(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.toml"
    good.write_text('width = 3\nheight = 1\n[[agents]]\nstart = [0, 0]\ntarget = [0, 2]\n'
                    "[[phases]]\nepisodes = 5\n")
    assert main(["scenario", "check", str(good)]) == 0
    bad = tmp_path / "bad.toml"
    bad.write_text('width = 3\nheight = 1\n[[agents]]\nstart = [0, 0]\ntarget = [0, 2]\n'
                   "[[phases]]\nepisodes = 5\nobstacles = [[0, 1]]\n")
    assert main(["scenario", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "unreachable" in err and "phases[0]" in err and "Traceback" not in err


EXPERIMENTS = {
    "malformed": ("seeds = [1,", "not valid TOML"),
    "unknown-algorithm": ("[algorithms.sarsa]", "unknown algorithm"),
    "unknown-parameter": ("[algorithms.dcbrl]\ngreed = 0.3", "greed: unknown parameter"),
    "negative": ("seeds = -1", "seeds"),
}


@pytest.mark.parametrize("case", sorted(EXPERIMENTS))
def test_bad_experiment_exits_2_and_leaves_the_store_untouched(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    good = tmp_path / "good.toml"
    good.write_text("seeds = 1\nepisodes = 5\nsave_teams = 0\n[algorithms.ma-ql]\n")
    assert main(["run", str(good), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    store = out / "results.sqlite"
    before = store.read_bytes()
    capsys.readouterr()
    text, needle = EXPERIMENTS[case]
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    assert main(["run", str(bad), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert store.read_bytes() == before


def test_another_experiment_into_a_used_folder_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exp = tmp_path / "e.toml"
    exp.write_text("seeds = 1\nepisodes = 5\nsave_teams = 0\n[algorithms.ma-ql]\n")
    out = tmp_path / "out"
    assert main(["run", str(exp), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    exp.write_text("seeds = 2\nepisodes = 5\nsave_teams = 0\n[algorithms.ma-ql]\n")
    assert main(["run", str(exp), "--out", str(out), "--workers", "1", "--no-progress"]) == 2
    assert "different experiment" in capsys.readouterr().err
    with sqlite3.connect(out / "results.sqlite") as db:
        assert db.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 1


def test_unwritable_folder_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    exp = tmp_path / "e.toml"
    exp.write_text("seeds = 1\nepisodes = 5\n[algorithms.ma-ql]\n")
    assert main(["run", str(exp), "--out", str(blocker / "sub"), "--no-progress"]) == 2
    assert "not writable" in capsys.readouterr().err


def test_negative_seed_count_on_reproduce_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["reproduce", "--seeds", "-4"])
    assert exit_.value.code == 2
    assert "must be positive" in capsys.readouterr().err


def test_report_of_a_folder_without_store_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["report", str(tmp_path)]) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_report_of_a_store_with_wrongly_typed_json_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    exp = tmp_path / "e.toml"
    exp.write_text("seeds = 1\nepisodes = 5\nsave_teams = 0\n[algorithms.ma-ql]\n")
    out = tmp_path / "out"
    assert main(["run", str(exp), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    with sqlite3.connect(out / "results.sqlite") as db:
        db.execute("UPDATE meta SET value = '[1, 2]' WHERE key = 'scenario'")
    capsys.readouterr()
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "meta scenario is not a JSON object" in err and "Traceback" not in err


def test_the_console_script_returns_mains_exit_status(tmp_path: Path) -> None:
    """``dcbrl`` (pyproject's script, `entry`) exits with `main`'s status and message, then
    leaves the objects it made out of the last collection (gc.freeze)."""
    import subprocess
    import sys
    import tomllib

    scripts = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert scripts["project"]["scripts"]["dcbrl"] == "dcbrl.cli:entry"
    code = ("import gc, sys; from dcbrl.cli import entry; "
            f"sys.argv = ['dcbrl', 'run', {str(tmp_path / 'missing.toml')!r}]; "
            "status = entry(); print(status, gc.get_freeze_count() > 0); sys.exit(status)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stdout.split() == ["2", "True"]
    assert "dcbrl: error:" in done.stderr and "missing.toml" in done.stderr
    assert "Traceback" not in done.stderr


class _InterruptedWhileFreed:
    """An object whose finalizer receives Ctrl-C (as a progress bar's may when the runs end)."""

    def __del__(self) -> None:
        signal.raise_signal(signal.SIGINT)


def _interrupted_in_a_finalizer(args: argparse.Namespace) -> int:
    _InterruptedWhileFreed()  # freed at once: SIGINT inside __del__, which Python swallows
    return 0


def _interrupted(args: argparse.Namespace) -> int:
    raise KeyboardInterrupt


@pytest.mark.parametrize("command", [_interrupted_in_a_finalizer, _interrupted])
def test_ctrl_c_anywhere_ends_the_command_as_interrupted(
    command: Callable[[argparse.Namespace], int], monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Exit status 130 and the message, also for a Ctrl-C that arrives inside a finalizer
    (Python swallows it there, as an "Exception ignored" traceback, and carried on: the command
    finished with status 0); the swallowed interrupt does not reach the unraisable hook that was
    in place, and the SIGINT handler and the hook are put back."""
    monkeypatch.setattr(cli, "cmd_scenario_show", command)
    unraisable: list[BaseException | None] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda info: unraisable.append(info.exc_value))
    hook = sys.unraisablehook
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert main(["scenario", "show", "paper"]) == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert "dcbrl: interrupted" in err and "Traceback" not in err
    assert unraisable == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert sys.unraisablehook is hook


def test_export_and_compare_from_the_command_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        stored_run: Callable[[Path], Path]) -> None:
    """`dcbrl export` and `dcbrl compare` write their files and print their paths; a folder
    without a store or a file of the user's in the way exits 2, nothing written."""
    out = stored_run(tmp_path)
    capsys.readouterr()
    assert main(["export", str(out), "--format", "csv"]) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(out / "export" / f"{t}.csv") for t in ("runs", "episodes",
                                                                 "evaluations")]
    with (out / "export" / "evaluations.csv").open() as f:  # 30 episodes: no evaluation
        assert f.read().count("\n") == 1
    assert main(["export", str(out), "--format", "marl-eval", "--out", str(tmp_path / "m")]) == 2
    assert "no run has greedy evaluations" in capsys.readouterr().err
    assert not (tmp_path / "m").exists() or not any((tmp_path / "m").iterdir())
    assert main(["compare", str(out), "--out", str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "compare.json").is_file()
    assert main(["export", str(tmp_path / "nothing"), "--format", "csv"]) == 2
    assert "no results store here" in capsys.readouterr().err
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "compare.svg").write_text("<svg>mine</svg>")
    assert main(["compare", str(out), "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "compare.svg: exists and was not written by dcbrl" in err and "Traceback" not in err
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["compare.svg"]


def test_warmup_compiles_the_kernel_of_the_given_q_precision(
        capsys: pytest.CaptureFixture[str]) -> None:
    """One line per kernel; the Q-tables' precision is part of its types (a float32 team's kernel
    is another one); an unknown precision is refused with exit status 2."""
    assert main(["warmup", "--scenario", "paper", "--algorithms", "ma-ql",
                 "--dtype", "float32"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].startswith("dcbrl warmup: paper ma-ql: ")
    with pytest.raises(SystemExit) as err:
        main(["warmup", "--dtype", "float16"])
    assert err.value.code == 2
