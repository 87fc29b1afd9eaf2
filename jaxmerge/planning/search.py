"""What receivers can achieve: closed-loop search in the JAX simulator, with no learner.

The yardstick for the learners, for any layout. From a given start, for each of the layout's
senders' cases (`Layout.cases`: on the paper's layout the 10 intent cases), the best team
return the receivers can get (the sum over receivers of each one's rewards while it is active;
on the paper's layout AV 1's return) when they know

- `"case"`: the case (every sender's intent and trigger): one deterministic episode per case,
  planned alone;
- `"intent"`: the intents only, as sharing tells them: the receivers observe the senders'
  intent vectors, and a trigger shows only once its sender acts on it;
- `"none"`: nothing (no sharing): the receivers must act alike in every case until the
  senders' behaviour tells the cases apart.

One planner drives every receiver (their joint meta-actions, `joint_actions`) and knows what
any of them has observed: for several receivers it is a cooperative ceiling with pooled
observations, not what receivers that each see only their own surroundings can do.

The model is the simulator itself (`MultiAgentMerge.transition`, deterministic from a start),
so the search needs no second copy of the dynamics, and what it returns is an *achievable*
policy: for each case, the receivers' actions, which replay the planned returns in the JAX
simulator and in highway-env (`jaxmerge.planning.replay`): a lower bound on the optimum at
each level.

Information sets (`jaxmerge.planning.information`): a policy may depend only on what the
receivers have observed; which cases are indistinguishable at each step is read once from a
probe episode and checked during the search on every node (`SearchResult.
partition_violations`, `split_margin`). On the paper's layout, with sharing the intent vector
tells the intents apart from step 0; without it, the first case known is SLOWER@160, when AV 2
slows at x = 160 m.

The search: a beam search over the receivers' joint actions, one beam of `width` nodes per
group, all groups of all starts stepped together under `vmap` (one compiled env step for the
whole search). A node of a group holds the states of the group's cases (which are identical
before a sender acts, and then differ only in the senders' and the humans' reactions); each
step it is expanded by its distinct joint actions, the children are scored by the group's
weighted return so far, nodes that reach the same state from the same parent are merged, and
the best `width` are kept. At a split every child group starts from the parent's nodes: a
node's value is then the sum over its child groups of the best descendant in each, and the
policy is read top down (the best root node, then in each child group the best descendant of
the chosen node, and so on). So that every promising parent keeps a descendant in every child
group, the best continuation of each of the parent group's top `reserve` nodes is always kept
(without it one child group may keep only descendants of parents that another child group
dropped).

Bounds. The returned values are lower bounds on the optimal value of each level. The optimal
value with less information never exceeds that with more, so the prior-weighted mean of the
`"case"` values bounds the other levels only up to the beam's own gap; docs/yardstick.md
reports the width at which the values stop changing.

Cost: every step expands up to `width x children^K` children of every case of every start;
at width 128 the paper's 10 cases of 101 starts are 650,000 env transitions per policy step.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmerge import dynamics
from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import PAPER_SINGLE, Layout, layout_named
from jaxmerge.planning.information import LEVELS, Group, Schedule, information_partition
from jaxmerge.state import EnvState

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
        resolution: (x, y, speed) in m, m, m/s: nodes of one group and parent whose receivers
            lie in the same cells of this grid (same lanes, targets, crash and merge flags)
            count as one state, the best return kept (`_fingerprint`); None: only equal
            states merge. Measured from the paper's nominal start: at width 32 with the
            default cells the "case" values equal width 512's with equal states only (and
            width 128's fall 0.1 short).
        children: stepped children per node and receiver, on average: K receivers get
            `children ** K` per node (the best-ranked parents' distinct joint actions first);
            at most 4 actions of a receiver differ from IDLE's in effect anywhere on this
            road, 3 on the ramp.
        reserve_children: how many continuations each reserved parent keeps.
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
# The search.
# --------------------------------------------------------------------------------------------
def joint_actions(num_receivers: int, movers: int | None = None) -> np.ndarray:
    """(J, K) int32: the joint meta-actions searched, in the order of `itertools.product` over
    the five (for one receiver: 0..4, the action itself). Every one of the 5^K (`movers`
    None), or those in which at most `movers` receivers take an action other than IDLE
    (1 + 4K for one mover)."""
    if movers is not None and (isinstance(movers, bool) or not isinstance(movers, int)
                               or movers < 1):
        raise ValueError(f"movers must be a positive int or None, got {movers!r}")
    idle = sc.ACTION_ID["IDLE"]
    joint = [a for a in itertools.product(range(NUM_ACTIONS), repeat=num_receivers)
             if movers is None or sum(x != idle for x in a) <= movers]
    return np.array(joint, np.int32).reshape(len(joint), num_receivers)


def movers_arg(text: str) -> int | None:
    """A command line's `movers`: a positive int, or "all" (None: every joint action)."""
    if text == "all":
        return None
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"movers must be a positive int or 'all', got {text!r}")
    return int(text)


