"""The four learner teams' step-by-step API over B worlds (`base.Learner`): each method runs the
per-world step of `dcbrl.learners.step` for every world, the code the training kernel runs.

`Team` holds a `TeamState` [B, N, ...]; the classes differ in their algorithm code, message kind
and saved arrays: DCBRL (CB, TCB, TCB_others and a Q-table per agent) and the MA-QL, MA-HQL and
MA-LQL baselines (a Q-table, and MA-LQL's temperatures).
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from dcbrl.arrays import F32, Bool, F, I, Table
from dcbrl.cbr.case_base import CaseBase, NewCases, Received, empty_stores, size
from dcbrl.cbr.reputation import empty_trust
from dcbrl.cbr.similarity import (
    BALL_COST,
    NO_LATTICE,
    ball_size,
    check_weights,
    lattice_of,
    range_weights,
)
from dcbrl.cbr.vectors import VectorStores, empty_vectors
from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import CASE, Q_VALUE, MessageKind, vector_case, with_finder
from dcbrl.envs.keys import KeySpace
from dcbrl.learners.base import (
    N_UNIFORMS,
    Algorithm,
    Outgoing,
    StepBuffers,
    TeamState,
    Transition,
    batch_buffers,
    learn_params,
    uses_vectors,
    world,
)
from dcbrl.learners.params import (
    DCBRLParams,
    HystereticParams,
    LearnerParams,
    LenientParams,
    QParams,
    for_vectors,
)
from dcbrl.learners.step import (
    act_world,
    end_world,
    learn_world,
    receive_hazards_world,
    receive_world,
)
from dcbrl.streams import UniformStream

#: Entries of an episode's TCB and TCB_others per agent with vector cases: its distinct keys
#: beyond are not recorded [ours; a grid episode's agent visits far fewer distinct states].
TCB_SIZE = 1024
#: Default cb_capacity with continuous keys, which have no count of observations [ours].
CONTINUOUS_CAPACITY = 4096


def no_vectors(n_worlds: int, n_agents: int) -> VectorStores:
    """The zero-sized vector stores of a team without similarity retrieval."""
    return empty_vectors(n_worlds, n_agents, 0, 0, 0, np.zeros(0, np.float32), NO_LATTICE, 0, 0)


def vector_stores(p: DCBRLParams, keys: KeySpace, n_worlds: int, n_agents: int, n_obs: int
                  ) -> VectorStores:
    """Empty vector case bases (SPEC 6.5): C = cb_capacity (default O, or `CONTINUOUS_CAPACITY`
    for continuous keys) cases per agent, the
    feature weights (default `range_weights`), and for discrete keys the exact-code index."""
    default = n_obs if keys.discrete else CONTINUOUS_CAPACITY
    capacity = p.cb_capacity if p.cb_capacity is not None else default
    weights = (range_weights(keys.low, keys.high) if p.feature_weights is None
               else check_weights(np.array(p.feature_weights), keys.n_features))
    lattice, size, ball = NO_LATTICE, 0, 0
    if keys.nvec is not None:
        lattice, size = lattice_of(keys.low.astype(np.int64), keys.nvec), keys.size
        if p.theta > 0:
            ball = ball_size(lattice, weights, p.theta, capacity // BALL_COST)
    return empty_vectors(n_worlds, n_agents, capacity, keys.n_features,
                         min(TCB_SIZE, capacity), weights, lattice, size, ball)


class Team:
    """A team of N agents in each of B worlds, learning by `algorithm`."""

    algorithm: ClassVar[Algorithm]
    message: MessageKind  #: the kind of message sent (vector cases set their own)
    #: the arrays `state` saves, by name (`_arrays` maps each name to its TeamState array)
    saved: ClassVar[tuple[str, ...]] = ("q",)

    def __init__(
        self,
        params: LearnerParams,
        n_agents: int,
        n_obs: int,
        n_actions: int,
        generators: list[np.random.Generator],
        keys: KeySpace | None = None,
    ) -> None:
        """`keys`: the vector form of the observations (SPEC 6.5; DCBRL's similarity retrieval
        reads it, the baselines' tables use the row o^p only); with it, share_scope defaults
        to "all" (`params.for_vectors`, SPEC 6.5): `self.params` are the parameters in force."""
        if keys is not None:
            params = for_vectors(params)
        self.params = params
        self.key_space = keys
        similar = uses_vectors(params, keys, n_obs)
        self.kernel_params = learn_params(self.algorithm, params, similar)
        b = self.n_worlds = len(generators)
        shape = (b, n_agents, n_obs, n_actions)
        temperature = (np.full(shape, params.t0) if isinstance(params, LenientParams)
                       else np.ones((b, 1, 1, 1)))
        slots = n_obs if self.algorithm == Algorithm.DCBRL and not similar else 0
        vectors = (vector_stores(params, keys, b, n_agents, n_obs)
                   if similar and isinstance(params, DCBRLParams) and keys is not None
                   else no_vectors(b, n_agents))
        hazard_obs = n_obs if params.safety == "learned" else 0
        self.team = TeamState(np.zeros(shape, dtype=params.dtype), temperature,
                              empty_stores((b, n_agents, slots)), np.zeros((b, 1), np.int64),
                              np.full((b, n_agents, hazard_obs, n_actions), -1, np.int64),
                              empty_trust((b,), n_agents, max(slots, vectors.present.shape[2])),
                              vectors)
        if similar and keys is not None:
            self.message = vector_case(keys.n_features, keys.discrete)
        gate = self.kernel_params.gate
        if gate.finder:  # SPEC 6.4, "beta-finder": + the finder, 1 byte (+ its signature)
            self.message = with_finder(self.message, gate.signed)
        self.uniforms = UniformStream(generators, (n_agents, N_UNIFORMS))
        self._u = np.zeros((b, n_agents, N_UNIFORMS))
        self._no_keys = np.zeros((n_agents, 0), np.float32)  # observations without a vector
        self._buf = batch_buffers(b, n_agents, n_actions, len(self.message.fields))

    # Each world's views of the state and the buffers, made once, on the step-by-step API's
    # first use (`train` slices the team itself; their arrays are only written, never
    # replaced): slicing them per call was most of a driver step's Python.
    @functools.cached_property
    def _worlds(self) -> list[TeamState]:
        return [world(self.team, w) for w in range(self.n_worlds)]

    @functools.cached_property
    def _bufs(self) -> list[StepBuffers]:
        return [world(self._buf, w) for w in range(self.n_worlds)]

    def __getstate__(self) -> dict[str, Any]:
        """A copy's or a pickle's state, without the views: copied, they would be arrays of
        their own, no longer the copy's state (`copy.deepcopy` of a learner, as greedy
        evaluation makes); the copy makes its own on first use."""
        state = self.__dict__.copy()
        state.pop("_worlds", None)
        state.pop("_bufs", None)
        return state

    @property
    def q(self) -> Table:
        """Q[b, n, o, a]."""
        return self.team.q

    def act(self, obs: I, acting: Bool, allowed: Bool | None = None, keys: F32 | None = None
            ) -> I:
        """`allowed` [B, N, A]: the sensed safety mask (`GridWorlds.sensed_mask`), read when
        safety is "sensed"; learned hazards are masked by the step itself (SPEC 6.3). `keys`
        [B, N, D]: the observations as vectors (SPEC 6.5), needed by similarity retrieval on a
        continuous world (discrete features are decoded from obs)."""
        self._u = self.uniforms.next()
        self._buf.allowed[...] = (True if allowed is None or self.params.safety != "sensed"
                                  else allowed)
        vectors = self.kernel_params.similar
        if vectors and keys is None and not (self.key_space and self.key_space.discrete):
            raise ValueError("act: similarity retrieval on continuous observations needs keys")
        k = None if keys is None or not vectors else np.ascontiguousarray(keys, np.float32)
        for b in range(self.n_worlds):
            act_world(self.kernel_params, self._worlds[b], obs[b],
                      self._no_keys if k is None else k[b], acting[b], self._u[b], self._bufs[b])
        return self._buf.actions.copy()

    def learn(self, obs: I, actions: I, rewards: F, next_obs: I, absorbing: Bool, acting: Bool,
              hit: Bool | None = None, next_allowed: Bool | None = None) -> Outgoing:
        """`hit` [B, N]: whose move went into an obstacle (safety "learned"; default none).
        `next_allowed` [B, N, A]: the sensed mask at s' (`GridWorlds.sensed_mask` after the
        step), where the TD target's max runs under safety "sensed" (SPEC 6.3); learned hazards
        are masked by the step itself."""
        self._buf.actions[...] = actions
        self._buf.next_allowed[...] = (True if next_allowed is None
                                       or self.params.safety != "sensed" else next_allowed)
        hits = np.zeros(acting.shape, bool) if hit is None else hit
        for b in range(self.n_worlds):
            tr = Transition(obs[b], actions[b], rewards[b], next_obs[b], absorbing[b], hits[b])
            learn_world(self.kernel_params, self._worlds[b], tr, acting[b], self._u[b],
                        self._bufs[b])
        return Outgoing(self._buf.send.copy(), self._buf.message.copy())

    def receive(self, delivery: Delivery) -> None:
        for b in range(self.n_worlds):
            receive_world(self.kernel_params, self._worlds[b], delivery.received[b],
                          delivery.payload[b])

    def hazards(self) -> Outgoing:
        """The new hazards (o, a) [B, N, 2] of the last `learn` (safety "learned"), to send to
        every agent as `comms.messages.HAZARD` messages."""
        return Outgoing(self._buf.hazard_send.copy(), self._buf.hazard_message.copy())

    def receive_hazards(self, delivery: Delivery) -> None:
        """Take in delivered hazards: each receiver masks them from now on."""
        for b in range(self.n_worlds):
            receive_hazards_world(self.kernel_params, self._worlds[b], delivery.received[b],
                                  delivery.payload[b])

    def end_episodes(self, worlds: I, success: Bool, returns: F, reached: Bool | None = None,
                     failure: Bool | None = None) -> None:
        """`reached` [len, N] (who is at its own target) and `failure` [len] (an obstacle was
        hit) give outcome "own" its per-agent success; without them every agent's outcome is
        the team's `success`."""
        for i, b in enumerate(worlds):
            own = np.full(returns.shape[1], bool(success[i])) if reached is None else reached[i]
            failed = False if reached is None or failure is None else bool(failure[i])
            end_world(self.kernel_params, self._worlds[int(b)], bool(success[i]), own,
                      failed, returns[i])

    def interventions(self) -> I:
        """[B] choices the safety mask changed since the last `reset_interventions`."""
        return self._buf.interventions[:, 0].copy()

    def reset_interventions(self, worlds: Bool) -> None:
        """Zero the intervention counts of the given worlds (their episode ended)."""
        self._buf.interventions[worlds] = 0

    def case_base_size(self) -> I:
        vector: I = self.team.vectors.present.sum(axis=(1, 2)).astype(np.int64)
        return size(self.team.cases.cb) + vector

    def _arrays(self) -> dict[str, NDArray[Any]]:
        cb, vs, trust = self.team.cases.cb, self.team.vectors, self.team.trust
        return {"q": self.team.q, "temperature": self.team.temperature,
                "cb_present": cb.present, "cb_action": cb.action, "cb_tv": cb.tv, "cb_er": cb.er,
                "vcb_keys": vs.keys, "vcb_action": vs.action, "vcb_tv": vs.tv, "vcb_er": vs.er,
                "vcb_uses": vs.uses, "vcb_present": vs.present, "vcb_code": vs.code,
                "trust_up": trust.up, "trust_down": trust.down, "trust_origin": trust.origin,
                "trust_finder": trust.finder, "trust_first_up": trust.first_up,
                "trust_first_down": trust.first_down}

    def saved_names(self) -> tuple[str, ...]:
        """The names `state` saves."""
        return self.saved

    def state(self) -> dict[str, NDArray[Any]]:
        arrays = self._arrays()
        return {name: arrays[name] for name in self.saved_names()}

    def load_state(self, arrays: dict[str, NDArray[Any]]) -> None:
        mine = self._arrays()
        for name in self.saved_names():
            mine[name][...] = arrays[name]


