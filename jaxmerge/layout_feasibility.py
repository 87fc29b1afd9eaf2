"""Sender safety for a layout: the senders never collide while the receivers are held back.

A sender is an `MDPVehicle` that never brakes for anyone, so a layout's humans (and its other
senders) must be placed where blind compliance does not hit them, as `jaxmerge.feasibility`
checks for the paper's scenario with the reference. Here, with the JAX simulator (which the
parity tests hold to the reference): every combination of the senders' (intent, trigger)
cases, each from `starts` jittered starts, run for the full 20 policy steps (not cut when a
receiver hits the obstacle) with every receiver taking SLOWER at each step (it stays at its
lowest target speed on the ramp and never changes lane). Only the senders' crash flags count.

Receivers that can merge, per case from the nominal start: random open-loop joint plans with
a closed-loop merge (`receivers_can_merge`), and the joint beam search of
`jaxmerge.layout_planning` with the case known (`planned_merges`), which finds a crash-free
all-merged plan where random plans are too rare to.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import Layout
from jaxmerge.layout_planning import LayoutPlanner

HOLD_ACTION = sc.ACTION_ID["SLOWER"]


def sender_cases(layout: Layout) -> list[tuple[tuple[str, float | None], ...]]:
    """Every combination of the senders' (intent, trigger) cases, one tuple per combination."""
    per_sender = [[(name, trigger) for name in sender.intents
                   for trigger in (sender.triggers(name) or (None,))]
                  for sender in layout.senders]
    return list(itertools.product(*per_sender))


def case_arrays(layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """The `sender_cases` as arrays: (C, M) int32 intent ids and (C, M) trigger x (m; inf for
    IDLE)."""
    cases, m = sender_cases(layout), layout.num_senders
    intents = np.array([[sc.INTENT_ID[name] for name, _ in case] for case in cases],
                       np.int32).reshape(len(cases), m)
    triggers = np.array([[sc.NO_TRIGGER if t is None else t for _, t in case]
                         for case in cases]).reshape(len(cases), m)
    return intents, triggers


def sender_crash_rates(layout: Layout, starts: int = 100, seed: int = 0) -> dict[str, float]:
    """Per senders' case (named "INTENT@trigger+..."), the share of jittered starts in which
    any sender crashes within 20 policy steps with the receivers held back."""
    env = MultiAgentMerge(layout)
    params = env.default_params
    cases = sender_cases(layout)
    intents, triggers = case_arrays(layout)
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


def case_label(case) -> str:
    return "+".join(name if trigger is None else f"{name}@{trigger:g}" for name, trigger in case)


def receiver_plans(num_receivers: int, count: int, seed: int = 0) -> tuple[np.ndarray, ...]:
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
    (`receiver_plans`), how many end (20 policy steps, or the episode's end) with every
    receiver on the highway and none crashed, and the best such plan's summed return."""
    env = MultiAgentMerge(layout)
    params = env.default_params.replace(jitter=jnp.asarray(False))
    cases = sender_cases(layout)
    intents, triggers = (jnp.asarray(x) for x in case_arrays(layout))
    speed, merge = receiver_plans(layout.num_receivers, plans, seed)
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
    """Per senders' case, from the nominal start: the joint plan of `layout_planning` (the
    receivers' joint beam search with the case known, `width` nodes, at most `movers`
    receivers acting per step; None: any) — its return per receiver, whether it ends with
    every receiver on the highway and none crashed, whether any vehicle crashed, and whether
    any plan of the final beam merges every receiver crash-free ("feasible")."""
    planner = LayoutPlanner(layout, width, movers)
    plans = planner.search(planner.start_states(*case_arrays(layout)))
    return {case_label(case): {
        "return_per_receiver": float(plans.return_per_receiver[i]),
        "merged_crash_free": bool(plans.merged_crash_free[i]),
        "any_crash": bool(plans.any_crash[i]),
        "feasible": bool(np.isfinite(plans.feasible_return[i]))}
        for i, case in enumerate(sender_cases(layout))}
