"""Sender safety for a layout: the senders never collide while the receivers are held back.

A sender is an `MDPVehicle` that never brakes for anyone, so a layout's humans (and its other
senders) must be placed where blind compliance does not hit them, as `jaxmerge.feasibility`
checks for the paper's scenario with the reference. Here, with the JAX simulator (which the
parity tests hold to the reference): every combination of the senders' (intent, trigger)
cases, each from `starts` jittered starts, run for the full 20 policy steps (not cut when a
receiver hits the obstacle) with every receiver taking SLOWER at each step (it stays at its
lowest target speed on the ramp and never changes lane). Only the senders' crash flags count.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.layout import Layout
from jaxmerge.multi_agent import MultiAgentMerge

HOLD_ACTION = sc.ACTION_ID["SLOWER"]


def sender_cases(layout: Layout) -> list[tuple[tuple[str, float | None], ...]]:
    """Every combination of the senders' (intent, trigger) cases, one tuple per combination."""
    per_sender = [[(name, trigger) for name in sender.intents
                   for trigger in (sender.triggers(name) or (None,))]
                  for sender in layout.senders]
    return list(itertools.product(*per_sender))


def sender_crash_rates(layout: Layout, starts: int = 100, seed: int = 0) -> dict[str, float]:
    """Per senders' case (named "INTENT@trigger+..."), the share of jittered starts in which
    any sender crashes within 20 policy steps with the receivers held back."""
    env = MultiAgentMerge(layout)
    params = env.default_params
    cases = sender_cases(layout)
    intents = np.array([[sc.INTENT_ID[name] for name, _ in case] for case in cases],
                       np.int32).reshape(len(cases), layout.num_senders)
    triggers = np.array([[sc.NO_TRIGGER if t is None else t for _, t in case]
                         for case in cases]).reshape(len(cases), layout.num_senders)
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
