"""Every learner parameter, with its meaning, default and source: [paper], [lit] or [ours].

The descriptions here are the single source of the parameter documentation (`docs/parameters.md`
is generated from them by `dcbrl params --markdown`).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from dcbrl.cbr import INITIAL_TRUST
from dcbrl.limits import MAX_PARAMETER


class LearnerParams(BaseModel):
    """What every learner has: the epsilon-greedy tabular Q-learner (DCBRL's problem solver).

    Strict types for user files (``share = "yes"`` or ``alpha = true`` are refused) and finite
    numbers only (NaN and infinity are refused).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    alpha: float = Field(0.1, gt=0, le=1, description="learning rate [ours, same for all]")
    gamma: float = Field(0.95, ge=0, le=1, description="discount factor [ours]")
    epsilon: float = Field(0.1, ge=0, le=1, description="exploration rate [ours]")
    epsilon_decay: float = Field(
        1.0, gt=0, le=1, description="epsilon_e = max(epsilon_min, epsilon * epsilon_decay^e) "
        "in training episode e; 1 keeps epsilon constant, the paper's setting [ours, SPEC 6.2]"
    )
    epsilon_min: float = Field(
        0.0, ge=0, le=1, description="floor of the decayed epsilon [ours, SPEC 6.2]"
    )
    share_scope: Literal["same-target", "all"] = Field(
        "same-target", description="share knowledge (Q entries, cases) only with the agents "
        "pursuing the same target, or with every agent; team targets: all [ours, SPEC 2]; on "
        "vector observations (features, continuous) the default is all [SPEC 6.5]"
    )
    safety: Literal["none", "sensed", "learned"] = Field(
        "none", description="mask moves into obstacles: sensed now (the 4 neighbours), or "
        "learned from hits and shared as hazard messages [ours, SPEC 6.3]"
    )
    hazard_ttl: int = Field(
        200, ge=1, le=MAX_PARAMETER, description="a learned hazard is forgotten this many "
        "episodes after it was last confirmed [ours, SPEC 6.3]"
    )
    dtype: Literal["float64", "float32"] = Field(
        "float64", description="Q-table precision; float32 halves memory on large maps [ours]"
    )
    # the sender-trust defence's rules every learner has (SPEC 6.4; `sender_trust` itself, its
    # kinds and its threshold are each learner's own, below)
    sender_trust_ratio: float = Field(
        0.75, gt=0, le=1, description="beta-median: distrust below this share of the median "
        "reputation of the receiver's senders [ours]"
    )
    sender_trust_forget: float = Field(
        1.0, gt=0, le=1, description="the beta reputation's forgetting factor: every count "
        "times this after each episode, 1 = never forget [lit: Josang and Ismail 2002]"
    )


class QParams(LearnerParams):
    """MA-QL: independent tabular Q-learning with Q-value sharing (SPEC section 3)."""

    share: bool = Field(True, description="broadcast each updated Q entry [paper]")
    alpha1: float = Field(0.7, ge=0, le=1, description="weight of the agent's own Q [paper]")
    alpha2: float = Field(0.3, ge=0, le=1, description="weight of a shared Q value [paper]")
    consensus: Literal["convex", "as-printed"] = Field(
        "convex",
        description="blend alpha1*Q_self + alpha2*Q_shared [ours], or the paper's printed "
        "(1-alpha1)*Q_self + alpha2*Q_shared",
    )
    sender_trust: Literal["none", "beta", "beta-bound", "beta-median", "beta-filter"] = Field(
        "none", description="blend a shared entry only while its sender's beta reputation (r: "
        "entries within sender_trust_tolerance of the own Q, s: others) passes [ours, SPEC 6.4]; "
        "beta-median: beta-bound against sender_trust_ratio times the median reputation of "
        "the receiver's senders [ours]; beta-filter: beta-median, and an entry that contradicts "
        "the own clear greedy action or lies outside sender_trust_values is refused and "
        "counts against its sender [ours; lit: Yin et al. 2018, robust aggregation]"
    )
    sender_trust_values: tuple[float, float] | None = Field(
        None, description="beta-filter: the least and largest Q-value the rewards allow; none: "
        "from the scenario's rewards and gamma where a scenario is known (`value_range`), "
        "else no bound [ours]"
    )
    sender_trust_min: float = Field(
        0.3, ge=0, le=1, description="with beta: no entry blended from a sender below [ours]"
    )
    sender_trust_tolerance: float = Field(
        1.0, ge=0, le=MAX_PARAMETER, description="a shared Q this close to the own agrees "
        "[ours: one step's reward]"
    )

    @field_validator("sender_trust_values", mode="before")
    @classmethod
    def _values_from_a_list(cls, value: Any) -> Any:
        """TOML and JSON give a list: taken as the tuple (the model is frozen)."""
        return tuple(value) if isinstance(value, list) else value

    @field_validator("sender_trust_values")
    @classmethod
    def _values_ordered(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not (-MAX_PARAMETER <= v[0] <= v[1] <= MAX_PARAMETER):
            raise ValueError(f"sender_trust_values must be [least, largest] with least <= "
                             f"largest, both within +-{MAX_PARAMETER:g}; got {list(v)}")
        return v


def value_range(rewards: Any, gamma: float) -> tuple[float, float]:
    """The least and largest Q-value a scenario's rewards allow (`sender_trust_values`) [ours].

    An agent's return is a discounted sum of step rewards ending, at most once, in the target's
    or an obstacle's reward (each ends its acting), so every Q-value, learned or blended from
    honest values, lies within min(0, r_step) / (1 - gamma) + min(0, r_target, r_obstacle) and
    the same with max. `rewards`: a scenario's `Rewards` (the rover's names the hazard `crater`).
    """
    step = float(rewards.step)
    ends = (0.0, float(rewards.target), float(getattr(rewards, "obstacle",
                                                      getattr(rewards, "crater", 0.0))))
    horizon = 1.0 / (1.0 - gamma) if gamma < 1.0 else float(MAX_PARAMETER)
    return (min(0.0, step) * horizon + min(ends), max(0.0, step) * horizon + max(ends))


def with_value_range(params: LearnerParams, rewards: Any) -> LearnerParams:
    """`params`, with a beta-filter baseline's unset `sender_trust_values` from `rewards` (a
    scenario's `Rewards`; None, a foreign env's: left unset, no bound)."""
    if (rewards is not None and isinstance(params, QParams) and params.sender_trust == "beta-filter"
            and params.sender_trust_values is None):
        return params.model_copy(update={"sender_trust_values": value_range(rewards,
                                                                            params.gamma)})
    return params


class HystereticParams(QParams):
    """MA-HQL: hysteretic Q-learning [lit: Matignon et al. 2007] with Q-value sharing."""

    beta: float = Field(
        0.01, gt=0, le=1, description="learning rate of negative TD errors, beta < alpha [lit]"
    )

    @model_validator(mode="after")
    def _beta_below_alpha(self) -> HystereticParams:
        if self.beta > self.alpha:
            raise ValueError(f"beta {self.beta} must not exceed alpha {self.alpha} (hysteresis)")
        return self


class LenientParams(QParams):
    """MA-LQL: lenient Q-learning [lit: Palmer et al. 2018] with Q-value sharing."""

    t0: float = Field(
        1.0, gt=0, le=MAX_PARAMETER, description="initial temperature of each (s, a) [ours]"
    )
    nu: float = Field(0.995, gt=0, le=1, description="temperature decay per update [ours]")
    k: float = Field(
        2.0, gt=0, le=MAX_PARAMETER, description="leniency 1 - exp(-K*T) moderation K [ours]"
    )


class DCBRLParams(LearnerParams):
    """DCBRL: per-agent CBR cycle over a case base with an epsilon-greedy Q problem solver."""

    p_cb: float = Field(0.9, ge=0, le=1, description="probability of trying the CB first [ours]")
    trust_up: float = Field(
        0.1, ge=0, le=1, description="tv increase of used cases on success [ours]"
    )
    trust_down: float = Field(0.2, ge=0, le=1, description="tv decrease on failure [ours]")
    trust_min: float = Field(0.3, ge=0, le=1, description="cases with tv below are removed [ours]")
    tv0: float = Field(
        INITIAL_TRUST, ge=0, le=1, description="trust value of a new or received case [paper]"
    )
    share_cases: bool = Field(True, description="broadcast each case reused from the CB [paper]")
    q_update: Literal["always", "solver-only"] = Field(
        "always", description="update Q after every step, or only after solver steps [ours]"
    )
    merge_shared: Literal["on-success", "always"] = Field(
        "on-success", description="merge TCB_others into the CB after a success only, or after "
        "every episode (the earlier rule) [ours, SPEC 4 step 7]"
    )
    outcome: Literal["team", "own"] = Field(
        "team", description="REVISE, RETAIN and the merge use the team's success [paper], or "
        "the agent's own: at its target and no obstacle hit [ours, SPEC 6.6]"
    )
    sender_trust: Literal["none", "beta", "beta-bound", "beta-agree", "beta-median",
                          "beta-filter", "beta-finder", "beta-finder-both",
                          "beta-finder-purge", "beta-finder-first",
                          "beta-finder-signed"] = Field(
        "none", description="adopt received cases by the sender's beta reputation (r + 1) / "
        "(r + s + 2), tv0 = reputation [SPEC 6.4; lit: Josang and Ismail 2002]; beta-bound: "
        "distrust only when P(rate < sender_trust_min) >= 0.95 [ours; lit: TRAVOS]; "
        "beta-agree: beta-bound, and each received case is evidence by its action's agreement "
        "with the own Q [ours]; beta-median: beta-agree against sender_trust_ratio times the "
        "median reputation of the receiver's senders [ours]; beta-filter: beta-median, a case "
        "contradicting the own clear greedy action is refused, and a distrusted sender's merged "
        "cases leave the CB [ours; lit: Yin et al. 2018, robust aggregation]; beta-finder: "
        "beta-filter, each case message names the case's finder (+1 byte), whose reputation its "
        "evidence counts for, and a distrusted finder's cases are refused and purged whoever "
        "relayed them [ours]; beta-finder-both: the relayer is charged too; beta-finder-purge: "
        "only the relayer is charged, the finder only refuses and purges; beta-finder-first: "
        "as beta-finder-purge, with the finder judged only on the cases it sent as its own "
        "[ours]; beta-finder-signed: beta-finder-first, the finder signs <o, a, er, f> (+64 "
        "bytes) and a case failing verification is dropped [ours; lit: Lamport, Shostak and "
        "Pease 1982, signed messages]"
    )
    sender_trust_min: float = Field(
        0.3, ge=0, le=1, description="with beta: no case adopted from a sender below [SPEC 6.4]"
    )
    sender_trust_tolerance: float = Field(
        1.0, ge=0, le=MAX_PARAMETER, description="beta-agree: a case whose action's Q is this "
        "close to the own greedy Q agrees [ours: one step's reward]"
    )
    theta: float = Field(
        0.0, ge=0, le=MAX_PARAMETER, description="vector observations: RETRIEVE the most "
        "similar case if its weighted distance is at most theta, and make a new case only where "
        "no case is within theta; 0 is the paper's exact match [SPEC 6.5; lit: PI-SRL, Garcia "
        "and Fernandez 2012, known-state threshold]"
    )
    cb_capacity: int | None = Field(
        None, ge=1, le=MAX_PARAMETER, description="vector observations: cases per agent; when "
        "full, the case of lowest tv (then least used) is forgotten; none: the number of "
        "observations O (the Q-table's rows) for discrete features, 4096 for continuous ones "
        "[SPEC 6.5; lit: Romdhane and Lamontagne, forgetting by usage; 4096 ours]"
    )
    feature_weights: tuple[Annotated[float, Field(gt=0, le=MAX_PARAMETER)], ...] | None = Field(
        None, description="vector observations: the weight w_i > 0 of each feature in the "
        "distance sum_i w_i abs(x_i - y_i); none: 1 / (high_i - low_i) over each feature's range "
        "(`cbr.similarity.range_weights`: a grid obstacle bit 1, a direction sign step 0.5, a "
        "cell of distance 1 / feature_max_distance) [ours, SPEC 6.5]"
    )

    @field_validator("feature_weights", mode="before")
    @classmethod
    def _weights_from_a_list(cls, value: Any) -> Any:
        """TOML and JSON give a list: taken as the tuple (the model is frozen)."""
        return tuple(value) if isinstance(value, list) else value


def for_vectors(params: LearnerParams) -> LearnerParams:
    """The parameters on vector observations (features, continuous): share_scope defaults to
    "all" there, since a feature case or Q row names no cell and holds for any target [SPEC
    6.5]; a share_scope the user set is kept."""
    if "share_scope" in params.model_fields_set:
        return params
    return params.model_copy(update={"share_scope": "all"})


ALGORITHMS: dict[str, type[LearnerParams]] = {
    "dcbrl": DCBRLParams,
    "ma-ql": QParams,
    "ma-lql": LenientParams,
    "ma-hql": HystereticParams,
}
#: Display names, as in the paper.
LABELS = {"dcbrl": "DCBRL", "ma-ql": "MA-QL", "ma-lql": "MA-LQL", "ma-hql": "MA-HQL"}


def parameters_markdown() -> str:
    """A Markdown table per algorithm: parameter, default, meaning and source."""
    out = ["# Learner parameters", "", "Generated by `dcbrl params --markdown` from "
           "`dcbrl.learners.params`. Sources: [paper] the DCBRL paper, [lit] the cited "
           "literature, [ours] a project decision (see SPEC.md).", "",
           "Values are strict and finite: a number for a number (not a string; NaN and "
           "infinity are refused), `true`/`false` for a switch, one of the listed words for a "
           "choice. `t0` and `k` are at most 10^6 (`dcbrl.limits.MAX_PARAMETER`).", ""]
    for name, model in ALGORITHMS.items():
        out += [f"## `{name}` ({LABELS[name]})", "", (model.__doc__ or "").strip(), "",
                "| parameter | default | meaning [source] |", "| --- | --- | --- |"]
        for field, info in model.model_fields.items():
            out.append(f"| `{field}` | `{info.default!r}` | {info.description} |")
        out.append("")
    return "\n".join(out)
