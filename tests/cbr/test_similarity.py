"""Similarity retrieval and the vector case base (SPEC 6.5): the compiled kernels against plain
references, the theta gate, the capacity's forgetting order, and the exact-code index against
brute force, on the learners' own stores (`dcbrl.cbr.vectors`)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dcbrl.cbr.cycle import TrustRules
from dcbrl.cbr.reputation import TrustGate, empty_trust
from dcbrl.cbr.similarity import (
    EVICTED,
    INSERTED,
    KEPT,
    NO_LATTICE,
    REPLACED,
    adopt_at,
    ball_size,
    check_weights,
    insert_case,
    lattice_of,
    nearest,
    nearest_brute,
    range_weights,
    theta_bound,
    victim,
)
from dcbrl.cbr.vectors import (
    KEY_FIELD,
    VectorStores,
    case_message,
    empty_vectors,
    end_vectors,
    learn_vectors,
    retrieve_vector,
    set_query,
    stored,
)
from dcbrl.envs.features import FeatureLayout
from dcbrl.learners.base import world

NO_INDEX = np.zeros(0, dtype=np.int32)
NO_KEYS = np.zeros((1, 0), dtype=np.float32)  # no world keys: the query decoded from its code


def distance32(key: np.ndarray, query: np.ndarray, weights: np.ndarray) -> np.float32:
    """The weighted L1 distance, summed in float32 in feature order like the kernel."""
    d = np.float32(0.0)
    for k, q, w in zip(key.astype(np.float32), query.astype(np.float32),
                       weights.astype(np.float32), strict=True):
        d = np.float32(d + w * abs(k - q))
    return d


def reference_nearest(keys: np.ndarray, present: np.ndarray, weights: np.ndarray,
                      query: np.ndarray, theta: float) -> int:
    """SPEC 6.5 plainly: the nearest present case if within theta (ties: lowest slot), else -1."""
    near = [(float(distance32(keys[:, c], query, weights)), c)
            for c in range(keys.shape[1]) if present[c]]
    near = [(d, c) for d, c in near if d <= np.float32(theta_bound(theta))]
    return min(near)[1] if near else -1


@st.composite
def case_bases(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    c = draw(st.integers(1, 40))
    d = draw(st.integers(1, 8))
    integral = draw(st.booleans())  # small integers (feature-like, many ties) or floats
    values = st.integers(-2, 2).map(float) if integral else st.floats(-10, 10, width=32)
    keys = np.array(draw(st.lists(values, min_size=c * d, max_size=c * d)),
                    dtype=np.float32).reshape(d, c)
    present = np.array(draw(st.lists(st.booleans(), min_size=c, max_size=c)))
    spread = draw(st.sampled_from([1, 9, 40]))  # dense, or sparse: `nearest_brute`'s two paths
    present &= np.arange(c) % spread == 0
    weights = np.array(draw(st.lists(st.sampled_from([0.25, 0.5, 1.0, 1 / 3, 2.0]),
                                     min_size=d, max_size=d)), dtype=np.float32)
    query = np.array(draw(st.lists(values, min_size=d, max_size=d)), dtype=np.float32)
    theta = draw(st.sampled_from([0.0, 0.5, 1.0, 2.5, 1e9]))
    return keys, present, weights, query, theta


@given(case_bases())
@settings(max_examples=300, deadline=None)
def test_retrieval_equals_the_reference(
    cb: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float],
) -> None:
    keys, present, weights, query, theta = cb
    slot, dist = nearest_brute(keys, present, weights, query, theta)
    assert slot == reference_nearest(keys, present, weights, query, theta)
    if slot >= 0:
        assert dist == float(distance32(keys[:, slot], query, weights))
        assert dist <= theta_bound(theta)  # theta respected
    else:
        assert dist == np.inf


def test_theta_is_respected_at_the_boundary() -> None:
    """A case 1.0 away (two direction steps of weight 0.5) is within theta = 1, not 0.99."""
    keys = np.array([[1.0], [1.0]], dtype=np.float32)
    present = np.array([True])
    w = np.array([0.5, 0.5], dtype=np.float32)
    query = np.array([0.0, 0.0], dtype=np.float32)
    assert nearest_brute(keys, present, w, query, 1.0) == (0, 1.0)
    assert nearest_brute(keys, present, w, query, 0.99)[0] == -1
    # thirds: three cells of weight 1/3 are within theta = 1 despite float32 rounding
    w3 = np.full(3, 1 / 3, dtype=np.float32)
    assert nearest_brute(np.ones((3, 1), dtype=np.float32), present, w3, np.zeros(3, np.float32),
                         1.0)[0] == 0
    # an absent case is never retrieved
    assert nearest_brute(keys, np.array([False]), w, query, 1e9)[0] == -1


RULES = TrustRules(trust_up=0.1, trust_down=0.2, trust_min=0.3, tv0=0.5)
NO_DEFENCE = TrustGate(False, 0.3)


def stores(capacity: int, d: int, n_agents: int = 1, lattice: np.ndarray = NO_LATTICE,
           index_size: int = 0, ball: int = 0, weights: np.ndarray | None = None,
           tcb_size: int = 4) -> VectorStores:
    """One world's vector stores (`vectors.empty_vectors`), as the learners make them."""
    w = np.ones(d, np.float32) if weights is None else weights
    return world(empty_vectors(1, n_agents, capacity, d, tcb_size, w, lattice, index_size, ball),
                 0)


