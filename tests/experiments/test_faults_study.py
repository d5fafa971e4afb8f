"""[[faults]] in experiment files (SPEC 6.4), the report's line, and `dcbrl study faults`."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from dcbrl.cli import main
from dcbrl.experiments.config import ConfigError, load_config, plan
from dcbrl.experiments.faults import describe_faults, fault_lines, sender_table
from dcbrl.experiments.loop import train
from dcbrl.experiments.runner import Execution, make_jobs
from dcbrl.experiments.store import FILENAME
from dcbrl.experiments.studies.faults import (
    FaultsStudy,
    experiments,
    paper_8,
    read_senders,
    run,
    trust_metrics,
)
from dcbrl.learners import make_params


def _config(tmp_path: Path, faults: str):
    path = tmp_path / "exp.toml"
    path.write_text("seeds = 2\nepisodes = 20\n[algorithms.dcbrl]\n" + faults)
    return load_config(path)


def test_faults_enter_the_identity_and_reach_the_jobs(tmp_path: Path) -> None:
    honest = plan(_config(tmp_path, ""))
    lying = plan(_config(tmp_path, '[[faults]]\nagents = [1]\nkind = "inverted"\nstart = 5\n'))
    assert "faults" not in json.loads(honest.config_json)
    assert json.loads(lying.config_json)["faults"] == [[[1], "inverted", 5]]
    assert honest.config_hash != lying.config_hash
    assert {r.run_id for r in honest.runs}.isdisjoint(r.run_id for r in lying.runs)
    job = make_jobs(lying, lying.runs, 5)[0]
    assert job.faults == (((1,), "inverted", 5),)
    assert make_jobs(honest, honest.runs, 5)[0].faults == ()
    assert fault_lines(lying.config_json)[-1] == "- agents [1] inverted from episode 5"
    assert fault_lines(honest.config_json) == []


@pytest.mark.parametrize(("table", "message"), [
    ('agents = [2]\nkind = "inverted"', "agent 2 is not in the scenario (agents 0..1)"),
    ('agents = [0]\nkind = "lying"', "kind"),
    ('agents = [0]\nkind = "silent"\nstart = -1', "start"),
    ('agents = []\nkind = "silent"', "agents"),
    ('agents = [0]', "kind"),
    ('agents = [0]\nkind = "silent"\n[[faults]]\nagents = [0]\nkind = "inflated"',
     "agent 0 is named by two fault tables"),
])
def test_bad_fault_tables_are_refused_by_name(tmp_path: Path, table: str, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        plan(_config(tmp_path, "[[faults]]\n" + table + "\n"))


def test_describe_faults() -> None:
    assert describe_faults([]) == "none"
    assert describe_faults([((0, 3), "silent", 0), ((1,), "inflated", 200)]) == (
        "agents [0, 3] silent; agents [1] inflated from episode 200")
    assert describe_faults([((0,), "inverted", 0, "honest")]) == (
        "agents [0] inverted naming an honest teammate as finder")


def test_a_tables_finder_enters_the_identity_only_when_it_frames(tmp_path: Path) -> None:
    """``finder = "self"`` is the default: the table's identity and jobs as without it;
    ``"honest"`` (framing) travels as the fault's fourth element and is in the report's line."""
    table = '[[faults]]\nagents = [1]\nkind = "inverted"\n'
    plain = plan(_config(tmp_path, table))
    named = plan(_config(tmp_path, table + 'finder = "self"\n'))
    framing = plan(_config(tmp_path, table + 'finder = "honest"\n'))
    assert named.config_hash == plain.config_hash
    assert [r.run_id for r in named.runs] == [r.run_id for r in plain.runs]
    assert framing.config_hash != plain.config_hash
    assert make_jobs(framing, framing.runs, 5)[0].faults == (((1,), "inverted", 0, "honest"),)
    assert fault_lines(framing.config_json)[-1] == (
        "- agents [1] inverted naming an honest teammate as finder")
    with pytest.raises(ConfigError, match="finder"):
        plan(_config(tmp_path, table + 'finder = "other"\n'))


def test_a_framing_study_names_the_finder_in_every_liars_table(tmp_path: Path) -> None:
    study = FaultsStudy(seeds=1, episodes=5, fractions=(0.0, 0.125), kinds=("inverted",),
                        defences=("none", "beta-finder-signed"), liar_finder="honest",
                        out=tmp_path / "s")
    for e in experiments(study):
        assert [f.finder for f in e.config.faults] == (["honest"] if e.liars else [])
    assert {f.finder for e in experiments(FaultsStudy(out=tmp_path / "t")) for f in
            e.config.faults} == {"self"}
    assert FaultsStudy().defences == ("none", "beta", "beta-bound", "beta-agree",
                                      "beta-median", "beta-filter")


def test_a_small_study_writes_its_rows(tmp_path: Path) -> None:
    study = FaultsStudy.quick(tmp_path / "s")
    out = run(study)
    assert sum(o.summary.stored for o in out.experiments) == 2 * (1 + 12) + 2 * (1 + 10)
    data = json.loads((tmp_path / "s" / "study.json").read_text())
    assert data["study"] == "faults"
    rows = data["rows"]
    # per algorithm: no sharing, then (defence x fractions): dcbrl 6 x 2, ma-ql 5 x 2
    assert len(rows) == (1 + 12) + (1 + 10)
    for r in rows:
        assert {"faulty_fraction", "kind", "defence", "success", "greedy_success", "success_ci",
                "seeds"} <= set(r)
        assert r["success_ci"][0] <= r["success"] <= r["success_ci"][1]
    liars = [r for r in rows if r["algorithm"] == "dcbrl" and r["faulty_fraction"] == 0.25]
    assert {r["defence"] for r in liars} == {"none", "beta", "beta-bound", "beta-agree",
                                             "beta-median", "beta-filter"}
    assert all(r["faulty_agents"] == [0, 1] and 0 <= r["faulty_case_share"] <= 1 for r in liars)
    for r in liars:  # SPEC 6.4's metrics: shares in [0, 1], the by-all share within the pairs'
        for key in ("liar_pairs_distrusted", "liar_pairs_distrusted_within_100",
                    "liars_distrusted_by_all", "honest_pairs_distrusted",
                    "honest_senders_distrusted"):
            assert 0 <= r[key] <= 1
        assert r["liars_distrusted_by_all"] <= r["liar_pairs_distrusted"]
        assert r["outcome"] == "team"
    assert all(p.exists() for p in out.written)
    assert (tmp_path / "s" / "faults.png").exists()
    # every cell is an ordinary experiment with its store and report
    assert (tmp_path / "s" / "beta" / "2of8-inverted" / FILENAME).is_file()
    assert (tmp_path / "s" / "beta" / "2of8-inverted" / "report.md").is_file()
    # run again: nothing is trained, the same rows come out of the stores
    again = run(study)
    assert sum(o.summary.stored for o in again.experiments) == 0
    assert sum(o.summary.skipped for o in again.experiments) == study.seeds * len(rows)
    assert json.loads((tmp_path / "s" / "study.json").read_text())["rows"] == rows


def test_stored_reputation_gives_the_metrics_of_the_trained_team(tmp_path: Path) -> None:
    """The store's senders table holds what the final team state says: the study's metrics from
    the store equal those computed from `train`'s own team (same config and seeds)."""
    study = FaultsStudy(seeds=2, episodes=40, fractions=(0.0, 0.25), kinds=("inverted",),
                        algorithms=("dcbrl",), defences=("none", "beta-agree"),
                        out=tmp_path / "s")
    run(study, Execution(chunk=1, show_progress=False))  # one seed per job: batch-independent
    cell = next(e for e in experiments(study) if e.defence == "beta-agree" and e.liars)
    params = make_params("dcbrl", cell.config.algorithms["dcbrl"])
    result = train(paper_8(40), "dcbrl", params, [0, 1], 40,
                   faults=[((0, 1), "inverted", 0)])
    team = result.learner.team
    from dcbrl.experiments.report import load_results

    res = load_results(cell.folder / FILENAME)
    by_seed = {r.seed: r.run_id for r in res.runs}
    stored = read_senders(cell.folder / FILENAME, list(by_seed.values()))
    at = np.stack([stored[by_seed[s]]["distrusted_at"] for s in (0, 1)])
    cases = np.stack([stored[by_seed[s]]["cases"] for s in (0, 1)])
    assert np.array_equal(at, team.trust.distrusted_at)
    # the cases per receiver add up to its CB size; from the liars as their origin says
    assert np.array_equal(cases.sum(axis=2), team.cases.cb.present.sum(axis=2))
    origin, present = team.trust.origin, team.cases.cb.present
    assert cases[:, :, :2].sum() == int((np.isin(origin, [0, 1]) & present).sum())
    row = next(r for r in json.loads((tmp_path / "s" / "study.json").read_text())["rows"]
               if r["defence"] == "beta-agree" and r["faulty_fraction"] == 0.25)
    expect = trust_metrics(team.trust.distrusted_at, cases, [0, 1])
    assert {k: row[k] for k in expect} == expect


