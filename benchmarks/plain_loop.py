"""The yardstick: MA-QL with Q-value sharing written by hand, the way a user would.

A plain Python loop over episodes, steps and agents; a dict Q-table per agent; one
``random.Random(seed)``; no NumPy in the loop. The rules are SPEC section 1 (rewards -100 / +100 /
-1, the whole team fails as soon as any agent moves into an obstacle, an agent at its target stops
acting, a step cap ends the episode as a failure) and SPEC section 3 (epsilon-greedy Q-learning,
alpha 0.1, gamma 0.95, epsilon 0.1; after each update the agent broadcasts (s, a, Q(s, a)) and
every other agent blends it into its own entry: Q <- 0.7 * Q_self + 0.3 * Q_shared).

Like the library, all agents of a step move simultaneously, then each updates its table, then
the shared entries are delivered (channel delay 0). With several senders of one entry in the same
step the library blends their mean once, this loop blends them one after the other (identical
with two agents, as in the paper preset). Greedy ties are broken uniformly at random, as in the
library (taking the first maximum would favour "up" while Q is all zeros).

It is written to be reasonable, not tuned: local variables for hot names, a precomputed move
table, ``list`` rows in the dict. It is not meant to reproduce the library's random streams, only
its work: the same number of agent-steps per episode for the same learning behaviour.

The other three learners change only what this loop marks with `algorithm`: MA-HQL learns
negative TD errors at rate beta (0.01); MA-LQL ignores a negative TD error with probability
1 - exp(-K * T(s, a)), its temperature T decaying by nu at each update; DCBRL keeps a case base
per agent (state -> action, trust value tv): with probability p_cb it reuses the case of its
state, else the Q solver acts; after a success the used cases gain trust and the solver's
(state, action) pairs are retained at tv0, after a failure they lose trust and drop below
trust_min; each reused case is broadcast and adopted by a teammate that has none for that state.
It is the same kind of work as the library's rules, not their exact replica.

Run ``python benchmarks/plain_loop.py`` for a quick run with timing.
"""

from __future__ import annotations

import argparse
import math
import random
import time
from dataclasses import dataclass, field

from dcbrl.envs.scenario import MOVES, Scenario, load_scenario


@dataclass(frozen=True)
class PlainParams:
    """SPEC section 3 defaults."""

    alpha: float = 0.1
    gamma: float = 0.95
    epsilon: float = 0.1
    alpha1: float = 0.7
    alpha2: float = 0.3
    share: bool = True
    beta: float = 0.01  # MA-HQL
    t0: float = 1.0  # MA-LQL
    nu: float = 0.995
    k: float = 2.0
    p_cb: float = 0.9  # DCBRL
    trust_up: float = 0.1
    trust_down: float = 0.2
    trust_min: float = 0.3
    tv0: float = 0.5


ALGORITHMS = ("dcbrl", "ma-ql", "ma-lql", "ma-hql")


@dataclass
class PlainResult:
    """Per-episode records of one run, as plain lists."""

    success: list[bool] = field(default_factory=list)
    team_return: list[float] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)  # summed over agents, as the library's
    messages: list[int] = field(default_factory=list)

    @property
    def agent_steps(self) -> int:
        return sum(self.steps)


