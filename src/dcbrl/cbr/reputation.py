"""The sender-trust defence (SPEC 6.4): a beta reputation per (receiver, sender) [lit: Josang and
Ismail 2002, the beta reputation system].

Each receiver counts, per sender, the REVISE outcomes of the CB cases it adopted from that sender:
r (revised up, a success) and s (revised down, a failure); the sender's reputation is
(r + 1) / (r + s + 2), 0.5 before any outcome (the paper's tv0). With ``sender_trust = "beta"`` a
received case is collected and merged only while its sender's reputation is at least
``sender_trust_min``, and it enters the CB with tv0 = that reputation. The counts, the origin of
every CB case and the first episode each sender fell below the threshold are kept whatever the
defence (they change no decision under "none"), for the study's metrics.

Two rules decide "below the threshold" (`distrusted`):

- ``beta`` (SPEC 6.4): the posterior mean (r + 1) / (r + s + 2) < sender_trust_min. Two failures
  and no success already make 1/4 < 0.3, so an honest sender whose first adopted cases happen to
  be used in failed episodes is judged on two observations.
- ``beta-bound`` [ours, after Teacy et al. 2006, TRAVOS, which weighs a Beta reputation by the
  confidence its evidence gives]: distrust only when the evidence makes it probable, i.e. the
  posterior Beta(r + 1, s + 1) puts at least `CONFIDENCE` of its mass below sender_trust_min
  (its upper 95 % credible bound is below the threshold). With no success that takes 8 failures
  at 0.3 (1 - 0.7^9 >= 0.95). tv0 is the posterior mean, raised to the case removal threshold
  `trust_min` of SPEC 4 step 8 (`TrustGate.case_min`): a sender the rule still trusts may have a
  mean below sender_trust_min, and its case would otherwise be removed in the step that merged
  it (after replacing the receiver's own).
- ``beta-agree`` [ours]: the rule of "beta-bound", with more evidence: besides the outcomes,
  every received case <o, a> counts r when a is the receiver's own clear greedy action at o (its
  problem solver's Q[o, :], best by more than `TrustGate.tolerance`), s when it is another, and
  nothing where the receiver has no clear preference (no experience of o, or Q still small). A
  receiver does not need to adopt a case to judge it, so a distrusted honest sender keeps being
  heard and can be trusted again.
- ``beta-median`` [ours, after the median rules of Byzantine-robust federated learning (Yin et
  al. 2018; FedPG-BR, Fan et al. 2021), which hold while fewer than half the senders lie]: the
  evidence of "beta-agree" (DCBRL) or of the Q-entries (baselines), and the bound rule, but
  against a threshold of the receiver's own: `TrustGate.ratio` times the median reputation of
  all its senders. A liar is judged against what the receiver's honest majority earns, not
  against a fixed 0.3 that an honest sender may fall below early or a liar may stay above.

- ``beta-filter`` [ours, after the robust aggregation of Byzantine-robust federated learning
  (Yin et al. 2018), which refuses an outlying value per coordinate rather than per sender]:
  beta-median's reputation, and each delivery judged on its own before it is taken in, whoever
  sent it. A delivery that contradicts the receiver's clear preference at o (`contradicts`: a
  case whose action is not the receiver's clear greedy action; a Q-entry that, written into the
  receiver's row, would change or remove its clear greedy action) is refused, and is evidence
  against its sender; a Q-entry outside the values the scenario's rewards allow
  (`TrustGate.value_lo`, `value_hi`) is refused and is evidence against its sender. When a
  receiver comes to distrust a sender, the cases it merged from that sender leave its CB
  (`distrusted_cases`): what a liar said before it was caught does not stay.

- ``beta-finder`` [ours]: beta-filter, with each case carrying the index of the agent that first
  found it, its finder f (`comms.messages.with_finder`: the case message grows by one byte;
  an agent's own case names itself, a merged case keeps the finder it arrived with, so a relayed
  case names its finder, not its relayer). The evidence a delivered case gives (its agreement
  or contradiction with the receiver's clear preference) and the REVISE outcome of a merged
  case count for or against the finder (`count_case`), not the sender that relayed it; a
  delivery naming a finder the receiver distrusts is refused (`gate_finders`), a merge from
  one is refused, and the purge removes the cases whose finder the receiver now distrusts,
  wherever they came from (`distrusted_cases`). A finder outside the team, or the receiver
  itself (its own case relayed back), is no finder: the sender stands for it (`named_finder`).
  Three variants, measured (docs/faults.md): ``beta-finder-both`` charges the relaying sender as
  well; ``beta-finder-purge`` charges the relaying sender only (beta-filter's evidence) and
  uses the finder only to refuse and purge; ``beta-finder-first`` charges the relaying sender
  as beta-filter does and keeps a second, first-hand reputation per (receiver, sender) from
  the cases a sender delivered naming itself as their finder (and their REVISE outcomes),
  which alone decides the finder's refusals and purge: a liar that names another agent as the
  finder is judged as under beta-filter, and the agent it names is not blamed. The field is not
  authenticated: with liars that name an honest teammate as the finder every variant loses
  more than beta-filter at 3 liars of 8 (measured, docs/faults.md), so these are opt-in.

- ``beta-finder-signed`` [ours; signed messages: lit, Lamport, Shostak and Pease 1982]:
  beta-finder-first, with the finder's signature over <o, a, er, f> in every case message
  (`comms.messages.with_finder`, 64 bytes more). A receiver verifies it and drops a message that
  fails (`verify_finders`), and counts it against the sender (an honest agent relays only what
  it verified): a liar can only lie under its own name, or relay an honest finder's case
  unchanged (tv, revised by every holder, is not signed).

`TrustGate.forget` is the beta reputation's forgetting factor [lit: Josang and Ismail 2002]:
after each episode every count is multiplied by it, so old evidence fades (a sleeper's honest
past stops shielding its lies); the bound rule then reads the counts rounded down.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit, jit_inline
from dcbrl.arrays import Bool, F, I, Table
from dcbrl.cbr.case_base import CaseBase
from dcbrl.cbr.retain import adopt_case, better
from dcbrl.comms.messages import FORGED

#: `origin` of a case the agent made itself (RETAIN), or of an empty slot.
OWN = -1
#: ``beta-bound``: the posterior probability of a rate below sender_trust_min that distrusts [ours:
#: the usual 95 %, not tuned]
CONFIDENCE = 0.95


class TrustGate(NamedTuple):
    """The defence's parameters (`DCBRLParams.sender_trust`, `sender_trust_min`)."""

    beta: bool  #: sender_trust is "beta" or "beta-bound": gate adoption, tv0 = reputation
    trust_min: float  #: a sender below this reputation is not adopted from [SPEC 6.4: 0.3]
    bound: bool = False  #: "beta-bound": below means P(rate < trust_min) >= CONFIDENCE [ours]
    #: "beta-bound": a merged case's tv0 is at least this (DCBRLParams.trust_min, the case removal
    #: threshold), so a case from a suspect but not distrusted sender is not removed at birth
    case_min: float = 0.0
    #: a shared Q (baselines), or the Q of a received case's action (beta-agree), within this
    #: of the receiver's own agrees [ours: one step's reward on the presets, r_step = -1]
    tolerance: float = 1.0
    #: "beta-agree": each received case is also evidence, by its action's agreement with the
    #: receiver's own Q (`judge_cases`) [ours]
    agree: bool = False
    #: "beta-median": the threshold is `ratio` times the median reputation of the receiver's
    #: senders, not `trust_min` [ours]
    relative: bool = False
    ratio: float = 0.75
    #: the forgetting factor of the counts, per episode (1: none) [lit: Josang and Ismail 2002]
    forget: float = 1.0
    #: "beta-filter": a delivery contradicting the receiver's clear preference, or a Q-entry
    #: outside [value_lo, value_hi], is refused whoever sent it; a distrusted sender's merged
    #: cases leave the CB [ours]
    filter: bool = False
    value_lo: float = -math.inf  #: the least Q-value the rewards allow (`value_range`)
    value_hi: float = math.inf  #: the largest Q-value the rewards allow
    #: "beta-finder": cases carry their finder (the message's last field); evidence, the gate
    #: and the purge follow the finder [ours]
    finder: bool = False
    #: with `finder`: a relayed case's evidence counts for or against its finder (not
    #: "beta-finder-purge") [ours]
    charge_finder: bool = True
    #: with `finder`: ... and its relayer ("beta-finder-both", "beta-finder-purge") [ours]
    charge_relayer: bool = False
    #: "beta-finder-first": the finder rules read the first-hand reputation (`first_hand`)
    first_hand: bool = False
    #: "beta-finder-signed": a case whose finder's signature fails verification is dropped
    #: (`verify_finders`) [ours; lit: Lamport, Shostak and Pease 1982]
    signed: bool = False