def test_sender_table_hand_checked() -> None:
    """2 agents, 3 CB slots: agent 0 holds its own case and one from 1, agent 1 one from 0."""
    result = train(paper_8(1).model_copy(update={"agents": paper_8(1).agents[:2]}), "dcbrl",
                   make_params("dcbrl", {}), [0], 1)
    team = result.learner.team
    team.trust.up[0] = [[0, 2], [3, 0]]
    team.trust.down[0] = [[0, 1], [0, 0]]
    team.trust.distrusted_at[0] = [[-1, 7], [-1, -1]]
    present, origin = team.cases.cb.present[0], team.trust.origin[0]
    present[...] = False
    origin[...] = -1
    present[0, :2] = True
    origin[0, 1] = 1
    present[1, 4] = True
    origin[1, 4] = 0
    t = sender_table(team, 0)
    assert t["receiver"].tolist() == [0, 0, 1, 1] and t["sender"].tolist() == [0, 1, 0, 1]
    assert t["trust_up"].tolist() == [0, 2, 3, 0] and t["trust_down"].tolist() == [0, 1, 0, 0]
    assert t["distrusted_at"].tolist() == [-1, 7, -1, -1]
    assert t["cases"].tolist() == [1, 1, 1, 0]  # diagonal: own cases


def test_the_study_refuses_a_foreign_study_json(tmp_path: Path, capsys) -> None:
    (tmp_path / "study.json").write_text('{"study": "channel"}')
    assert main(["study", "faults", "--out", str(tmp_path), "--seeds", "1"]) == 2
    assert "not a faults study" in capsys.readouterr().err
    assert main(["study", "faults", "--out", str(tmp_path / "x"), "--kinds", "lying"]) == 2
    assert main(["study", "faults", "--out", str(tmp_path / "x"), "--defences", "beta"]) == 2
    assert "must include none" in capsys.readouterr().err
    assert main(["study", "faults", "--out", str(tmp_path / "x"), "--fractions", "0.25"]) == 2
    assert "fractions must include 0" in capsys.readouterr().err
    assert main(["study", "faults", "--out", str(tmp_path / "x"), "--defences", "none,trust"]) == 2
    assert "unknown defence 'trust'" in capsys.readouterr().err
    assert main(["study", "faults", "--out", str(tmp_path / "x"), "--algorithms", "dqn"]) == 2
    assert "unknown algorithm 'dqn'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_the_study_runs_on_a_preset_with_safe_actions_and_sleepers(tmp_path: Path) -> None:
    """--map mars-crater: the preset itself (no paper-8 file), every learner with safety
    "sensed"; a sleeper is inverted from episode SLEEPER_START (its faults table says so)."""
    from dcbrl.experiments.studies.faults import SLEEPER_START

    study = FaultsStudy(map="mars-crater", seeds=1, episodes=20, fractions=(0.0, 3 / 8),
                        kinds=("sleeper", "inflated"), algorithms=("dcbrl", "ma-ql"),
                        defences=("none",), out=tmp_path)
    cells = {e.folder.name: e for e in experiments(study)}
    assert set(cells) == {"no-sharing", "honest", "3of8-sleeper", "3of8-inflated"}
    sleeper = cells["3of8-sleeper"].config
    assert sleeper.scenario == "mars-crater"
    assert [(f.agents, f.kind, f.start) for f in sleeper.faults] == [
        ([0, 1, 2], "inverted", SLEEPER_START)]
    assert [f.start for f in cells["3of8-inflated"].config.faults] == [0]
    assert all(v["safety"] == "sensed" for v in sleeper.algorithms.values())
    assert sleeper.algorithms["dcbrl"]["outcome"] == "own"  # the extensions where sharing pays
    assert sleeper.algorithms["dcbrl"]["merge_shared"] == "always"
    paper = FaultsStudy(map="paper-8")  # the paper's rules on the study's own map
    assert (paper.learner_safety, paper.dcbrl_outcome, paper.dcbrl_merge) == (
        "none", "team", "on-success")
    with pytest.raises(ConfigError, match="unknown map 'moon'"):
        FaultsStudy.parse({"map": "moon"})
    with pytest.raises(ConfigError, match="unknown fault kind 'nap'"):
        FaultsStudy.parse({"kinds": ("nap",)})


