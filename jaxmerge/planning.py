"""What a receiver can achieve: closed-loop search in the JAX simulator, with no learner.

The yardstick for the learners. From a given start (the humans' jitter), for each of the 10
intent cases, the best return a receiver (AV 1) can get when it knows

- `"case"`: the case (intent and trigger): one deterministic episode per case, planned alone;
- `"intent"`: the intent only, as sharing tells it: AV 1's observation holds the intent vector,
  and the trigger shows only once AV 2 acts on it;
- `"none"`: nothing (no sharing): AV 1 must act alike in every case until AV 2's behaviour
  tells the cases apart.

The model is the simulator itself (`IntentMerge.transition`, deterministic from a start), so
the search needs no second copy of the dynamics, and what it returns is an *achievable*
policy: for each case, AV 1's actions, which replay the planned returns in the JAX simulator
and in highway-env (`jaxmerge.reference`): a lower bound on the optimum at each level.

Information sets. A receiver's policy may depend only on what it has observed. The cases of a
start are one simulation each; two cases are *indistinguishable* at policy step t when AV 1's
observations agreed at every step up to t (they then must get the same action at t). Before
AV 2 acts on its intent every case of a start is the same simulation, bit for bit (AV 2 is
driven by its trigger rule, not by AV 1), so which cases are indistinguishable at step t does
not depend on AV 1's actions: it is read once from a probe episode (`information_partition`)
and checked during the search on every node (`SearchResult.partition_violations`). With
sharing the intent vector tells the intents apart from step 0; without it, the first case
known is SLOWER@160, when AV 2 slows at x = 160 m. The partition over time is a tree: each
set of indistinguishable cases (a *group*) splits into smaller ones as AV 2 acts.

The search: a beam search over AV 1's actions, one beam of `width` nodes per group, all
groups of all starts stepped together under `vmap` (one compiled env step for the whole
search). A node of a group holds the states of the group's cases (which are identical before
AV 2 acts, and then differ only in AV 2's and the humans' reactions); each step it is expanded
by the five meta-actions, the children are scored by the group's weighted return so far, nodes
that reach the same state from the same parent are merged, and the best `width` are kept. At
a split every child group starts from the parent's nodes: a node's value is then the sum over
its child groups of the best descendant in each, and the policy is read top down (the best
root node, then in each child group the best descendant of the chosen node, and so on). So
that every promising parent keeps a descendant in every child group, the best continuation of
each of the parent group's top `reserve` nodes is always kept (without it one child group may
keep only descendants of parents that another child group dropped).

Bounds. The returned values are lower bounds on the optimal value of each level. Upper bounds
where the search gives them: the optimal value with less information never exceeds that with
more, so the prior-weighted mean of the `"case"` values bounds the other levels only up to
the beam's own gap; `docs` report the width at which the values stop changing.

Cost: every step expands `width x 5` children of every case of every start; at width 128 the
10 cases of 101 starts are 650,000 env transitions per policy step.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmerge import dynamics, feasibility
from jaxmerge import scenario as sc
from jaxmerge.env import IntentMerge, initial_vehicles
from jaxmerge.state import EnvState

LEVELS = ("case", "intent", "none")
NUM_ACTIONS = len(sc.ACTIONS)
# A score added to the reserved continuations so that `top_k` keeps them first; larger than
# any return gap (returns lie within +-100 over an episode).
_RESERVED = 1e6


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Attributes:
        width: beam nodes kept per group and start.
        reserve: at a split, each of the parent group's best `reserve` nodes keeps its best
            continuation in every child group (at most `width`).
        horizon: policy steps searched (the episode's truncation).
        resolution: (x, y, speed) in m, m, m/s: nodes of one group and parent whose AV 1 lies
            in one cell of this grid (same lanes, targets, crash and merge flags) count as one
            state, the best return kept (`_fingerprint`); None: only equal states merge.
            Measured from the nominal start: at width 32 with the default cells the "case"
            values equal width 512's with equal states only (and width 128's fall 0.1 short).
        children: stepped children per node, on average (the best-ranked parents' distinct
            actions first); at most 4 actions of AV 1 differ from IDLE's in effect anywhere on
            this road, 3 on the ramp.
    """

    width: int = 128
    reserve: int = 16
    horizon: int = sc.MAX_EPISODE_STEPS
    resolution: tuple[float, float, float] | None = (1.0, 0.5, 0.5)
    children: float = 3.5
    reserve_children: int = 1

    def __post_init__(self):
        if not isinstance(self.width, int) or self.width < 1:
            raise ValueError(f"width must be a positive int, got {self.width!r}")
        if not isinstance(self.reserve, int) or not 0 <= self.reserve <= self.width:
            raise ValueError(f"reserve must be an int in [0, width={self.width}], "
                             f"got {self.reserve!r}")
        if not isinstance(self.horizon, int) or not 1 <= self.horizon <= sc.MAX_EPISODE_STEPS:
            raise ValueError(f"horizon must be an int in [1, {sc.MAX_EPISODE_STEPS}], "
                             f"got {self.horizon!r}")


# Each level's search, chosen on 8 jittered starts apart from the reported ones (seed 123) and
# the nominal start (docs/yardstick.md): the widths at which the values stopped changing.
LEVEL_CONFIGS = {"case": SearchConfig(width=32, reserve=16),
                 "intent": SearchConfig(width=64, reserve=32),
                 "none": SearchConfig(width=64, reserve=48)}