def _fingerprint(state: EnvState, num_receivers: int, resolution=None, active=None):
    """() a number that equal states share: the state's fields under a fixed random projection.

    With `resolution` (x, y, speed in m, m, m/s), the receivers' positions and speeds are
    rounded to it first and only the receivers' state is read: nodes whose receivers are about
    as far, as fast, on the same lanes and targets, then count as one (the better return is
    kept). `active` (K,) bool, where given, is read too (which receivers still count).
    """
    v, k = state.vehicles, num_receivers
    if resolution is None:
        fields = jnp.concatenate([
            v.position.reshape(-1), v.heading, v.speed, v.target_speed,
            v.target_lane.astype(v.speed.dtype), v.lane.astype(v.speed.dtype),
            v.crashed.astype(v.speed.dtype), v.timer,
            state.merged.astype(v.speed.dtype), state.sender_fired.astype(v.speed.dtype)])
    else:
        dx, dy, dv = resolution
        fields = jnp.concatenate([
            jnp.floor(v.position[:k, 0] / dx), jnp.floor(v.position[:k, 1] / dy),
            jnp.floor(v.speed[:k] / dv), v.target_speed[:k],
            v.target_lane[:k].astype(v.speed.dtype), v.lane[:k].astype(v.speed.dtype),
            v.crashed[:k].astype(v.speed.dtype), state.merged.astype(v.speed.dtype)])
    if active is not None:
        fields = jnp.concatenate([fields, active.astype(fields.dtype)])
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


def _distinct_actions(env: MultiAgentMerge, state: EnvState, active) -> jax.Array:
    """(K, 5) bool: per receiver, the meta-actions that change its targets otherwise than IDLE
    would (IDLE itself included); IDLE only for an inactive receiver (`active` (K,) False: it
    has ended its episode, and the evaluators drive it IDLE). The others (a lane change to a
    lane out of reach, FASTER at the top target speed, ...) leave the whole step as IDLE
    there leaves it, so only joint actions of distinct ones are searched."""
    idle = sc.ACTION_ID["IDLE"]
    k, c = env.num_agents, env.layout.num_controlled

    def targets(action):  # every receiver taking `action`, the senders IDLE
        actions = jnp.full((c,), idle, jnp.int32).at[:k].set(action)
        v = dynamics.apply_meta_actions(state.vehicles, actions, env.fleet)
        return v.target_lane[:k], v.target_speed[:k]

    lanes, speeds = jax.vmap(targets)(jnp.arange(NUM_ACTIONS, dtype=jnp.int32))  # (5, K)
    is_idle = (jnp.arange(NUM_ACTIONS) == idle)[:, None]
    distinct = ((lanes != lanes[idle]) | (speeds != speeds[idle])) & active[None] | is_idle
    return distinct.T