class IndependentQ(Team):
    """MA-QL: each agent's own epsilon-greedy Q-table, updated by Q-learning, entries shared."""

    algorithm = Algorithm.Q
    message = Q_VALUE
    params: QParams
    #: the Q-table and the sender reputation of the Q-entries (SPEC 6.4)
    saved: ClassVar[tuple[str, ...]] = ("q", "trust_up", "trust_down")


class HystereticQ(IndependentQ):
    """MA-HQL: alpha for non-negative TD errors, beta for negative ones."""

    algorithm = Algorithm.HYSTERETIC
    params: HystereticParams


class LenientQ(IndependentQ):
    """MA-LQL: negative TD errors ignored with probability 1 - exp(-K T(s,a)); T decays."""

    algorithm = Algorithm.LENIENT
    params: LenientParams
    saved = ("q", "temperature", "trust_up", "trust_down")

    @property
    def temperature(self) -> F:
        """T[b, n, s, a]."""
        return self.team.temperature


class DCBRL(Team):
    """A DCBRL team in each of B worlds: CB, TCB, TCB_others and a Q-table per agent."""

    algorithm = Algorithm.DCBRL
    message = CASE
    params: DCBRLParams
    saved = ("q", "cb_present", "cb_action", "cb_tv", "cb_er")
    #: with similarity retrieval (SPEC 6.5): the vector CB instead of the slots
    saved_vectors = ("q", "vcb_keys", "vcb_action", "vcb_tv", "vcb_er", "vcb_uses", "vcb_present",
                     "vcb_code")
    #: the sender reputation (SPEC 6.4), each case's sender and finder, and the first-hand
    #: reputation ("beta-finder-first", "beta-finder-signed"), saved with either
    saved_trust = ("trust_up", "trust_down", "trust_origin", "trust_finder", "trust_first_up",
                   "trust_first_down")

    def saved_names(self) -> tuple[str, ...]:
        cases = self.saved_vectors if self.kernel_params.similar else self.saved
        return cases + self.saved_trust

    def load_state(self, arrays: dict[str, NDArray[Any]]) -> None:
        """Restore the state, then rebuild the vector CB's exact-code index from its codes."""
        super().load_state(arrays)
        vs = self.team.vectors
        vs.slot_of[...] = -1
        if vs.slot_of.shape[2] > 0:
            b, n, c = np.nonzero(vs.present & (vs.code >= 0))
            vs.slot_of[b, n, vs.code[b, n, c]] = c.astype(np.int32)

    @property
    def vectors(self) -> VectorStores:
        """The vector case stores (similarity retrieval, SPEC 6.5; C = 0 without)."""
        return self.team.vectors

    @property
    def cb(self) -> CaseBase:
        return self.team.cases.cb

    @property
    def used(self) -> Bool:
        return self.team.cases.used

    @property
    def tcb(self) -> NewCases:
        return self.team.cases.tcb

    @property
    def others(self) -> Received:
        return self.team.cases.others