# --------------------------------------------------------------------------------------------
# Information sets.
# --------------------------------------------------------------------------------------------
def case_weights(cases: Sequence[int] = tuple(range(len(sc.CASES)))) -> np.ndarray:
    """(C,) the probability training gives each case (`scenario.CASES` indices): intent uniform
    over the four, then trigger uniform over its three (IDLE 1/4, others 1/12), renormalised
    (`feasibility.case_weights`)."""
    return feasibility.case_weights([sc.CASES[c] for c in cases])


def jittered_starts(num_starts: int, seed: int = 0, nominal: bool = True) -> list[sc.Scenario]:
    """The starts searched: the nominal one (first, with `nominal`) and `num_starts` jittered.

    A start is the humans' placement; every case of it shares it (the cases then differ only
    in AV 2's intent and trigger, what the receiver does not know). Jittered start j is
    `Scenario.sample(numpy.random.default_rng([seed, j]), intent="IDLE")`: the humans' s
    uniform +-5 m and speeds uniform +-1 m/s around their nominal values, as training draws
    them. Returned as IDLE scenarios; `case_scenarios` gives each case's.
    """
    if num_starts < 0:
        raise ValueError(f"num_starts must be >= 0, got {num_starts}")
    starts = [sc.Scenario.nominal("IDLE")] if nominal else []
    return starts + [sc.Scenario.sample(np.random.default_rng([seed, j]), intent="IDLE")
                     for j in range(num_starts)]


def case_scenarios(start: sc.Scenario, cases: Sequence[int]) -> list[sc.Scenario]:
    """Each case's scenario from one start (the same placement, the case's intent, trigger)."""
    return [dataclasses.replace(start, intent=sc.CASES[c][0], trigger=sc.CASES[c][1])
            for c in cases]


def start_states(env: IntentMerge, starts: Sequence[sc.Scenario],
                 cases: Sequence[int]) -> EnvState:
    """The JAX states of every case from each start: leaves (P, C, ...), as `IntentMerge.
    reset_to` makes them (one compiled call), so that highway-env can start from the same
    `Scenario`s (`case_scenarios`)."""
    scenarios = [case_scenarios(start, cases) for start in starts]

    def field(name, dtype):
        return np.array([[getattr(s, name) for s in row] for row in scenarios], dtype)

    intent = np.array([[sc.INTENT_ID[s.intent] for s in row] for row in scenarios], np.int32)
    trigger_x = np.array([[s.trigger_x for s in row] for row in scenarios])
    sharing = np.array([[s.sharing for s in row] for row in scenarios])
    return _start_states(env, field("lanes", np.int32), field("longitudinal", np.float64),
                         field("speeds", np.float64), intent, trigger_x, sharing)


@functools.partial(jax.jit, static_argnums=0)
def _start_states(env: IntentMerge, lanes, longitudinal, speeds, intent, trigger_x, sharing):
    def one(lanes, longitudinal, speeds, intent, trigger_x, sharing):
        return env.start(initial_vehicles(lanes, longitudinal, speeds), intent, trigger_x,
                         sharing)[1]

    return jax.vmap(jax.vmap(one))(lanes, longitudinal, speeds, intent, trigger_x, sharing)


def information_partition(env: IntentMerge, states: EnvState, level: str,
                          horizon: int = sc.MAX_EPISODE_STEPS) -> np.ndarray:
    """(horizon, C) int: at each policy step, each case's group, named by its first case.

    Cases c and c' share a group at step t when AV 1's observations of them agreed at every
    step before t (and at the start), under the level's observation: with the intent vector
    ("intent"), without it ("none"); every case alone ("case"). Read from one probe episode of
    the given start states (leaves (C, ...), one start) in which AV 1 holds on the ramp
    (SLOWER); the search checks on every node that it holds for other actions too.
    """
    if level not in LEVELS:
        raise ValueError(f"unknown information level {level!r}; allowed: {', '.join(LEVELS)}")
    num_cases = states.step_count.shape[0]
    if level == "case":
        return np.tile(np.arange(num_cases), (horizon, 1))
    states = states.replace(sharing=jnp.full((num_cases,), level == "intent"))
    hold = jnp.full((horizon - 1, num_cases), sc.ACTION_ID["SLOWER"], jnp.int32)
    observations = np.asarray(_probe(env, states, hold))  # (horizon, C, obs_dim)
    partition = np.zeros((horizon, num_cases), np.int64)
    history = np.zeros((num_cases, 0), np.float32)
    for t in range(horizon):
        history = np.concatenate([history, observations[t]], axis=1)
        for c in range(num_cases):
            partition[t, c] = next(k for k in range(num_cases)
                                   if np.array_equal(history[k], history[c]))
    return partition


@functools.partial(jax.jit, static_argnums=0)
def _probe(env: IntentMerge, states: EnvState, actions):
    """(T + 1, C, obs_dim) AV 1's observations from `states` (C,) under `actions` (T, C)."""

    def step(states, action):
        obs, states, *_ = jax.vmap(env.transition)(states, action)
        return states, obs

    _, observations = jax.lax.scan(step, states, actions)
    return jnp.concatenate([jax.vmap(env.observe)(states)[None], observations])


@dataclasses.dataclass(frozen=True)
class Group:
    """A set of cases that are indistinguishable over the policy steps [start, end).

    Attributes:
        cases: the cases (indices into the search's case list), in increasing order.
        start, end: policy steps; the group acts at steps start .. end - 1.
        event: the index of the split event at `start` (`Schedule.event_steps`).
        children: indices of the groups it splits into at `end` (none when end = horizon).
    """

    cases: tuple[int, ...]
    start: int
    end: int
    event: int
    children: tuple[int, ...]