def cb(vs: VectorStores, n: int = 0) -> tuple[np.ndarray, ...]:
    """Agent n's CB arrays, in the argument order of the per-agent kernels (as `vectors._adopt`
    passes them)."""
    return (vs.keys[n], vs.action[n], vs.tv[n], vs.er[n], vs.uses[n], vs.present[n], vs.code[n],
            vs.slot_of[n])


def adopt(vs: VectorStores, theta: float, key: np.ndarray, key_code: int, a: int,
          reward: float, tv0: float = 0.5, n: int = 0) -> tuple[int, int]:
    """`similarity.adopt_at` on agent n's CB with the stores' own weights, lattice and ball."""
    outcome, slot = adopt_at(*cb(vs, n), vs.lattice, int(vs.ball[0]), vs.weights, theta,
                             np.asarray(key, np.float32), key_code, a, reward, tv0)
    return int(outcome), int(slot)


def test_capacity_forgets_lowest_trust_then_least_used_then_lowest_slot() -> None:
    vs = stores(3, 1)
    keys, action, tv, er, uses, present, code, slot_of = cb(vs)
    for i in range(3):
        slot, evicted = insert_case(keys, action, tv, er, uses, present, code, slot_of,
                                    np.array([float(i)], np.float32), -1, i, 0.5, 1.0)
        assert (slot, evicted) == (i, False)
    tv[:] = [0.6, 0.5, 0.5 + 1e-12]   # slots 1 and 2 tie on trust (within float slack)
    uses[:] = [0, 3, 1]                 # slot 2 is the less used of the two
    assert victim(present, tv, uses) == 2
    slot, evicted = insert_case(keys, action, tv, er, uses, present, code, slot_of,
                                np.array([9.0], np.float32), -1, 7, 0.5, 2.0)
    assert (slot, evicted) == (2, True)
    assert keys[0, 2] == 9.0 and action[2] == 7 and uses[2] == 0 and er[2] == 2.0
    # now slots 1 (tv 0.5, 3 uses) and 2 (tv 0.5, 0 uses): the new, unused case goes first
    assert victim(present, tv, uses) == 2
    uses[2] = 3                         # full tie: the lowest slot
    assert victim(present, tv, uses) == 1
    tv[0] = 0.1                         # trust before usage
    assert victim(present, tv, uses) == 0
    # adoption into the full store of a case with nothing within theta forgets slot 0
    assert adopt(vs, 0.5, np.array([100.0]), -1, 8, 0.0) == (EVICTED, 0)
    assert keys[0, 0] == 100.0 and tv[0] == 0.5 and present.all()


