"""What the kernels and the step-by-step API share: algorithm codes, the kernel's parameters
(`LearnParams`), a team's learned arrays (`TeamState`), one step's work arrays (`StepBuffers`),
and the `Learner` protocol of a team over B worlds (PettingZoo driver, replay).

Every structure is a NamedTuple, which numba compiles as a typed record: a kernel reads
``p.alpha``, never a position. Adding a parameter is adding one field (with its neutral default)
to `LearnParams` and one line to `learn_params`; adding a learned array is one field of
`TeamState` and one line of `Team.__init__` (`dcbrl.learners.team`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit
from dcbrl.arrays import F32, Bool, F, I, Table
from dcbrl.cbr.case_base import CaseStores
from dcbrl.cbr.cycle import TrustRules
from dcbrl.cbr.reputation import SenderTrust, TrustGate
from dcbrl.cbr.vectors import VectorStores
from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import MessageKind
from dcbrl.envs.keys import KeySpace
from dcbrl.errors import InputError
from dcbrl.learners.consensus import self_weight
from dcbrl.learners.params import (
    DCBRLParams,
    HystereticParams,
    LearnerParams,
    LenientParams,
    QParams,
)
from dcbrl.streams import UniformStream

#: Uniform draws per agent and step: explore?, which action, (DCBRL) CB?, (lenient) ignore?
N_UNIFORMS = 4


class Algorithm(IntEnum):
    """The kernel's algorithm codes: the baselines by their update rule, and DCBRL."""

    Q = 0  #: MA-QL: Q-learning [paper]
    HYSTERETIC = 1  #: MA-HQL [lit: Matignon et al. 2007]
    LENIENT = 2  #: MA-LQL [lit: Palmer et al. 2018]
    DCBRL = 3  #: DCBRL, whose problem solver learns by Q-learning [paper]


class LearnParams(NamedTuple):
    """Every parameter the kernels read (SPEC sections 3-4; `dcbrl.learners.params` documents
    each). A field an algorithm lacks keeps its default, which that algorithm never reads."""

    algorithm: int  #: an `Algorithm` code
    epsilon: float  #: exploration rate [ours] (LearnerParams.epsilon)
    alpha: float  #: learning rate [ours] (LearnerParams.alpha)
    gamma: float  #: discount factor [ours] (LearnerParams.gamma)
    epsilon_decay: float = 1.0  #: epsilon_e = max(epsilon_min, epsilon * decay^e) [ours, 6.2]
    epsilon_min: float = 0.0  #: the decayed epsilon's floor [ours, SPEC 6.2]
    safety: int = 0  #: a `Safety` code: which moves the action choice masks [ours, SPEC 6.3]
    hazard_ttl: int = 200  #: episodes a learned hazard stays masked [ours, SPEC 6.3]
    share: bool = False  #: broadcast each updated Q entry [paper] (QParams.share)
    w_self: float = 1.0  #: weight of Q_self in the blend [paper] (QParams.alpha1, consensus)
    alpha2: float = 0.0  #: weight of a shared Q value [paper] (QParams.alpha2)
    beta: float = 0.0  #: negative-TD learning rate [lit] (HystereticParams.beta)
    k: float = 0.0  #: leniency moderation K [ours] (LenientParams.k)
    nu: float = 1.0  #: temperature decay [ours] (LenientParams.nu)
    p_cb: float = 0.0  #: probability of trying the CB [ours] (DCBRLParams.p_cb)
    solver_only: bool = False  #: Q learns only after solver steps [ours] (DCBRLParams.q_update)
    share_cases: bool = False  #: broadcast each reused case a^c [paper] (DCBRLParams.share_cases)
    #: REVISE/RETAIN/removal trust values [ours; tv0 paper] (DCBRLParams.trust_*, tv0)
    trust: TrustRules = TrustRules(0.0, 0.0, 0.0, 0.0)
    #: the sender-trust defence [SPEC 6.4] (DCBRLParams.sender_trust, sender_trust_min)
    gate: TrustGate = TrustGate(False, 0.3)
    #: DCBRL retrieves by similarity over vector cases (`TeamState.vectors`) [SPEC 6.5]
    similar: bool = False
    #: RETRIEVE's distance bound; 0 is the exact match [SPEC 6.5] (DCBRLParams.theta)
    theta: float = 0.0