@dataclasses.dataclass(frozen=True)
class Schedule:
    """The information tree of a partition (`information_partition`), as the search reads it.

    Attributes:
        partition: (horizon, C) each case's group (its first case) at each step.
        event_steps: the steps at which the partition changes; step 0 is always one (the
            start, a virtual group of every case with one node, splits into step 0's groups).
        groups: the tree's groups; their `event` indexes `event_steps`.
    """

    partition: np.ndarray
    event_steps: tuple[int, ...]
    groups: tuple[Group, ...]

    @classmethod
    def from_partition(cls, partition: np.ndarray) -> Schedule:
        partition = np.asarray(partition)
        horizon, num_cases = partition.shape
        for t in range(1, horizon):  # information sets only refine
            for c in range(num_cases):
                if not np.all(partition[t - 1, partition[t] == partition[t, c]]
                              == partition[t - 1, c]):
                    raise ValueError(f"the partition merges groups at step {t}")
        events = [0] + [t for t in range(1, horizon)
                        if not np.array_equal(partition[t], partition[t - 1])]
        groups: list[Group] = []
        open_groups: dict[tuple[int, ...], int] = {}
        for t in range(horizon + 1):
            current = ({} if t == horizon else
                       {tuple(np.flatnonzero(partition[t] == rep)): None
                        for rep in np.unique(partition[t])})
            for members, index in list(open_groups.items()):
                if members not in current:  # it ends here: split (or the horizon)
                    children = tuple(k for k in range(num_cases)
                                     if t < horizon and partition[t, k] == k
                                     and set(np.flatnonzero(partition[t] == k)) <= set(members))
                    groups[index] = dataclasses.replace(groups[index], end=t,
                                                        children=children)
                    del open_groups[members]
            for members in current:
                if members not in open_groups:
                    open_groups[members] = len(groups)
                    groups.append(Group(cases=members, start=t, end=horizon,
                                        event=events.index(t), children=()))
        # children were recorded by their first case; turn them into group indices
        by_start_and_first = {(g.start, g.cases[0]): i for i, g in enumerate(groups)}
        groups = [dataclasses.replace(g, children=tuple(by_start_and_first[(g.end, k)]
                                                        for k in g.children))
                  for g in groups]
        return cls(partition=partition, event_steps=tuple(events), groups=tuple(groups))

    @property
    def roots(self) -> tuple[int, ...]:
        """The groups of step 0."""
        return tuple(i for i, g in enumerate(self.groups) if g.start == 0)

    def start_event(self) -> np.ndarray:
        """(horizon, C) the event index at which each case's group of step t began."""
        horizon, num_cases = self.partition.shape
        table = np.zeros((horizon, num_cases), np.int32)
        for g in self.groups:
            table[g.start:g.end, list(g.cases)] = g.event
        return table


# --------------------------------------------------------------------------------------------
# The search.
# --------------------------------------------------------------------------------------------
def _fingerprint(state: EnvState, resolution=None):
    """() a number that equal states share: the state's fields under a fixed random projection.

    With `resolution` (x, y, speed in m, m, m/s), AV 1's position and speed are rounded to it
    first and only AV 1's state is read: nodes whose AV 1 is about as far, as fast, on the same
    lanes and targets, then count as one (the better return is kept).
    """
    v = state.vehicles
    if resolution is None:
        fields = jnp.concatenate([
            v.position.reshape(-1), v.heading, v.speed, v.target_speed,
            v.target_lane.astype(v.speed.dtype), v.lane.astype(v.speed.dtype),
            v.crashed.astype(v.speed.dtype), v.timer,
            jnp.stack([state.merged, state.sender_fired]).astype(v.speed.dtype)])
    else:
        dx, dy, dv = resolution
        fields = jnp.stack([
            jnp.floor(v.position[0, 0] / dx), jnp.floor(v.position[0, 1] / dy),
            jnp.floor(v.speed[0] / dv), v.target_speed[0], v.target_lane[0].astype(v.speed.dtype),
            v.lane[0].astype(v.speed.dtype), v.crashed[0].astype(v.speed.dtype),
            state.merged.astype(v.speed.dtype)])
    weights = jax.random.normal(jax.random.key(0), fields.shape, fields.dtype)
    return jnp.sum(fields * weights)


@struct.dataclass
class _Tables:
    """The schedule as arrays the compiled search indexes by step (traced inputs)."""

    same_group: jax.Array  # (H, C, C) bool: c and c' in one group at step t
    representative: jax.Array  # (H, C) int: the group's first case
    start_event: jax.Array  # (H, C) int: the event at which the group began
    event_of_step: jax.Array  # (H,) int: the event at step t, or -1


def _tables(schedule: Schedule) -> _Tables:
    partition = schedule.partition
    horizon = partition.shape[0]
    event_of_step = -np.ones(horizon, np.int32)
    for e, t in enumerate(schedule.event_steps):
        event_of_step[t] = e
    return _Tables(same_group=jnp.asarray(partition[:, :, None] == partition[:, None, :]),
                   representative=jnp.asarray(partition, jnp.int32),
                   start_event=jnp.asarray(schedule.start_event()),
                   event_of_step=jnp.asarray(event_of_step))


def _distinct_actions(vehicles) -> jax.Array:
    """(5,) bool: the meta-actions whose effect on AV 1's targets differs from IDLE's (IDLE
    itself included). The others (a lane change to a lane out of reach, FASTER at the top
    target speed, ...) leave the whole step as IDLE leaves it, so only IDLE is searched."""
    idle = sc.ACTION_ID["IDLE"]

    def targets(action):
        v = dynamics.apply_meta_actions(vehicles, jnp.stack([action, jnp.asarray(idle)]))
        return v.target_lane[0], v.target_speed[0]

    lanes, speeds = jax.vmap(targets)(jnp.arange(NUM_ACTIONS, dtype=jnp.int32))
    return (lanes != lanes[idle]) | (speeds != speeds[idle]) | (jnp.arange(NUM_ACTIONS) == idle)