class SenderTrust(NamedTuple):
    """A team's reputation state: [B, ...] in a learner, one world's [N, ...] in the kernels."""

    up: F  #: [N_receiver, N_sender] r: outcomes revised up
    down: F  #: [N_receiver, N_sender] s: outcomes revised down
    origin: NDArray[np.int16]  #: [N, O] sender of each CB case, OWN for the agent's own
    others_from: NDArray[np.int16]  #: [N, O] sender of each TCB_others case
    #: [N, O] finder of each CB case as its message named it (OWN for the agent's own; the
    #: sender when messages carry no finder) ("beta-finder")
    finder: NDArray[np.int16]
    others_finder: NDArray[np.int16]  #: [N, O] finder of each TCB_others case
    distrusted_at: I  #: [N_receiver, N_sender] first episode ending below trust_min, -1 never
    episodes: I  #: [1] episodes ended
    #: [N_receiver, N_sender] r and s from the cases the sender named itself the finder of
    #: ("beta-finder-first"; counted under every finder defence, read only by that one)
    first_up: F
    first_down: F


def empty_trust(shape: tuple[int, ...], n_agents: int, n_slots: int) -> SenderTrust:
    """Fresh state for `shape` worlds (``(B,)``): no outcomes, every slot OWN, none distrusted."""
    pair, slots = (*shape, n_agents, n_agents), (*shape, n_agents, n_slots)
    return SenderTrust(np.zeros(pair), np.zeros(pair), np.full(slots, OWN, np.int16),
                       np.full(slots, OWN, np.int16), np.full(slots, OWN, np.int16),
                       np.full(slots, OWN, np.int16), np.full(pair, -1, np.int64),
                       np.zeros((*shape, 1), np.int64), np.zeros(pair), np.zeros(pair))