def run(
    scenario: Scenario,
    seed: int,
    episodes: int | None = None,
    params: PlainParams | None = None,
    algorithm: str = "ma-ql",
) -> PlainResult:
    """Train one team of `algorithm` (MA-QL by default) for `episodes` episodes."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}")
    p = params or PlainParams()
    hysteretic, lenient, dcbrl = (algorithm == a for a in ("ma-hql", "ma-lql", "dcbrl"))
    share_q = p.share and not dcbrl
    rng = random.Random(seed)
    rand = rng.random
    width, height = scenario.width, scenario.height
    n_cells = width * height
    n_agents = scenario.n_agents
    n_actions = scenario.n_actions
    actions = range(n_actions)
    starts = [a.start[0] * width + a.start[1] for a in scenario.agents]
    targets = [a.target[0] * width + a.target[1] for a in scenario.agents]
    r_obstacle = float(scenario.rewards.obstacle)
    r_target = float(scenario.rewards.target)
    r_step = float(scenario.rewards.step)
    max_steps = scenario.max_steps
    alpha, gamma, epsilon = p.alpha, p.gamma, p.epsilon
    alpha1, alpha2 = p.alpha1, p.alpha2

    # next_cell[s][a]: the cell reached by action a from cell s; a move off the grid stays.
    next_cell: list[list[int]] = []
    for s in range(n_cells):
        r, c = divmod(s, width)
        row = []
        for dr, dc in MOVES[:n_actions]:
            nr, nc = r + dr, c + dc
            row.append(nr * width + nc if 0 <= nr < height and 0 <= nc < width else s)
        next_cell.append(row)

    # The obstacle schedule: a set of cells per phase, and the phase of every episode.
    if any(phase.generator is not None for phase in scenario.phases):
        phase_obstacles = [
            {i for i, blocked in enumerate(mask.tolist()) if blocked}
            for mask in scenario.obstacle_masks
        ]
    else:
        phase_obstacles = [{r * width + c for r, c in ph.obstacles} for ph in scenario.phases]
    schedule: list[set[int]] = []
    for phase, obstacles in zip(scenario.phases, phase_obstacles, strict=True):
        schedule += [obstacles] * phase.episodes
    n_episodes = len(schedule) if episodes is None else episodes

    tables: list[dict[int, list[float]]] = [{} for _ in range(n_agents)]
    temps: list[dict[int, list[float]]] = [{} for _ in range(n_agents)]  # MA-LQL's T(s, a)
    cases: list[dict[int, list[float]]] = [{} for _ in range(n_agents)]  # DCBRL: s -> [a, tv]
    exp = math.exp
    out = PlainResult()

    for episode in range(n_episodes):
        obstacles = schedule[min(episode, len(schedule) - 1)]
        pos = list(starts)
        done = [False] * n_agents
        returns = [0.0] * n_agents
        steps = 0
        messages = 0
        success = False
        used: list[set[int]] = [set() for _ in range(n_agents)]  # DCBRL: cases reused
        solved: list[dict[int, int]] = [{} for _ in range(n_agents)]  # DCBRL: solver's (s, a)
        for _t in range(max_steps):
            # 1. every acting agent picks its action (epsilon-greedy, random tie-break) and moves
            moved: list[tuple[int, int, int, int]] = []  # (agent, s, a, s')
            hit_any = False
            for i in range(n_agents):
                if done[i]:
                    continue
                s = pos[i]
                q = tables[i].get(s)
                case = cases[i].get(s) if dcbrl else None
                if case is not None and rand() < p.p_cb:
                    a = int(case[0])
                    used[i].add(s)
                elif rand() < epsilon or q is None:
                    a = int(rand() * n_actions)
                else:
                    best = max(q)
                    ties = [k for k in actions if q[k] == best]
                    a = ties[int(rand() * len(ties))] if len(ties) > 1 else ties[0]
                if dcbrl and s not in used[i]:
                    solved[i][s] = a
                s2 = next_cell[s][a]
                if s2 in obstacles:
                    hit_any = True
                moved.append((i, s, a, s2))
            steps += len(moved)
            # 2. the team's outcome of this step
            for i, _s, _a, s2 in moved:
                pos[i] = s2
            if not hit_any:
                for i, _s, _a, s2 in moved:
                    if s2 == targets[i]:
                        done[i] = True
                success = all(done)
            # 3. each agent learns from its transition and broadcasts the updated entry
            sent: list[tuple[int, int, int, float]] = []
            for i, s, a, s2 in moved:
                if s2 in obstacles:
                    reward, absorbing = r_obstacle, True
                elif s2 == targets[i]:
                    reward, absorbing = r_target, True
                else:
                    reward, absorbing = r_step, hit_any or success
                returns[i] += reward
                table = tables[i]
                q = table.get(s)
                if q is None:
                    q = table[s] = [0.0] * n_actions
                if absorbing:
                    target = reward
                else:
                    q2 = table.get(s2)
                    target = reward + gamma * max(q2) if q2 is not None else reward
                delta = target - q[a]
                if hysteretic and delta < 0:
                    q[a] += p.beta * delta
                elif lenient:
                    tq = temps[i].get(s)
                    if tq is None:
                        tq = temps[i][s] = [p.t0] * n_actions
                    if delta >= 0 or rand() > 1.0 - exp(-p.k * tq[a]):
                        q[a] += alpha * delta
                    tq[a] *= p.nu
                else:
                    q[a] += alpha * delta
                if share_q:
                    sent.append((i, s, a, q[a]))
                elif dcbrl and s in used[i]:
                    sent.append((i, s, a, 0.0))
            # 4. delivery (delay 0): every other agent blends the shared entry into its own
            messages += len(sent)
            for i, s, a, value in sent:
                for j in range(n_agents):
                    if j == i:
                        continue
                    if dcbrl:  # adopt a received case when there is none for that state
                        if s not in cases[j]:
                            cases[j][s] = [float(a), p.tv0]
                        continue
                    table = tables[j]
                    q = table.get(s)
                    if q is None:
                        q = table[s] = [0.0] * n_actions
                    q[a] = alpha1 * q[a] + alpha2 * value
            if hit_any or success:
                break
        if dcbrl:  # end of episode: revise the used cases, retain the solver's on success
            for i in range(n_agents):
                cb = cases[i]
                for s in used[i]:
                    case = cb.get(s)
                    if case is None:
                        continue
                    case[1] += p.trust_up if success else -p.trust_down
                    if case[1] < p.trust_min:
                        del cb[s]
                if success:
                    for s, a in solved[i].items():
                        cb.setdefault(s, [float(a), p.tv0])
        out.success.append(success)
        out.team_return.append(sum(returns))
        out.steps.append(steps)
        out.messages.append(messages)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper", help="preset name or TOML path")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=None, help="default: the scenario's total")
    ap.add_argument("--algorithm", choices=ALGORITHMS, default="ma-ql")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        res = run(sc, seed, args.episodes, algorithm=args.algorithm)
        dt = time.perf_counter() - t0
        rate = res.agent_steps / dt
        rate_ok = sum(res.success) / len(res.success)
        print(
            f"seed {seed}: {len(res.success)} episodes, success {rate_ok:.4f}, "
            f"{res.agent_steps} agent-steps in {dt:.3f} s = {rate:,.0f} agent-steps/s"
        )


if __name__ == "__main__":
    main()