def _search_program(env: IntentMerge, config: SearchConfig, num_cases: int, num_events: int):
    """The beam search as one jittable function of (start states (P, C), weights (C,),
    sharing, tables).

    Nodes are (P, W, C) arrays: start, slot, case (the slots of one group's cases hold one
    node). Each step: (1) the partition is checked on every node; (2) at a split event the
    ancestors are snapshot and each node becomes its own ancestor; (3) every valid node that
    is not done is expanded by its distinct actions (`_distinct_actions`), packed into
    `children x W` stepped children (the best-ranked parents first, should there be more), and
    every finished node is carried as it is; (4) the children are scored, merged, reserved and
    the best W kept per group. It stops when every node is done.

    Returns the snapshots the host combines (`_combine`): valid (E+1, P, W, C), ancestors
    (E+1, P, W, C, E) at each event and at the end (the slot, at event e, of each node's
    ancestor), returns (P, W, C), actions (P, W, C, H); and diagnostics: the largest
    observation difference between cases of one group (0 when the partition holds), the
    smallest between cases the partition has just split (> 0), the largest share of the
    stepped children's room that the distinct actions asked for (> 1: some were dropped), and
    the steps run.
    """
    width, reserve, horizon = config.width, config.reserve, config.horizon
    IDLE = sc.ACTION_ID["IDLE"]  # noqa: N806
    room = int(np.ceil(config.children * width))
    transition = jax.vmap(env.transition)
    observe = jax.vmap(env.observe)
    distinct = jax.vmap(lambda state: _distinct_actions(state.vehicles))
    fingerprint = jax.vmap(lambda state: _fingerprint(state, config.resolution))

    def flat(tree, axes=3):
        return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[axes:]), tree)

    def along_slots(x, index):
        """x (P, N, C, ...) at index (P, K, C) along axis 1 -> (P, K, C, ...)."""
        return jnp.take_along_axis(x, index.reshape(index.shape + (1,) * (x.ndim - 3)), axis=1)

    def search(states0: EnvState, weights, sharing, tables: _Tables, guides):
        p, w, c = states0.step_count.shape[0], width, num_cases
        num_guides = guides.shape[0]
        dtype = states0.episode_return.dtype
        nodes = {
            "states": jax.tree.map(lambda x: jnp.broadcast_to(x[:, None], (p, w) + x.shape[1:]),
                                   states0),
            "valid": jnp.zeros((p, w, c), bool).at[:, 0].set(True),
            "done": jnp.zeros((p, w, c), bool),
            "returns": jnp.zeros((p, w, c), dtype),
            "ancestors": jnp.zeros((p, w, c, num_events), jnp.int32),
            "actions": -jnp.ones((p, w, c, horizon), jnp.int32),
            "guided": jnp.zeros((p, w, c, num_guides), bool).at[:, 0].set(True),
        }
        diagnostics = {"worst_within": jnp.zeros((), jnp.float32),
                       "least_between": jnp.full((), jnp.inf, jnp.float32),
                       "fullest_room": jnp.zeros((), jnp.float32)}
        snapshots = {"valid": jnp.zeros((num_events + 1, p, w, c), bool),
                     "ancestors": jnp.zeros((num_events + 1, p, w, c, num_events), jnp.int32)}

        def check_partition(nodes, t, diagnostics):
            same = tables.same_group[t]
            states = nodes["states"]
            obs = observe(flat(states.replace(sharing=jnp.broadcast_to(
                sharing, states.sharing.shape)))).reshape(p, w, c, -1)
            diff = jnp.max(jnp.abs(obs[:, :, :, None] - obs[:, :, None, :]), axis=-1)
            live = nodes["valid"] & ~nodes["done"]
            pairs = live[:, :, :, None] & live[:, :, None, :]
            just_split = tables.same_group[jnp.maximum(t - 1, 0)] & ~same & (t > 0)
            return dict(diagnostics,
                        worst_within=jnp.maximum(diagnostics["worst_within"], jnp.max(
                            jnp.where(pairs & same, diff, 0.0))),
                        least_between=jnp.minimum(diagnostics["least_between"], jnp.min(
                            jnp.where(pairs & just_split, diff, jnp.inf))))

        def children_of(nodes, t, diagnostics):
            """(candidates (P, room + W, C) as nodes, the action taken, diagnostics)."""
            rep = tables.representative[t]
            live = nodes["valid"] & ~nodes["done"]
            wanted = distinct(flat(nodes["states"])).reshape(p, w, c, NUM_ACTIONS)
            wanted = wanted & live[..., None]
            # One packing per group: its first case's (all its cases hold the same AV 1).
            wanted = jnp.take_along_axis(wanted, rep[None, None, :, None], axis=2)
            # A guide's action here, or IDLE where it has IDLE's effect (or the guide ended).
            guide_action = jnp.moveaxis(guides[..., t], 0, -1)[:, rep]  # (P, C, G)
            guide_action = jnp.broadcast_to(guide_action[:, None], (p, w, c, num_guides))
            guide_action = jnp.where(
                (guide_action >= 0) & jnp.take_along_axis(
                    wanted, jnp.maximum(guide_action, 0), axis=-1), guide_action, IDLE)
            wanted = jnp.moveaxis(wanted, 2, 1).reshape(p, c, w * NUM_ACTIONS)
            count = jnp.sum(wanted, axis=-1)
            diagnostics = dict(diagnostics, fullest_room=jnp.maximum(
                diagnostics["fullest_room"], jnp.max(count) / room))
            order = jnp.argsort(~wanted, axis=-1, stable=True)[..., :room]  # (P, C, room)
            packed_ok = jnp.moveaxis(jnp.take_along_axis(wanted, order, axis=-1), 1, 2)
            order = jnp.moveaxis(order, 1, 2)  # (P, room, C)
            parent, action = order // NUM_ACTIONS, order % NUM_ACTIONS
            parents = {k: along_slots(v, parent) if k != "states" else
                       jax.tree.map(lambda x: along_slots(x, parent), v)
                       for k, v in nodes.items()}
            followed = along_slots(guide_action, parent) == action[..., None]
            _, stepped, reward, terminated, truncated, _ = transition(
                flat(parents["states"]), action.reshape(-1))
            stepped = jax.tree.map(lambda x: x.reshape((p, room, c) + x.shape[1:]), stepped)
            stepped_nodes = dict(
                parents, states=stepped, valid=packed_ok,
                done=(terminated | truncated).reshape(p, room, c),
                returns=parents["returns"] + reward.reshape(p, room, c),
                actions=parents["actions"].at[..., t].set(action),
                guided=parents["guided"] & followed)
            carried = dict(nodes, valid=nodes["valid"] & nodes["done"])
            candidates = jax.tree.map(lambda a, b: jnp.concatenate([a, b], axis=1),
                                      stepped_nodes, carried)
            return candidates, diagnostics

        def select(candidates, t):
            """The best W per group (see the module docstring): scored, merged, reserved."""
            same = tables.same_group[t]
            score = jnp.einsum("pnk,ck->pnc", candidates["returns"] * weights,
                               same.astype(dtype))
            score = jnp.where(candidates["valid"], score, -jnp.inf)
            # The parent a candidate serves: its ancestor when its group began.
            served = jnp.take_along_axis(candidates["ancestors"],
                                         tables.start_event[t][None, None, :, None],
                                         axis=-1)[..., 0]
            # The guides' lineages first (kept whatever their score), then the reserved ones.
            guided = jnp.any(candidates["guided"], axis=-1)
            priority = jnp.where(guided, score + 2 * _RESERVED, score)
            key = fingerprint(flat(candidates["states"])).reshape(score.shape)
            order = jnp.lexsort((-priority, served, key), axis=1)
            sorted_key = jnp.take_along_axis(key, order, axis=1)
            sorted_served = jnp.take_along_axis(served, order, axis=1)
            repeated = jnp.concatenate(
                [jnp.zeros(score.shape[:1] + (1,) + score.shape[2:], bool),
                 (sorted_key[:, 1:] == sorted_key[:, :-1])
                 & (sorted_served[:, 1:] == sorted_served[:, :-1])], axis=1)
            rows = jnp.arange(p)[:, None, None]
            columns = jnp.arange(c)[None, None, :]
            duplicate = jnp.zeros_like(repeated).at[rows, order, columns].set(repeated)
            # A guide's lineage is never merged away: two guides that pass through one cell may
            # part later, and the one dropped could have scored more (the promise that the
            # policy found scores at least each guide's would fail).
            duplicate = duplicate & ~guided
            score = jnp.where(duplicate, -jnp.inf, score)
            rank = jnp.where(duplicate, -jnp.inf, priority)
            if reserve:
                mine = jnp.where(served[..., None] == jnp.arange(reserve), score[..., None],
                                 -jnp.inf)  # (P, N, C, R)
                best_score, best = jax.lax.top_k(jnp.moveaxis(mine, 1, -1),
                                                 config.reserve_children)  # (P, C, R, m)
                kept = jnp.zeros(score.shape, bool).at[
                    rows[..., None], best, jnp.arange(c)[None, :, None, None]].max(
                        jnp.isfinite(best_score))
                rank = jnp.where(kept, rank + _RESERVED, rank)
            _, chosen = jax.lax.top_k(jnp.moveaxis(rank, 1, -1), w)  # (P, C, W)
            chosen = jnp.moveaxis(chosen, -1, 1)
            # Every case takes its group's selection (its first case's column).
            chosen = jnp.take_along_axis(
                chosen, jnp.broadcast_to(tables.representative[t][None, None], (p, w, c)),
                axis=2)
            nodes = {k: along_slots(v, chosen) if k != "states" else
                     jax.tree.map(lambda x: along_slots(x, chosen), v)
                     for k, v in candidates.items()}
            return dict(nodes, valid=jnp.isfinite(along_slots(score, chosen)))

        def body(carry):
            t, nodes, snapshots, diagnostics = carry
            diagnostics = check_partition(nodes, t, diagnostics)
            event = tables.event_of_step[t]
            e = jnp.maximum(event, 0)
            snapshots = jax.tree.map(
                lambda snap, now: jnp.where(event >= 0, snap.at[e].set(now), snap),
                snapshots, {"valid": nodes["valid"], "ancestors": nodes["ancestors"]})
            slot = jnp.broadcast_to(jnp.arange(w)[None, :, None], (p, w, c))
            nodes = dict(nodes, ancestors=jnp.where(
                event >= 0, nodes["ancestors"].at[..., e].set(slot), nodes["ancestors"]))
            candidates, diagnostics = children_of(nodes, t, diagnostics)
            return t + 1, select(candidates, t), snapshots, diagnostics

        def running(carry):
            t, nodes, _, _ = carry
            return (t < horizon) & jnp.any(nodes["valid"] & ~nodes["done"])

        steps, nodes, snapshots, diagnostics = jax.lax.while_loop(
            running, body, (jnp.zeros((), jnp.int32), nodes, snapshots, diagnostics))
        snapshots = jax.tree.map(lambda snap, now: snap.at[num_events].set(now), snapshots,
                                 {"valid": nodes["valid"], "ancestors": nodes["ancestors"]})
        return {**snapshots, "returns": nodes["returns"], "actions": nodes["actions"],
                **diagnostics, "steps": steps}

    return search


