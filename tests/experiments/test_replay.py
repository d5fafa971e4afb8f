"""Replay: a saved team plays an episode in the terminal and as a GIF."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from PIL import Image

from dcbrl.envs.pettingzoo_env import GridWorldParallelEnv
from dcbrl.envs.scenario import ScenarioError, load_scenario
from dcbrl.errors import InputError
from dcbrl.experiments.loop import train
from dcbrl.experiments.replay import replay
from dcbrl.learners import make_params
from dcbrl.learners.io import save_team


@pytest.fixture(scope="module")
def team_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sc = load_scenario("paper")
    params = make_params("dcbrl")
    result = train(sc, "dcbrl", params, [0], episodes=1500)
    path = tmp_path_factory.mktemp("teams") / "dcbrl.npz"
    save_team(path, result.learner, "dcbrl", params, sc, seed=0, episodes_trained=1500)
    return path


def test_replay_plays_phase_and_writes_gif(team_file: Path, tmp_path: Path) -> None:
    out = io.StringIO()
    gif = tmp_path / "ep.gif"
    result = replay(team_file, phase=2, gif=gif, delay=0, out=out)
    text = out.getvalue()
    assert "phase 2" in text and "T" in text
    steps = result["steps"]
    assert isinstance(steps, int) and 1 <= steps <= 100
    with Image.open(gif) as img:
        assert img.n_frames == steps + 1  # the start plus one frame per step
    # trained 500 episodes into phase 2, the greedy team should solve phase 2 (6 + 6 steps)
    assert result["outcome"] == "success"
    assert result["team_return"] == 2 * (100 - 5)


def test_replay_refuses_a_phase_that_does_not_exist(team_file: Path) -> None:
    with pytest.raises(ScenarioError, match="phases 1..3"):
        replay(team_file, phase=4, delay=0, out=io.StringIO())


@pytest.mark.parametrize(
    ("gif", "delay", "words"),
    [
        (None, float("inf"), "--delay must be a finite number"),
        (None, float("nan"), "--delay must be a finite number"),
        (None, -1.0, "--delay must be in 0..10"),
        ("missing/x.gif", 0.0, "no folder"),
        ("x.png", 0.0, "must end in .gif"),
    ],
)
def test_bad_replay_arguments_are_refused_before_the_team_is_read(
    tmp_path: Path, gif: str | None, delay: float, words: str
) -> None:
    with pytest.raises(InputError, match=words):
        replay(tmp_path / "no-team.npz", gif=tmp_path / gif if gif else None, delay=delay,
               out=io.StringIO())
    assert list(tmp_path.iterdir()) == []


def test_replay_without_gif_draws_no_frame(team_file: Path, monkeypatch: pytest.MonkeyPatch
                                           ) -> None:
    """Without --gif no RGB image is made (so none is kept in memory)."""
    def no_frames(self: object) -> None:
        raise AssertionError("an RGB frame was drawn without --gif")

    monkeypatch.setattr(GridWorldParallelEnv, "rgb_frame", no_frames)
    result = replay(team_file, delay=0, out=io.StringIO())
    assert result["steps"] > 0
