"""SPEC 6.3: under a safety mask the TD target's max runs over the actions the mask allows at s'.

With the max over all four actions, a masked action is never taken, so its Q-value keeps its
initial 0, above every learned value under the -1 step reward: every cell beside an obstacle
looks like a free stop, and an agent beside one keeps coming back to it instead of crossing the
open field to its target. The tests drive one agent through the step-by-step API on a
hand-built map, once with the rule (`next_allowed`: the sensed mask at s') and once with the
old max (every action counted), and check the compiled loop against the former.
"""

from __future__ import annotations

import numpy as np

from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.scenario import Scenario, parse_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_learner, make_params
from dcbrl.learners.tabular import allowed_max, row_max
from dcbrl.streams import world_generators

#: 9 x 9, one agent that starts beside a block of obstacles; its target is across the open field.
FIELD = {
    "name": "field", "width": 9, "height": 9, "max_steps": 60,
    "agents": [{"start": [1, 0], "target": [8, 8]}],
    "phases": [{"episodes": 400, "obstacles": [[0, 1], [1, 1], [2, 1], [3, 1]]}],
}


def _field() -> Scenario:
    return parse_scenario(FIELD)


def _play(sc: Scenario, episodes: int, old_max: bool, seed: int = 0) -> tuple[list[bool], int]:
    """MA-QL with safety "sensed" through `Team`; returns each episode's success and the steps
    of a last, greedy episode (max_steps if it never arrives)."""
    params = make_params("ma-ql", {"safety": "sensed", "share": False})
    team = make_learner("ma-ql", params, 1, sc.n_observations, sc.n_actions,
                        world_generators([seed], "learner"))
    core = GridWorlds(sc, 1)
    obs = core.reset()
    successes: list[bool] = []

    def episode() -> tuple[bool, int]:
        nonlocal obs
        while True:
            acting = ~core.at_target
            actions = team.act(obs, acting, core.sensed_mask())
            out = core.step(actions)
            nxt = np.ones_like(core.sensed_mask()) if old_max else core.sensed_mask()
            team.learn(obs, actions, out.rewards, out.next_obs, out.absorbing, out.acting,
                       out.hit, nxt)
            obs = out.next_obs
            if out.ended[0]:
                team.end_episodes(np.array([0]), out.success, core.returns.copy())
                steps = int(core.steps[0].sum())
                obs = core.reset_worlds(np.array([True]))
                return bool(out.success[0]), steps

    for _ in range(episodes):
        successes.append(episode()[0])
    team.kernel_params = team.kernel_params._replace(epsilon=0.0)
    return successes, episode()[1]


def test_the_max_over_all_actions_makes_the_cell_beside_an_obstacle_an_attractor() -> None:
    old, old_greedy = _play(_field(), 300, old_max=True)
    new, new_greedy = _play(_field(), 300, old_max=False)
    assert old_greedy == FIELD["max_steps"]  # the greedy agent loops and never arrives
    assert new_greedy == 15  # the shortest path: 7 down column 0, 8 along row 8 (both free)
    assert sum(new[-100:]) > 90 > sum(old[-100:])


def test_the_compiled_loop_uses_the_masked_max() -> None:
    """`train` (the compiled loop) learns the field as the step-by-step rule does, and its
    greedy evaluation reaches the target."""
    from dcbrl.experiments.records import EvalSchedule

    res = train(_field(), "ma-ql", make_params("ma-ql", {"safety": "sensed", "share": False}),
                [0, 1], 300, evaluation=EvalSchedule(every=100, episodes=5))
    assert res.records.success[:, -100:].mean() > 0.9
    assert res.evaluations is not None and res.evaluations.success[:, -5:].all()
    assert res.records.hits.sum() == 0


def test_allowed_max_skips_masked_actions_and_ignores_an_all_masked_row() -> None:
    q = np.array([[[0.0, -3.0, -1.0, 0.0]]])  # agent 0, observation 0: a and d masked, untouched
    allowed = np.array([[False, True, True, False]])
    assert allowed_max(q, 0, 0, allowed) == -1.0
    assert row_max(q, 0, 0) == 0.0
    assert allowed_max(q, 0, 0, np.zeros((1, 4), bool)) == 0.0  # none allowed: the mask is off