def _combine(schedule: Schedule, weights: np.ndarray, out: dict) -> tuple[np.ndarray, ...]:
    """The best policy from the search's snapshots, bottom-up then top-down (on the host).

    Returns (value (P,), per-case returns (P, C), per-case final slots (P, C)).
    """
    valid, ancestors, returns = (np.asarray(out[k]) for k in ("valid", "ancestors", "returns"))
    final = valid.shape[0] - 1  # the snapshot after the last step
    num_starts, width, num_cases = returns.shape
    rows = np.arange(num_starts)[:, None]

    def end_snapshot(group: Group) -> int:
        """The snapshot of the group's end: its children's event, or the final one."""
        if not group.children:
            return final
        return schedule.groups[group.children[0]].event

    values: dict[int, np.ndarray] = {}  # group -> (P, W) value of its nodes at its end
    for index in sorted(range(len(schedule.groups)), key=lambda i: -schedule.groups[i].start):
        group = schedule.groups[index]
        first = group.cases[0]
        if not group.children:
            value = (returns[:, :, list(group.cases)] * weights[list(group.cases)]).sum(-1)
        else:
            value = np.zeros((num_starts, width))
            for child in group.children:
                value = value + _best_by_parent(schedule, child, values[child], ancestors,
                                                end_snapshot, width)
        snap = end_snapshot(group)
        values[index] = np.where(valid[snap][:, :, first], value, -np.inf)

    # The virtual root: one node, slot 0 at event 0.
    total = np.zeros(num_starts)
    for root in schedule.roots:
        total = total + _best_by_parent(schedule, root, values[root], ancestors, end_snapshot,
                                        width)[:, 0]

    # Top down: the chosen slot of each group's end, from its parent's chosen slot.
    chosen_end: dict[int, np.ndarray] = {}
    parent_slot = {root: np.zeros(num_starts, np.int64) for root in schedule.roots}
    for index in sorted(range(len(schedule.groups)), key=lambda i: schedule.groups[i].start):
        group = schedule.groups[index]
        snap = end_snapshot(group)
        served = ancestors[snap][:, :, group.cases[0], group.event]  # (P, W)
        candidate = np.where(served == parent_slot[index][:, None], values[index], -np.inf)
        chosen_end[index] = np.argmax(candidate, axis=1)
        for child in group.children:
            parent_slot[child] = chosen_end[index]
    final_slot = np.zeros((num_starts, num_cases), np.int64)
    for index, group in enumerate(schedule.groups):
        if not group.children:
            final_slot[:, list(group.cases)] = chosen_end[index][:, None]
    case_returns = returns[rows, final_slot, np.arange(num_cases)[None, :]]
    return total, case_returns, final_slot