def test_a_sleepers_catches_count_from_its_turn() -> None:
    """Distrust before the sleeper lies is no catch; after, episodes count from its turn."""
    at = np.full((1, 3, 3), -1, np.int64)
    at[0, 1, 0] = 350  # receiver 1 caught liar 0 fifty episodes after it turned at 300
    at[0, 2, 0] = 120  # receiver 2 distrusted it while it was still honest
    m = trust_metrics(at, None, [0], start=300)
    assert m["liar_pairs_distrusted"] == 0.5 and m["liar_pairs_distrusted_within_100"] == 0.5
    assert m["episodes_to_distrust_median"] == 50.0
    assert trust_metrics(at, None, [0])["liar_pairs_distrusted"] == 1.0  # a liar from 0


def test_first_seed_runs_the_same_cells_on_other_seeds(tmp_path: Path) -> None:
    """--first-seed 100: every cell's config lists seeds 100.. (another set of the same cells);
    the default keeps the count, so the experiments' identities are those of before."""
    from dcbrl.experiments.studies.faults import experiments

    base = dict(seeds=2, episodes=40, fractions=(0.0, 0.25), kinds=("inverted",),
                algorithms=("dcbrl",), defences=("none",), out=tmp_path / "s")
    later = experiments(FaultsStudy.parse({**base, "first_seed": 100}))
    assert {tuple(e.config.seeds) for e in later} == {(100, 101)}
    assert {e.config.seeds for e in experiments(FaultsStudy.parse(base))} == {2}
    with pytest.raises(ConfigError, match="first_seed"):
        FaultsStudy.parse({**base, "first_seed": -1})