@jit_inline
def first_hand(trust: SenderTrust) -> SenderTrust:
    """The first-hand reputation as a `SenderTrust` (its counts in up, down), for `distrusted`
    ("beta-finder-first")."""
    return SenderTrust(trust.first_up, trust.first_down, trust.origin, trust.others_from,
                       trust.finder, trust.others_finder, trust.distrusted_at, trust.episodes,
                       trust.first_up, trust.first_down)


@jit_inline
def reputation(trust: SenderTrust, r: int, s: int) -> float:
    """Receiver r's beta reputation of sender s: (r + 1) / (r + s + 2)."""
    return float((trust.up[r, s] + 1.0) / (trust.up[r, s] + trust.down[r, s] + 2.0))


@jit
def below_probability(up: float, down: float, x: float) -> float:
    """P(rate < x) under the posterior Beta(up + 1, down + 1) of whole counts up, down.

    For whole a = up + 1, b = down + 1 the Beta CDF is a binomial tail: P(Bin(n, x) >= a), n =
    a + b - 1, = 1 - sum_{k < a} C(n, k) x^k (1 - x)^(n - k). The terms are summed in logs from
    k = a - 1 down (pmf(k - 1) = pmf(k) k (1 - x) / ((n - k + 1) x)), stopping once they fall
    below 1e-17 of the sum while decreasing: O(sqrt(n)) terms, as the Q-entry evidence counts of
    the baselines reach the tens of thousands. Compiled apart and called (scalars only: the
    call costs nothing next to the sum): inlined into every caller of `distrusted` it was the
    largest single part of the training kernel's code.
    """
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    a, n = int(up) + 1, int(up) + int(down) + 1
    odds = math.log1p(-x) - math.log(x)
    k = a - 1
    lt = (math.lgamma(n + 1.0) - math.lgamma(k + 1.0) - math.lgamma(n - k + 1.0)
          + k * math.log(x) + (n - k) * math.log1p(-x))
    head, top = 0.0, lt  # top: the largest log term so far
    while k >= 0:
        top = max(top, lt)
        head += math.exp(lt)
        step = math.log(k) - math.log(n - k + 1.0) + odds if k > 0 else 0.0
        if k == 0 or (step < 0.0 and lt < top - 40.0):
            break
        lt += step
        k -= 1
    return max(0.0, 1.0 - head)


