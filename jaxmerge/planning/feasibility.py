"""Whether a scenario is worth learning: the checks behind the placement constraints.

The constraints and the figures: docs/scenario.md, "Vehicles and where they start" and "Is the
scenario worth learning?"; for the layouts, docs/layouts.md.

The paper's two cars: two questions, both answered with the highway-env reference
(`jaxmerge.reference`):

(a) Sender safety. AV 2 is an `MDPVehicle` that never brakes for anyone, so the humans must be
    placed where its blind compliance does not hit them. `sender_safety` runs each of the ten
    (intent, trigger) cases from jittered starts with AV 1 kept on the ramp (it takes SLOWER at
    every step, so it stays at its lowest target speed, 20 m/s, and never changes lane) and
    counts AV 2's collisions. Each run lasts the full `MAX_EPISODE_STEPS` = 20 policy steps and
    is *not* cut when AV 1 hits the obstacle at x = 310 m (it does, around step 14): 20 steps
    is the longest an episode can last, so AV 2 must be safe over all of them. Only AV 2's crash
    flag counts; AV 1's crash on the obstacle is expected.

(b) The intent matters. `plan_scores` scores a fixed set of open-loop receiver plans (AV 1's
    action at every policy step, decided before the episode starts) in each case, from the
    nominal start: the score is the episode's cumulative reward. `intent_value` compares, for
    a receiver told the intent (what sharing gives: the intent vector, not the trigger), the
    best plan of each intent (mean score over its triggers) with the best single plan for all
    intents, weighted as training draws them (intent uniform, then trigger uniform): the gap
    is the value of the intent to an open-loop receiver. `case_value` does the same per case
    (a receiver told the trigger too). `figure2_behaviour` checks *how* each case's best plan
    merges against the paper's Figure 2: behind AV 2 under IDLE and FASTER, in front of it
    under SLOWER, alongside AV 2 at the step it changes lane under LANE_LEFT.

The plan set (`receiver_plans`): at each of the first `speed_steps` policy steps one of IDLE,
FASTER, SLOWER; IDLE after; and at most one LANE_LEFT, at any step after the speed steps (the
merge). Before it merges AV 1 only changes its own target speed (20, 25 or 30 m/s), so this
covers every early speed profile and every merge time; what it leaves out is speed changes
after step `speed_steps`.

Cost: one policy step of the reference is a few tens of ms, so `plan_scores` shares work
between plans: plans with a common prefix share the simulation of that prefix (the env is
deep-copied at each branch), and an action that leaves AV 1's state unchanged (SLOWER at the
lowest target speed, LANE_LEFT before the merge lane) is merged with IDLE.

Any layout, with the JAX simulator (which the parity tests hold to the reference):

(a) Sender safety (`sender_crash_rates`): every combination of the senders' cases
    (`Layout.cases`), each from jittered starts, run for the full 20 policy steps with every
    receiver taking SLOWER at each step; only the senders' crash flags count.
(b) Receivers that can merge, per case from the nominal start: random open-loop joint plans
    with a closed-loop merge (`receivers_can_merge`), and the planner's search with the case
    known (`planned_merges`), which finds a crash-free all-merged plan where random plans are
    too rare to.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
from collections.abc import Iterable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import PAPER, Layout, case_label
from jaxmerge.planning.replay import merged_crash_free, replay
from jaxmerge.planning.search import SearchConfig, plan_each
from jaxmerge.planning.starts import start_states
from jaxmerge.reference import IntentMergeEnv

Case = tuple[str, float | None]
HumanStart = tuple[int, float, float]  # lane id, s (m), speed (m/s)

# AV 1's action while it is kept off the highway in check (a): SLOWER keeps its target speed at
# the lowest, 20 m/s, and never changes lane (IDLE would too from the nominal start; SLOWER also
# holds if a start ever gave AV 1 a higher target).
HOLD_ACTION = sc.ACTION_ID["SLOWER"]
SPEED_ACTIONS = (sc.ACTION_ID["IDLE"], sc.ACTION_ID["FASTER"], sc.ACTION_ID["SLOWER"])
MERGE_ACTION = sc.ACTION_ID["LANE_LEFT"]
IDLE = sc.ACTION_ID["IDLE"]


# --------------------------------------------------------------------------------------------
# Placements: AV 1's start on the ramp and the humans' nominal starts.
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Placement:
    """The decided part of a start: AV 1's s on the ramp j-k and the four humans' nominal starts.

    Attributes:
        av1_s: AV 1's longitudinal position (m) on the ramp lane j-k (AV 1's speed and AV 2's
            whole start are the paper's, from `scenario.py`).
        humans: four (lane id, s in m, speed in m/s) nominal human starts, in slot order.
    """

    av1_s: float
    humans: tuple[HumanStart, ...]

    @classmethod
    def current(cls) -> Placement:
        """The placement written in `scenario.py` (`AV1_START`, `HUMAN_STARTS`)."""
        return cls(av1_s=sc.AV1_START[1], humans=tuple(sc.HUMAN_STARTS))

    def nominal(self, intent: str, trigger: float | None, sharing: bool = True) -> sc.Scenario:
        """The unjittered start of a case under this placement."""
        av1 = (sc.AV1_START[0], self.av1_s, sc.AV1_START[2])
        starts = (av1, sc.AV2_START) + tuple(self.humans)
        return sc.Scenario(intent=intent, trigger=trigger, sharing=sharing,
                           lanes=tuple(start[0] for start in starts),
                           longitudinal=tuple(start[1] for start in starts),
                           speeds=tuple(start[2] for start in starts))

    def jittered(self, intent: str, trigger: float | None, rng: np.random.Generator,
                 sharing: bool = True) -> sc.Scenario:
        """A jittered start of a case: the same draws, in the same order, as `Scenario.sample`
        with a given intent and trigger (s uniform +-5 m, then speed uniform +-1 m/s)."""
        base = self.nominal(intent, trigger, sharing)
        s_jitter = rng.uniform(-sc.HUMAN_S_JITTER, sc.HUMAN_S_JITTER, sc.NUM_HUMANS)
        v_jitter = rng.uniform(-sc.HUMAN_SPEED_JITTER, sc.HUMAN_SPEED_JITTER, sc.NUM_HUMANS)
        return dataclasses.replace(
            base,
            longitudinal=base.longitudinal[:2] + tuple(
                s + ds for s, ds in zip(base.longitudinal[2:], s_jitter, strict=True)),
            speeds=base.speeds[:2] + tuple(
                v + dv for v, dv in zip(base.speeds[2:], v_jitter, strict=True)),
        )

    def margins(self) -> tuple[float, ...]:
        """Each human's distance (m) from its nominal s to the nearer end of its lane; at least
        `HUMAN_S_JITTER` keeps every jittered start on the lane."""
        return tuple(min(s, sc.LANES[lane].length - s) for lane, s, _ in self.humans)


def case_name(case: Case) -> str:
    """'IDLE', 'LANE_LEFT@220', ...: a case as written in tables."""
    intent, trigger = case
    return intent if trigger is None else f"{intent}@{trigger:g}"


def case_weights(cases: Sequence[Case] = sc.CASES) -> np.ndarray:
    """(len(cases),) the probability training gives each case: intent uniform over the four
    intents, then trigger uniform over the intent's three (IDLE 1/4, every other case 1/12),
    renormalised over the given cases (`Layout.case_weights` of `PAPER`)."""
    return PAPER.case_weights([(case,) for case in cases])


def new_env() -> IntentMergeEnv:
    """A reference env to reuse across runs (each run resets it with its own scenario)."""
    return IntentMergeEnv(scenario=sc.Scenario.nominal("IDLE"))


# --------------------------------------------------------------------------------------------
# (a) Sender safety.
# --------------------------------------------------------------------------------------------
def sender_crashes(scenario: sc.Scenario, env: IntentMergeEnv | None = None,
                   horizon: int = sc.MAX_EPISODE_STEPS) -> bool:
    """Whether AV 2 collides within `horizon` policy steps while AV 1 is held on the ramp.

    The run is not cut at AV 1's termination (its crash into the obstacle at x = 310 m): see the
    module docstring. A crashed vehicle keeps `crashed` set, so the flag at the end tells.
    """
    env = env or new_env()
    env.reset(options={"scenario": scenario})
    for _ in range(horizon):
        env.step(HOLD_ACTION)
        if env.sender.crashed:
            return True
    return False


@dataclasses.dataclass(frozen=True)
class SafetyResult:
    """AV 2's collisions over jittered starts of one case."""

    case: Case
    starts: int
    crashes: int

    @property
    def collision_free_rate(self) -> float:
        """Share of starts (0-1) in which AV 2 did not collide."""
        return 1.0 - self.crashes / self.starts


