"""`dcbrl.experiments.report_helper.ReportHelper`: the report of `run` and `reproduce` built in a
forked helper process, the same bytes as here; here if the helper fails or cannot start."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


def _run_python(code: str) -> list[str]:
    """stdout of `code` in a fresh interpreter (one thread: where `ReportHelper` can start)."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stdout.split("\n")


HELPER = ("import sys; from pathlib import Path; "
          "from dcbrl.experiments.report_helper import ReportHelper; "
          "h = ReportHelper.start(); assert h is not None; ")


@pytest.mark.parametrize(("helper_dies", "prepare"), [(False, None), (False, 2), (False, 5),
                                                    (True, 2)])
def test_the_report_helper_writes_what_this_process_would(
        tmp_path: Path, helper_dies: bool, prepare: int | None,
        stored_run: Callable[[Path], Path]) -> None:
    """`ReportHelper` builds the report in its own process (this one never imports matplotlib)
    with the same bytes as `build_report` here, told the number of groups ahead (`prepare`:
    Figure 2's frame made early) or not, or told a wrong one; if it dies, this process builds
    it."""
    import shutil

    from dcbrl.experiments.runner import build_report

    out = stored_run(tmp_path)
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

    from dcbrl.experiments.report_helper import ReportHelper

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
        tmp_path: Path, prepare: int | None, frames: list[str],
        stored_run: Callable[[Path], Path]) -> None:
    """Told the right number of groups, the helper makes Figure 2's frame once and draws into
    it (no second frame); told a wrong one, it makes another for the report's count."""
    out = stored_run(tmp_path)  # two groups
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
        code = ("import os, time; from pathlib import Path\n"
                "from dcbrl.experiments import background\n"
                "c = background.start_child(time.sleep, 60); assert c is not None\n"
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
