"""[[faults]] in experiment files (SPEC 6.4), the report's line, and `dcbrl study faults`."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from dcbrl.cli import main
from dcbrl.experiments.config import ConfigError, load_config, plan
from dcbrl.experiments.faults import describe_faults, fault_lines
from dcbrl.experiments.runner import make_jobs
from dcbrl.experiments.studies.faults import FaultsStudy, run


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


def test_a_small_study_writes_its_rows(tmp_path: Path) -> None:
    study = FaultsStudy(seeds=2, episodes=60, fractions=(0.0, 0.25), kinds=("inverted",),
                        algorithms=("dcbrl", "ma-ql"), out=tmp_path / "s")
    out = run(study)
    data = json.loads((tmp_path / "s" / "study.json").read_text())
    assert data["study"] == "faults"
    rows = data["rows"]
    # per algorithm: no sharing, then (defence x fractions): dcbrl 4 x 2, ma-ql 3 x 2
    assert len(rows) == (1 + 8) + (1 + 6)
    for r in rows:
        assert {"faulty_fraction", "kind", "defence", "success", "greedy_success", "success_ci",
                "seeds"} <= set(r)
        assert r["success_ci"][0] <= r["success"] <= r["success_ci"][1]
    liars = [r for r in rows if r["algorithm"] == "dcbrl" and r["faulty_fraction"] == 0.25]
    assert {r["defence"] for r in liars} == {"none", "beta", "beta-bound", "beta-agree"}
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


def test_the_study_refuses_a_foreign_study_json(tmp_path: Path, capsys) -> None:
    (tmp_path / "study.json").write_text('{"study": "channel"}')
    assert main(["study", "faults", "--out", str(tmp_path), "--seeds", "1"]) == 2
    assert "not a faults study" in capsys.readouterr().err
    assert main(["study", "faults", "--out", str(tmp_path / "x"), "--kinds", "lying"]) == 2
    assert main(["study", "faults", "--out", str(tmp_path / "x"), "--defences", "beta"]) == 2
    assert "must include none" in capsys.readouterr().err
    assert main(["study", "faults", "--out", str(tmp_path / "x"), "--defences", "none,trust"]) == 2
    assert "unknown defence 'trust'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