def sender_safety(placement: Placement, starts: int, seed: int = 0,
                  cases: Sequence[Case] = sc.CASES) -> list[SafetyResult]:
    """AV 2's collision count per case over `starts` jittered starts (check (a)).

    Case k's starts are drawn from `np.random.default_rng([seed, k])`, k its index in
    `scenario.CASES`, so a case's starts do not depend on which other cases are run.
    """
    env = new_env()
    results = []
    for case in cases:
        rng = np.random.default_rng([seed, sc.CASES.index(case)])
        crashes = sum(sender_crashes(placement.jittered(*case, rng), env)
                      for _ in range(starts))
        results.append(SafetyResult(case, starts, crashes))
    return results


# --------------------------------------------------------------------------------------------
# (b) Receiver plans.
# --------------------------------------------------------------------------------------------
def receiver_plans(speed_steps: int = 4,
                   horizon: int = sc.MAX_EPISODE_STEPS) -> tuple[tuple[int, ...], ...]:
    """The open-loop plans of check (b), each AV 1's action (highway-env id) at policy steps
    1..horizon.

    At steps 1..speed_steps one of IDLE, FASTER, SLOWER; IDLE after; and at most one LANE_LEFT,
    at one of the steps speed_steps+1..horizon (or none: AV 1 then hits the obstacle). Ordered
    so that, among plans with equal scores, the first has the fewest speed changes.
    """
    plans = []
    for prefix in itertools.product(SPEED_ACTIONS, repeat=speed_steps):
        for merge_step in [*range(speed_steps + 1, horizon + 1), None]:
            actions = list(prefix) + [IDLE] * (horizon - speed_steps)
            if merge_step is not None:
                actions[merge_step - 1] = MERGE_ACTION
            plans.append(tuple(actions))
    return tuple(sorted(plans, key=lambda p: (sum(a != IDLE for a in p[:speed_steps]), p)))


