"""Transfer (issue 14): `train(..., init=...)` starts every world from a trained team, and
``dcbrl study transfer`` compares carried teams with learning from scratch on unseen maps."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from dcbrl.cli import main
from dcbrl.envs.scenario import load_scenario, parse_scenario
from dcbrl.experiments.config import ConfigError
from dcbrl.experiments.loop import train
from dcbrl.experiments.studies.transfer import TransferStudy, family_map, greedy_play, run
from dcbrl.learners import ALGORITHMS, make_learner, make_params
from dcbrl.learners.io import carry_state
from dcbrl.streams import world_generators


def fresh(algorithm: str, n_worlds: int, n_obs: int = 25) -> object:
    return make_learner(algorithm, make_params(algorithm), 2, n_obs, 4,
                        world_generators(list(range(n_worlds)), "learner"))


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_carry_state_copies_world_by_world_or_broadcasts_one(algorithm: str) -> None:
    paper = load_scenario("paper")
    trained = train(paper, algorithm, make_params(algorithm), [0, 1], episodes=50).learner
    same = fresh(algorithm, 2)
    carry_state(trained, same)  # type: ignore[arg-type]
    for name, a in trained.state().items():
        np.testing.assert_array_equal(same.state()[name], a)  # type: ignore[attr-defined]
    one = train(paper, algorithm, make_params(algorithm), [5], episodes=50).learner
    three = fresh(algorithm, 3)
    carry_state(one, three)  # type: ignore[arg-type]
    for name, a in one.state().items():
        for b in range(3):
            np.testing.assert_array_equal(three.state()[name][b], a[0])  # type: ignore[attr-defined]


def test_carry_state_refuses_other_shapes_and_algorithms() -> None:
    trained = fresh("ma-ql", 2)
    with pytest.raises(ValueError, match="cannot start worlds"):
        carry_state(trained, fresh("ma-ql", 2, n_obs=30))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="cannot start worlds"):
        carry_state(trained, fresh("ma-ql", 3))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="another algorithm"):
        carry_state(trained, fresh("dcbrl", 2))  # type: ignore[arg-type]


def test_a_carried_team_starts_ahead_and_is_deterministic() -> None:
    """On the paper preset a trained DCBRL team succeeds more in its first 50 episodes than an
    empty one, and the same init and seeds give the same records."""
    paper = load_scenario("paper")
    params = make_params("dcbrl")
    trained = train(paper, "dcbrl", params, [0, 1, 2], episodes=500).learner
    carried = train(paper, "dcbrl", params, [7, 8, 9], episodes=50, init=trained)
    scratch = train(paper, "dcbrl", params, [7, 8, 9], episodes=50)
    assert carried.records.success.mean() > scratch.records.success.mean()
    assert (carried.records.cb_size[:, 0] > 0).all()  # the carried cases are counted
    again = train(paper, "dcbrl", params, [7, 8, 9], episodes=50, init=trained)
    np.testing.assert_array_equal(carried.records.team_return, again.records.team_return)
    before = {k: v.copy() for k, v in trained.state().items()}
    greedy = greedy_play(paper, trained, [0, 1, 2])
    assert greedy.shape == (3,) and greedy.dtype == bool
    np.testing.assert_array_equal(greedy, greedy_play(paper, trained, [0, 1, 2]))  # its seeds
    barely = train(paper, "dcbrl", params, [0, 1, 2], episodes=1).learner
    assert greedy.sum() >= greedy_play(paper, barely, [0, 1, 2]).sum()
    for name, arr in before.items():  # the learner is not changed
        np.testing.assert_array_equal(trained.state()[name], arr)


def test_family_maps_differ_by_generator_seed_only() -> None:
    a = family_map((11, 12), 10, 4, "features")
    b = family_map((101,), 10, 4, "features")
    assert len(a.phases) == 2 and a.total_episodes == 20 and a.n_agents == 4
    assert a.agents == b.agents
    assert not np.array_equal(a.obstacle_masks[0], b.obstacle_masks[0])
    assert a.n_observations == b.n_observations  # features: the same tables on every map


def test_study_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="also training maps"):
        TransferStudy.parse({"train_maps": (1, 2), "test_maps": (2,)})
    with pytest.raises(ConfigError, match="repeated"):
        TransferStudy.parse({"train_maps": (1, 1)})
    with pytest.raises(ConfigError, match="episodes"):
        TransferStudy.parse({"episodes": 0})
    with pytest.raises(ConfigError, match="algorithms: unknown 'ppo'"):
        TransferStudy.parse({"algorithms": ("ppo",)})
    with pytest.raises(ConfigError, match="agents"):
        TransferStudy.parse({"agents": 65})
    with pytest.raises(ValidationError, match="agents"):  # the model itself, as pydantic's
        TransferStudy(agents=65)


def test_tiny_study_writes_its_rows(tmp_path: Path) -> None:
    study = TransferStudy(train_maps=(11,), test_maps=(101, 102), train_episodes=20, episodes=10,
                          seeds=2, agents=2, algorithms=("dcbrl", "ma-ql"), out=tmp_path)
    outcome = run(study)
    assert {p.name for p in outcome.written} == {"study.json", "study.md", "transfer.png",
                                                  "transfer.svg"}
    data = json.loads((tmp_path / "study.json").read_text())
    assert data["study"] == "transfer"
    rows = data["rows"]
    assert len(rows) == 2 * 2 * 2
    keys = {(r["algorithm"], r["observation"], r["init"]) for r in rows}
    assert keys == {(a, o, i) for a in ("dcbrl", "ma-ql") for o in ("cell", "features")
                    for i in ("carried", "scratch")}
    for r in rows:
        assert {"variant", "success", "greedy_success", "success_ci", "seeds",
                "greedy_success_start", "cb_size"} <= set(r)
        assert 0 <= r["success_ci"][0] <= r["success"] <= r["success_ci"][1] <= 1
        assert r["seeds"] == 2
        assert (r["cb_size"] is None) == (r["algorithm"] != "dcbrl")
        if r["init"] == "scratch":  # empty tables: the greedy policy is "up" everywhere
            assert r["greedy_success_start"] == 0.0
    # a row's success is the mean over seeds and maps of a direct run of `train`
    sc = family_map((101,), 10, 2, "features")
    sc2 = family_map((102,), 10, 2, "features")
    direct = np.mean([train(s, "ma-ql", make_params("ma-ql"), [0, 1]).records.success.mean()
                      for s in (sc, sc2)])
    row = next(r for r in rows if (r["algorithm"], r["observation"], r["init"])
               == ("ma-ql", "features", "scratch"))
    assert row["success"] == pytest.approx(direct)
    assert "carried / scratch" in (tmp_path / "study.md").read_text()


def test_cli_refuses_bad_settings(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "transfer", "--train-maps", "3", "--test-maps", "3"]) == 2
    assert "also training maps" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["study", "transfer", "--help"])
    assert exit_.value.code == 0
    assert "default 11,12,13,14" in " ".join(capsys.readouterr().out.split())


def test_scenario_with_features_survives_parse() -> None:
    sc = family_map((11,), 5, 2, "features")
    assert parse_scenario(sc.model_dump(mode="json")) == sc
