"""Similarity retrieval and the vector case base (SPEC 6.5): the compiled kernels against plain
references, the theta gate, the capacity's forgetting order, and the exact-code index against
brute force."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dcbrl.cbr.similarity import (
    EVICTED,
    INSERTED,
    KEPT,
    NO_LATTICE,
    REPLACED,
    VectorCases,
    adopt_vector,
    ball_size,
    case_message_bytes,
    check_weights,
    forget_untrusted,
    insert_case,
    lattice_of,
    nearest,
    nearest_brute,
    range_weights,
    reuse_vector,
    theta_bound,
    victim,
)
from dcbrl.envs.features import FeatureLayout

NO_INDEX = np.zeros(0, dtype=np.int32)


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


def store(capacity: int, d: int, index_size: int = 0) -> tuple[np.ndarray, ...]:
    cb = VectorCases.empty(1, 1, capacity, d, index_size)
    return cb.agent(0, 0)


def test_capacity_forgets_lowest_trust_then_least_used_then_lowest_slot() -> None:
    keys, action, tv, er, uses, present, code, slot_of = store(3, 1)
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
    outcome = adopt_vector(keys, action, tv, er, uses, present, code, slot_of, NO_LATTICE, 0,
                           np.ones(1, np.float32), 0.5, np.array([100.0], np.float32), -1, 8,
                           0.0, 0.5)
    assert outcome == EVICTED and keys[0, 0] == 100.0 and tv[0] == 0.5 and present.all()


def test_adoption_replaces_within_theta_else_inserts() -> None:
    keys, action, tv, er, uses, present, code, slot_of = store(4, 2)
    w = np.ones(2, dtype=np.float32)

    def adopt(key: list[float], a: int, reward: float, theta: float = 1.0) -> int:
        return int(adopt_vector(keys, action, tv, er, uses, present, code, slot_of, NO_LATTICE,
                                0, w, theta, np.array(key, np.float32), -1, a, reward, 0.5))

    assert adopt([0, 0], 1, 10.0) == INSERTED
    assert adopt([0, 1], 2, 5.0) == KEPT        # within theta of [0, 0], lower er
    assert adopt([0, 1], 3, 20.0) == REPLACED   # higher er: replaces it, key and all
    assert present.sum() == 1 and keys[:, 0].tolist() == [0, 1] and action[0] == 3
    assert adopt([3, 3], 4, 0.0) == INSERTED    # nothing within theta: a new case
    assert adopt([3, 3], 5, 1.0, theta=0.0) == REPLACED
    assert present.sum() == 2
    tv[:] = [0.9, 0.2, 0.5, 0.5]
    assert forget_untrusted(present, tv, code, slot_of, 0.3) == 1 and present.tolist() == [
        True, False, False, False]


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
    """The same adoptions with and without the index give the same stores, and every retrieval
    path (exact hit, lattice walk, brute force) the same answer."""
    layout = FeatureLayout(5, 5, max_distance=2)
    w = range_weights(layout.start, layout.start + layout.nvec - 1)
    lattice = lattice_of(layout.start, layout.nvec)
    np.testing.assert_array_equal(lattice[2], layout.radix)
    ball = int(ball_size(lattice, w, theta, 1 << 20))
    with_index = VectorCases.empty(1, 1, capacity, 11, layout.size)
    brute = VectorCases.empty(1, 1, capacity, 11, 0)
    keys, codes = features_and_codes(layout, [c for c, _, _ in cases])
    for i, (_, a, reward) in enumerate(cases):
        outcomes = [
            adopt_vector(*with_index.agent(0, 0), lattice, ball, w, theta, keys[i],
                         int(codes[i]), a, float(reward), 0.5),
            adopt_vector(*brute.agent(0, 0), NO_LATTICE, 0, w, theta, keys[i], -1, a,
                         float(reward), 0.5),
        ]
        assert outcomes[0] == outcomes[1]
    np.testing.assert_array_equal(with_index.present, brute.present)
    np.testing.assert_array_equal(with_index.keys, brute.keys)
    # the index holds exactly the present keys' codes, and they are distinct
    held = with_index.present[0, 0]
    assert sorted(np.flatnonzero(with_index.slot_of[0, 0] >= 0).tolist()) == sorted(
        with_index.code[0, 0][held].tolist())
    assert len(set(with_index.code[0, 0][held].tolist())) == int(held.sum())
    qkeys, qcodes = features_and_codes(layout, queries)
    ik, ip, islot = with_index.keys[0, 0], with_index.present[0, 0], with_index.slot_of[0, 0]
    for q, qc in zip(qkeys, qcodes, strict=True):
        expected = reference_nearest(brute.keys[0, 0], brute.present[0, 0], w, q, theta)
        assert nearest(brute.keys[0, 0], brute.present[0, 0], w, q, theta, -1, NO_INDEX,
                       NO_LATTICE, 0)[0] == expected
        assert nearest(ik, ip, w, q, theta, int(qc), islot, lattice, ball)[0] == expected
        # the lattice walk forced (ball 1: used whatever the capacity)
        assert nearest(ik, ip, w, q, theta, int(qc), islot, lattice, 1)[0] == expected


def test_ball_size_counts_lattice_points() -> None:
    """Hand count in a 2-feature space of 5 x 5 values, weights 1: the L1 ball of radius 1 about
    the centre has 5 points, radius 2 has 13; theta 0 is one point; infinity the whole space."""
    lattice = lattice_of(np.array([0, 0]), np.array([5, 5]))
    w = np.ones(2, dtype=np.float32)
    assert [int(ball_size(lattice, w, t, 1000)) for t in (0.0, 1.0, 2.0, np.inf)] == [
        1, 5, 13, 25]
    assert int(ball_size(lattice, w, np.inf, 10)) == 11  # counted up to limit + 1


def test_batched_retrieve_and_input_checks() -> None:
    cb = VectorCases.empty(2, 2, 3, 2)
    keys, action, tv, er, uses, present, code, slot_of = cb.agent(1, 0)
    insert_case(keys, action, tv, er, uses, present, code, slot_of,
                np.array([1.0, 1.0], np.float32), -1, 3, 0.5, 1.0)
    q = np.zeros((2, 2, 2), dtype=np.float32)
    found, act, slot = cb.retrieve(q, np.full((2, 2), -1), np.ones(2), theta=2.0)
    assert found.tolist() == [[False, False], [True, False]]
    assert act[1, 0] == 3 and slot[1, 0] == 0 and cb.size().tolist() == [0, 1]
    with pytest.raises(ValueError, match="> 0"):
        check_weights(np.array([1.0, 0.0]), 2)
    with pytest.raises(ValueError, match="one value per feature"):
        check_weights(np.ones(3), 2)
    with pytest.raises(ValueError, match="cb_capacity"):
        VectorCases.empty(1, 1, 0, 2)
    assert range_weights(np.array([0, -1, 0]), np.array([1, 1, 0])).tolist() == [1.0, 0.5, 1.0]


def test_case_message_bytes() -> None:
    assert case_message_bytes(11, exact_code=True) == 13   # as the cell CASE message
    assert case_message_bytes(10, exact_code=False) == 49  # 10 float32 + 1 + 4 + 4


def test_reuse_marks_counts_and_writes_the_code() -> None:
    keys, action, tv, er, uses, present, code, slot_of = store(2, 11, FeatureLayout(3, 3).size)
    insert_case(keys, action, tv, er, uses, present, code, slot_of, np.zeros(11, np.float32),
                42, 3, 0.7, 12.0)
    used = np.zeros(2, dtype=bool)
    message = np.zeros(4)
    assert reuse_vector(action, tv, er, uses, used, code, 0, message) == 3
    assert reuse_vector(action, tv, er, uses, used, code, 0, message) == 3
    assert used.tolist() == [True, False] and uses[0] == 2 and slot_of[42] == 0
    assert message.tolist() == [42.0, 3.0, 0.7, 12.0]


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
            adopt_vector(keys, action, tv, er, uses, present, code, slot_of, lattice, 1, w, 1.0,
                         key, c, i % 4, float(i), 0.5)
            found[i] = nearest(keys, present, w, key, 1.0, c, slot_of, lattice, 1)[0]
        return found

    cells = np.arange(16)
    compiled = VectorCases.empty(1, 1, 6, 11, layout.size)
    found = run(compiled.agent(0, 0), cells, layout.start, layout.radix)
    plain = VectorCases.empty(1, 1, 6, 11, layout.size)
    vecs = layout.encode(cells, np.full(16, 15), obstacles, 0)
    for i, vec in enumerate(vecs):
        key = vec.astype(np.float32)
        adopt_vector(*plain.agent(0, 0), lattice, 1, w, 1.0, key, int(layout.index(vec)), i % 4,
                     float(i), 0.5)
        assert found[i] == nearest(plain.keys[0, 0], plain.present[0, 0], w, key, 1.0,
                                   int(layout.index(vec)), plain.slot_of[0, 0], lattice, 1)[0]
        assert found[i] >= 0  # just adopted or matched within theta
    for a, b in zip(compiled.agent(0, 0), plain.agent(0, 0), strict=True):
        np.testing.assert_array_equal(a, b)