class Safety(IntEnum):
    """The kernel's codes of `LearnerParams.safety` (SPEC 6.3)."""

    NONE = 0  #: every action may be chosen (the paper)
    SENSED = 1  #: moves into an obstacle cell sensed now are masked
    LEARNED = 2  #: (o, a) pairs that hit an obstacle, here or at a teammate, are masked


def uses_vectors(p: LearnerParams, keys: KeySpace | None, n_obs: int) -> bool:
    """Whether DCBRL runs on vector cases with similarity retrieval (SPEC 6.5): with vector
    observations that are continuous, or with theta > 0 or a cb_capacity below O; else (cells,
    or features with theta = 0 and no capacity) one slot per observation, the exact match.
    Raises InputError for theta or cb_capacity without vector observations."""
    if not isinstance(p, DCBRLParams):
        return False
    wanted = p.theta > 0 or (p.cb_capacity is not None and p.cb_capacity < n_obs)
    if keys is None:
        if p.theta > 0 or p.cb_capacity is not None or p.feature_weights is not None:
            raise InputError(
                f"dcbrl: theta = {p.theta}, cb_capacity = {p.cb_capacity} and feature_weights "
                "apply to vector observations only (observation = \"features\" or a "
                "continuous-state world; SPEC 6.5); these observations are cell indices"
            )
        return False
    if p.feature_weights is not None and len(p.feature_weights) != keys.n_features:
        raise InputError(
            f"dcbrl: feature_weights has {len(p.feature_weights)} values, but the observation "
            f"has {keys.n_features} features"
        )
    return wanted or not keys.discrete


#: DCBRL's defences whose case messages carry their finder (SPEC 6.4 [ours])
FINDER = ("beta-finder", "beta-finder-both", "beta-finder-purge", "beta-finder-first",
          "beta-finder-signed")
#: the finder defences whose finder is judged by its first-hand reputation alone, the relaying
#: sender charged for the evidence (as beta-filter charges it)
FIRST_HAND = ("beta-finder-first", "beta-finder-signed")
#: the finder defences that charge the relaying sender (with or instead of the finder)
CHARGE_RELAYER = ("beta-finder-both", "beta-finder-purge", *FIRST_HAND)
#: the defences that judge each delivery on its own (beta-filter's rules)
FILTER = ("beta-filter", *FINDER)
#: the defences whose threshold is relative to the median reputation of the receiver's senders
RELATIVE = ("beta-median", *FILTER)


def trust_gate(p: QParams | DCBRLParams, case_min: float,
               values: tuple[float, float] | None = None) -> TrustGate:
    """The kernel's `TrustGate` of a learner's `sender_trust` defence (SPEC 6.4; the rules in
    `dcbrl.cbr.reputation`); `case_min`, a merged case's least tv (DCBRL's trust_min; 0 for the
    baselines, which merge no case); `values`, the Q-entries' allowed range (None: unbounded)."""
    kind = p.sender_trust
    lo, hi = values or (-math.inf, math.inf)
    return TrustGate(beta=kind != "none", trust_min=p.sender_trust_min,
                     bound=kind in ("beta-bound", "beta-agree", *RELATIVE), case_min=case_min,
                     tolerance=p.sender_trust_tolerance,
                     agree=isinstance(p, DCBRLParams) and kind in ("beta-agree", *RELATIVE),
                     relative=kind in RELATIVE, ratio=p.sender_trust_ratio,
                     forget=p.sender_trust_forget, filter=kind in FILTER, value_lo=lo,
                     value_hi=hi, finder=kind in FINDER,
                     charge_finder=kind in ("beta-finder", "beta-finder-both")
                     or kind not in FINDER,  # (the default where it is never read)
                     charge_relayer=kind in CHARGE_RELAYER, first_hand=kind in FIRST_HAND,
                     signed=kind == "beta-finder-signed")


