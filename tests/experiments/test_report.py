"""Tests of the report: a synthetic store (conftest.make_store) -> figures and report.md."""

from __future__ import annotations

import hashlib
import json
import re
import sqlite3
from collections.abc import Callable
from pathlib import Path

import pytest
from PIL import Image

from dcbrl.experiments.report import (
    ReportError,
    SummaryRow,
    build_report,
    load_results,
    summary_rows,
)
from dcbrl.experiments.store import episodes_sql
from dcbrl.learners.params import LABELS

StoreFactory = Callable[..., Path]
PAPER_TEXT = {"dcbrl": "90.30 %", "ma-ql": "79.93 %", "ma-lql": "50.83 %", "ma-hql": "40.80 %"}


def sql_rates(store: Path) -> dict[tuple[str, str], float]:
    """Mean over seeds of each run's success rate, per (algorithm, variant), computed in SQL."""
    con = episodes_sql(store)
    rows = con.execute(
        "SELECT algorithm, variant, AVG(rate) FROM ("
        "  SELECT r.algorithm, r.variant, AVG(e.success) AS rate FROM episodes e"
        "  JOIN runs r USING (run_id) WHERE r.status = 'done' GROUP BY r.run_id"
        ") GROUP BY algorithm, variant"
    ).fetchall()
    con.close()
    return {(a, v): float(rate) for a, v, rate in rows}


def sql_phase_rates(store: Path) -> dict[tuple[str, int], float]:
    con = episodes_sql(store)
    rows = con.execute(
        "SELECT algorithm, phase, AVG(rate) FROM ("
        "  SELECT algorithm, run_id, phase, AVG(success) AS rate FROM episodes"
        "  GROUP BY run_id, phase"
        ") GROUP BY algorithm, phase"
    ).fetchall()
    con.close()
    return {(a, int(p)): float(rate) for a, p, rate in rows}


@pytest.fixture(scope="module")
def paper_dir(store_factory: StoreFactory) -> Path:
    out = store_factory(scenario_name="paper", seeds=3, episodes=60)
    build_report(out, window=10)
    return out


def test_report_writes_the_figures_and_markdown(store_factory: StoreFactory) -> None:
    out = store_factory(seeds=3, episodes=60)
    paths = build_report(out, window=10)
    names = sorted(p.name for p in paths)
    assert names == ["figure2.png", "figure2.svg", "report.html", "report.md"]
    for p in paths:
        assert p.is_file() and p.stat().st_size > 0
    with Image.open(out / "figure2.png") as img:
        img.verify()
    with Image.open(out / "figure2.png") as img:
        assert img.format == "PNG"
        w, h = img.size
        assert w > 1000 and h > 400  # three panels side by side at ~150 dpi
    assert (out / "figure2.svg").read_text().lstrip().startswith(("<?xml", "<svg"))
    assert not (out / "sweep.png").exists()


def test_figure2_svg_keeps_its_text_as_text(paper_dir: Path) -> None:
    """In the SVG only the dense curves are pixels: every tick label, axis label and title is
    an SVG text element (the rasterised part once swallowed the axes' ticks and labels)."""
    svg = (paper_dir / "figure2.svg").read_text()
    texts = {m.group(1).strip() for m in re.finditer(r"<text[^>]*>([^<]*)</text>", svg)}
    assert {"episode", "success rate (%)", "team return (sum over agents)"} <= texts
    assert any(t.startswith("(a) Average team reward") for t in texts)
    assert {"0", "20", "40", "60", "80", "100"} <= texts  # (c)'s and (d)'s y tick labels
    assert svg.count("<image") == 4  # one image per curve panel: (a), (b), (d), (e)


def test_report_shows_the_success_rates_computed_from_the_store(paper_dir: Path) -> None:
    text = (paper_dir / "report.md").read_text()
    rates = sql_rates(paper_dir / "results.sqlite")
    assert len(rates) == 4
    for (algo, _), rate in rates.items():
        row = next(line for line in text.splitlines() if line.startswith(f"| {LABELS[algo]} |"))
        assert f"{100 * rate:.2f} %" in row
        assert "| 3 |" in row  # seeds
    for (algo, phase), rate in sql_phase_rates(paper_dir / "results.sqlite").items():
        per_phase = text.split("Success rate per phase")[1].split("Steps to success per phase")[0]
        row = next(line for line in per_phase.splitlines()
                   if line.startswith(f"| {LABELS[algo]} |"))
        assert row.split("|")[2 + phase].strip().startswith(f"{100 * rate:.2f} %")