def _search_program(env: MultiAgentMerge, joint: np.ndarray, config: SearchConfig,
                    num_cases: int, num_events: int):
    """The beam search as one jittable function of (start states (P, C), weights (C,),
    sharing, tables, guides); `joint` (J, K) the joint actions searched (`joint_actions`).

    Nodes are (P, W, C) arrays: start, slot, case (the slots of one group's cases hold one
    node). Each step: (1) the partition is checked on every node; (2) at a split event the
    ancestors are snapshot and each node becomes its own ancestor; (3) every valid node that
    is not done is expanded by its distinct joint actions (`_distinct_actions`), packed into
    `children^K x W` stepped children (the best-ranked parents first, should there be more), and
    every finished node is carried as it is; (4) the children are scored, merged, reserved and
    the best W kept per group. It stops when every node is done.

    Returns the snapshots the host combines (`_combine`): valid (E+1, P, W, C), ancestors
    (E+1, P, W, C, E) at each event and at the end (the slot, at event e, of each node's
    ancestor), returns (P, W, C), actions (P, W, C, H) joint action indices; and
    diagnostics: the largest
    observation difference between cases of one group (0 when the partition holds), the
    smallest between cases the partition has just split (> 0), the largest share of the
    stepped children's room that the distinct actions asked for (> 1: some were dropped), and
    the steps run.
    """
    width, reserve, horizon = config.width, config.reserve, config.horizon
    idle = sc.ACTION_ID["IDLE"]
    k = env.num_agents
    num_joint = len(joint)
    room = min(int(np.ceil(config.children ** k * width)), width * num_joint)
    # A joint action's index from its receivers' actions (base-5 digits; -1: not searched).
    radix = NUM_ACTIONS ** np.arange(k - 1, -1, -1)
    index_of = -np.ones(NUM_ACTIONS ** k, np.int32)
    index_of[joint @ radix] = np.arange(num_joint)
    joint, radix, index_of = (jnp.asarray(x, jnp.int32) for x in (joint, radix, index_of))
    transition = jax.vmap(env.transition)
    observe = jax.vmap(env.observe)
    distinct = jax.vmap(functools.partial(_distinct_actions, env))
    fingerprint = jax.vmap(lambda state: _fingerprint(state, k, config.resolution))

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
            "active": jnp.ones((p, w, c, k), bool),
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
            own = distinct(flat(nodes["states"]), nodes["active"].reshape(-1, k))
            own = own.reshape(p, w, c, k, NUM_ACTIONS)
            # One packing per group: its first case's (all its cases hold the same receivers).
            own = jnp.take_along_axis(own, rep[None, None, :, None, None], axis=2)
            wanted = jnp.all(own[..., jnp.arange(k), joint], axis=-1)  # (P, W, C, J)
            wanted = wanted & jnp.take_along_axis(live, rep[None, None, :], axis=2)[..., None]
            # A guide's joint action here, each receiver's action replaced by IDLE where it has
            # IDLE's effect (all IDLE where the guide ended).
            guide_action = jnp.moveaxis(guides[..., t], 0, -1)[:, rep]  # (P, C, G)
            guide_action = jnp.broadcast_to(guide_action[:, None], (p, w, c, num_guides))
            components = joint[jnp.maximum(guide_action, 0)]  # (P, W, C, G, K)
            kept = jnp.take_along_axis(
                jnp.broadcast_to(own[:, :, :, None], components.shape + (NUM_ACTIONS,)),
                components[..., None], axis=-1)[..., 0]
            components = jnp.where(kept & (guide_action >= 0)[..., None], components, idle)
            guide_action = index_of[components @ radix]
            wanted = jnp.moveaxis(wanted, 2, 1).reshape(p, c, w * num_joint)
            count = jnp.sum(wanted, axis=-1)
            diagnostics = dict(diagnostics, fullest_room=jnp.maximum(
                diagnostics["fullest_room"], jnp.max(count) / room))
            order = jnp.argsort(~wanted, axis=-1, stable=True)[..., :room]  # (P, C, room)
            packed_ok = jnp.moveaxis(jnp.take_along_axis(wanted, order, axis=-1), 1, 2)
            order = jnp.moveaxis(order, 1, 2)  # (P, room, C)
            parent, action = order // num_joint, order % num_joint
            parents = {k: along_slots(v, parent) if k != "states" else
                       jax.tree.map(lambda x: along_slots(x, parent), v)
                       for k, v in nodes.items()}
            followed = along_slots(guide_action, parent) == action[..., None]
            _, stepped, reward, terminated, truncated, _ = transition(
                flat(parents["states"]), joint[action.reshape(-1)])
            stepped = jax.tree.map(lambda x: x.reshape((p, room, c) + x.shape[1:]), stepped)
            # The team's reward: each receiver's while it is active (`env.count_step`).
            active = parents["active"]
            reward = jnp.sum(jnp.where(active, reward.reshape(active.shape), 0.0), axis=-1)
            active = active & ~(terminated | truncated).reshape(active.shape)
            stepped_nodes = dict(
                parents, states=stepped, valid=packed_ok, active=active,
                done=~jnp.any(active, axis=-1),
                returns=parents["returns"] + reward,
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
        cases: the cases searched (indices into the layout's `Layout.cases`; on the paper's
            layout, `scenario.CASES`).
        weights: (C,) the prior the level's policy maximises (training's,
            `Layout.case_weights`).
        value: (P,) the prior-weighted team return of the policy from each start (the sum
            over receivers of each one's rewards while active).
        returns: (P, C) each case's team return under it.
        actions: (P, C, H) the joint action (an index into `joint`) in each case (-1 after
            the episode's end); cases that are indistinguishable at a step have the same
            action there. With one receiver the index is its action.
        joint: (J, K) the joint actions searched (`joint_actions`).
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
    joint: np.ndarray
    partition: np.ndarray
    partition_violations: float
    split_margin: float
    fullest_room: float
    steps: int

    @property
    def receiver_actions(self) -> np.ndarray:
        """(P, C, H, K) each receiver's meta-action (-1 after the episode's end)."""
        return np.where(self.actions[..., None] >= 0, self.joint[np.maximum(self.actions, 0)],
                        -1)


class Planner:
    """Beam search over the receivers' joint actions in the JAX simulator, compiled once per
    shape.

    Args:
        layout: the layout, or a shipped layout's name (default the paper's, as `IntentMerge`
            observes it).
        config: the search's settings.
        cases: the cases searched, indices into `layout.cases` (default all of them: on the
            paper's layout the 10 of `scenario.CASES`).
        movers: at most this many receivers act (not IDLE) in one joint action; None: any
            (`joint_actions`).
    """

    def __init__(self, layout: Layout | str = PAPER_SINGLE,
                 config: SearchConfig = SearchConfig(), cases: Sequence[int] | None = None,
                 movers: int | None = None):
        self.layout = layout_named(layout)
        self.env = MultiAgentMerge(self.layout)
        self.config = config
        all_cases = self.layout.cases
        self.cases = tuple(range(len(all_cases)) if cases is None else (int(c) for c in cases))
        for c in self.cases:
            if not 0 <= c < len(all_cases):
                raise ValueError(f"case index {c} is not one of 0..{len(all_cases) - 1}")
        self.weights = self.layout.case_weights([all_cases[c] for c in self.cases])
        self.joint = joint_actions(self.layout.num_receivers, movers)
        # The partition cannot change more often than there are cases (plus step 0).
        self._num_events = len(self.cases)
        self._search = jax.jit(_search_program(self.env, self.joint, config, len(self.cases),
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
                (G, P, C, H) joint actions (indices into `joint`) per case (-1 or a receiver's
                action with IDLE's effect: IDLE). Their lineages are kept first at every
                step, so the policy found scores at least as well as each of them (a guide
                that acts unalike in cases the level cannot tell apart is followed as its
                group's first case acts).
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
        if guides.size and guides.max() >= len(self.joint):
            raise ValueError(f"guides hold joint actions 0..{len(self.joint) - 1} (or -1), "
                             f"got {guides.max()}")
        out = self._search(states, weights, jnp.asarray(level == "intent"), _tables(schedule),
                           jnp.asarray(guides))
        value, returns, final_slot = _combine(schedule, self.weights, out)
        actions = np.asarray(out["actions"])
        rows = np.arange(actions.shape[0])[:, None]
        case_actions = actions[rows, final_slot, np.arange(len(self.cases))[None, :]]
        return SearchResult(
            level=level, cases=self.cases, weights=self.weights, value=value, returns=returns,
            actions=case_actions, joint=self.joint, partition=schedule.partition,
            partition_violations=float(out["worst_within"]),
            split_margin=float(out["least_between"]),
            fullest_room=float(out["fullest_room"]), steps=int(out["steps"]))


def plan_each(layout: Layout | str, states: EnvState, config: SearchConfig = SearchConfig(),
              movers: int | None = None) -> SearchResult:
    """Case-known plans of B states, each searched on its own: the "case" level with every
    state its own start, so one batch may mix cases and placements (e.g. the jittered starts
    on which a learner crashed). The case level plans each case alone, so which of the
    layout's cases a state holds is read from the state itself (its senders' intents and
    triggers), not from the planner's case list.

    Args:
        states: leaves (B, ...), `MultiAgentMerge(layout)` states.
    Returns:
        the case level's `SearchResult` with P = B and C = 1: value (B,), returns (B, 1),
        actions (B, 1, H) (`receiver_actions`: (B, 1, H, K)).
    """
    planner = Planner(layout, config, cases=(0,), movers=movers)
    return planner.search("case", jax.tree.map(lambda x: x[:, None], states))


# The nominal start is searched once more, wider, guided by the first search's policy (which
# the wider search then keeps within reach), where the level's width left value behind
# (measured from the nominal start, weighted: "none" 2.928 -> 3.014; "case" and "intent"
# unchanged from width 64 to 512; docs/yardstick.md).
REFINE_CONFIGS = {"case": (), "intent": (),
                  "none": (SearchConfig(width=256, reserve=64, reserve_children=3),)}


def search_starts(level: str, states: EnvState, guide=None, chunk: int = 32,
                  progress=None, layout: Layout | str = PAPER_SINGLE,
                  configs: Sequence[SearchConfig] | None = None,
                  movers: int | None = None) -> SearchResult:
    """The level's best policies from P starts (leaves (P, C, ...), the first the nominal one),
    as the yardstick and the demonstrations search them.

    The first start: the level's search (`configs[0]`; default `LEVEL_CONFIGS[level]`), guided
    by `guide` ((C, H), e.g. the best open-loop plan, or (G, C, H): several policies, e.g.
    trained receivers' nominal episodes) if given, then each of the further `configs`
    (default `REFINE_CONFIGS[level]`) guided by the policy so far. The other starts, `chunk`
    per call (the last padded with repeats, so that every call has one shape), searched as
    `configs[0]` and guided by the first start's policy (and `guide`): each start's values are
    at least what those policies score there. `progress(message)` hears of each call.
    """
    say = progress or (lambda message: None)
    if configs is None:
        configs = (LEVEL_CONFIGS[level], *REFINE_CONFIGS[level])
    planner = Planner(layout, configs[0], movers=movers)
    first_states = jax.tree.map(lambda x: x[:1], states)
    given = (np.zeros((0,) + states.step_count.shape[1:] + (planner.config.horizon,), np.int32)
             if guide is None else np.asarray(guide, np.int32))
    given = given.reshape((-1,) + given.shape[-2:])  # (G, C, H)
    results = [planner.search(level, first_states, guides=given if len(given) else None)]
    for config in configs[1:]:
        results[0] = Planner(layout, config, movers=movers).search(
            level, first_states, guides=results[0].actions[0][None])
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