def learn_params(algorithm: Algorithm, p: LearnerParams, similar: bool = False) -> LearnParams:
    """The kernel's parameters of `algorithm` from its validated `LearnerParams`; `similar`:
    DCBRL retrieves by similarity over vector cases (`uses_vectors`)."""
    out = LearnParams(int(algorithm), p.epsilon, p.alpha, p.gamma, p.epsilon_decay,
                      p.epsilon_min, int(SAFETY[p.safety]), p.hazard_ttl)
    if isinstance(p, QParams):
        out = out._replace(share=p.share, w_self=self_weight(p.alpha1, p.consensus),
                           alpha2=p.alpha2,
                           gate=trust_gate(p, 0.0, p.sender_trust_values))
    if isinstance(p, HystereticParams):
        out = out._replace(beta=p.beta)
    if isinstance(p, LenientParams):
        out = out._replace(k=p.k, nu=p.nu)
    if isinstance(p, DCBRLParams):
        out = out._replace(p_cb=p.p_cb, solver_only=p.q_update == "solver-only",
                           share_cases=p.share_cases,
                           trust=TrustRules(p.trust_up, p.trust_down, p.trust_min, p.tv0,
                                            p.merge_shared == "always", p.outcome == "own"),
                           gate=trust_gate(p, p.trust_min),
                           similar=similar, theta=p.theta)
    return out


class TeamState(NamedTuple):
    """A team's learned arrays: [B, N, ...] in a learner, [N, ...] for one world (`world`)."""

    q: Table  #: Q[o, a] of each agent, starting at 0 [ours]
    temperature: F  #: lenient T(s, a) (MA-LQL; [1, 1, 1] per world for the others)
    cases: CaseStores  #: CB, used, TCB, TCB_others (DCBRL; O = 0 for the others)
    episodes: I  #: [1] training episodes ended (epsilon_e and hazard ages, SPEC 6.2-6.3)
    hazard: I  #: [N, O, A] episode a hit at (o, a) was last confirmed, -1: none (O = 0 unless
    #: safety = "learned")
    trust: SenderTrust  #: per-sender reputation and case origins [SPEC 6.4] (DCBRL)
    vectors: VectorStores  #: vector cases, with similarity retrieval [SPEC 6.5] (else C = 0)


class Transition(NamedTuple):
    """One step's transitions (s, a, r, s', absorbing) of one world's agents, arrays [N]."""

    obs: I
    actions: I
    rewards: F
    next_obs: I
    absorbing: Bool
    hit: Bool  #: the move went into an obstacle


class StepBuffers(NamedTuple):
    """One step's work arrays ([B, N, ...] in a learner, [N, ...] per world)."""

    actions: I  #: a^p
    reused: Bool  #: DCBRL: the action came from a CB case
    update: Bool  #: whose Q-table learns this step
    new_q: F  #: the updated Q(s, a), before rounding to the table's dtype
    send: Bool  #: who broadcasts its message this step
    message: F  #: [N, fields] a^c (a case) or the shared (o, a, Q)
    allowed: Bool  #: [N, A] the moves the safety mask leaves (all True with safety "none")
    #: [N, A] the moves the mask allows at s', where the TD target's max runs (SPEC 6.3)
    next_allowed: Bool
    hazard_send: Bool  #: who broadcasts a new hazard this step (safety "learned")
    hazard_message: F  #: [N, 2] the new hazard (o, a) (`comms.messages.HAZARD`)
    interventions: I  #: [1] choices the mask changed this episode


@jit
def new_buffers(n_agents: int, n_actions: int, fields: int) -> StepBuffers:
    """Zeroed step buffers of one world (every move allowed): the one builder, called by the
    compiled loop per world and by `batch_buffers` for a learner's B worlds."""
    return StepBuffers(np.zeros(n_agents, np.int64), np.zeros(n_agents, np.bool_),
                       np.zeros(n_agents, np.bool_), np.zeros(n_agents),
                       np.zeros(n_agents, np.bool_), np.zeros((n_agents, fields)),
                       np.ones((n_agents, n_actions), np.bool_),
                       np.ones((n_agents, n_actions), np.bool_), np.zeros(n_agents, np.bool_),
                       np.zeros((n_agents, 2)), np.zeros(1, np.int64))