def _best_by_parent(schedule, child, child_values, ancestors, end_snapshot, width):
    """(P, W) for each node of the parent group at the child's start: the best value among the
    child group's end nodes descending from it (-inf where none does)."""
    group = schedule.groups[child]
    served = ancestors[end_snapshot(group)][:, :, group.cases[0], group.event]  # (P, W)
    best = np.full(child_values.shape[:1] + (width,), -np.inf)
    rows = np.broadcast_to(np.arange(served.shape[0])[:, None], served.shape)
    np.maximum.at(best, (rows, served), child_values)
    return best


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """A level's best policy found from P starts over C cases.

    Attributes:
        level: "case", "intent" or "none".
        cases: the cases searched (`scenario.CASES` indices).
        weights: (C,) the prior the level's policy maximises (training's, `case_weights`).
        value: (P,) the prior-weighted return of the policy from each start.
        returns: (P, C) each case's return under it.
        actions: (P, C, H) AV 1's actions in each case (-1 after the episode's end); cases
            that are indistinguishable at a step have the same action there.
        partition: (H, C) the information sets searched (`information_partition`).
        partition_violations: the largest observation difference, over every searched node,
            between two cases the partition treats as one (0 when the partition holds).
        split_margin: the smallest observation difference between two cases at the step the
            partition splits them (> 0 when every split is observable).
        fullest_room: the largest share of the stepped children's room (`SearchConfig.
            children`) the distinct actions asked for at a step (> 1: the children of the
            worst-ranked parents were left out there).
        steps: policy steps searched (fewer than the horizon when every node ended sooner).
    """

    level: str
    cases: tuple[int, ...]
    weights: np.ndarray
    value: np.ndarray
    returns: np.ndarray
    actions: np.ndarray
    partition: np.ndarray
    partition_violations: float
    split_margin: float
    fullest_room: float
    steps: int


