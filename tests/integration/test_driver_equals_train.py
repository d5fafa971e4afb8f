"""The step-by-step API and the compiled loop are one implementation: on the grid world's
PettingZoo env, `train_parallel_env` with its default arguments gives `train`'s episodes."""

from __future__ import annotations

import numpy as np
import pytest

from dcbrl.comms.config import ChannelConfig
from dcbrl.envs import GridWorldParallelEnv, load_scenario
from dcbrl.experiments.loop import train
from dcbrl.integration.driver import train_parallel_env
from dcbrl.learners import ALGORITHMS, make_params

EPISODES = 60


@pytest.mark.parametrize("algorithm", list(ALGORITHMS))
@pytest.mark.parametrize("seed", [0, 3, 17])
def test_train_parallel_env_gives_the_records_of_train(algorithm: str, seed: int) -> None:
    expected = train(load_scenario("paper"), algorithm, make_params(algorithm), [seed], EPISODES)
    learner, history = train_parallel_env(GridWorldParallelEnv("paper"), algorithm,
                                          episodes=EPISODES, seed=seed)
    rec = expected.records
    assert [e["success"] for e in history] == rec.success[0].tolist()
    assert 0 < rec.success[0].sum() < EPISODES  # both outcomes occur, so the rule is exercised
    assert [e["return"] for e in history] == rec.team_return[0].tolist()
    assert [e["steps"] for e in history] == rec.steps[0].tolist()
    assert [e["messages"] for e in history] == rec.messages[0].tolist()
    assert [e["bytes"] for e in history] == rec.bytes[0].tolist()
    for name, arr in expected.learner.state().items():
        np.testing.assert_array_equal(learner.state()[name], arr, err_msg=name)


@pytest.mark.parametrize("algorithm", ["ma-ql", "dcbrl"])
@pytest.mark.parametrize("safety", ["none", "sensed", "learned"])
@pytest.mark.parametrize("channel", [{"drop": 0.3, "range": 2}, {"delay": 2, "drop": 0.3}],
                         ids=["range-drops", "delay-drops"])
def test_the_driver_gives_trains_records_over_a_faulty_channel(
    algorithm: str, safety: str, channel: dict[str, float]
) -> None:
    """With drops, a range and a delay, and learned hazards (their own link): the driver
    measures the range between the grid's cells and draws both links' drops from one stream
    in the kernel's blocks, so its episodes are still `train`'s (the kernel delivers a link
    without delay straight into its inbox, the driver's `Channel` through its ring)."""
    cfg = ChannelConfig.model_validate(channel)
    params = make_params(algorithm, {"safety": safety})
    expected = train(load_scenario("paper"), algorithm, params, [5], EPISODES, channel=cfg)
    learner, history = train_parallel_env(GridWorldParallelEnv("paper"), algorithm, params,
                                          episodes=EPISODES, seed=5, channel=cfg)
    rec = expected.records
    assert [e["return"] for e in history] == rec.team_return[0].tolist()
    assert [e["messages"] for e in history] == rec.messages[0].tolist()
    assert [e["hits"] for e in history] == rec.hits[0].tolist()
    assert rec.messages[0].sum() > 0
    for name, arr in expected.learner.state().items():
        np.testing.assert_array_equal(learner.state()[name], arr, err_msg=name)


@pytest.mark.parametrize("algorithm", ["ma-ql", "dcbrl"])
@pytest.mark.parametrize("kind", ["silent", "random-cases", "inverted", "inflated"])
def test_the_driver_applies_faults_as_train_does(algorithm: str, kind: str) -> None:
    """A faulty sender (SPEC 6.4), a sleeper from episode 10, with learned hazards and a
    defence on: the driver rewrites its messages where the compiled loop does, so the records
    and the state (reputations included) are `train`'s."""
    faults = [((0,), kind, 10)]
    params = make_params(algorithm, {"safety": "learned", "sender_trust": "beta-bound"})
    expected = train(load_scenario("paper"), algorithm, params, [7], EPISODES, faults=faults)
    learner, history = train_parallel_env(GridWorldParallelEnv("paper"), algorithm, params,
                                          episodes=EPISODES, seed=7, faults=faults)
    honest = train(load_scenario("paper"), algorithm, params, [7], EPISODES)
    rec = expected.records
    assert [e["return"] for e in history] == rec.team_return[0].tolist()
    assert [e["messages"] for e in history] == rec.messages[0].tolist()
    lied = (rec.messages[0] != honest.records.messages[0]).any() or any(
        not np.array_equal(arr, honest.learner.state()[name])
        for name, arr in expected.learner.state().items())
    assert lied  # the fault was exercised: fewer messages, or what the team learned differs
    for name, arr in expected.learner.state().items():
        np.testing.assert_array_equal(learner.state()[name], arr, err_msg=name)


def test_the_driver_refuses_a_fault_outside_the_team() -> None:
    with pytest.raises(ValueError, match="agent 5 is not in the team"):
        train_parallel_env(GridWorldParallelEnv("paper"), "ma-ql", episodes=1,
                           faults=[((5,), "inverted", 0)])
    with pytest.raises(ValueError, match="unknown kind 'lying'"):
        train_parallel_env(GridWorldParallelEnv("paper"), "ma-ql", episodes=1,
                           faults=[((0,), "lying", 0)])
