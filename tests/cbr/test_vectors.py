"""The episode lists of DCBRL's vector stores (`dcbrl.cbr.vectors`): with continuous keys the
TCB and TCB_others find a key through a hash table, and must list exactly what a plain scan of
the list would (one entry per exact key, the latest action / the higher er), however the keys
collide in the table."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dcbrl.cbr.reputation import TrustGate
from dcbrl.cbr.similarity import NO_LATTICE
from dcbrl.cbr.vectors import (
    KEY_FIELD,
    _unindex,
    collect_vectors,
    empty_vectors,
    hash_size,
    learn_vectors,
)
from dcbrl.learners.base import world

D, T = 3, 8
#: a pool of keys with near and exact repeats; 0.0 and -0.0 are the same key
POOL = np.array([[0.0, 0.5, 1.0], [-0.0, 0.5, 1.0], [0.0, 0.5, 1.0000001], [1e-30, 2.0, -3.0],
                 [0.25, 0.25, 0.25], [0.25, 0.25, 0.2500001], [7.0, -7.0, 7.0], [1.0, 1.0, 1.0],
                 [2.0, 2.0, 2.0], [3.0, 3.0, 3.0], [4.0, 4.0, 4.0], [1e6, -1e-6, 0.5]],
                np.float32)


def _stores(n_agents: int):  # one world's stores, continuous keys (no lattice)
    return world(empty_vectors(1, n_agents, 16, D, T, np.ones(D, np.float32), NO_LATTICE, 0, 0),
                 0)


def test_the_hash_table_is_a_power_of_two_at_least_twice_the_list() -> None:
    assert [hash_size(t) for t in (0, 1, 2, 3, 8, 1000, 1024)] == [0, 2, 4, 8, 16, 2048, 2048]
    assert _stores(1).tcb_at.shape == (1, 16)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, len(POOL) - 1), st.integers(0, 7)), max_size=40))
def test_the_tcb_lists_the_latest_action_per_exact_key(steps: list[tuple[int, int]]) -> None:
    vs = _stores(1)
    model: dict[tuple[float, ...], int] = {}
    acting, reused = np.ones(1, np.bool_), np.zeros(1, np.bool_)
    for k, a in steps:
        vs.query[0] = POOL[k]
        learn_vectors(vs, acting, reused, np.array([a]), np.array([0]))
        key = tuple(float(x) + 0.0 for x in POOL[k])  # -0.0 == 0.0 as a dict key too
        if key in model or len(model) < T:
            model[key] = a
    n = int(vs.tcb_n[0])
    listed = {tuple(float(x) + 0.0 for x in vs.tcb_keys[0, i]): int(vs.tcb_action[0, i])
              for i in range(n)}
    assert n == len(model) and listed == model
    assert sorted(vs.tcb_at[0][vs.tcb_at[0] >= 0].tolist()) == list(range(n))
    _unindex(vs.tcb_at[0], vs.tcb_keys[0], vs.tcb_code[0], n)
    assert (vs.tcb_at[0] == -1).all()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.tuples(st.integers(0, len(POOL) - 1), st.integers(0, 9)),
                         min_size=3, max_size=3), max_size=12))
def test_tcb_others_keeps_the_higher_er_per_exact_key(rounds: list[list[tuple[int, int]]]
                                                      ) -> None:
    """Three senders deliver to agent 3 each round; per key the higher er is kept, on a tie
    the case held (as `cbr.share.collect_world`)."""
    vs = _stores(4)
    received = np.zeros((4, 4), np.bool_)
    received[:3, 3] = True
    model: dict[tuple[float, ...], tuple[float, int]] = {}
    for deliveries in rounds:
        payload = np.zeros((4, KEY_FIELD + D))
        for s, (k, er) in enumerate(deliveries):
            payload[s, 0], payload[s, 1], payload[s, 3] = -1, s, er
            payload[s, KEY_FIELD:] = POOL[k]
            key = tuple(float(x) + 0.0 for x in POOL[k])
            if key in model:
                if er > model[key][0]:
                    model[key] = (er, s)
            elif len(model) < T:
                model[key] = (er, s)
        collect_vectors(vs, received, payload, TrustGate(False, 0.3))
    n = int(vs.others_n[3])
    listed = {tuple(float(x) + 0.0 for x in vs.others_keys[3, i]):
              (float(vs.others_er[3, i]), int(vs.others_from[3, i])) for i in range(n)}
    assert listed == model
    _unindex(vs.others_at[3], vs.others_keys[3], vs.others_code[3], n)
    assert (vs.others_at == -1).all()


def test_beta_finder_keeps_and_purges_by_the_finder_in_the_vector_cb() -> None:
    """SPEC 6.4 "beta-finder" on vector cases: sender 2 relays to agent 1 a case found by 0
    (the finder the message's last field, after the key): TCB_others and the merged CB slot
    remember finder 0; once agent 1 distrusts 0, the episode's end removes it, though its
    relayer 2 is trusted (beta-filter keeps it)."""
    from dcbrl.cbr.cycle import TrustRules
    from dcbrl.cbr.reputation import empty_trust
    from dcbrl.cbr.vectors import end_vectors

    finder = TrustGate(True, 0.3, bound=True, case_min=0.3, agree=True, relative=True,
                       filter=True, finder=True)
    rules = TrustRules(0.1, 0.2, 0.3, 0.5, merge_always=True)
    for gate, kept in ((finder._replace(finder=False), True), (finder, False)):
        vs, trust = _stores(3), world(empty_trust((1,), 3, 16), 0)
        received = np.zeros((3, 3), np.bool_)
        received[2, 1] = True
        payload = np.zeros((3, KEY_FIELD + D + 1))
        payload[2, :KEY_FIELD] = (-1, 3, 0.5, 9.0)
        payload[2, KEY_FIELD:KEY_FIELD + D] = POOL[4]
        payload[2, -1] = 0
        collect_vectors(vs, received, payload if gate.finder else payload[:, :-1].copy(), gate)
        assert (vs.others_from[1, 0], vs.others_finder[1, 0]) == (2, 0 if gate.finder else 2)
        end_vectors(vs, np.zeros(3, np.bool_), np.zeros(3), rules, 0.0, trust, gate)
        slot = int(np.argmax(vs.present[1]))
        assert vs.present[1, slot] and vs.action[1, slot] == 3
        assert (trust.origin[1, slot], trust.finder[1, slot]) == (2, 0 if gate.finder else 2)
        trust.down[1, 0], trust.up[1, 2] = 20.0, 20.0  # agent 1 now distrusts agent 0
        end_vectors(vs, np.zeros(3, np.bool_), np.zeros(3), rules, 0.0, trust, gate)
        assert bool(vs.present[1, slot]) == kept