class Planner:
    """Beam search over AV 1's actions in the JAX simulator, compiled once per shape.

    Args:
        env: the JAX env.
        config: the search's settings.
        cases: the cases searched (default the 10 of `scenario.CASES`).
    """

    def __init__(self, env: IntentMerge | None = None, config: SearchConfig = SearchConfig(),
                 cases: Sequence[int] = tuple(range(len(sc.CASES)))):
        self.env = env or IntentMerge()
        self.config = config
        self.cases = tuple(int(c) for c in cases)
        for c in self.cases:
            if not 0 <= c < len(sc.CASES):
                raise ValueError(f"case index {c} is not one of 0..{len(sc.CASES) - 1}")
        self.weights = case_weights(self.cases)
        # The partition cannot change more often than there are cases (plus step 0).
        self._num_events = len(self.cases)
        self._search = jax.jit(_search_program(self.env, config, len(self.cases),
                                               self._num_events))
        self._schedules: dict[str, Schedule] = {}

    def schedule(self, level: str, states: EnvState) -> Schedule:
        """The level's information tree, read from a probe of the first start's states."""
        if level not in self._schedules:
            partition = information_partition(self.env, jax.tree.map(lambda x: x[0], states),
                                              level, self.config.horizon)
            self._schedules[level] = Schedule.from_partition(partition)
        return self._schedules[level]

    def search(self, level: str, states: EnvState, guides=None) -> SearchResult:
        """The level's best policy found from each start.

        Args:
            level: "case", "intent" or "none".
            states: leaves (P, C, ...), the searched cases' states from P starts
                (`start_states`).
            guides: None, or G policies the search must keep within reach: (G, C, H) or
                (G, P, C, H) AV 1's actions per case (-1 or an action with IDLE's effect:
                IDLE). Their lineages are kept first at every step, so the policy found
                scores at least as well as each of them (a guide that acts unalike in cases
                the level cannot tell apart is followed as its group's first case acts).
        """
        if level not in LEVELS:
            raise ValueError(f"unknown information level {level!r}; allowed: "
                             f"{', '.join(LEVELS)}")
        if states.step_count.shape[1:] != (len(self.cases),):
            raise ValueError(f"states must hold the {len(self.cases)} searched cases of each "
                             f"start (leaves (P, {len(self.cases)}, ...)), got "
                             f"{states.step_count.shape}")
        schedule = self.schedule(level, states)
        weights = jnp.asarray(self.weights, states.episode_return.dtype)
        num_starts, num_cases = states.step_count.shape
        if guides is None:
            guides = np.zeros((0, num_starts, num_cases, self.config.horizon), np.int32)
        guides = np.asarray(guides, np.int32)
        if guides.ndim == 3:
            guides = np.broadcast_to(guides[:, None], (guides.shape[0], num_starts,
                                                       *guides.shape[1:]))
        if guides.shape[1:] != (num_starts, num_cases, self.config.horizon):
            raise ValueError(f"guides must be (G, {num_cases}, {self.config.horizon}) or (G, "
                             f"{num_starts}, {num_cases}, {self.config.horizon}), got "
                             f"{guides.shape}")
        if guides.shape[0] > self.config.width:
            raise ValueError(f"{guides.shape[0]} guides: at most width={self.config.width} (each "
                             "guide's lineage keeps a node of the beam)")
        if guides.size and guides.max() >= NUM_ACTIONS:
            raise ValueError(f"guides hold actions 0..{NUM_ACTIONS - 1} (or -1), got "
                             f"{guides.max()}")
        out = self._search(states, weights, jnp.asarray(level == "intent"), _tables(schedule),
                           jnp.asarray(guides))
        value, returns, final_slot = _combine(schedule, self.weights, out)
        actions = np.asarray(out["actions"])
        rows = np.arange(actions.shape[0])[:, None]
        case_actions = actions[rows, final_slot, np.arange(len(self.cases))[None, :]]
        return SearchResult(
            level=level, cases=self.cases, weights=self.weights, value=value, returns=returns,
            actions=case_actions, partition=schedule.partition,
            partition_violations=float(out["worst_within"]),
            split_margin=float(out["least_between"]),
            fullest_room=float(out["fullest_room"]), steps=int(out["steps"]))


# The nominal start is searched once more, wider, guided by the first search's policy (which
# the wider search then keeps within reach), where the level's width left value behind
# (measured from the nominal start, weighted: "none" 2.928 -> 3.014; "case" and "intent"
# unchanged from width 64 to 512; docs/yardstick.md).
REFINE_CONFIGS = {"case": (), "intent": (),
                  "none": (SearchConfig(width=256, reserve=64, reserve_children=3),)}


def search_starts(level: str, states: EnvState, guide=None, chunk: int = 32,
                  progress=None) -> SearchResult:
    """The level's best policies from P starts (leaves (P, C, ...), the first the nominal one),
    as the yardstick and the demonstrations search them.

    The first start: the level's search (`LEVEL_CONFIGS`), guided by `guide` ((C, H), e.g. the
    best open-loop plan, or (G, C, H): several policies, e.g. trained receivers' nominal
    episodes) if given, then each of `REFINE_CONFIGS[level]` guided by the policy so far. The
    other starts, `chunk` per call (the last padded with repeats, so that every call has one
    shape), guided by the first start's policy (and `guide`): each start's values are at least
    what those policies score there. `progress(message)` hears of each call.
    """
    say = progress or (lambda message: None)
    planner = Planner(config=LEVEL_CONFIGS[level])
    first_states = jax.tree.map(lambda x: x[:1], states)
    given = (np.zeros((0,) + states.step_count.shape[1:] + (planner.config.horizon,), np.int32)
             if guide is None else np.asarray(guide, np.int32))
    given = given.reshape((-1,) + given.shape[-2:])  # (G, C, H)
    results = [planner.search(level, first_states, guides=given if len(given) else None)]
    for config in REFINE_CONFIGS[level]:
        results[0] = Planner(config=config).search(level, first_states,
                                                   guides=results[0].actions[0][None])
    say(f"  {level}: first start searched, value {results[0].value[0]:.3f}")
    guides = np.concatenate([results[0].actions[0][None], given])
    num_starts = states.step_count.shape[0]
    for first in range(1, num_starts, chunk):
        index = np.minimum(np.arange(first, first + chunk), num_starts - 1)
        part = planner.search(level, jax.tree.map(lambda x, i=index: x[i], states),
                              guides=guides)
        keep = min(chunk, num_starts - first)
        results.append(dataclasses.replace(part, value=part.value[:keep],
                                           returns=part.returns[:keep],
                                           actions=part.actions[:keep]))
        say(f"  {level}: starts {first + 1}-{first + keep} of {num_starts} searched")
    return dataclasses.replace(
        results[0],
        value=np.concatenate([r.value for r in results]),
        returns=np.concatenate([r.returns for r in results]),
        actions=np.concatenate([r.actions for r in results]),
        partition_violations=max(r.partition_violations for r in results),
        split_margin=min(r.split_margin for r in results),
        fullest_room=max(r.fullest_room for r in results),
        steps=max(r.steps for r in results))