@jit
def _order_statistic(trust: SenderTrust, r: int, k: int) -> float:
    """The k-th smallest (from 0) of receiver r's reputations of its senders (all but r), by
    counting (no allocation: `distrusted` calls it per delivery; N is at most a few dozen).
    Compiled on its own and called, not inlined: inlined into every caller of `distrusted` it
    cost 16 % more of the kernels' compile time (332 s against 279 s, measured side by side)."""
    n = trust.up.shape[1]
    for s in range(n):
        if s == r:
            continue
        v = reputation(trust, r, s)
        below = equal = 0
        for t in range(n):
            if t != r:
                w = reputation(trust, r, t)
                below += w < v
                equal += w == v
        if below <= k < below + equal:
            return v
    return 0.5


@jit
def median_reputation(trust: SenderTrust, r: int) -> float:
    """The median of receiver r's reputations of its senders (every agent but r; the mean of
    the two middle ones for an even count), 0.5 alone: `distrusted`'s relative threshold."""
    k = trust.up.shape[1] - 1
    if k <= 0:
        return 0.5
    if k % 2:
        return _order_statistic(trust, r, k // 2)
    return 0.5 * (_order_statistic(trust, r, k // 2 - 1) + _order_statistic(trust, r, k // 2))


@jit_inline
def distrusted(trust: SenderTrust, gate: TrustGate, r: int, s: int) -> bool:
    """Whether receiver r holds sender s below its threshold, by the gate's rule (module doc):
    gate.trust_min, or ("beta-median") gate.ratio times r's median reputation of its senders.

    "beta-bound" sums the posterior only where it must: a mean at or above the threshold never
    reaches CONFIDENCE (for a Beta with both parameters >= 1, P(rate < mean) < 0.7, tested); a
    threshold at least sqrt(C / (1 - C)) posterior deviations above the mean always does
    (Cantelli's inequality: P(rate >= mean + l) <= var / (var + l^2) <= 1 - C), which settles the
    large evidence counts of the baselines' Q-entries without the sum.
    """
    mean = reputation(trust, r, s)
    threshold = gate.ratio * median_reputation(trust, r) if gate.relative else gate.trust_min
    if mean >= threshold:
        return False
    if not gate.bound:
        return True
    a, b = trust.up[r, s] + 1.0, trust.down[r, s] + 1.0
    var = a * b / ((a + b) * (a + b) * (a + b + 1.0))
    if (threshold - mean) ** 2 >= var * CONFIDENCE / (1.0 - CONFIDENCE):
        return True
    return below_probability(trust.up[r, s], trust.down[r, s], threshold) >= CONFIDENCE


@jit
def finder_distrusted(trust: SenderTrust, gate: TrustGate, r: int, f: int) -> bool:
    """Whether receiver r refuses the cases that name finder f ("beta-finder"): by its
    first-hand reputation of f under "beta-finder-first" and "-signed", else by its sender
    reputation. Compiled apart (not inlined at its call sites): read only under the finder
    defences, and one copy of `distrusted` in the kernel instead of one per caller."""
    return distrusted(first_hand(trust) if gate.first_hand else trust, gate, r, f)


@jit_inline
def count_evidence(trust: SenderTrust, r: int, s: int, agrees: bool) -> None:
    """One piece of receiver r's evidence about sender s: an outcome revised up (r) or not (s)."""
    if agrees:
        trust.up[r, s] += 1.0
    else:
        trust.down[r, s] += 1.0


@jit_inline
def clear_greedy(q: Table, r: int, o: int, tolerance: float) -> int:
    """Receiver r's greedy action of Q[o, :] (q [N, O, A]) where it is clear, its value more
    than `tolerance` above every other action's; -1 where it is not."""
    best = 0
    for b in range(1, q.shape[2]):
        if q[r, o, b] > q[r, o, best]:
            best = b
    for b in range(q.shape[2]):
        if b != best and q[r, o, b] >= q[r, o, best] - tolerance:
            return -1
    return best


@jit_inline
def contradicts(q: Table, r: int, o: int, a: int, value: float, best: int, tolerance: float
                ) -> bool:
    """Whether writing `value` into receiver r's Q[o, a] (q [N, O, A]) would change or remove its
    clear greedy action `best` at o (`clear_greedy`; "beta-filter"): the entry claims a
    non-best action is about as good as the best, or the best no better than another. No clear
    preference (best < 0): False."""
    if best < 0:
        return False
    top = value if a == best else float(q[r, o, best])
    for b in range(q.shape[2]):
        v = value if b == a else float(q[r, o, b])
        if b != best and v >= top - tolerance:
            return True
    return False


@jit_inline
def claimed_finder(gate: TrustGate, payload: F, s: int) -> int:
    """The finder f a delivered case from sender s names ("beta-finder": the message's last
    field, `comms.messages.with_finder`); s itself without the option, or when the field names
    no agent of the team (N = payload.shape[0])."""
    if not gate.finder:
        return s
    f = payload[s, payload.shape[1] - 1]
    if not 0.0 <= f < payload.shape[0]:
        return s
    return int(f)


@jit_inline
def named_finder(gate: TrustGate, r: int, s: int, f: int) -> int:
    """The finder whose reputation receiver r's finder rules read for a case sender s delivered
    naming finder f (or, in r's CB, merged from s with finder f): f under "beta-finder" when f
    is another agent (f >= 0, f != r; r's own case relayed back names r), else s [ours]."""
    if gate.finder and f >= 0 and f != r:
        return f
    return s


@jit
def count_case(trust: SenderTrust, gate: TrustGate, r: int, s: int, f: int, agrees: bool
               ) -> None:
    """Under the finder defences, one piece of receiver r's evidence about a case from sender s
    (an agent) with finder f: about s alone, first-hand too, when the case names no other finder
    (`named_finder`); else about the finder (with gate.charge_finder) and the relaying s (with
    gate.charge_relayer). Compiled apart, as `verify_finders` and `gate_finders`: the finder
    defences' code, called only under them."""
    who = named_finder(gate, r, s, f)
    if who == s:  # s named itself (or no other agent): first-hand evidence as well
        count_evidence(trust, r, s, agrees)
        if agrees:
            trust.first_up[r, s] += 1.0
        else:
            trust.first_down[r, s] += 1.0
        return
    if gate.charge_finder:
        count_evidence(trust, r, who, agrees)
    if gate.charge_relayer:
        count_evidence(trust, r, s, agrees)


@jit
def verify_finders(trust: SenderTrust, gate: TrustGate, received: Bool, payload: F) -> None:
    """"beta-finder-signed": every receiver r drops a delivered case whose finder's signature
    fails verification (received[s, r] cleared; its finder field holds `FORGED`), and counts it
    against sender s, first-hand too: an honest agent relays only what it verified, so a forged
    case is its sender's own lie [ours]."""
    if not gate.signed:
        return
    for s in range(received.shape[0]):
        if payload[s, payload.shape[1] - 1] != FORGED:
            continue
        for r in range(received.shape[1]):
            if received[s, r]:
                received[s, r] = False
                trust.down[r, s] += 1.0  # a contradiction, as `count_case` of s's own case
                trust.first_down[r, s] += 1.0


@jit
def judge_cases(trust: SenderTrust, gate: TrustGate, q: Table, received: Bool, payload: F
                ) -> None:
    """"beta-agree": each delivered case <o, a, ...> (payload [N_sender, 4]) is evidence about its
    sender where the receiver's own Q[o, :] (q [N, O, A]) has a clear greedy action, its best
    more than gate.tolerance above every other: r if a is that action, else s. A row without
    a clear preference (flat before any experience of o, or close values while Q is still
    small) is no evidence. With "beta-filter" a case that disagrees is also refused (received[s,
    r] cleared), whoever sent it. With "beta-finder" the evidence is about the case's finder
    (`count_case`). Compiled apart, like `gate_world`, and called only under the defences that
    use them (cases arrive seldom: the call costs DCBRL nothing measurable), so the paper's
    training kernel compiles without them. `judge_entries` stays inlined: a baseline receives
    Q-entries at every step, and the call made MA-QL under "beta" 0.36x as fast."""
    if not gate.agree:
        return
    for s in range(received.shape[0]):
        for r in range(received.shape[1]):
            if not received[s, r]:
                continue
            o, a = int(payload[s, 0]), int(payload[s, 1])
            best = clear_greedy(q, r, o, gate.tolerance)
            if best >= 0:
                if gate.finder:
                    count_case(trust, gate, r, s, claimed_finder(gate, payload, s), a == best)
                else:
                    count_evidence(trust, r, s, a == best)
                if gate.filter and a != best:
                    received[s, r] = False


@jit_inline
def judge_entries(trust: SenderTrust, gate: TrustGate, q: Table, received: Bool, payload: F,
                  episode: int) -> None:
    """The baselines' sender reputation on Q-entries (SPEC 6.4's defence, for MA-QL/LQL/HQL) [ours].

    Each delivered (o, a, Q) is evidence about its sender: it agrees (r + 1) when within
    gate.tolerance of the receiver's own Q[o, a] before the blend, else disagrees (s + 1); the
    beta reputation and rule of `distrusted` (mean, bound or median) then decide whether this
    delivery is blended (received[s, r] cleared if not). The evidence does not need the blend, so
    it keeps coming while a sender is distrusted, and an honest one can be trusted again.
    `episode` (episodes ended) + 1 is recorded as the first distrust, as DCBRL's end_trust does.

    With "beta-filter" the evidence and the blend are the entry's own: outside [gate.value_lo,
    gate.value_hi] or contradicting the receiver's clear preference at o (`contradicts`) it
    disagrees and is refused, whoever sent it; else it agrees where the receiver's row has a
    clear greedy action and is no evidence where it has none (as DCBRL's `judge_cases`).
    """
    if not gate.beta:
        return
    for s in range(received.shape[0]):
        for r in range(received.shape[1]):
            if not received[s, r]:
                continue
            o, a, value = int(payload[s, 0]), int(payload[s, 1]), float(payload[s, 2])
            if not gate.filter:
                count_evidence(trust, r, s, abs(value - q[r, o, a]) <= gate.tolerance)
            else:
                best = clear_greedy(q, r, o, gate.tolerance)
                if not gate.value_lo <= value <= gate.value_hi or contradicts(
                        q, r, o, a, value, best, gate.tolerance):
                    count_evidence(trust, r, s, False)
                    received[s, r] = False
                elif best >= 0:
                    count_evidence(trust, r, s, True)
            if distrusted(trust, gate, r, s):  # (recorded even for a refused entry)
                received[s, r] = False
                if trust.distrusted_at[r, s] < 0:
                    trust.distrusted_at[r, s] = episode + 1


@jit
def gate_world(trust: SenderTrust, gate: TrustGate, received: Bool) -> None:
    """With the beta defence, drop the deliveries received[s, r] from senders r distrusts."""
    if not gate.beta:
        return
    for s in range(received.shape[0]):
        for r in range(received.shape[1]):
            if received[s, r] and distrusted(trust, gate, r, s):
                received[s, r] = False


@jit
def gate_finders(trust: SenderTrust, gate: TrustGate, received: Bool, payload: F) -> None:
    """"beta-finder": drop the delivered cases received[s, r] whose finder (`claimed_finder`)
    receiver r distrusts, whoever relayed them (`gate_world` drops those of distrusted senders)."""
    if not gate.finder:
        return
    for s in range(received.shape[0]):
        for r in range(received.shape[1]):
            if not received[s, r]:
                continue
            f = named_finder(gate, r, s, claimed_finder(gate, payload, s))
            if (gate.first_hand or f != s) and finder_distrusted(trust, gate, r, f):
                received[s, r] = False


@jit_inline
def finder_of(trust: SenderTrust, n: int, o: int) -> int:
    """The finder agent n's case o names when sent ("beta-finder"): the finder it was merged
    with, or n itself for its own case."""
    f = int(trust.finder[n, o])
    return n if f < 0 else f


@jit_inline
def credit_sender(trust: SenderTrust, gate: TrustGate, n: int, o: int, success: bool) -> None:
    """REVISE of agent n's used case o: count the outcome against the case's sender (under
    "beta-finder" its finder, `count_case`); nothing for the agent's own case."""
    s = int(trust.origin[n, o])
    if s >= 0:
        if gate.finder:
            # (int64 arguments: numba's int() keeps int16, a second compile of count_case)
            count_case(trust, gate, n, int(np.int64(s)), int(np.int64(trust.finder[n, o])),
                       success)
        else:
            count_evidence(trust, n, s, success)


@jit_inline
def retain_own(trust: SenderTrust, cb: CaseBase, n: int, o: int, action: int,
               er: float, tv0: float) -> int:
    """RETAIN agent n's own case (`adopt_case`), marking the slot OWN when adopted."""
    if better(cb.present[o], cb.er[o], er):
        trust.origin[n, o] = OWN
        trust.finder[n, o] = OWN
    return adopt_case(cb, o, action, er, tv0)


@jit_inline
def merge_trust(trust: SenderTrust, gate: TrustGate, n: int, s: int, tv0: float, f: int
                ) -> float:
    """The tv a case that receiver n merges from sender s (finder f, -1: none known) starts
    with: tv0, or with the beta defence the sender's reputation (at least gate.case_min under
    "beta-bound"; under "beta-finder" the lowest reputation of the parties `count_case`
    charges: the finder, the sender, or both); -1 when the defence refuses the sender (or the
    finder). The one rule of both merges (cells and vector cases)."""
    if not (gate.beta and s >= 0):
        return tv0
    if distrusted(trust, gate, n, s):
        return -1.0
    who = named_finder(gate, n, s, f)
    if (gate.first_hand or who != s) and finder_distrusted(trust, gate, n, int(np.int64(who))):
        return -1.0
    tv = reputation(trust, n, s)
    if who != s:
        tv = reputation(trust, n, who) if gate.charge_finder else 1.0
        if gate.charge_relayer:
            tv = min(tv, reputation(trust, n, s))
    return max(tv, gate.case_min) if gate.bound else tv


@jit_inline
def merge_received(trust: SenderTrust, gate: TrustGate, cb: CaseBase, n: int,
                   o: int, action: int, er: float, tv0: float) -> int:
    """Merge agent n's TCB_others case o (`adopt_case`), recording its sender as the origin
    and the finder it named.

    With the beta defence: refused while the sender is below trust_min, else tv0 = reputation.
    """
    s, f = int(trust.others_from[n, o]), int(trust.others_finder[n, o])
    tv = merge_trust(trust, gate, n, s, tv0, f)
    if tv < 0.0:
        return 0
    if better(cb.present[o], cb.er[o], er):
        trust.origin[n, o] = s
        trust.finder[n, o] = f
    return adopt_case(cb, o, action, er, tv)


@jit_inline
def distrusted_cases(trust: SenderTrust, gate: TrustGate, n: int, present: Bool) -> Bool:
    """"beta-filter", at an episode's end: [slots] which of agent n's cases (present [slots])
    were merged from a sender it now distrusts (under "beta-finder" also: whose finder it now
    distrusts, whoever relayed them), their origin and finder reset to OWN: the caller removes
    them (what a liar said before it was caught does not stay)."""
    gone = np.zeros(present.shape[0], np.bool_)
    n_senders = trust.up.shape[1]
    bad = np.zeros(n_senders, np.bool_)
    bad_finder = np.zeros(n_senders, np.bool_)  # by the first-hand reputation, or as bad
    for s in range(n_senders):
        bad[s] = s != n and distrusted(trust, gate, n, s)
        bad_finder[s] = ((s != n and finder_distrusted(trust, gate, n, s)) if gate.first_hand
                         else bad[s])
    for o in range(present.shape[0]):
        s = trust.origin[n, o]
        if not (present[o] and s >= 0):
            continue
        f = named_finder(gate, n, s, int(trust.finder[n, o]))
        if bad[s] or bad_finder[f]:
            gone[o] = True
            trust.origin[n, o] = OWN
            trust.finder[n, o] = OWN
    return gone


@jit_inline
def forget_trust(trust: SenderTrust, gate: TrustGate) -> None:
    """After an episode: every count times gate.forget (old evidence fades) [lit: Josang and
    Ismail 2002]; nothing at 1, the default."""
    if gate.forget >= 1.0:
        return
    for r in range(trust.up.shape[0]):
        for s in range(trust.up.shape[1]):
            trust.up[r, s] *= gate.forget
            trust.down[r, s] *= gate.forget
            trust.first_up[r, s] *= gate.forget
            trust.first_down[r, s] *= gate.forget


@jit_inline
def end_trust(trust: SenderTrust, gate: TrustGate) -> None:
    """After an episode's REVISE: count it, and note who first fell below the threshold (by the
    gate's rule; under "none" by the mean, as "beta" would)."""
    trust.episodes[0] += 1
    n = trust.up.shape[0]
    for r in range(n):
        for s in range(n):
            if trust.distrusted_at[r, s] < 0 and distrusted(trust, gate, r, s):
                trust.distrusted_at[r, s] = trust.episodes[0]
