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


class SenderTrust(NamedTuple):
    """A team's reputation state: [B, ...] in a learner, one world's [N, ...] in the kernels."""

    up: F  #: [N_receiver, N_sender] r: outcomes revised up
    down: F  #: [N_receiver, N_sender] s: outcomes revised down
    origin: NDArray[np.int16]  #: [N, O] sender of each CB case, OWN for the agent's own
    others_from: NDArray[np.int16]  #: [N, O] sender of each TCB_others case
    distrusted_at: I  #: [N_receiver, N_sender] first episode ending below trust_min, -1 never
    episodes: I  #: [1] episodes ended


def empty_trust(shape: tuple[int, ...], n_agents: int, n_slots: int) -> SenderTrust:
    """Fresh state for `shape` worlds (``(B,)``): no outcomes, every slot OWN, none distrusted."""
    pair = (*shape, n_agents, n_agents)
    return SenderTrust(np.zeros(pair), np.zeros(pair),
                       np.full((*shape, n_agents, n_slots), OWN, np.int16),
                       np.full((*shape, n_agents, n_slots), OWN, np.int16),
                       np.full(pair, -1, np.int64), np.zeros((*shape, 1), np.int64))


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
def judge_cases(trust: SenderTrust, gate: TrustGate, q: Table, received: Bool, payload: F
                ) -> None:
    """"beta-agree": each delivered case <o, a, ...> (payload [N_sender, 4]) is evidence about its
    sender where the receiver's own Q[o, :] (q [N, O, A]) has a clear greedy action, its best
    more than gate.tolerance above every other: r if a is that action, else s. A row without
    a clear preference (flat before any experience of o, or close values while Q is still
    small) is no evidence. With "beta-filter" a case that disagrees is also refused (received[s,
    r] cleared), whoever sent it."""
    if not gate.agree:
        return
    for s in range(received.shape[0]):
        for r in range(received.shape[1]):
            if not received[s, r]:
                continue
            o, a = int(payload[s, 0]), int(payload[s, 1])
            best = clear_greedy(q, r, o, gate.tolerance)
            if best >= 0:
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


@jit_inline
def gate_world(trust: SenderTrust, gate: TrustGate, received: Bool) -> None:
    """With the beta defence, drop the deliveries received[s, r] from senders r distrusts."""
    if not gate.beta:
        return
    for s in range(received.shape[0]):
        for r in range(received.shape[1]):
            if received[s, r] and distrusted(trust, gate, r, s):
                received[s, r] = False


@jit_inline
def credit_sender(trust: SenderTrust, n: int, o: int, success: bool) -> None:
    """REVISE of agent n's used case o: count the outcome against the case's sender."""
    s = trust.origin[n, o]
    if s >= 0:
        count_evidence(trust, n, s, success)


@jit_inline
def retain_own(trust: SenderTrust, cb: CaseBase, n: int, o: int, action: int,
               er: float, tv0: float) -> int:
    """RETAIN agent n's own case (`adopt_case`), marking the slot OWN when adopted."""
    if better(cb.present[o], cb.er[o], er):
        trust.origin[n, o] = OWN
    return adopt_case(cb, o, action, er, tv0)


@jit_inline
def merge_trust(trust: SenderTrust, gate: TrustGate, n: int, s: int, tv0: float) -> float:
    """The tv a case that receiver n merges from sender s starts with: tv0, or with the beta
    defence the sender's reputation (at least gate.case_min under "beta-bound"); -1 when the
    defence refuses the sender. The one rule of both merges (cells and vector cases)."""
    if not (gate.beta and s >= 0):
        return tv0
    if distrusted(trust, gate, n, s):
        return -1.0
    tv = reputation(trust, n, s)
    return max(tv, gate.case_min) if gate.bound else tv


@jit_inline
def merge_received(trust: SenderTrust, gate: TrustGate, cb: CaseBase, n: int,
                   o: int, action: int, er: float, tv0: float) -> int:
    """Merge agent n's TCB_others case o (`adopt_case`), recording its sender as the origin.

    With the beta defence: refused while the sender is below trust_min, else tv0 = reputation.
    """
    s = int(trust.others_from[n, o])
    tv = merge_trust(trust, gate, n, s, tv0)
    if tv < 0.0:
        return 0
    if better(cb.present[o], cb.er[o], er):
        trust.origin[n, o] = s
    return adopt_case(cb, o, action, er, tv)


@jit_inline
def distrusted_cases(trust: SenderTrust, gate: TrustGate, n: int, present: Bool) -> Bool:
    """"beta-filter", at an episode's end: [slots] which of agent n's cases (present [slots])
    were merged from a sender it now distrusts, their origin reset to OWN: the caller removes
    them (what a liar said before it was caught does not stay)."""
    gone = np.zeros(present.shape[0], np.bool_)
    n_senders = trust.up.shape[1]
    bad = np.zeros(n_senders, np.bool_)
    for s in range(n_senders):
        bad[s] = s != n and distrusted(trust, gate, n, s)
    for o in range(present.shape[0]):
        s = trust.origin[n, o]
        if present[o] and s >= 0 and bad[s]:
            gone[o] = True
            trust.origin[n, o] = OWN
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