def test_adoption_replaces_within_theta_else_inserts() -> None:
    vs = stores(4, 2)

    def put(key: list[float], a: int, reward: float, theta: float = 1.0) -> tuple[int, int]:
        return adopt(vs, theta, np.array(key), -1, a, reward)

    assert put([0, 0], 1, 10.0) == (INSERTED, 0)
    assert put([0, 1], 2, 5.0) == (KEPT, -1)        # within theta of [0, 0], lower er
    assert put([0, 1], 3, 20.0) == (REPLACED, 0)    # higher er: replaces it, key and all
    assert vs.present.sum() == 1 and vs.keys[0, :, 0].tolist() == [0, 1] and vs.action[0, 0] == 3
    assert put([3, 3], 4, 0.0) == (INSERTED, 1)     # nothing within theta: a new case
    assert put([3, 3], 5, 1.0, theta=0.0) == (REPLACED, 1)
    assert vs.present.sum() == 2 and vs.action[0, 1] == 5


def test_the_episodes_end_removes_the_cases_below_trust_min() -> None:
    """SPEC 4 step 8 (`vectors.end_vectors`): after a failure the used cases lose trust_down; a
    case below trust_min is removed (its exact-code index entry too), one at trust_min after float
    drift stays, an unused case is not touched whatever its tv."""
    layout = FeatureLayout(3, 3)
    lattice = lattice_of(layout.start, layout.nvec)
    vs = stores(4, 11, lattice=lattice, index_size=layout.size)
    keys, codes = features_and_codes(layout, [5, 17, 40, 99])
    drifted = 0.5 + 0.1 + 0.1 - 0.2  # less 0.2: 0.29999999999999993, exactly 0.3 on paper
    for slot, tv0 in enumerate([0.9, 0.4, drifted, 0.2]):  # slot 3: low, but not used
        assert adopt(vs, 0.0, keys[slot], int(codes[slot]), 1, 10.0, tv0) == (INSERTED, slot)
    for slot in range(3):  # REUSE slots 0-2 (as the step: the reused slot, then learn_vectors)
        vs.slot[0] = slot
        learn_vectors(vs, np.ones(1, np.bool_), np.ones(1, np.bool_), np.zeros(1, np.int64),
                      codes[slot:slot + 1])
    trust = world(empty_trust((1,), 1, 4), 0)
    change = end_vectors(vs, np.zeros(1, np.bool_), np.array([-100.0]), RULES, 0.0, trust,
                         NO_DEFENCE)
    # 0.9 - 0.2 = 0.7 stays, 0.4 - 0.2 = 0.2 < 0.3 goes, the drifted 0.3 stays
    assert change == -1 and vs.present[0].tolist() == [True, False, True, True]
    assert vs.tv[0].tolist() == pytest.approx([0.7, 0.2, 0.3, 0.2])
    assert vs.slot_of[0, codes[1]] == -1
    assert [int(vs.slot_of[0, c]) for c in codes[[0, 2, 3]]] == [0, 2, 3]
    assert not vs.used.any() and vs.n_marked[0] == 0 and not vs.is_marked.any()


def features_and_codes(layout: FeatureLayout, codes: list[int]) -> tuple[np.ndarray, np.ndarray]:
    arr = np.array(codes, dtype=np.int64)
    return layout.decode(arr).astype(np.float32), arr


CODES = st.integers(0, 256 * 9 * 3 - 1)  # the space of FeatureLayout(5, 5, max_distance=2)


@given(st.lists(st.tuples(CODES, st.integers(0, 3), st.integers(-50, 50)), min_size=1,
                max_size=80),
       st.lists(CODES, min_size=1, max_size=30),
       st.sampled_from([0.0, 0.5, 1.0, 1.5, 2.0, np.inf]), st.integers(1, 60))