def batch_buffers(n_worlds: int, n_agents: int, n_actions: int, fields: int) -> StepBuffers:
    """[B, N, ...] step buffers of a learner's B worlds: `new_buffers`' arrays (run as Python:
    nothing to compile for the step-by-step API), one copy per world."""
    one = getattr(new_buffers, "py_func", new_buffers)(n_agents, n_actions, fields)
    return StepBuffers(*(np.repeat(x[None], n_worlds, axis=0) for x in one))


#: `LearnerParams.safety` by name.
SAFETY = {"none": Safety.NONE, "sensed": Safety.SENSED, "learned": Safety.LEARNED}

T = TypeVar("T")


def world(tree: T, b: int) -> T:
    """World b's slice of every array of a (nested) NamedTuple of [B, ...] arrays."""
    node: Any = tree
    if node is None:
        return None  # type: ignore[return-value]
    if isinstance(node, np.ndarray):
        return node[b]  # type: ignore[no-any-return]
    return type(node)(*(world(x, b) for x in node))  # type: ignore[no-any-return]


@dataclass(frozen=True)
class Outgoing:
    """The messages a team sends this step: at most one per agent, ``payload`` [B, N, F]."""

    mask: Bool
    payload: F


class Learner(Protocol):
    """A team of N learning agents in each of B worlds; every method works on all of them.

    `dcbrl.experiments.loop.train` reads `algorithm`, `kernel_params`, `team` and `uniforms`
    and runs the same per-world step (`dcbrl.learners.step`) in its compiled loop.
    """

    algorithm: Algorithm
    message: MessageKind
    params: LearnerParams
    kernel_params: LearnParams
    team: TeamState
    uniforms: UniformStream

    def act(self, obs: I, acting: Bool, allowed: Bool | None = None, keys: F32 | None = None
            ) -> I:
        """Actions a^p [B, N] for observations o^p [B, N]; only `acting` agents' actions count;
        `allowed` [B, N, A] the sensed safety mask (SPEC 6.3); `keys` [B, N, D] the same o^p as
        vectors (SPEC 6.5: DCBRL's similarity retrieval; none: decoded from discrete codes)."""
        ...

    def learn(self, obs: I, actions: I, rewards: F, next_obs: I, absorbing: Bool, acting: Bool,
              hit: Bool | None = None, next_allowed: Bool | None = None) -> Outgoing:
        """Learn from the transitions (s, a, r, s', absorbing) of the acting agents; `hit`
        [B, N] marks moves into an obstacle (learned hazards); `next_allowed` [B, N, A] is the
        sensed mask at s' (SPEC 6.3: the TD target's max runs over it)."""
        ...

    def receive(self, delivery: Delivery) -> None:
        """Take in the messages the channel delivered this step."""
        ...

    def hazards(self) -> Outgoing:
        """The new hazards of the last `learn` (safety "learned"), to send to every agent."""
        ...

    def receive_hazards(self, delivery: Delivery) -> None:
        """Take in the hazards the channel delivered this step."""
        ...

    def interventions(self) -> I:
        """[B] choices the safety mask changed since the last `reset_interventions`."""
        ...

    def reset_interventions(self, worlds: Bool) -> None:
        """Zero the intervention counts of the worlds in the mask [B]."""
        ...

    def end_episodes(self, worlds: I, success: Bool, returns: F, reached: Bool | None = None,
                     failure: Bool | None = None) -> None:
        """End-of-episode work for the worlds (indices) whose episode ended; returns [len, N];
        reached [len, N] and failure [len] give outcome "own" (SPEC 6.6) its per-agent success."""
        ...

    def case_base_size(self) -> I:
        """[B] number of stored cases over the team (0 for learners without a case base)."""
        ...

    def state(self) -> dict[str, NDArray[np.generic]]:
        """The learned arrays, by name, for saving."""
        ...

    def load_state(self, arrays: dict[str, NDArray[np.generic]]) -> None:
        """Restore arrays saved by `state` (shapes already checked)."""
        ...
