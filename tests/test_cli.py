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


def test_study_commands_have_help(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert "study" in sub.choices  # type: ignore[operator]
    for study in ("channel", "team-size"):
        with pytest.raises(SystemExit) as exit_:
            main(["study", study, "--help"])
        assert exit_.value.code == 0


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


def _run_python(code: str) -> list[str]:
    """stdout of `code` in a fresh interpreter (one thread: where `ReportHelper` can start)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stdout.split("\n")


def _stored_run(tmp_path: Path) -> Path:
    exp = tmp_path / "e.toml"
    exp.write_text("seeds = 2\nepisodes = 30\nsave_teams = 0\n[algorithms.ma-ql]\n"
                   "[algorithms.dcbrl]\n")
    out = tmp_path / "out"
    assert main(["run", str(exp), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    return out


HELPER = ("import sys; from pathlib import Path; from dcbrl.cli import ReportHelper; "
          "h = ReportHelper.start(); assert h is not None; ")


@pytest.mark.parametrize(("helper_dies", "prepare"), [(False, None), (False, 2), (False, 5),
                                                    (True, 2)])
def test_the_report_helper_writes_what_this_process_would(
        tmp_path: Path, helper_dies: bool, prepare: int | None) -> None:
    """`ReportHelper` builds the report in its own process (this one never imports matplotlib)
    with the same bytes as `build_report` here, told the number of groups ahead (`prepare`:
    Figure 2's frame made early) or not, or told a wrong one; if it dies, this process builds
    it."""
    import shutil

    from dcbrl.experiments.runner import build_report

    out = _stored_run(tmp_path)
    here = tmp_path / "here"
    shutil.copytree(out, here)
    build_report(here)
    kill = "h.process.kill(); h.process.join(); " if helper_dies else ""
    told = f"h.prepare({prepare}); " if prepare is not None else ""
    lines = _run_python(HELPER + told + kill + f"paths = h(Path({str(out)!r})); h.close(); "
                        "print('matplotlib' in sys.modules); print(*[p.name for p in paths])")
    assert lines[0] == str(helper_dies)
    assert lines[1].split() == ["figure2.png", "figure2.svg", "report.md", "report.html"]
    for name in lines[1].split():
        assert (out / name).read_bytes() == (here / name).read_bytes(), name


def test_a_bad_folder_gives_the_report_helpers_caller_its_own_error(tmp_path: Path) -> None:
    from dcbrl.experiments.runner import build_report

    with pytest.raises(Exception) as here:
        build_report(tmp_path)
    lines = _run_python(HELPER + f"\ntry:\n    h(Path({str(tmp_path)!r}))\n"
                        "except Exception as e:\n    print(type(e).__name__, e)\nh.close()")
    assert lines[0] == f"{type(here.value).__name__} {here.value}"


def test_no_report_helper_beside_other_threads() -> None:
    """A fork copies only the calling thread, so with another thread running none is made."""
    import threading

    from dcbrl.cli import ReportHelper

    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert ReportHelper.start() is None
    finally:
        stop.set()
        other.join()


@pytest.mark.parametrize(("prepare", "frames"), [(2, ["2"]), (5, ["5", "2"]), (None, ["2"])])
def test_the_report_helper_draws_into_the_frame_it_was_told_to_make(
        tmp_path: Path, prepare: int | None, frames: list[str]) -> None:
    """Told the right number of groups, the helper makes Figure 2's frame once and draws into
    it (no second frame); told a wrong one, it makes another for the report's count."""
    out = _stored_run(tmp_path)  # two groups
    log = tmp_path / "frames.log"
    patch = ("import dcbrl.experiments.plots as P; made = P.figure2_frame\n"
             "def logged(n, **options):\n"
             f"    open({str(log)!r}, 'a').write(f'{{n}}\\n')\n"
             "    return made(n, **options)\n"
             "P.figure2_frame = logged\n")
    told = f"h.prepare({prepare}); " if prepare is not None else ""
    _run_python(patch + HELPER + told + f"h(Path({str(out)!r})); h.close()")
    assert log.read_text().split() == frames


def _running(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
@pytest.mark.parametrize("child", ["helper", "svg"])
def test_a_forked_child_ends_with_the_process_that_made_it(tmp_path: Path, child: str) -> None:
    """The report helper and a figure's SVG child do not outlive a parent that ends without
    stopping them (killed, or interrupted in the middle of a report)."""
    import subprocess
    import sys
    import time

    pid_file = tmp_path / "pid"
    if child == "helper":
        code = HELPER + f"import os; Path({str(pid_file)!r}).write_text(str(h.process.pid)); "
    else:
        code = ("import os, time; from pathlib import Path; from dcbrl.experiments import plots\n"
                "c = plots._start_child(time.sleep, 60); assert c is not None\n"
                f"Path({str(pid_file)!r}).write_text(str(c.pid))\n")
    # no pipes: a child that outlived its parent would hold them open, and the test would hang
    subprocess.run([sys.executable, "-c", code + "os._exit(0)"], check=True, timeout=120,
                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    pid = int(pid_file.read_text())
    deadline = time.monotonic() + 20
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _running(pid)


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


def test_other_unraisable_errors_are_still_passed_on(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only a swallowed KeyboardInterrupt is taken: another finalizer's error still reaches
    the previous unraisable hook."""
    seen: list[type[BaseException]] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda info: seen.append(type(info.exc_value)))

    class Failing:
        def __del__(self) -> None:
            raise ValueError("a finalizer's own error")

    with cli.catch_interrupts() as interrupts:
        Failing()
    assert seen == [ValueError] and not interrupts.seen


def test_an_ignored_ctrl_c_stays_ignored() -> None:
    """A process started with SIGINT ignored (a background job) keeps ignoring it."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with cli.catch_interrupts():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_export_and_compare_from_the_command_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`dcbrl export` and `dcbrl compare` write their files and print their paths; a folder
    without a store or a file of the user's in the way exits 2, nothing written."""
    out = _stored_run(tmp_path)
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
