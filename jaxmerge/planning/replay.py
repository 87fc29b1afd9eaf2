"""The policies found, run again: in the JAX simulator, in highway-env, and the open-loop floor.

`replay` runs fixed actions through `MultiAgentMerge.transition` (what the search's values
must equal), `reference_replay` the same episodes through highway-env's reference (float64),
and `open_loop_scores` / `open_loop_guide` score open-loop plans (`feasibility.
receiver_plans`), the floor the searches are guided from.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import PAPER, Episode, Layout
from jaxmerge.planning.information import LEVELS
from jaxmerge.state import EnvState


@functools.partial(jax.jit, static_argnums=0)
def replay(env: MultiAgentMerge, states: EnvState, actions) -> dict[str, jax.Array]:
    """The receivers' episodes under fixed actions: states leaves (N, ...), actions (N, H, K)
    meta-actions, or (N, H) with one receiver (-1, or anything, once the episode has ended:
    an episode stops at its termination or truncation, or at its first -1).

    Returns {"return": (N,) the team return (each receiver's rewards while it is active,
    summed: what the planner maximises), "returns": (N, K) per receiver, "crashed": (N,) a
    receiver crashed, "merged": (N,) every receiver merged, "length": (N,) policy steps}.
    """
    n, k = actions.shape[0], env.num_agents
    actions = actions.reshape(n, actions.shape[1], k)

    def step(carry, action):
        states, active, totals = carry
        _, after, reward, terminated, truncated, info = jax.vmap(env.transition)(
            states, jnp.maximum(action, 0))
        acting = jnp.any(active, axis=-1) & (action[:, 0] >= 0)
        counted = active & acting[:, None]
        states = jax.tree.map(
            lambda new, old: jnp.where(acting.reshape(acting.shape + (1,) * (new.ndim - 1)),
                                       new, old), after, states)
        reward = jnp.where(counted, reward, 0.0)
        # The team's sum per step, then over steps: the search's order of additions.
        totals = {"return": totals["return"] + jnp.sum(reward, axis=-1),
                  "returns": totals["returns"] + reward,
                  "crashed": totals["crashed"] | jnp.any(counted & info["crashed"], axis=-1),
                  "length": totals["length"] + acting.astype(jnp.int32)}
        active = jnp.where(acting[:, None], active & ~(terminated | truncated), False)
        return (states, active, totals), None

    dtype = states.episode_return.dtype
    totals = {"return": jnp.zeros((n,), dtype), "returns": jnp.zeros((n, k), dtype),
              "crashed": jnp.zeros((n,), bool), "length": jnp.zeros((n,), jnp.int32)}
    (states, _, totals), _ = jax.lax.scan(step, (states, jnp.ones((n, k), bool), totals),
                                          jnp.swapaxes(actions, 0, 1))
    return dict(totals, merged=jnp.all(states.merged, axis=-1))


def reference_replay(layout: Layout, episodes: Sequence[Episode], actions
                     ) -> dict[str, np.ndarray]:
    """The same episodes in highway-env (`jaxmerge.reference.MultiAgentMergeEnv`, float64):
    one `Episode` and one action row (H, K) (or (H,) with one receiver) each. Returns what
    `replay` does."""
    from jaxmerge.reference import MultiAgentMergeEnv  # highway-env only where it replays

    # The reference's physics and rewards do not depend on what the receivers observe.
    env = MultiAgentMergeEnv(dataclasses.replace(layout, observation="kinematics"))
    k = layout.num_receivers
    out = {"return": [], "returns": [], "crashed": [], "merged": [], "length": []}
    for episode, row in zip(episodes, np.asarray(actions), strict=True):
        env.reset(options={"episode": episode})
        returns, active = np.zeros(k), np.ones(k, bool)
        crashed, length, info = False, 0, {"merged": (False,) * k}
        for action in row.reshape(len(row), k):
            if action[0] < 0:
                break
            _, _, terminated, truncated, info = env.step(action)
            returns += np.where(active, info["agents_rewards"], 0.0)
            crashed = crashed or bool(np.any(active & np.asarray(info["crashed"])))
            active &= ~np.asarray(info["agents_terminated"], bool) & (not truncated)
            length += 1
            if terminated or truncated:
                break
        out["returns"].append(returns)
        out["return"].append(returns.sum())
        out["crashed"].append(crashed)
        out["merged"].append(bool(all(info["merged"])))
        out["length"].append(length)
    return {name: np.asarray(values) for name, values in out.items()}


def merged_crash_free(episodes: dict) -> np.ndarray:
    """(N,) bool from `replay`'s or `reference_replay`'s episodes: every receiver merged and
    none crashed."""
    return np.asarray(episodes["merged"]) & ~np.asarray(episodes["crashed"])


def open_loop_scores(env: MultiAgentMerge, states: EnvState,
                     plans: Sequence[Sequence[int]]) -> np.ndarray:
    """(n_plans, C) each open-loop plan's team return in each case from one start (states
    leaves (C, ...)), in the JAX simulator (`replay`); plans (n_plans, H), or (n_plans, H, K)
    joint plans."""
    plans = np.asarray(plans, np.int32)
    n, num_cases = plans.shape[0], states.step_count.shape[0]
    repeated = jax.tree.map(lambda x: jnp.broadcast_to(x[None], (n,) + x.shape).reshape(
        (n * num_cases,) + x.shape[1:]), states)
    actions = np.repeat(plans, num_cases, axis=0)
    return np.asarray(replay(env, repeated, actions)["return"]).reshape(n, num_cases)


def open_loop_guide(level: str, scores: np.ndarray, plans: Sequence[Sequence[int]],
                    cases: Sequence[int] | None = None, layout: Layout = PAPER
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The level's best open-loop policy among `plans`: per case ("case"), per intents (the
    senders' intents alike), the best mean over their triggers ("intent"), or one plan for
    every case, weighted as training draws the cases ("none"). `cases` index `layout.cases`
    (default all). Returns (guide (C, H) actions, its returns (C,))."""
    plans = np.asarray(plans, np.int32)
    cases = tuple(range(len(layout.cases))) if cases is None else tuple(cases)
    if level == "case":
        best = np.argmax(scores, axis=0)
    elif level == "intent":
        intents = [tuple(name for name, _ in layout.cases[c]) for c in cases]
        best = np.zeros(len(cases), np.int64)
        for names in dict.fromkeys(intents):
            members = [i for i, other in enumerate(intents) if other == names]
            best[members] = np.argmax(scores[:, members].mean(axis=1))
    elif level == "none":
        weights = layout.case_weights([layout.cases[c] for c in cases])
        best = np.full(len(cases), np.argmax(scores @ weights))
    else:
        raise ValueError(f"unknown information level {level!r}; allowed: {', '.join(LEVELS)}")
    return plans[best], scores[best, np.arange(len(cases))]
