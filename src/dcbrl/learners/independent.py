"""MA-QL, MA-LQL and MA-HQL: independent Q-learners with Q-value sharing (SPEC section 3).

The three differ only in their update rule (`qlearning`, `hysteretic`, `lenient`), the function
that turns (Q(s,a), TD target) into the new Q(s,a); `td_update_world` applies the chosen one
(DCBRL's problem solver uses it with Q-learning). After each update an agent broadcasts the entry
it updated, (o, a, Q(o,a)); receivers blend it in (`tabular.blend_world`).
"""

from __future__ import annotations

import dcbrl.learners.hysteretic as hysteretic
import dcbrl.learners.lenient as lenient
import dcbrl.learners.qlearning as qlearning
from dcbrl._jit import jit_inline
from dcbrl.arrays import Bool, F, I, Table
from dcbrl.learners.base import Algorithm, LearnParams, Safety, Transition
from dcbrl.learners.tabular import allowed_max, choose, choose_safe, row_max


@jit_inline
def solver_action(q: Table, n: int, o: int, epsilon: float, u_explore: float, u_pick: float,
                  safe: bool, allowed: Bool, acting: bool, interventions: I) -> int:
    """Agent n's epsilon-greedy a^p for o^p: among the moves allowed [N, A] leaves when `safe`
    (SPEC 6.3; interventions [1] counts the acting agents' choices the mask changed), else over
    every move. The one choice of the independent learners and of DCBRL's solver."""
    if safe:
        return choose_safe(q, n, o, epsilon, u_explore, u_pick, allowed, acting, interventions)
    return choose(q, n, o, epsilon, u_explore, u_pick)


@jit_inline
def td_update_world(rule: int, p: LearnParams, q: Table, temperature: F, tr: Transition,
                    update: Bool, u: F, next_allowed: Bool, new_q: F) -> None:
    """One world's TD updates of the agents in `update` [N] by `rule` (an `Algorithm` code);
    new_q [N] receives each updated Q(s, a) before it is stored in the table's dtype.

    With safety on, the target's max over next actions runs over the actions next_allowed
    [N, A] leaves at s' (SPEC 6.3): a masked action's Q stays at its initial 0, above every
    learned value under the -1 step reward, and would make every cell beside a hazard an
    attractor."""
    masked = p.safety != Safety.NONE
    obs, actions, rewards, next_obs, absorbing = tr.obs, tr.actions, tr.rewards, tr.next_obs, \
        tr.absorbing
    for n in range(obs.shape[0]):
        if not update[n]:
            continue
        s, a = obs[n], actions[n]
        q_sa = float(q[n, s, a])
        o_next = next_obs[n]
        best = allowed_max(q, n, o_next, next_allowed) if masked else row_max(q, n, o_next)
        target = qlearning.td_target(rewards[n], best, absorbing[n], p.gamma)
        if rule == Algorithm.Q:
            new = qlearning.update(q_sa, target, p.alpha)
        elif rule == Algorithm.HYSTERETIC:
            new = hysteretic.update(q_sa, target, p.alpha, p.beta)
        else:
            t = temperature[n, s, a]
            new = lenient.update(q_sa, target, p.alpha, t, p.k, u[n, 3])
            temperature[n, s, a] = lenient.decay(t, p.nu)
        q[n, s, a] = new
        new_q[n] = new