def test_summary_table_matches_sql(paper_dir: Path) -> None:
    rows = summary_table(paper_dir)
    rates = sql_rates(paper_dir / "results.sqlite")
    assert [r.algorithm for r in rows] == list(LABELS)  # the paper's order
    for r in rows:
        assert r.metrics["success"].mean == pytest.approx(rates[(r.algorithm, "{}")])
        iv = r.metrics["success"]
        assert iv.low <= iv.mean <= iv.high
        assert r.seeds == 3
    con = episodes_sql(paper_dir / "results.sqlite")
    (steps,) = con.execute(
        "SELECT AVG(s) FROM (SELECT AVG(steps) AS s FROM episodes "
        "WHERE algorithm = 'dcbrl' AND success = 1 GROUP BY run_id)"
    ).fetchone()
    (final_cb,) = con.execute(
        "SELECT AVG(cb_size) FROM episodes e WHERE algorithm = 'dcbrl' AND episode = "
        "(SELECT MAX(episode) FROM episodes WHERE run_id = e.run_id)"
    ).fetchone()
    con.close()
    dcbrl = rows[0]
    assert dcbrl.metrics["steps_to_success"].mean == pytest.approx(steps)
    assert dcbrl.metrics["cb_final"].mean == pytest.approx(final_cb)


def test_paper_column_only_for_the_paper_scenario(
    paper_dir: Path, store_factory: StoreFactory
) -> None:
    text = (paper_dir / "report.md").read_text()
    assert "| paper's success rate |" in text
    for algo, rate in PAPER_TEXT.items():
        row = next(line for line in text.splitlines() if line.startswith(f"| {LABELS[algo]} |"))
        assert f"{rate} (paper)" in row
    other = store_factory(scenario_name="craters", seeds=2, episodes=30)
    build_report(other, window=5)
    text = (other / "report.md").read_text()
    assert "| paper's success rate |" not in text
    assert "(paper)" not in text
    assert all(rate not in text for rate in PAPER_TEXT.values())
    assert all(r.paper_success is None for r in summary_table(other))


def test_report_states_floor_params_provenance_and_method(paper_dir: Path) -> None:
    text = (paper_dir / "report.md").read_text()
    con = sqlite3.connect(paper_dir / "results.sqlite")
    meta = dict(con.execute("SELECT key, value FROM meta").fetchall())
    params = json.loads(con.execute(
        "SELECT params FROM runs WHERE algorithm = 'dcbrl' LIMIT 1").fetchone()[0])
    version, revision = con.execute("SELECT package_version, git_revision FROM runs").fetchone()
    con.close()
    for k, phase in enumerate(json.loads(meta["shortest_paths"])):
        assert f"| phase {k + 1} | {' | '.join(map(str, phase))} | {sum(phase)} |" in text
    for name, value in params.items():
        assert f"| `{name}` | `{json.dumps(value)}` |" in text
    assert f"`{version}`" in text and f"`{revision}`" in text
    assert '"delay": 0' in text  # the channel config
    assert "moving average of 10 episodes" in text
    assert "bootstrap" in text and "resampled with replacement" in text
    assert "![figure2](figure2.png)" in text


def test_sweep_groups_rows_and_draws_sweep_figure(store_factory: StoreFactory) -> None:
    out = store_factory(
        seeds=2, episodes=30,
        variants={"dcbrl": [{"p_cb": 0.5}, {"p_cb": 0.9}],
                  "ma-ql": [{"channel.delay": 0}, {"channel.delay": 2}]},
        algorithms=("dcbrl", "ma-ql", "ma-hql"),
    )
    paths = build_report(out, window=5)
    assert {"sweep.png", "sweep.svg"} <= {p.name for p in paths}
    with Image.open(out / "sweep.png") as img:
        img.verify()
    rows = summary_table(out)
    labels = [r.label for r in rows]
    assert labels == ["DCBRL p_cb=0.5", "DCBRL p_cb=0.9", "MA-QL channel.delay=0",
                      "MA-QL channel.delay=2", "MA-HQL"]
    rates = sql_rates(out / "results.sqlite")
    text = (out / "report.md").read_text()
    for r in rows:
        key = (r.algorithm, json.dumps(r.variant, sort_keys=True))
        assert r.metrics["success"].mean == pytest.approx(rates[key])
        assert r.seeds == 2
        line = next(x for x in text.splitlines() if x.startswith(f"| {r.label} |"))
        assert f"{100 * rates[key]:.2f} %" in line
    assert "`0.5`, `0.9` (swept)" in text


def test_report_opens_the_store_read_only(paper_dir: Path) -> None:
    store = paper_dir / "results.sqlite"
    before = hashlib.sha256(store.read_bytes()).hexdigest()
    summary_table(paper_dir)
    assert hashlib.sha256(store.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in paper_dir.iterdir()) == [
        "figure2.png", "figure2.svg", "report.html", "report.md", "results.sqlite"]


# ---- bad stores ------------------------------------------------------------------------------


def test_missing_store(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match="no results store"):
        build_report(tmp_path)


def test_not_sqlite(tmp_path: Path) -> None:
    (tmp_path / "results.sqlite").write_text("this is not a database, just text " * 50)
    with pytest.raises(ReportError, match="not an SQLite database"):
        build_report(tmp_path)


