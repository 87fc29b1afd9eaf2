"""The multi-agent PQN's action masks, targets and losses (docs/multi_agent_learning.md).

Shapes: T rollout steps, N envs, K receivers, A actions, D input features; B rows of a
minibatch (env steps). Masks are bool: `avail` (..., K, A) the env's `avail_actions`;
`active` (..., K) the receiver had not yet been terminal in its episode before the step (its
transition counts); `continuing` (..., K) it is still active after the step (its value is
bootstrapped from).

Both mixers build on PQN's `q_lambda_targets` (a termination stops the bootstrap, a
truncation bootstraps from the episode's last observation, either ends the trace):
- "independent": per receiver, its own reward, its own termination (`terminated[k]`: it
  crashed or arrived, or the episode terminated) and max over its valid actions of its own
  next Q-values; its rows are regressed with PQN's `pqn_loss`, K rows per env step.
- "vdn": one team target per env step, from the sum of the active receivers' rewards, the
  episode's termination and the sum over continuing receivers of their masked max Q; the
  regressed value is Q_tot = sum over active receivers of Q_k(o_k, a_k).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from train.agents.pqn.losses import chosen_q, pqn_loss, q_lambda_targets, regression_loss


def masked_q(q: jax.Array, avail: jax.Array) -> jax.Array:
    """(..., A) the Q-values with the unavailable actions at -inf (IDLE is always
    available, so every row keeps a finite maximum)."""
    return jnp.where(avail, q, -jnp.inf)


def greedy_actions(q: jax.Array, avail: jax.Array) -> jax.Array:
    """(...) int32 argmax of Q (..., A) over the available actions."""
    return jnp.argmax(masked_q(q, avail), axis=-1).astype(jnp.int32)


def masked_max(q: jax.Array, avail: jax.Array) -> jax.Array:
    """(...) max of Q (..., A) over the available actions."""
    return jnp.max(masked_q(q, avail), axis=-1)


def team_sum(values: jax.Array, mask: jax.Array) -> jax.Array:
    """(...) the sum over receivers of values (..., K) where mask (..., K), 0 elsewhere."""
    return jnp.sum(jnp.where(mask, values, 0.0), axis=-1)


def mixed_targets(mixer: str, reward: jax.Array, terminated: jax.Array, truncated: jax.Array,
                  active: jax.Array, continuing: jax.Array, episode_terminated: jax.Array,
                  episode_done: jax.Array, next_value: jax.Array, gamma: jax.Array,
                  lam: jax.Array, next_greedy: jax.Array | None = None) -> jax.Array:
    """Q(lambda) targets of one rollout, held constant in the loss.

    Args:
        mixer: "independent" or "vdn".
        reward, terminated, truncated: (T, N, K) the env's per-receiver outputs.
        active, continuing: (T, N, K) bool (module docstring).
        episode_terminated, episode_done: (T, N) bool, the episode terminated / ended.
        next_value: (T, N, K) max over valid actions of Q_k at the state after each step
            (a finished episode's last state, not the reset's).
        gamma, lam: () discount and trace parameter.
        next_greedy: None (Peng's Q(lambda)), or (T, N, K) bool: receiver k's action at
            step t + 1 was its greedy one, or k was inactive then (Watkins's: the trace is
            cut after exploration; for "vdn" after any receiver's).

    Returns:
        (T, N, K) per-receiver targets ("independent") or (T, N) team targets ("vdn").
    """
    if mixer == "independent":
        return q_lambda_targets(reward, terminated, terminated | truncated, next_value, gamma,
                                lam, next_greedy)
    if mixer == "vdn":
        joint_greedy = None if next_greedy is None else jnp.all(next_greedy, axis=-1)
        return q_lambda_targets(team_sum(reward, active), episode_terminated, episode_done,
                                team_sum(next_value, continuing), gamma, lam, joint_greedy)
    raise ValueError(f"unknown mixer {mixer!r}")


def mixed_loss(params, apply_fn, obs: jax.Array, action: jax.Array, active: jax.Array,
               target: jax.Array, kind: str, mixer: str) -> tuple[jax.Array, jax.Array]:
    """Mean regression loss of a minibatch of env steps.

    Args:
        apply_fn: `(params, x (..., D)) -> (..., A)`, the shared Q-network.
        obs: (B, K, D) the receivers' inputs; action: (B, K) int32; active: (B, K) bool (rows
            of replay slots not yet written are all inactive).
        target: (B, K) ("independent") or (B,) ("vdn").
        kind: "mse" (0.5 (Q - G)^2) or "huber" (delta 1).

    Returns:
        () loss and the regressed values: (B * K,) Q_k(o, a) or (B,) Q_tot.
    """
    b, k, d = obs.shape
    rows = obs.reshape(b * k, d), action.reshape(b * k)
    if mixer == "independent":
        return pqn_loss(params, apply_fn, *rows, target.reshape(b * k), kind,
                        active.reshape(b * k))
    q_tot = team_sum(chosen_q(apply_fn(params, rows[0]), rows[1]).reshape(b, k), active)
    return regression_loss(q_tot, target, kind, jnp.any(active, axis=-1)), q_tot