def describe_plan(plan: Sequence[int], steps: int | None = None) -> str:
    """A plan in words: its non-IDLE actions with their policy steps (1-based), e.g.
    'FASTER@1 FASTER@2 LANE_LEFT@7'; 'IDLE' if it has none. `steps` cuts it at the episode's
    end, so that actions the episode never reached are not listed."""
    steps = len(plan) if steps is None else steps
    words = [f"{sc.ACTIONS[a]}@{t + 1}" for t, a in enumerate(plan[:steps]) if a != IDLE]
    return " ".join(words) or "IDLE"


@dataclasses.dataclass(frozen=True)
class Outcome:
    """One episode of a plan in one case.

    Attributes:
        score: cumulative reward.
        steps: policy steps until the episode ended.
        crashed: AV 1 crashed.
        merge_step: the policy step of the merge (-1: AV 1 never merged).
        lead: AV 1's x minus AV 2's x (m) at the end of the merge step (nan: no merge);
            positive when AV 1 merged ahead of AV 2.
        sender_step: the policy step at which AV 2 took its committed action (-1: none yet).
        sender_crashed: AV 2 crashed during the episode.
    """

    score: float
    steps: int
    crashed: bool
    merge_step: int
    lead: float
    sender_step: int
    sender_crashed: bool


@dataclasses.dataclass(frozen=True)
class _Running:
    """An episode's figures so far (`Outcome` without the final state)."""

    score: float = 0.0
    merge_step: int = -1
    lead: float = math.nan
    sender_step: int = -1

    def after(self, env: IntentMergeEnv, reward: float, info: dict) -> _Running:
        merged = info["merge_step"] == env.policy_steps
        fired = info["sender_action"] != IDLE
        return _Running(
            score=self.score + reward,
            merge_step=env.policy_steps if merged else self.merge_step,
            lead=float(env.vehicle.position[0] - env.sender.position[0]) if merged else self.lead,
            sender_step=env.policy_steps if fired else self.sender_step)

    def outcome(self, env: IntentMergeEnv) -> Outcome:
        return Outcome(score=self.score, steps=env.policy_steps,
                       crashed=bool(env.vehicle.crashed), merge_step=self.merge_step,
                       lead=self.lead, sender_step=self.sender_step,
                       sender_crashed=bool(env.sender.crashed))


def _av1_key(env: IntentMergeEnv) -> tuple:
    """AV 1's full state after a step: equal keys after two actions from the same state mean
    the two actions had the same effect (the dynamics are deterministic)."""
    v = env.vehicle
    return (tuple(v.position), v.heading, v.speed, v.target_speed, v.speed_index,
            v.target_lane_index, v.crashed)