# --------------------------------------------------------------------------------------------
# Replays: the policies found, run again in the JAX simulator and in highway-env.
# --------------------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnums=0)
def replay(env: IntentMerge, states: EnvState, actions) -> dict[str, jax.Array]:
    """AV 1's episodes under fixed actions: states leaves (N, ...), actions (N, H) (-1, or
    anything, once the episode has ended: an episode stops at its termination or truncation,
    or at its first -1). Returns {"return", "crashed", "merged", "length"}, each (N,)."""

    def step(carry, action):
        states, alive, totals = carry
        _, after, reward, terminated, truncated, info = jax.vmap(env.transition)(
            states, jnp.maximum(action, 0))
        acting = alive & (action >= 0)
        states = jax.tree.map(
            lambda new, old: jnp.where(acting.reshape(acting.shape + (1,) * (new.ndim - 1)),
                                       new, old), after, states)
        totals = {"return": totals["return"] + jnp.where(acting, reward, 0.0),
                  "crashed": totals["crashed"] | (acting & info["crashed"]),
                  "merged": totals["merged"] | (acting & after.merged),
                  "length": totals["length"] + acting.astype(jnp.int32)}
        return (states, acting & ~(terminated | truncated), totals), None

    n = actions.shape[0]
    totals = {"return": jnp.zeros((n,), states.episode_return.dtype),
              "crashed": jnp.zeros((n,), bool), "merged": jnp.zeros((n,), bool),
              "length": jnp.zeros((n,), jnp.int32)}
    (_, _, totals), _ = jax.lax.scan(step, (states, jnp.ones((n,), bool), totals),
                                     jnp.swapaxes(actions, 0, 1))
    return totals


def reference_replay(scenarios: Sequence[sc.Scenario], actions) -> dict[str, np.ndarray]:
    """The same episodes in highway-env (`jaxmerge.reference.IntentMergeEnv`, float64): one
    scenario and one action row (H,) each. Returns {"return", "crashed", "merged", "length"}."""
    from jaxmerge.reference import IntentMergeEnv  # highway-env only where it is replayed

    env = IntentMergeEnv(scenario=sc.Scenario.nominal("IDLE"))
    out = {"return": [], "crashed": [], "merged": [], "length": []}
    for scenario, row in zip(scenarios, np.asarray(actions), strict=True):
        env.reset(options={"scenario": scenario})
        total, crashed, length, info = 0.0, False, 0, {"merged": False}
        for action in row:
            if action < 0:
                break
            _, reward, terminated, truncated, info = env.step(int(action))
            total, crashed, length = total + reward, crashed or info["crashed"], length + 1
            if terminated or truncated:
                break
        out["return"].append(total)
        out["crashed"].append(crashed)
        out["merged"].append(bool(info["merged"]))
        out["length"].append(length)
    return {k: np.asarray(v) for k, v in out.items()}


# --------------------------------------------------------------------------------------------
# The open-loop floor: `feasibility`'s receiver plans as guides.
# --------------------------------------------------------------------------------------------
def open_loop_scores(env: IntentMerge, states: EnvState,
                     plans: Sequence[Sequence[int]]) -> np.ndarray:
    """(n_plans, C) each open-loop plan's return in each case from one start (states leaves
    (C, ...)), in the JAX simulator (`replay`)."""
    plans = np.asarray(plans, np.int32)
    n, num_cases = plans.shape[0], states.step_count.shape[0]
    repeated = jax.tree.map(lambda x: jnp.broadcast_to(x[None], (n,) + x.shape).reshape(
        (n * num_cases,) + x.shape[1:]), states)
    actions = np.repeat(plans, num_cases, axis=0)
    return np.asarray(replay(env, repeated, actions)["return"]).reshape(n, num_cases)


def open_loop_guide(level: str, scores: np.ndarray, plans: Sequence[Sequence[int]],
                    cases: Sequence[int] = tuple(range(len(sc.CASES)))
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The level's best open-loop policy among `plans`: per case ("case"), per intent, the best
    mean over its triggers ("intent"), or one plan for every case, weighted as training draws
    the cases ("none"). Returns (guide (C, H) actions, its returns (C,))."""
    plans = np.asarray(plans, np.int32)
    if level == "case":
        best = np.argmax(scores, axis=0)
    elif level == "intent":
        best = np.zeros(len(cases), np.int64)
        for intent in sc.INTENTS:
            members = [k for k, c in enumerate(cases) if sc.CASES[c][0] == intent]
            if members:
                best[members] = np.argmax(scores[:, members].mean(axis=1))
    elif level == "none":
        best = np.full(len(cases), np.argmax(scores @ case_weights(cases)))
    else:
        raise ValueError(f"unknown information level {level!r}; allowed: {', '.join(LEVELS)}")
    return plans[best], scores[best, np.arange(len(cases))]
