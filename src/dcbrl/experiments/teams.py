"""Saving the trained teams of a run into the results folder's `teams/`, for `dcbrl replay`."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from dcbrl.envs.scenario import Scenario
from dcbrl.experiments.config import Plan
from dcbrl.experiments.jobs import Job, JobResult


def team_path(out_dir: Path, job: Job, seed: int) -> Path:
    """teams/<algorithm>[-<variant values>]-seed<seed>.npz"""
    values = json.loads(job.variant)
    tag = "".join(f"-{k.replace('channel.', '')}{v}" for k, v in sorted(values.items()))
    return out_dir / "teams" / f"{job.algorithm}{tag}-seed{seed}.npz"


def team_saver(plan: Plan, out_dir: Path) -> Callable[[Job, int, JobResult], None]:
    """A callback for `run_plan` that writes each returned team with `dcbrl.learners.io`."""
    from dcbrl.learners import make_learner, make_params
    from dcbrl.learners.io import save_team
    from dcbrl.learners.params import with_value_range
    from dcbrl.streams import world_generators

    sc = plan.scenario

    def save(job: Job, seed: int, result: JobResult) -> None:
        """Rebuild a one-world team from the job's arrays and write it."""
        assert isinstance(sc, Scenario), "config.plan refuses save_teams on rover scenarios"
        params = with_value_range(make_params(job.algorithm, job.params), sc.rewards)  # as train
        team = make_learner(job.algorithm, params, sc.n_agents, sc.n_observations, sc.n_actions,
                            world_generators([seed], "learner"))
        team.load_state({k: v[None] for k, v in result.teams[seed].items()})
        path = team_path(out_dir, job, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        save_team(path, team, job.algorithm, params, sc, seed=seed, episodes_trained=job.episodes)

    return save
