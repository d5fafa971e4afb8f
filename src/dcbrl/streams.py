"""Per-world random streams that do not depend on the batch size, backend or worker count.

Each world (one run's seed) owns a `numpy.random.Generator` derived from its seed with
`SeedSequence` (DESIGN.md, "Randomness"). `UniformStream` serves the step-by-step API: each
generator fills a block of `block` steps at once (the training kernel draws its own blocks of
256 steps); because a Generator's stream does not depend on how draws are chunked, world b sees
the same numbers whatever B and block are.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

#: Sub-streams spawned from each run's seed, by purpose; a new purpose appends, never reorders.
PURPOSES = ("learner", "channel", "evaluation", "faults", "env")
#: Steps of draws the training kernel takes at once from a generator. A stream alone does not
#: depend on it; two streams drawn from one generator in turn do (the channel's knowledge and
#: hazard drops): the step-by-step API draws those in blocks of the same size.
BLOCK = 256


def world_generators(seeds: Sequence[int], purpose: str) -> list[np.random.Generator]:
    """One Generator per seed for `purpose`, independent across purposes [ours]: the k-th child
    of ``SeedSequence(seed)`` (k = the purpose's index), made directly as the sequence with
    spawn key (k,), which is what ``SeedSequence(seed).spawn(len(PURPOSES))[k]`` returns,
    without making its siblings (a third of the time)."""
    k = PURPOSES.index(purpose)
    return [np.random.default_rng(np.random.SeedSequence(s, spawn_key=(k,))) for s in seeds]


class UniformStream:
    """Uniform [0, 1) draws of a fixed shape per step for B worlds: next() is [B, *shape]."""

    def __init__(
        self, generators: Sequence[np.random.Generator], shape: tuple[int, ...], block: int = 0
    ) -> None:
        self.generators = list(generators)
        self.shape = shape
        per_step = max(1, int(np.prod(shape)))
        # about 8 MiB of buffer by default, at least 16 steps
        self.block = block or max(16, (1 << 20) // max(1, len(self.generators) * per_step))
        self._buffer = np.empty((0,), dtype=np.float64)
        self._i = self.block

    def next(self) -> NDArray[np.float64]:
        if self._i >= self.block:
            self._buffer = np.stack(
                [g.random((self.block, *self.shape)) for g in self.generators], axis=1
            )
            self._i = 0
        out: NDArray[np.float64] = self._buffer[self._i]
        self._i += 1
        return out