@settings(max_examples=150, deadline=None)
def test_exact_code_index_agrees_with_brute_force(
    cases: list[tuple[int, int, int]], queries: list[int], theta: float, capacity: int,
) -> None:
    """The same adoptions into stores with and without the index give the same stores, and
    every retrieval path (exact hit, lattice walk, brute force) the same answer."""
    layout = FeatureLayout(5, 5, max_distance=2)
    w = range_weights(layout.start, layout.start + layout.nvec - 1)
    lattice = lattice_of(layout.start, layout.nvec)
    np.testing.assert_array_equal(lattice[2], layout.radix)
    ball = int(ball_size(lattice, w, theta, 1 << 20))
    with_index = stores(capacity, 11, lattice=lattice, index_size=layout.size, ball=ball,
                        weights=w)
    brute = stores(capacity, 11, weights=w)
    assert brute.slot_of.shape == (1, 0) and brute.lattice.shape == (3, 0)
    keys, codes = features_and_codes(layout, [c for c, _, _ in cases])
    for i, (_, a, reward) in enumerate(cases):
        indexed = adopt(with_index, theta, keys[i], int(codes[i]), a, float(reward))
        assert indexed == adopt(brute, theta, keys[i], -1, a, float(reward))
    np.testing.assert_array_equal(with_index.present, brute.present)
    np.testing.assert_array_equal(with_index.keys, brute.keys)
    # the index holds exactly the present keys' codes, and they are distinct
    held = with_index.present[0]
    assert sorted(np.flatnonzero(with_index.slot_of[0] >= 0).tolist()) == sorted(
        with_index.code[0][held].tolist())
    assert len(set(with_index.code[0][held].tolist())) == int(held.sum())
    qkeys, qcodes = features_and_codes(layout, queries)
    ik, ip, islot = with_index.keys[0], with_index.present[0], with_index.slot_of[0]
    for q, qc in zip(qkeys, qcodes, strict=True):
        expected = reference_nearest(brute.keys[0], brute.present[0], w, q, theta)
        assert nearest(brute.keys[0], brute.present[0], w, q, theta, -1, NO_INDEX,
                       NO_LATTICE, 0)[0] == expected
        assert nearest(ik, ip, w, q, theta, int(qc), islot, lattice, ball)[0] == expected
        # the lattice walk forced (ball 1: used whatever the capacity)
        assert nearest(ik, ip, w, q, theta, int(qc), islot, lattice, 1)[0] == expected
        # the step's RETRIEVE: the query decoded from its exact code (`vectors.set_query`)
        assert set_query(with_index, 0, int(qc), NO_KEYS) == int(qc)
        np.testing.assert_array_equal(with_index.query[0], q)
        assert retrieve_vector(with_index, 0, int(qc), theta) == expected
        brute.query[0] = q
        assert retrieve_vector(brute, 0, -1, theta) == expected


def test_ball_size_counts_lattice_points() -> None:
    """Hand count in a 2-feature space of 5 x 5 values, weights 1: the L1 ball of radius 1 about
    the centre has 5 points, radius 2 has 13; theta 0 is one point; infinity the whole space."""
    lattice = lattice_of(np.array([0, 0]), np.array([5, 5]))
    w = np.ones(2, dtype=np.float32)
    assert [int(ball_size(lattice, w, t, 1000)) for t in (0.0, 1.0, 2.0, np.inf)] == [
        1, 5, 13, 25]
    assert int(ball_size(lattice, w, np.inf, 10)) == 11  # counted up to limit + 1


def test_retrieve_in_each_world_and_agent_and_input_checks() -> None:
    """Stores of 2 worlds x 2 agents (`empty_vectors`): a case held by world 1's agent 0 is
    found there only (`vectors.retrieve_vector` on each world's slice)."""
    vs = empty_vectors(2, 2, 3, 2, 4, np.ones(2, np.float32), NO_LATTICE, 0, 0)
    insert_case(*cb(world(vs, 1), 0), np.array([1.0, 1.0], np.float32), -1, 3, 0.5, 1.0)
    slots = [[retrieve_vector(world(vs, b), n, -1, 2.0) for n in range(2)] for b in range(2)]
    assert slots == [[-1, -1], [0, -1]]
    assert retrieve_vector(world(vs, 1), 0, -1, 1.99) == -1  # 2.0 away: not within 1.99
    assert vs.action[1, 0, 0] == 3 and [stored(world(vs, b)) for b in range(2)] == [0, 1]
    with pytest.raises(ValueError, match="> 0"):
        check_weights(np.array([1.0, 0.0]), 2)
    with pytest.raises(ValueError, match="one value per feature"):
        check_weights(np.ones(3), 2)
    assert range_weights(np.array([0, -1, 0]), np.array([1, 1, 0])).tolist() == [1.0, 0.5, 1.0]


