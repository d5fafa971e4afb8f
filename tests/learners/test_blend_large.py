"""The Q blend of large teams (sorted senders) gives exactly the pairwise rule's tables."""

from __future__ import annotations

import numpy as np
import pytest

from dcbrl.learners.tabular import BLEND_PAIRWISE_MAX, blend_world


def _pairwise(q: np.ndarray, received: np.ndarray, payload: np.ndarray, w_self: float,
              alpha2: float) -> None:
    """The rule as stated: per receiver, each entry's first sender blends the mean, in order."""
    n = received.shape[0]
    for r in range(n):
        for s in range(n):
            if not received[s, r]:
                continue
            o, a = int(payload[s, 0]), int(payload[s, 1])
            if any(received[s2, r] and int(payload[s2, 0]) == o and int(payload[s2, 1]) == a
                   for s2 in range(s)):
                continue
            values = [payload[s2, 2] for s2 in range(s, n)
                      if received[s2, r] and int(payload[s2, 0]) == o and int(payload[s2, 1]) == a]
            total = 0.0
            for v in values:
                total += v
            q[r, o, a] = w_self * q[r, o, a] + alpha2 * (total / len(values))


@pytest.mark.parametrize("n_agents", [BLEND_PAIRWISE_MAX + 1, 24])
@pytest.mark.parametrize("seed", range(4))
def test_sorted_blend_equals_the_pairwise_rule(n_agents: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_obs, n_actions = 3, 2  # few entries: many senders share one
    q = rng.normal(size=(n_agents, n_obs, n_actions))
    received = rng.random((n_agents, n_agents)) < 0.6
    np.fill_diagonal(received, False)
    payload = np.column_stack([rng.integers(0, n_obs, n_agents),
                               rng.integers(0, n_actions, n_agents),
                               rng.normal(size=n_agents)]).astype(np.float64)
    expected = q.copy()
    _pairwise(expected, received, payload, 0.7, 0.3)
    blend_world(q, received, payload, 0.7, 0.3)
    np.testing.assert_array_equal(q, expected)