def plan_scores(scenario: sc.Scenario, plans: Sequence[Sequence[int]],
                env: IntentMergeEnv | None = None) -> list[Outcome]:
    """Every plan's `Outcome` in one start; equal to running each plan with `rollout`.

    Simulates the trie of plan prefixes depth-first, deep-copying the env where plans branch.
    All plans must have the same length.
    """
    env = env or new_env()
    env.reset(options={"scenario": scenario})
    outcomes: list[Outcome | None] = [None] * len(plans)
    horizon = len(plans[0])

    def expand(env: IntentMergeEnv, members: list[int], running: _Running) -> None:
        depth = env.policy_steps
        groups: dict[int, list[int]] = {}
        for i in members:
            groups.setdefault(plans[i][depth], []).append(i)
        # Step each distinct action (IDLE first, so that no-op actions join it), then merge the
        # groups whose action had the same effect.
        children: dict[tuple, list] = {}
        ordered = sorted(groups, key=lambda a: a != IDLE)
        for k, action in enumerate(ordered):
            child = env if k == len(ordered) - 1 else copy.deepcopy(env)
            _, reward, terminated, truncated, info = child.step(action)
            key = _av1_key(child)
            if key in children:
                children[key][1].extend(groups[action])
                continue
            done = terminated or truncated or child.policy_steps == horizon
            children[key] = [child, list(groups[action]), running.after(child, reward, info),
                             done]
        for child, group, child_running, done in children.values():
            if done:
                outcome = child_running.outcome(child)
                for i in group:
                    outcomes[i] = outcome
            else:
                expand(child, group, child_running)

    expand(env, list(range(len(plans))), _Running())
    return outcomes


def rollout(scenario: sc.Scenario, plan: Sequence[int],
            env: IntentMergeEnv | None = None) -> Outcome:
    """One plan's `Outcome`, by running the episode plainly (the check on `plan_scores`)."""
    env = env or new_env()
    env.reset(options={"scenario": scenario})
    running = _Running()
    for action in plan:
        _, reward, terminated, truncated, info = env.step(action)
        running = running.after(env, reward, info)
        if terminated or truncated:
            break
    return running.outcome(env)


def score_table(placement: Placement, plans: Sequence[Sequence[int]],
                cases: Iterable[Case] = sc.CASES) -> list[list[Outcome]]:
    """Each case's plan outcomes from the nominal start of `placement`: [case][plan]."""
    env = new_env()
    return [plan_scores(placement.nominal(*case), plans, env) for case in cases]


@dataclasses.dataclass(frozen=True)
class IntentValue:
    """Check (b)'s figures: how much a receiver that knows the group (the case, or only the
    intent: what sharing tells) gains over the best single plan for all groups.

    Attributes:
        labels: the groups: case names (`case_name`) or intent names.
        weights: (n_groups,) each group's probability under training's draw.
        scores: (n_groups, n_plans) each plan's score in each group (for an intent, the mean
            over its triggers, which training draws uniformly).
        best: (n_groups,) index of each group's best plan (the first among equals).
        common: index of the best single plan for all groups (highest weighted mean score).
    """

    labels: tuple[str, ...]
    weights: np.ndarray
    scores: np.ndarray
    best: np.ndarray
    common: int

    @property
    def best_scores(self) -> np.ndarray:
        """(n_groups,) each group's best score."""
        return self.scores[np.arange(len(self.labels)), self.best]

    @property
    def common_scores(self) -> np.ndarray:
        """(n_groups,) the best single plan's score in each group."""
        return self.scores[:, self.common]

    @property
    def informed(self) -> float:
        """Weighted mean of the per-group best scores: what knowing the group allows."""
        return float(self.weights @ self.best_scores)

    @property
    def uninformed(self) -> float:
        """Weighted mean score of the best single plan: the best without knowing the group."""
        return float(self.weights @ self.common_scores)

    @property
    def value(self) -> float:
        """informed - uninformed (>= 0): the value of knowing the group, in reward."""
        return self.informed - self.uninformed

    def regret(self) -> np.ndarray:
        """(n_groups, n_groups): entry [i, j] is how much group j's best score exceeds the
        score in group j of group i's best plan (0 on the diagonal); > 0 means group i's best
        plan is not optimal in group j."""
        return self.best_scores[None, :] - self.scores[:, self.best].T

    def pair_regrets(self) -> dict[tuple[str, str], float]:
        """For each pair of groups, the smaller of the two ways' `regret`: positive means
        neither group's best plan is optimal in the other (their best plans differ)."""
        regret = self.regret()
        n = len(self.labels)
        return {(self.labels[i], self.labels[j]): float(min(regret[i, j], regret[j, i]))
                for i in range(n) for j in range(i + 1, n)}


