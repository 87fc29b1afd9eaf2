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
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmerge import scenario as sc
from jaxmerge.env import IntentMerge
from jaxmerge.state import EnvParams, EnvState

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
    """

    width: int = 128
    reserve: int = 16
    horizon: int = sc.MAX_EPISODE_STEPS
    resolution: tuple[float, float, float] | None = None

    def __post_init__(self):
        if not isinstance(self.width, int) or self.width < 1:
            raise ValueError(f"width must be a positive int, got {self.width!r}")
        if not isinstance(self.reserve, int) or not 0 <= self.reserve <= self.width:
            raise ValueError(f"reserve must be an int in [0, width={self.width}], "
                             f"got {self.reserve!r}")
        if not isinstance(self.horizon, int) or not 1 <= self.horizon <= sc.MAX_EPISODE_STEPS:
            raise ValueError(f"horizon must be an int in [1, {sc.MAX_EPISODE_STEPS}], "
                             f"got {self.horizon!r}")


# --------------------------------------------------------------------------------------------
# Information sets.
# --------------------------------------------------------------------------------------------
def case_weights(cases: Sequence[int] = tuple(range(len(sc.CASES)))) -> np.ndarray:
    """(C,) the probability training gives each case (`scenario.CASES` indices): intent uniform
    over the four, then trigger uniform over its three (IDLE 1/4, others 1/12), renormalised."""
    weights = np.array([1.0 / len(sc.INTENTS) / max(len(sc.TRIGGERS[sc.CASES[c][0]]), 1)
                        for c in cases])
    return weights / weights.sum()


def start_states(env: IntentMerge, keys, cases: Sequence[int], jitter: bool = True) -> EnvState:
    """The states of every case from each start: leaves (P, C, ...).

    Start p jitters the humans with `keys[p]` for every case alike (`reset_case` draws the
    jitter from the key alone), so the cases of a start differ only in AV 2's intent and
    trigger: what the receiver does not know.
    """
    cases = jnp.asarray(cases, jnp.int32)
    params = EnvParams(sharing=jnp.asarray(True), jitter=jnp.asarray(jitter))

    def one_start(key):
        return jax.vmap(lambda c: env.reset_case(key, c, params)[1])(cases)

    return jax.vmap(one_start)(keys)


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
    hold = jnp.full((num_cases,), sc.ACTION_ID["SLOWER"], jnp.int32)
    observations = [np.asarray(jax.vmap(env.observe)(states))]
    step = jax.jit(jax.vmap(env.transition))
    for _ in range(horizon - 1):
        obs, states, *_ = step(states, hold)
        observations.append(np.asarray(obs))
    partition = np.zeros((horizon, num_cases), np.int64)
    history = np.zeros((num_cases, 0), np.float32)
    for t in range(horizon):
        history = np.concatenate([history, observations[t]], axis=1)
        for c in range(num_cases):
            partition[t, c] = next(k for k in range(num_cases)
                                   if np.array_equal(history[k], history[c]))
    return partition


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


def _search_program(env: IntentMerge, config: SearchConfig, num_cases: int, num_events: int):
    """The beam search as one jittable function of (start states (P, C), weights (C,), tables).

    Returns per start the final nodes and the snapshots the host combines (`_combine`):
    valid (E+1, P, W, C), ancestors (E+1, P, W, C, E) at each event and at the end (the slot,
    at event e, of each node's ancestor), returns (P, W, C), actions (P, W, C, H), and the
    largest observation difference between cases of one group (should be 0) and the smallest
    between cases that the partition has just split (should be > 0).
    """
    width, reserve, horizon = config.width, config.reserve, config.horizon
    transition = jax.vmap(env.transition)
    observe = jax.vmap(env.observe)
    fingerprint = jax.vmap(lambda state: _fingerprint(state, config.resolution))

    def gather_slots(x, index):
        """x (P, N, C, ...) -> (P, W, C, ...) at index (P, W, C) along axis 1."""
        index = index.reshape(index.shape + (1,) * (x.ndim - 3))
        return jnp.take_along_axis(x, index, axis=1)

    def search(states0: EnvState, weights, sharing, tables: _Tables):
        num_starts = states0.step_count.shape[0]
        p, w, c = num_starts, width, num_cases
        states = jax.tree.map(lambda x: jnp.broadcast_to(x[:, None], (p, w) + x.shape[1:]),
                              states0)
        valid = jnp.zeros((p, w, c), bool).at[:, 0].set(True)
        done = jnp.zeros((p, w, c), bool)
        returns = jnp.zeros((p, w, c), states0.episode_return.dtype)
        ancestors = jnp.zeros((p, w, c, num_events), jnp.int32)
        actions = -jnp.ones((p, w, c, horizon), jnp.int32)
        snap_valid = jnp.zeros((num_events + 1, p, w, c), bool)
        snap_ancestors = jnp.zeros((num_events + 1, p, w, c, num_events), jnp.int32)
        worst_within = jnp.zeros((), jnp.float32)
        least_between = jnp.full((), jnp.inf, jnp.float32)

        def body(t, carry):
            (states, valid, done, returns, ancestors, actions, snap_valid, snap_ancestors,
             worst_within, least_between) = carry
            same = tables.same_group[t]  # (C, C)
            event = tables.event_of_step[t]

            # The partition, checked on every valid node: the observation AV 1 acts on.
            obs = observe(jax.tree.map(lambda x: x.reshape((-1,) + x.shape[3:]),
                                       states.replace(sharing=jnp.broadcast_to(
                                           sharing, states.sharing.shape))))
            obs = obs.reshape(p, w, c, -1)
            diff = jnp.max(jnp.abs(obs[:, :, :, None] - obs[:, :, None, :]), axis=-1)
            pair_valid = valid[:, :, :, None] & valid[:, :, None, :]
            worst_within = jnp.maximum(worst_within, jnp.max(
                jnp.where(pair_valid & same & ~done[:, :, :, None], diff, 0.0)))
            previous = tables.same_group[jnp.maximum(t - 1, 0)]
            just_split = previous & ~same & (t > 0)
            least_between = jnp.minimum(least_between, jnp.min(
                jnp.where(pair_valid & just_split & ~done[:, :, :, None], diff, jnp.inf)))

            # A split event: snapshot, then each node is its own ancestor at this event.
            is_event = event >= 0
            e = jnp.maximum(event, 0)
            snap_valid = jnp.where(is_event, snap_valid.at[e].set(valid), snap_valid)
            snap_ancestors = jnp.where(is_event, snap_ancestors.at[e].set(ancestors),
                                       snap_ancestors)
            slot = jnp.broadcast_to(jnp.arange(w)[None, :, None], (p, w, c))
            ancestors = jnp.where(is_event, ancestors.at[..., e].set(slot), ancestors)

            # Expand every node by the five actions: children (P, W * 5, C).
            def repeat(x):
                x = jnp.repeat(x[:, :, None], NUM_ACTIONS, axis=2)
                return x.reshape((p, w * NUM_ACTIONS) + x.shape[3:])

            parents = jax.tree.map(repeat, states)
            action = jnp.broadcast_to(
                jnp.tile(jnp.arange(NUM_ACTIONS, dtype=jnp.int32), w)[None, :, None],
                (p, w * NUM_ACTIONS, c))
            flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[3:]), parents)
            _, children, reward, terminated, truncated, _ = transition(flat, action.reshape(-1))
            children = jax.tree.map(lambda x: x.reshape((p, w * NUM_ACTIONS, c) + x.shape[1:]),
                                    children)
            parent_done = repeat(done)
            alive = ~parent_done
            children = jax.tree.map(
                lambda new, old: jnp.where(alive.reshape(alive.shape + (1,) * (new.ndim - 3)),
                                           new, old), children, parents)
            child_returns = repeat(returns) + jnp.where(alive, reward.reshape(alive.shape), 0.0)
            child_done = parent_done | (terminated | truncated).reshape(alive.shape)
            child_valid = repeat(valid)
            child_ancestors = repeat(ancestors)

            # Score: the group's weighted return so far, for each case's column.
            score = jnp.einsum("pnk,ck->pnc", child_returns * weights, same.astype(weights.dtype))
            score = jnp.where(child_valid, score, -jnp.inf)
            # The node's ancestor when its group began: the parent it serves.
            start = tables.start_event[t]  # (C,)
            served = jnp.take_along_axis(child_ancestors, start[None, None, :, None],
                                         axis=-1)[..., 0]  # (P, W5, C)
            # Merge children that reach the same state from the same served parent.
            key = fingerprint(jax.tree.map(lambda x: x.reshape((-1,) + x.shape[3:]),
                                           children)).reshape(score.shape)  # (P, W5, C)
            order = jnp.lexsort((-score, served, key), axis=1)
            sorted_key = jnp.take_along_axis(key, order, axis=1)
            sorted_served = jnp.take_along_axis(served, order, axis=1)
            repeated = jnp.concatenate(
                [jnp.zeros((p, 1, c), bool),
                 (sorted_key[:, 1:] == sorted_key[:, :-1])
                 & (sorted_served[:, 1:] == sorted_served[:, :-1])], axis=1)
            duplicate = jnp.zeros_like(repeated).at[
                jnp.arange(p)[:, None, None], order, jnp.arange(c)[None, None, :]].set(repeated)
            score = jnp.where(duplicate, -jnp.inf, score)
            # Reserve: the best child serving each of the top `reserve` parents is kept.
            if reserve:
                candidates = jnp.where(served[..., None] == jnp.arange(reserve),
                                       score[..., None], -jnp.inf)  # (P, W5, C, R)
                best = jnp.argmax(candidates, axis=1)  # (P, C, R)
                best_score = jnp.max(candidates, axis=1)
                kept = jnp.zeros(score.shape, bool).at[
                    jnp.arange(p)[:, None, None], best, jnp.arange(c)[None, :, None]].max(
                    jnp.isfinite(best_score))
                rank = jnp.where(kept, score + _RESERVED, score)
            else:
                rank = score
            # The best `width` per group: computed on each case's column, then every case
            # takes its group's (its representative's) selection.
            _, selected = jax.lax.top_k(jnp.moveaxis(rank, 1, -1), w)  # (P, C, W)
            selected = jnp.moveaxis(selected, -1, 1)  # (P, W, C)
            selected = jnp.take_along_axis(
                selected, jnp.broadcast_to(tables.representative[t][None, None], (p, w, c)),
                axis=2)
            states = jax.tree.map(lambda x: gather_slots(x, selected), children)
            valid = jnp.isfinite(gather_slots(score, selected))
            done = gather_slots(child_done, selected)
            returns = gather_slots(child_returns, selected)
            ancestors = gather_slots(child_ancestors, selected)
            # The action taken at step t; -1 where the episode had already ended.
            taken = jnp.where(gather_slots(parent_done, selected), -1,
                              gather_slots(action, selected))
            actions = gather_slots(repeat(actions), selected).at[..., t].set(taken)
            return (states, valid, done, returns, ancestors, actions, snap_valid,
                    snap_ancestors, worst_within, least_between)

        carry = (states, valid, done, returns, ancestors, actions, snap_valid, snap_ancestors,
                 worst_within, least_between)
        carry = jax.lax.fori_loop(0, horizon, body, carry)
        (states, valid, done, returns, ancestors, actions, snap_valid, snap_ancestors,
         worst_within, least_between) = carry
        snap_valid = snap_valid.at[num_events].set(valid)
        snap_ancestors = snap_ancestors.at[num_events].set(ancestors)
        return {"valid": snap_valid, "ancestors": snap_ancestors, "returns": returns,
                "actions": actions, "worst_within": worst_within,
                "least_between": least_between}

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

    def schedule(self, level: str, keys) -> Schedule:
        """The level's information tree, read from a probe of the first start."""
        if level not in self._schedules:
            states = start_states(self.env, keys[:1], self.cases)
            partition = information_partition(self.env, jax.tree.map(lambda x: x[0], states),
                                              level, self.config.horizon)
            self._schedules[level] = Schedule.from_partition(partition)
        return self._schedules[level]

    def search(self, level: str, keys, jitter: bool = True) -> SearchResult:
        """The level's best policy found from the starts `keys` (P,) (humans jittered by each
        key, or nominal with `jitter=False`)."""
        schedule = self.schedule(level, keys)
        states = start_states(self.env, keys, self.cases, jitter)
        weights = jnp.asarray(self.weights, states.episode_return.dtype)
        out = self._search(states, weights, jnp.asarray(level == "intent"), _tables(schedule))
        value, returns, final_slot = _combine(schedule, self.weights, out)
        actions = np.asarray(out["actions"])
        rows = np.arange(actions.shape[0])[:, None]
        case_actions = actions[rows, final_slot, np.arange(len(self.cases))[None, :]]
        return SearchResult(
            level=level, cases=self.cases, weights=self.weights, value=value, returns=returns,
            actions=case_actions, partition=schedule.partition,
            partition_violations=float(out["worst_within"]),
            split_margin=float(out["least_between"]))
