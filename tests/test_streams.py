"""Randomness per world: draws and whole training runs do not depend on the batch around them."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from numpy.typing import NDArray

from dcbrl.comms.config import ChannelConfig
from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import EpisodeRecords, train
from dcbrl.learners import make_params
from dcbrl.streams import PURPOSES, UniformStream, world_generators

SHAPE = (2, 3)


def draws(seeds: list[int], steps: int, block: int = 0, purpose: str = "learner"
          ) -> NDArray[np.float64]:
    """[steps, B, *SHAPE] from a fresh stream over the given seeds."""
    stream = UniformStream(world_generators(seeds, purpose), SHAPE, block)
    return np.stack([stream.next() for _ in range(steps)])


def test_a_worlds_draws_do_not_depend_on_the_batch() -> None:
    """Seed 7's draws are the same alone, with other seeds before or after it, in any order."""
    alone = draws([7], 50)[:, 0]
    assert (draws([3, 7, 11], 50)[:, 1] == alone).all()
    assert (draws([11, 3, 7], 50)[:, 2] == alone).all()
    big = draws(list(range(40)), 50)  # a different default block size
    assert (big[:, 7] == alone).all()


@pytest.mark.parametrize("block", [1, 3, 16, 1000])
def test_a_worlds_draws_do_not_depend_on_the_block_size(block: int) -> None:
    """Filling the buffer 1, 3, 16 or 1000 steps at a time gives the same sequence."""
    assert (draws([3, 7], 50, block) == draws([3, 7], 50)).all()


def test_streams_differ_across_seeds_and_purposes() -> None:
    """Different seeds, and the learner and channel streams of one seed, are not the same."""
    # appended: earlier unchanged
    assert PURPOSES == ("learner", "channel", "evaluation", "faults", "env")
    a = draws([3, 7], 5)
    assert not np.array_equal(a[:, 0], a[:, 1])
    assert not np.array_equal(draws([3], 5), draws([3], 5, purpose="channel"))
    assert np.array_equal(draws([3], 5), draws([3], 5))  # and it is reproducible
    assert ((a >= 0) & (a < 1)).all()


ALGORITHMS = ["dcbrl", "ma-ql", "ma-lql", "ma-hql"]
CHANNELS = {"perfect": ChannelConfig(), "faulty": ChannelConfig(drop=0.3, delay=2)}
EPISODES = 60


@cache
def run(algorithm: str, channel: str, seeds: tuple[int, ...]) -> EpisodeRecords:
    result = train(load_scenario("paper"), algorithm, make_params(algorithm), list(seeds),
                   episodes=EPISODES, channel=CHANNELS[channel])
    return result.records


def same_records(a: dict[str, NDArray[np.generic]], b: dict[str, NDArray[np.generic]]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("channel", list(CHANNELS))
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_training_does_not_depend_on_the_batch(algorithm: str, channel: str) -> None:
    """train() on the paper preset: seeds [3, 7] together give each seed's records alone."""
    together = run(algorithm, channel, (3, 7))
    assert together.success.shape == (2, EPISODES)
    for b, seed in enumerate((3, 7)):
        assert same_records(together.world(b), run(algorithm, channel, (seed,)).world(0))
    assert not same_records(together.world(0), together.world(1))  # the seeds do differ
    assert (together.messages > 0).any()


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_channel_faults_change_the_run(algorithm: str) -> None:
    """A faulty channel is not a no-op: drop and delay change what the team learns."""
    perfect, faulty = run(algorithm, "perfect", (3, 7)), run(algorithm, "faulty", (3, 7))
    assert not all(same_records(perfect.world(b), faulty.world(b)) for b in range(2))


@pytest.mark.parametrize("seed", [0, 1, 7, 2**40 + 3, 2**63 - 1])
def test_each_purpose_is_the_seeds_spawned_child(seed: int) -> None:
    """world_generators(seed, purpose) draws what the k-th of ``SeedSequence(seed).spawn(5)``
    draws (DESIGN.md, "Randomness"): the streams of stored runs stay as they were."""
    for k, purpose in enumerate(PURPOSES):
        child = np.random.SeedSequence(seed).spawn(len(PURPOSES))[k]
        expected = np.random.default_rng(child).random(64)
        assert (world_generators([seed], purpose)[0].random(64) == expected).all()