def test_case_message_bytes() -> None:
    """A vector case's size on the link (`comms.messages.vector_case`): its exact code (4 bytes)
    or its D float32 values, then a (1), tv and er (4 each)."""
    from dcbrl.comms.messages import vector_case

    assert vector_case(11, True).size_bytes == 13   # as the cell CASE message
    assert vector_case(10, False).size_bytes == 49  # 10 float32 + 1 + 4 + 4


def test_reuse_marks_counts_and_writes_the_code() -> None:
    """REUSE as the step does it: the reused case's message a^c = <o, a, tv, er, key>
    (`vectors.case_message`, o its exact code), then `learn_vectors` marks it used for REVISE,
    counts the use (the forgetting order) and lists the slot once for the episode's end."""
    layout = FeatureLayout(3, 3)
    vs = stores(2, 11, lattice=lattice_of(layout.start, layout.nvec), index_size=layout.size)
    key = np.arange(11, dtype=np.float32)
    insert_case(*cb(vs), key, 42, 3, 0.7, 12.0)
    message = np.zeros(KEY_FIELD + 11)
    case_message(vs, 0, 0, message)
    assert message.tolist() == [42.0, 3.0, 0.7, 12.0, *key.tolist()]
    acting, reused = np.ones(1, np.bool_), np.ones(1, np.bool_)
    for _ in range(2):
        vs.slot[0] = 0
        learn_vectors(vs, acting, reused, np.array([3]), np.array([42]))
    assert vs.used[0].tolist() == [True, False] and vs.uses[0].tolist() == [2, 0]
    assert vs.n_marked[0] == 1 and vs.marked[0, 0] == 0 and vs.slot_of[0, 42] == 0
    assert vs.tcb_n[0] == 0  # a reuse records no solver case
    learn_vectors(vs, np.zeros(1, np.bool_), reused, np.array([3]), np.array([42]))
    assert vs.uses[0, 0] == 2  # an agent not acting reuses nothing


def test_kernels_are_callable_from_another_kernel() -> None:
    """The training kernel will call the encoder and the case-base kernels from nopython code:
    a compiled loop that encodes, adopts and retrieves gives the same stores as Python calls."""
    import numba

    from dcbrl.envs.features import encode_agent, feature_index

    layout = FeatureLayout(4, 4, max_distance=3)
    w = range_weights(layout.start, layout.start + layout.nvec - 1)
    lattice = lattice_of(layout.start, layout.nvec)
    obstacles = np.zeros((1, 16), dtype=bool)
    obstacles[0, [5, 10]] = True

    @numba.njit
    def run(cb: tuple, cells: np.ndarray, start: np.ndarray, radix: np.ndarray) -> np.ndarray:
        keys, action, tv, er, uses, present, code, slot_of = cb
        vec = np.zeros(11, dtype=np.int64)
        found = np.empty(cells.shape[0], dtype=np.int64)
        for i in range(cells.shape[0]):
            encode_agent(cells[i], 15, obstacles, 0, 4, 4, 3, vec)
            c = feature_index(vec, start, radix)
            key = vec.astype(np.float32)
            adopt_at(keys, action, tv, er, uses, present, code, slot_of, lattice, 1, w, 1.0,
                     key, c, i % 4, float(i), 0.5)
            found[i] = nearest(keys, present, w, key, 1.0, c, slot_of, lattice, 1)[0]
        return found

    cells = np.arange(16)
    compiled = stores(6, 11, lattice=lattice, index_size=layout.size, ball=1, weights=w)
    found = run(cb(compiled), cells, layout.start, layout.radix)
    plain = stores(6, 11, lattice=lattice, index_size=layout.size, ball=1, weights=w)
    vecs = layout.encode(cells, np.full(16, 15), obstacles, 0)
    for i, vec in enumerate(vecs):
        key = vec.astype(np.float32)
        adopt(plain, 1.0, key, int(layout.index(vec)), i % 4, float(i))
        assert found[i] == nearest(plain.keys[0], plain.present[0], w, key, 1.0,
                                   int(layout.index(vec)), plain.slot_of[0], lattice, 1)[0]
        assert found[i] >= 0  # just adopted or matched within theta
    for a, b in zip(cb(compiled), cb(plain), strict=True):
        np.testing.assert_array_equal(a, b)
