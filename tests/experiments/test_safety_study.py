"""`dcbrl study safety` with tiny settings.

The kernel's side (the learning rules and `train(evaluation=...)`) is replaced by the fake
`train` of test_evaluation_output, and learner parameters this tree's learners do not know yet
are dropped before validation, so these tests check the study's own work: which experiments it
runs with which parameters, and that study.md, the figure and study.json follow from the stores.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from test_evaluation_output import fake_train

from dcbrl.cli import main
from dcbrl.experiments import config as config_module
from dcbrl.experiments import jobs
from dcbrl.experiments.config import ConfigError
from dcbrl.experiments.store import episodes_sql
from dcbrl.experiments.studies import common, safety
from dcbrl.learners import make_params

REAL = make_params


def _known(algorithm: str, values: dict[str, Any]) -> Any:
    fields = type(REAL(algorithm, {})).model_fields
    return REAL(algorithm, {k: v for k, v in values.items() if k in fields})


@pytest.fixture
def fake_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jobs, "train", fake_train)
    monkeypatch.setattr(jobs, "make_params", _known)
    monkeypatch.setattr(config_module, "make_params", _known)
    monkeypatch.setattr(common, "make_params", _known)  # the studies' parameter check


def test_each_variant_is_the_paper_s_rules_plus_its_extension() -> None:
    assert safety.variant_params("paper", "ma-ql") == {"share_scope": "all"}
    assert safety.variant_params("paper", "dcbrl") == safety.PAPER_RULES
    assert safety.variant_params("own", "ma-ql") is None  # the same as "paper" for a baseline
    assert safety.variant_params("own", "dcbrl") == safety.PAPER_RULES | {"outcome": "own"}
    assert safety.variant_params("scoped", "ma-hql") == {}
    learned = safety.variant_params("all-learned", "ma-lql")
    assert learned is not None and learned["safety"] == "learned" and "outcome" not in learned
    assert pytest.approx(safety.EPSILON_DECAY) == 0.5 ** (1 / 300)
    assert pytest.approx(0.5) == safety.EPSILON_DECAY ** 300


def test_a_tiny_study_writes_its_outputs_from_the_stores(tmp_path: Path,
                                                        fake_kernel: None) -> None:
    out = tmp_path / "s"
    argv = ["study", "safety", "--maps", "lander-32,team-size", "--sizes", "2",
            "--variants", "paper,learned,own", "--algorithms", "dcbrl,ma-ql", "--seeds", "2",
            "--episodes", "20", "--eval-every", "10", "--eval-episodes", "2", "--out", str(out),
            "--workers", "1", "--no-progress"]
    assert main(argv) == 0
    for name in ("study.md", "study.json", "safety.png", "safety.svg"):
        assert (out / name).is_file()
    assert (out / "team-size-n2" / "scenario.toml").is_file()
    doc = json.loads((out / "study.json").read_text())
    assert doc["study"] == "safety"
    rows = doc["rows"]
    # per map: paper x 2, learned x 2, own for DCBRL only
    assert len(rows) == 10
    assert {(r["scenario"], r["agents"]) for r in rows} == {("lander-32", 8),
                                                            ("team-size-n2", 2)}
    keys = {"variant", "algorithm", "scenario", "agents", "success", "success_last",
            "greedy_success", "success_ci", "hits_per_episode", "messages_per_agent_episode",
            "seconds_per_agent_step", "seeds", "name"}
    for r in rows:
        assert set(r) == keys and r["seeds"] == 2
        assert r["variant"] == safety.variant_params(r["name"], r["algorithm"])
        folder = out / r["scenario"] / r["name"]
        with episodes_sql(folder / "results.sqlite") as con:
            run_ids = [x[0] for x in con.execute(
                "SELECT run_id FROM runs WHERE algorithm = ?", (r["algorithm"],))]
            last = [con.execute("SELECT AVG(success) FROM episodes WHERE run_id = ? AND "
                                "episode >= 15", (i,)).fetchone()[0] for i in run_ids]
            greedy = [con.execute("SELECT AVG(success) FROM evaluations WHERE run_id = ?",
                                  (i,)).fetchone()[0] for i in run_ids]
            params = [json.loads(x[0]) for x in con.execute(
                "SELECT params FROM runs WHERE algorithm = ?", (r["algorithm"],))]
        assert len(run_ids) == 2
        assert math.isclose(r["success_last"], sum(last) / 2)
        assert math.isclose(r["greedy_success"], sum(greedy) / 2)
        for p in params:  # what the runs stored is what the variant asked for (where known)
            assert all(p[k] == v for k, v in r["variant"].items() if k in p)
    text = (out / "study.md").read_text()
    assert "## lander-32 (8 agents)" in text and "## team-size-n2 (2 agents)" in text
    # resuming stores nothing new and rewrites the same study.json
    assert main(argv) == 0
    assert json.loads((out / "study.json").read_text())["rows"] == rows


@pytest.mark.parametrize("argv", [
    ["--maps", "moon"], ["--variants", "paper,wild"], ["--algorithms", "dqn"],
    ["--sizes", "0"], ["--maps", "lander-32,lander-32"], ["--eval-every", "0"],
    ["--eval-episodes", "-1"], ["--seeds", "0"],
])
def test_bad_options_exit_2_before_anything_is_written(
        tmp_path: Path, argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "never"
    try:
        code = main(["study", "safety", *argv, "--out", str(out)])
    except SystemExit as exit_:  # argparse's own refusals (a value of the wrong form)
        code = exit_.code  # type: ignore[assignment]
    assert code == 2
    assert not out.exists()
    assert "error" in capsys.readouterr().err


def test_the_settings_refuse_unknown_and_repeated_values() -> None:
    with pytest.raises(ConfigError, match="unknown 'moon'"):
        safety.SafetyStudy.parse({"maps": ("moon",)})
    with pytest.raises(ConfigError, match="repeated"):
        safety.SafetyStudy.parse({"variants": ("paper", "paper")})
    with pytest.raises(ConfigError, match="team size 65"):
        safety.SafetyStudy.parse({"sizes": (65,)})
    safety.SafetyStudy(maps=("lander-32",), sizes=(65,))  # sizes only count with team-size maps
