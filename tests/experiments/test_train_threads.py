"""`train` runs worlds on parallel threads with the same records and teams as one thread."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params


@pytest.mark.parametrize("algorithm", ["ma-ql", "dcbrl"])
def test_threads_do_not_change_results(algorithm: str) -> None:
    sc = load_scenario("paper")
    seeds = [3, 1, 4, 1, 5]
    one = train(sc, algorithm, make_params(algorithm), seeds, episodes=40, threads=1)
    many = train(sc, algorithm, make_params(algorithm), seeds, episodes=40, threads=3)
    for f in fields(one.records):
        np.testing.assert_array_equal(getattr(one.records, f.name), getattr(many.records, f.name))
    for name, array in one.learner.state().items():
        np.testing.assert_array_equal(array, many.learner.state()[name])
    assert one.records.steps.sum() > 0


@pytest.mark.parametrize("threads", [1, 2])
def test_the_worlds_arguments_are_typed_once_per_call(threads: int,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """numba types a NamedTuple argument in Python (`_jit.compiled_for`): `train` has the
    first world's arguments typed, then calls the compiled code for every world, so a call's
    typing does not grow with its worlds; each world's records are those it has alone."""
    from dcbrl.experiments import loop

    sc, params = load_scenario("paper"), make_params("ma-ql")
    train(sc, "ma-ql", params, [0], episodes=2)  # compiled or loaded before counting
    typed = [0]
    typeof = loop.run_world.typeof_pyval  # type: ignore[attr-defined]

    def counting(value: object) -> object:
        typed[0] += 1
        return typeof(value)

    monkeypatch.setattr(loop.run_world, "typeof_pyval", counting)
    counts, runs = [], []
    for seeds in ([7, 8], [7, 8, 9, 10, 11, 12]):
        typed[0] = 0
        runs.append(train(sc, "ma-ql", params, seeds, episodes=5, threads=threads))
        counts.append(typed[0])
    assert counts[0] > 0
    if threads == 1:  # (on threads the first worlds may start before the first one is typed)
        assert counts[1] == counts[0]
    else:
        assert counts[1] < 3 * counts[0]
    for f in fields(runs[0].records):
        np.testing.assert_array_equal(getattr(runs[0].records, f.name),
                                      getattr(runs[1].records, f.name)[:2])


@pytest.mark.parametrize(("n_worlds", "n_threads"),
                         [(1, 2), (2, 2), (5, 3), (7, 2), (30, 2), (4, 8)])
def test_world_blocks_hand_out_every_world_once(n_worlds: int, n_threads: int) -> None:
    """Whichever threads ask, in any order, every world is handed out once, then None."""
    from dcbrl.experiments.loop import WorldBlocks

    rng = np.random.default_rng(n_worlds * 10 + n_threads)
    blocks = WorldBlocks(n_worlds, n_threads)
    assert len(blocks.blocks) <= n_threads
    taken = []
    while (b := blocks.take(int(rng.integers(len(blocks.blocks))))) is not None:
        taken.append(b)
    assert sorted(taken) == list(range(n_worlds))
    assert all(blocks.take(t) is None for t in range(len(blocks.blocks)))


def test_world_blocks_keep_the_worlds_playing_at_once_apart() -> None:
    """Two threads in step play worlds half the batch apart (not neighbours, whose slices of
    the [B, ...] arrays share cache lines); a thread done with its block takes the far end of
    the other's."""
    from dcbrl.experiments.loop import WorldBlocks

    blocks = WorldBlocks(30, 2)
    pairs = [(blocks.take(0), blocks.take(1)) for _ in range(15)]
    assert pairs == [(b, b + 15) for b in range(15)]
    blocks = WorldBlocks(30, 2)
    first = [blocks.take(0) for _ in range(20)]  # before thread 1 takes any
    assert blocks.take(1) == 15
    assert first == [*range(15), 29, 28, 27, 26, 25]


def test_run_on_threads_plays_each_world_once_and_raises_a_worlds_error() -> None:
    from dcbrl.experiments.loop import WorldBlocks, run_on_threads

    seen: list[int] = []
    played: list[None] = []
    run_on_threads(WorldBlocks(9, 2), seen.append, lambda: played.append(None))
    assert sorted(seen) == list(range(9)) and len(played) == 9

    def failing(b: int) -> None:
        if b == 3:
            raise ValueError("world 3")

    with pytest.raises(ValueError, match="world 3"):
        run_on_threads(WorldBlocks(9, 2), failing, lambda: None)


def test_no_worlds_make_no_blocks() -> None:
    from dcbrl.experiments.loop import WorldBlocks, run_on_threads

    assert WorldBlocks(0, 2).blocks == []
    seen: list[int] = []
    run_on_threads(WorldBlocks(0, 2), seen.append, lambda: None)
    assert seen == []


def test_one_thread_loads_the_kernel_while_the_others_wait(monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """The first worlds on parallel threads do not load or compile the kernel at once (numba's
    cache loading and typing are not thread-safe: a cold cache failed so): one thread does, the
    others wait for its code."""
    import threading
    import time

    from dcbrl.experiments import loop

    sc, params = load_scenario("paper"), make_params("ma-ql")
    train(sc, "ma-ql", params, [0], episodes=2)  # in the cache: loading it is quick
    calls, inside, overlap = [0], [0], [False]
    lock, ensure = threading.Lock(), loop.ensure_compiled

    def slow(*args: object, **kwargs: object) -> float:
        with lock:
            calls[0] += 1
            inside[0] += 1
            overlap[0] = overlap[0] or inside[0] > 1
        time.sleep(0.2)  # a long load: a second thread would arrive meanwhile
        try:
            return ensure(*args, **kwargs)  # type: ignore[arg-type]
        finally:
            with lock:
                inside[0] -= 1

    monkeypatch.setattr(loop, "ensure_compiled", slow)
    many = train(sc, "ma-ql", params, [1, 2, 3, 4], episodes=5, threads=2)
    assert calls[0] == 1 and not overlap[0]
    one = train(sc, "ma-ql", params, [1, 2, 3, 4], episodes=5, threads=1)
    np.testing.assert_array_equal(one.records.team_return, many.records.team_return)