def test_empty_database_has_no_schema(tmp_path: Path) -> None:
    sqlite3.connect(tmp_path / "results.sqlite").close()
    with pytest.raises(ReportError, match="no table 'meta'"):
        build_report(tmp_path)


def test_foreign_schema(tmp_path: Path) -> None:
    con = sqlite3.connect(tmp_path / "results.sqlite")
    con.executescript("CREATE TABLE meta (key TEXT, value TEXT); CREATE TABLE runs (id TEXT);"
                      "CREATE TABLE episodes (id TEXT);")
    con.close()
    with pytest.raises(ReportError, match="table runs has columns id"):
        build_report(tmp_path)


def test_other_schema_version(store_factory: StoreFactory) -> None:
    out = store_factory(seeds=1, episodes=6, algorithms=("ma-ql",))
    con = sqlite3.connect(out / "results.sqlite")
    con.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    con.commit()
    con.close()
    with pytest.raises(ReportError, match="schema_version"):
        build_report(out)


def test_no_finished_runs(store_factory: StoreFactory) -> None:
    out = store_factory(seeds=0, episodes=6)
    with pytest.raises(ReportError, match="no finished runs"):
        build_report(out)
    assert not (out / "report.md").exists()


def test_report_error_is_a_value_error() -> None:
    assert issubclass(ReportError, ValueError)


def test_a_seed_without_success_is_left_out_of_steps_and_said_so(
    store_factory: StoreFactory,
) -> None:
    out = store_factory(seeds=3, episodes=30, algorithms=("ma-hql",), schema=2)
    con = sqlite3.connect(out / "results.sqlite")
    con.execute("UPDATE episodes SET success = 0 WHERE seed = 0")
    con.commit()
    (steps,) = con.execute(
        "SELECT AVG(s) FROM (SELECT AVG(steps) AS s FROM episodes WHERE success = 1 "
        "GROUP BY run_id)").fetchone()
    con.close()
    build_report(out, window=5)
    (row,) = summary_table(out)
    assert row.metrics["steps_to_success"].n == 2 and row.seeds == 3
    assert row.metrics["steps_to_success"].mean == pytest.approx(steps)
    line = next(x for x in (out / "report.md").read_text().splitlines()
                if x.startswith("| MA-HQL |"))
    assert f"{steps:.1f} [" in line and "(2 seeds)" in line


def summary_table(folder: Path) -> list[SummaryRow]:
    return summary_rows(load_results(folder / "results.sqlite"))


@pytest.mark.parametrize(("schema", "sql", "message"), [
    (3, "UPDATE runs SET seed = 'abc'", "runs.seed holds 'abc', not integer"),
    (2, "UPDATE episodes SET success = 'yes' WHERE episode = 3", "episodes.success holds 'yes'"),
    (2, "UPDATE episodes SET phase = 1000000000 WHERE episode = 5", "episodes.phase ranges over"),
    (2, "UPDATE episodes SET success = 7 WHERE episode = 5", "episodes.success ranges over"),
    (2, "UPDATE episodes SET steps = -1 WHERE episode = 5", "episodes.steps ranges over"),
    (3, "UPDATE episode_arrays SET success = 'yes'", "episode_arrays.success holds 'yes'"),
    (3, "UPDATE episode_arrays SET phase = x'0000'", "episode_arrays.phase holds 2 bytes"),
    (3, "UPDATE episode_arrays SET episodes = -1", "episode_arrays.episodes holds -1"),
    (3, "UPDATE episode_arrays SET success = CAST(zeroblob(11) || x'07' AS BLOB)",
     "episodes.success ranges over"),
    (3, "UPDATE episode_arrays SET steps = CAST(zeroblob(88) || x'ffffffffffffffff' AS BLOB)",
     "episodes.steps ranges over"),
])
def test_corrupt_values_are_refused_with_their_column(
    schema: int, sql: str, message: str, store_factory: StoreFactory
) -> None:
    """A hand-edited or corrupt store: a clear ReportError naming the column, no crash or hang."""
    out = store_factory(seeds=2, episodes=12, schema=schema)
    with sqlite3.connect(out / "results.sqlite") as con:
        con.execute(sql)
    with pytest.raises(ReportError, match=message):
        build_report(out)
    assert not (out / "report.md").exists()


@pytest.mark.parametrize("blocked", ["figure2.png", "figure2.svg", "report.md", "report.html"])
def test_a_report_file_that_cannot_be_written_is_a_report_error(
        store_factory: StoreFactory, blocked: str) -> None:
    """Whichever file cannot be written (the PNG's encoding runs on a thread, the SVG in a
    child), `build_report` raises ReportError naming it, and the store is left as it was."""
    out = store_factory(seeds=2, episodes=30)
    store = out / "results.sqlite"
    before = store.read_bytes()
    (out / blocked).mkdir()
    with pytest.raises(ReportError, match=f"{blocked}: cannot write the report"):
        build_report(out, window=10)
    assert store.read_bytes() == before