def case_value(scores: np.ndarray, cases: Sequence[Case] = sc.CASES) -> IntentValue:
    """Check (b)'s figures per case, from a (n_cases, n_plans) score table."""
    scores = np.asarray(scores, dtype=np.float64)
    weights = case_weights(cases)
    return IntentValue(labels=tuple(case_name(c) for c in cases), weights=weights,
                       scores=scores, best=np.argmax(scores, axis=1),
                       common=int(np.argmax(weights @ scores)))


def intent_value(scores: np.ndarray, cases: Sequence[Case] = sc.CASES) -> IntentValue:
    """Check (b)'s figures per intent (its cases' mean score), from a (n_cases, n_plans) score
    table: what a receiver that is told the intent, not the trigger, can do."""
    scores = np.asarray(scores, dtype=np.float64)
    case_w = case_weights(cases)
    intents = tuple(dict.fromkeys(intent for intent, _ in cases))
    rows = [[c for c, (intent, _) in enumerate(cases) if intent == name] for name in intents]
    grouped = np.stack([scores[r].mean(axis=0) for r in rows])
    weights = np.array([case_w[r].sum() for r in rows])
    return IntentValue(labels=intents, weights=weights, scores=grouped,
                       best=np.argmax(grouped, axis=1), common=int(np.argmax(weights @ grouped)))


def min_cross_intent_regret(value: IntentValue, cases: Sequence[Case]) -> float:
    """For a per-case `IntentValue`: the smallest loss from running one case's best plan in a
    case of another intent. Positive means no plan is best for cases of two intents."""
    intents = np.array([intent for intent, _ in cases])
    other = intents[:, None] != intents[None, :]
    return float(value.regret()[other].min())


# "Alongside AV 2" for LANE_LEFT's merge: centres within two vehicle lengths (m). The merges
# measured are 3.7-6.3 m from AV 2; a merge 30 m behind it is not into the space it leaves.
ALONGSIDE = 2 * 5.0


def figure2_behaviour(case: Case, outcome: Outcome) -> bool:
    """Whether a case's best plan merges as the paper's Figure 2 describes the trained AV 1:
    IDLE: behind AV 2; FASTER: behind it (late in the zone); SLOWER: in front of it; LANE_LEFT:
    at the policy step at which AV 2 changes lane, alongside it (into the space it leaves).
    AV 1 must merge without crashing."""
    intent, _ = case
    if outcome.crashed or outcome.merge_step < 0:
        return False
    if intent in ("IDLE", "FASTER"):
        return outcome.lead < 0
    if intent == "SLOWER":
        return outcome.lead > 0
    return outcome.merge_step == outcome.sender_step and abs(outcome.lead) < ALONGSIDE


# --------------------------------------------------------------------------------------------
# Any layout, in the JAX simulator.
# --------------------------------------------------------------------------------------------
def sender_crash_rates(layout: Layout, starts: int = 100, seed: int = 0) -> dict[str, float]:
    """Per senders' case (named "INTENT@trigger+..."), the share of jittered starts in which
    any sender crashes within 20 policy steps with the receivers held back."""
    env = MultiAgentMerge(layout)
    params = env.default_params
    cases = layout.cases
    intents, triggers = layout.case_arrays()
    hold = jnp.full((layout.num_receivers,), HOLD_ACTION)

    def episode(key, intent, trigger_x):
        _, state = env.jittered_start(key, intent, trigger_x, params)

        def body(state, _):
            state = env.transition(state, hold)[1]
            return state, None

        state, _ = jax.lax.scan(body, state, None, length=sc.MAX_EPISODE_STEPS)
        return jnp.any(state.vehicles.crashed[layout.sender_slots])

    keys = jax.random.split(jax.random.PRNGKey(seed), starts)
    run = jax.jit(jax.vmap(jax.vmap(episode, in_axes=(0, None, None)), in_axes=(None, 0, 0)))
    crashed = np.asarray(run(keys, jnp.asarray(intents), jnp.asarray(triggers)))  # (cases, S)
    return {case_label(case): float(rate) for case, rate in zip(cases, crashed.mean(axis=1),
                                                                strict=True)}


