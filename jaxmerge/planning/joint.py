"""Joint plans for a layout's receivers: a beam search with the senders' case known.

A second search beside `jaxmerge.planning.search`'s "case" level, kept for what that one does
not report yet: each plan's per-receiver figures and the best crash-free all-merged plan of
the final beam (`Plans.feasible_return`), which `train.layout_yardstick` and
`planning.feasibility.planned_merges` read. For each start (a senders'
case from the nominal start, or a jittered one), one deterministic episode of
`MultiAgentMerge` is planned with the case known: the K receivers' *joint* meta-actions are
searched together, as if one planner drove them all. The model is the simulator itself
(`MultiAgentMerge.transition`), so a plan found is achievable: replayed through the JAX env
its actions give the planned returns exactly (tests/test_layout_planning.py), and highway-env's
reference agrees within float32 noise.

The search, per start, all starts stepped together under `vmap` through one compiled step:
`width` nodes, each a partial episode (its state, which receivers are still active, their
figures so far, its actions). Each policy step expands every node by every joint action its
receivers may take: the actions `avail_actions` allows each active receiver (IDLE only for an
inactive one, as the evaluator drives it), `5^K` joint actions at most, or those in which at
most `movers` receivers act (the others IDLE, holding their targets; `search.joint_actions`).
The children are ranked by the team return so far, the sum over receivers of each
receiver's rewards while active (`env.count_step`, the evaluator's own count), and the best
`width` kept. A crash is not forbidden: it costs its reward already and ends the episode;
each plan reports its crash flags. An ended episode is frozen (its state kept, no further
reward, its one child the all-IDLE action), so it keeps its place in the beam. Children that
repeat a better child's state are dropped first, states counting as one when the receivers
lie in the same cells of a grid (`resolution`, as `jaxmerge.planning.search` merges states):
without it the beam fills with near-copies and loses the prefixes (slowing down to merge
behind a sender) that pay only later.

Returned per start (`Plans`): the best final node's joint actions (T, K), its team return
and return per receiver (team / K), per receiver its return, crash and merge flags (merged:
ended its last active step on a highway lane without crashing, as the evaluator counts it),
which vehicles crashed, whether every receiver merged with no receiver crashed, and the best
plan of the final beam that does merge every receiver crash-free, where one is in it.

Bounds: each value is a lower bound on the optimal team return with the case known (the
search is a beam, and ranks by return so far, so it can drop a prefix whose reward comes
later). A value that stops changing as `width` grows suggests, not proves, the optimum. It is
a cooperative ceiling for the receivers: one planner that knows the case and drives all K,
not what a receiver that observes only its own surroundings can achieve.

Cost: per policy step, starts x width x joint actions env transitions (e.g. dense, 40 cases,
width 8, 125 joint actions: 40,000 transitions per step, 800,000 per search). At equal cost a
wide beam with one mover (1 + 4K joint actions) searched `one_by_three` better than a narrow
one over all 5^K, and `two_by_two` (K = 2) worse (docs/multi_agent_learning.md).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmerge import scenario as sc
from jaxmerge.env import EnvState, MultiAgentMerge, count_step, receiver_totals
from jaxmerge.layout import LAYOUTS, Layout
from jaxmerge.planning.search import _fingerprint, joint_actions

IDLE = sc.ACTION_ID["IDLE"]
NUM_ACTIONS = len(sc.ACTIONS)
CANDIDATES = 4  # children examined for repeated states per node kept (x width)


@struct.dataclass
class Beam:
    """One start's search nodes, W of them (leaves with a leading (W,) axis).

    Attributes:
        state: each node's episode state.
        active: (W, K) bool, the receivers still active (`count_step`).
        totals: `receiver_totals` per node: "return" (W, K) float32 ...
        score: (W,) float32, the team return so far; -inf for an empty node.
        actions: (W, T, K) int8, the joint actions applied; -1 after the episode's end.
    """

    state: EnvState
    active: jax.Array
    totals: dict
    score: jax.Array
    actions: jax.Array


@dataclasses.dataclass(frozen=True)
class Plans:
    """The searched plans of B starts (numpy, leading (B,) axis).

    Attributes:
        actions: (B, T, K) int8, the best plan's joint actions (highway-env's numbering), -1
            after the episode's end; T = `MAX_EPISODE_STEPS`.
        team_return: (B,) its team return (the receivers' returns summed).
        return_per_receiver: (B,) team_return / K.
        returns: (B, K) each receiver's return (its rewards summed while active).
        crashed, merged: (B, K) bool per receiver (`count_step`).
        vehicle_crashed: (B, N) bool, the slots that crashed (receivers, senders, humans).
        merged_crash_free: (B,) bool, every receiver merged, none crashed.
        any_crash: (B,) bool, any vehicle crashed.
        feasible_return: (B,) the best team return over the final beam's plans that merge every
            receiver crash-free; nan where the beam holds none.
        feasible_actions: (B, T, K) int8, that plan's actions (the best plan's where none).
    """

    actions: np.ndarray
    team_return: np.ndarray
    return_per_receiver: np.ndarray
    returns: np.ndarray
    crashed: np.ndarray
    merged: np.ndarray
    vehicle_crashed: np.ndarray
    merged_crash_free: np.ndarray
    any_crash: np.ndarray
    feasible_return: np.ndarray
    feasible_actions: np.ndarray


class LayoutPlanner:
    """The joint beam search of a layout's receivers (module docstring).

    Args:
        layout: the layout, or a shipped layout's name (`layout.LAYOUTS`).
        width: nodes kept per start (>= 1).
        movers: at most this many receivers act (not IDLE) in one joint action; None: any
            (5^K joint actions, the full joint search).
        resolution: (x, y, speed) in m, m, m/s: children whose receivers lie in the same cells
            of this grid (same lanes, targets, flags) count as one state, the better return
            kept (`search._fingerprint`, which active receivers read too); None: only equal
            states merge.
    """

    def __init__(self, layout: Layout | str, width: int = 16, movers: int | None = None,
                 resolution: tuple[float, float, float] | None = (1.0, 0.5, 0.5)):
        if isinstance(layout, str):
            if layout not in LAYOUTS:
                raise ValueError(f"unknown layout {layout!r}; shipped: {', '.join(LAYOUTS)}")
            layout = LAYOUTS[layout]
        if not isinstance(layout, Layout):
            raise ValueError(f"LayoutPlanner needs a jaxmerge Layout or a shipped layout's "
                             f"name, got {type(layout).__name__}")
        if isinstance(width, bool) or not isinstance(width, int) or width < 1:
            raise ValueError(f"width must be an int >= 1, got {width!r}")
        self.layout, self.width, self.movers = layout, width, movers
        self.resolution = resolution
        self.env = MultiAgentMerge(layout)
        self.joint = joint_actions(layout.num_receivers, movers)
        self._step = jax.jit(jax.vmap(self._expand, in_axes=(0, None)))

    @property
    def transitions_per_step(self) -> int:
        """Env transitions per start and policy step: width x joint actions."""
        return self.width * len(self.joint)

    def start_states(self, intents, triggers, keys=None) -> EnvState:
        """The starts searched, leaves (B, ...): per case (`intents`, `triggers`: (C, M) ids
        and x (m), inf for IDLE) its nominal start (`keys` None; B = C), or its jittered start
        from each of `keys` (S,) (`MultiAgentMerge.jittered_start`; B = C x S, case-major)."""
        intents, triggers = jnp.asarray(intents, jnp.int32), jnp.asarray(triggers)
        params = self.env.default_params
        if keys is None:
            params = params.replace(jitter=jnp.asarray(False))
            keys = jax.random.PRNGKey(0)[None]
        count = len(keys)
        intents, triggers = (jnp.repeat(x, count, axis=0) for x in (intents, triggers))
        keys = jnp.tile(keys, (intents.shape[0] // count, 1))
        start = jax.vmap(self.env.jittered_start, in_axes=(0, 0, 0, None))
        return start(keys, intents, triggers, params)[1]

    def _root(self, state: EnvState) -> Beam:
        """One start's beam before the first step: the start in node 0, the others empty."""
        w, k = self.width, self.layout.num_receivers
        totals = receiver_totals(k, self.layout.num_vehicles)
        widen = lambda x: jnp.broadcast_to(x, (w, *jnp.shape(x)))  # noqa: E731
        return Beam(state=jax.tree.map(widen, state), active=jnp.ones((w, k), bool),
                    totals=jax.tree.map(widen, totals),
                    score=jnp.full((w,), -jnp.inf, jnp.float32).at[0].set(0.0),
                    actions=jnp.full((w, sc.MAX_EPISODE_STEPS, k), -1, jnp.int8))

    def _expand(self, beam: Beam, t) -> Beam:
        """One policy step t of one start's search: every node by every allowed joint action,
        the best `width` children kept."""
        env, w, k = self.env, self.width, self.layout.num_receivers
        joint = jnp.asarray(self.joint)  # (J, K)
        avail = jax.vmap(env.avail_actions)(beam.state)  # (W, K, 5)
        allowed = jnp.where(beam.active[..., None], avail, jnp.arange(NUM_ACTIONS) == IDLE)
        valid = jnp.all(allowed[:, jnp.arange(k), joint], axis=-1)  # (W, J)
        valid &= jnp.isfinite(beam.score)[:, None]

        def child(state, active, totals, action):
            _, reached, reward, terminated, truncated, info = env.transition(state, action)
            totals, still = count_step(totals, active, reached, reward, terminated, truncated,
                                       info)
            # An ended episode stays as it ended (the evaluator's steps after it count nothing).
            reached = jax.tree.map(lambda a, b: jnp.where(jnp.any(active), a, b), reached, state)
            return reached, still, totals

        per_action = jax.vmap(child, in_axes=(None, None, None, 0))
        states, active, totals = jax.vmap(per_action, in_axes=(0, 0, 0, None))(
            beam.state, beam.active, beam.totals, joint)  # leaves (W, J, ...)
        score = jnp.where(valid, jnp.sum(totals["return"], axis=-1), -jnp.inf)
        flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731
        # The best candidates, those that repeat a better one's state dropped: without it the
        # beam fills with near-copies (one receiver's action barely moves the others) and
        # loses the slower prefixes that pay only later.
        score, index = jax.lax.top_k(score.reshape(-1), min(score.size, CANDIDATES * w))
        prints = jax.vmap(lambda s, a: _fingerprint(s, k, self.resolution, a))(
            jax.tree.map(lambda x: flat(x)[index], states), flat(active)[index])
        earlier = jnp.tril(jnp.ones((index.size, index.size), bool), -1)
        repeat = jnp.any(earlier & (prints[:, None] == prints[None, :])
                         & jnp.isfinite(score)[None, :], axis=1)
        score, kept = jax.lax.top_k(jnp.where(repeat, -jnp.inf, score), w)
        index = index[kept]
        parent, action = index // joint.shape[0], index % joint.shape[0]
        take = lambda x: flat(x)[index]  # noqa: E731
        applied = jnp.where(jnp.any(beam.active[parent], axis=-1)[:, None], joint[action], -1)
        actions = beam.actions[parent].at[:, t].set(applied.astype(jnp.int8))
        return Beam(state=jax.tree.map(take, states), active=take(active),
                    totals=jax.tree.map(take, totals), score=score, actions=actions)

    def search(self, states: EnvState) -> Plans:
        """The plans of B starts (`start_states`' leaves (B, ...)), `MAX_EPISODE_STEPS`
        policy steps each."""
        beam = jax.jit(jax.vmap(self._root))(states)
        for t in range(sc.MAX_EPISODE_STEPS):
            beam = self._step(beam, jnp.asarray(t, jnp.int32))
        return self._read(jax.device_get(beam))

    def _read(self, beam: Beam) -> Plans:
        totals, k = beam.totals, self.layout.num_receivers
        rows = np.arange(beam.score.shape[0])
        best = np.argmax(beam.score, axis=1)
        good = (np.all(totals["merged"], axis=-1) & ~np.any(totals["crashed"], axis=-1)
                & np.isfinite(beam.score))  # (B, W)
        feasible = np.argmax(np.where(good, beam.score, -np.inf), axis=1)
        found = good[rows, feasible]
        team = np.sum(totals["return"][rows, best], axis=-1, dtype=np.float64)
        pick = lambda x: np.asarray(x)[rows, best]  # noqa: E731
        return Plans(
            actions=pick(beam.actions), team_return=team, return_per_receiver=team / k,
            returns=pick(totals["return"]), crashed=pick(totals["crashed"]),
            merged=pick(totals["merged"]), vehicle_crashed=pick(totals["vehicle_crashed"]),
            merged_crash_free=good[rows, best],
            any_crash=np.any(pick(totals["vehicle_crashed"]), axis=-1),
            feasible_return=np.where(found, np.sum(totals["return"][rows, feasible], axis=-1,
                                                   dtype=np.float64), np.nan),
            feasible_actions=np.where(found[:, None, None], beam.actions[rows, feasible],
                                      pick(beam.actions)))