def random_joint_plans(num_receivers: int, count: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    """`count` random joint plans: per receiver, its speed actions for the first 4 policy
    steps (IDLE, FASTER or SLOWER each) and the step (4-15) from which it asks LANE_LEFT at
    every step until it is on the highway (then IDLE). Returns (speed (P, K, 4), merge (P, K))."""
    rng = np.random.default_rng(seed)
    choices = np.array([sc.ACTION_ID[a] for a in ("IDLE", "FASTER", "SLOWER")], np.int32)
    speed = choices[rng.integers(0, 3, (count, num_receivers, 4))]
    merge = rng.integers(4, 16, (count, num_receivers)).astype(np.int32)
    return speed, merge


def receivers_can_merge(layout: Layout, plans: int = 512, seed: int = 0) -> dict[str, dict]:
    """Per senders' case, from the nominal start: over `plans` random joint receiver plans
    (`random_joint_plans`), how many end (20 policy steps, or the episode's end) with every
    receiver on the highway and none crashed, and the best such plan's summed return."""
    env = MultiAgentMerge(layout)
    params = env.default_params.replace(jitter=jnp.asarray(False))
    cases = layout.cases
    intents, triggers = (jnp.asarray(x) for x in layout.case_arrays())
    speed, merge = random_joint_plans(layout.num_receivers, plans, seed)
    highway = jnp.asarray(np.isin(np.arange(sc.NUM_LANES), sc.HIGHWAY_LANE_IDS))

    def episode(intent, trigger_x, speed, merge):
        _, state = env.jittered_start(jax.random.PRNGKey(0), intent, trigger_x, params)

        def body(carry, t):
            state, done, total = carry
            on_highway = highway[state.vehicles.lane[:layout.num_receivers]]
            action = jnp.where(t < 4, speed[:, jnp.minimum(t, 3)], sc.ACTION_ID["IDLE"])
            action = jnp.where((t >= merge) & ~on_highway, sc.ACTION_ID["LANE_LEFT"], action)
            _, next_state, reward, _, _, info = env.transition(state, action)
            ended = info["episode_terminated"] | info["episode_truncated"]
            state = jax.tree.map(lambda a, b: jnp.where(done, a, b), state, next_state)
            total = total + jnp.where(done, 0.0, jnp.sum(reward))
            return (state, done | ended, total), None

        init = (state, jnp.asarray(False), jnp.zeros((), state.vehicles.speed.dtype))
        (state, _, total), _ = jax.lax.scan(body, init, jnp.arange(sc.MAX_EPISODE_STEPS))
        k = layout.num_receivers
        ok = jnp.all(state.merged) & ~jnp.any(state.vehicles.crashed[:k])
        return ok, total

    run = jax.jit(jax.vmap(jax.vmap(episode, in_axes=(None, None, 0, 0)),
                           in_axes=(0, 0, None, None)))
    ok, total = (np.asarray(x) for x in run(intents, triggers, jnp.asarray(speed),
                                            jnp.asarray(merge)))
    out = {}
    for i, case in enumerate(cases):
        good = ok[i]
        out[case_label(case)] = {
            "plans": int(plans), "merging_crash_free": int(good.sum()),
            "best_return": float(total[i][good].max()) if good.any() else None}
    return out


def planned_merges(layout: Layout, width: int = 8, movers: int | None = None
                   ) -> dict[str, dict]:
    """Per senders' case, from the nominal start: the receivers' joint plan with the case
    known (`search.plan_each`, `width` nodes, at most `movers` receivers acting per step;
    None: any), replayed in the JAX simulator: its return per receiver, and whether it ends
    with every receiver merged and none crashed."""
    env = MultiAgentMerge(layout)
    states = jax.tree.map(lambda x: x[0], start_states(env, [layout.nominal()],
                                                       range(len(layout.cases))))
    plans = plan_each(layout, states, SearchConfig(width=width), movers)
    ok = merged_crash_free(replay(env, states, plans.receiver_actions[:, 0]))
    return {case_label(case): {
        "return_per_receiver": float(plans.value[i]) / layout.num_receivers,
        "merged_crash_free": bool(ok[i])}
        for i, case in enumerate(layout.cases)}
