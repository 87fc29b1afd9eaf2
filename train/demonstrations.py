"""The planner's episodes as transitions a learner can train on (demonstrations).

`jaxmerge.planning` finds, from a start, AV 1's best policy for an information level:
"intent" (what a receiver told the intent can achieve: the with-sharing runs' demonstrations)
or "none" (without sharing). Replayed in the JAX simulator, each (start, case) policy is an
episode of transitions with the observation the learner sees (the intent vector when the run
shares it, zeros when not), the planner's action, the reward and the episode's end: a fixed
dataset of good behaviour, consistent with what the learner observes (cases that look alike to
it get the same actions), for DQfD-style training (Hester et al. 2018: the demonstrations'
TD targets and a large-margin loss that makes their actions greedy).

Demonstrations are not the evaluation's starts: they come from starts drawn for them
(`planning.jittered_starts` with their own seed), the nominal start included.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import time
from collections.abc import Sequence
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import planning
from jaxmerge import scenario as sc
from jaxmerge.env import IntentMerge

# Their own starts: apart from the evaluation's (train.evaluation.EvalConfig.seed, 20230) and
# the yardstick's (the same seed); the nominal start is in every set.
DEMONSTRATION_SEED = 777


@flax.struct.dataclass
class Demonstrations:
    """D episodes of H policy steps (rows after an episode's end are not valid).

    Attributes:
        obs: (D, H, obs_dim) float32, AV 1's observation before each step.
        action: (D, H) int32, the planner's action (highway-env numbering).
        reward: (D, H) float32.
        terminated: (D, H) bool, the step ended the episode by termination (no bootstrap).
        done: (D, H) bool, the step ended the episode (terminated or truncated).
        next_obs: (D, H, obs_dim) float32, the observation after the step.
        valid: (D, H) bool, the step belongs to the episode.
        returns: (D,) float32, each episode's return (the planner's value of its case).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    done: jax.Array
    next_obs: jax.Array
    valid: jax.Array
    returns: jax.Array

    @property
    def num_transitions(self) -> int:
        return int(np.asarray(self.valid).sum())


@functools.partial(jax.jit, static_argnums=0)
def record(env: IntentMerge, states, actions) -> Demonstrations:
    """The episodes of fixed actions from states (leaves (D, ...); their `sharing` decides the
    observation), actions (D, H) (-1 after the episode's end), as `Demonstrations`."""

    def step(carry, action):
        states, alive = carry
        obs = jax.vmap(env.observe)(states)
        next_obs, after, reward, terminated, truncated, _ = jax.vmap(env.transition)(
            states, jnp.maximum(action, 0))
        acting = alive & (action >= 0)
        states = jax.tree.map(
            lambda new, old: jnp.where(acting.reshape(acting.shape + (1,) * (new.ndim - 1)),
                                       new, old), after, states)
        row = {"obs": obs, "action": jnp.maximum(action, 0), "reward": reward,
               "terminated": terminated & acting, "done": (terminated | truncated) & acting,
               "next_obs": next_obs, "valid": acting}
        return (states, acting & ~(terminated | truncated)), row

    n = actions.shape[0]
    _, rows = jax.lax.scan(step, (states, jnp.ones((n,), bool)), jnp.swapaxes(actions, 0, 1))
    rows = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rows)  # (D, H, ...)
    return Demonstrations(
        obs=rows["obs"].astype(jnp.float32), action=rows["action"].astype(jnp.int32),
        reward=rows["reward"].astype(jnp.float32), terminated=rows["terminated"],
        done=rows["done"], next_obs=rows["next_obs"].astype(jnp.float32),
        valid=rows["valid"],
        returns=jnp.sum(jnp.where(rows["valid"], rows["reward"], 0.0), axis=1).astype(
            jnp.float32))


def planner_demonstrations(sharing: bool, num_starts: int = 7,
                           seed: int = DEMONSTRATION_SEED,
                           cases: Sequence[int] = tuple(range(len(sc.CASES))),
                           env: IntentMerge | None = None) -> Demonstrations:
    """The planner's episodes of every case from the nominal start and `num_starts` jittered
    ones (`planning.search_starts`): the "intent" level's policies with sharing, the "none"
    level's without; the observations as the run sees them. D = (num_starts + 1) x
    len(cases) episodes."""
    env = env or IntentMerge()
    level = "intent" if sharing else "none"
    starts = planning.jittered_starts(num_starts, seed)
    states = planning.start_states(env, starts, tuple(range(len(sc.CASES))))
    result = planning.search_starts(level, states, chunk=max(num_starts, 1))
    cases = list(cases)
    chosen = jax.tree.map(lambda x: x[:, cases].reshape((-1,) + x.shape[2:]), states)
    chosen = chosen.replace(sharing=jnp.full(chosen.sharing.shape, sharing))
    return record(env, chosen, result.actions[:, cases].reshape(-1, result.actions.shape[-1]))


# --------------------------------------------------------------------------------------------
# Learning from them (DQfD's two losses on the demonstrations).
# --------------------------------------------------------------------------------------------
def demonstration_targets(apply_fn, params, demos: Demonstrations, gamma, lam) -> jax.Array:
    """(D, H) Q(lambda) targets of the demonstrations' transitions under `params`
    (`train.agents.pqn.losses.q_lambda_targets` along each episode: the planner's returns,
    bootstrapped with max_a Q where the trace is cut)."""
    from train.agents.pqn.losses import q_lambda_targets  # the learners import this module

    next_value = jnp.max(apply_fn(params, demos.next_obs), axis=-1)  # (D, H)
    targets = q_lambda_targets(demos.reward.T, demos.terminated.T, demos.done.T,
                               next_value.T, gamma, lam)
    return targets.T


def margin_loss(q_values: jax.Array, action: jax.Array, margin, valid: jax.Array) -> jax.Array:
    """DQfD's large-margin loss (Hester et al. 2018, eq. 2), mean over the valid rows:
    max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E), l = margin where a != a_E, else 0. Zero once the
    demonstrated action a_E leads every other by the margin.

    Args:
        q_values: (B, A); action: (B,) int32 a_E; margin: () >= 0; valid: (B,) bool.
    """
    num_actions = q_values.shape[-1]
    others = jax.nn.one_hot(action, num_actions, dtype=q_values.dtype)
    shifted = q_values + margin * (1.0 - others)
    demonstrated = jnp.take_along_axis(q_values, action[:, None], axis=-1)[:, 0]
    loss = jnp.max(shifted, axis=-1) - demonstrated
    weight = valid.astype(loss.dtype)
    return jnp.sum(loss * weight) / jnp.maximum(jnp.sum(weight), 1.0)


# --------------------------------------------------------------------------------------------
# The learners' copy: both scenarios' demonstrations, searched once and kept on disk.
# --------------------------------------------------------------------------------------------
CACHE_ENV = "JAXMERGE_DEMONSTRATIONS_CACHE"
DEFAULT_CACHE = Path.home() / ".cache" / "jaxmerge" / "demonstrations"


def _source_digest() -> str:
    """A digest of the simulator's and the planner's source (jaxmerge/*.py) and this module:
    demonstrations searched by other code are searched again."""
    digest = hashlib.sha256()
    package = Path(planning.__file__).parent
    for path in sorted(package.glob("*.py")) + [Path(__file__)]:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_path(num_starts: int, seed: int = DEMONSTRATION_SEED) -> Path:
    """Where `scenario_demonstrations(num_starts, seed)` is kept (`$JAXMERGE_DEMONSTRATIONS_CACHE`
    or ~/.cache/jaxmerge/demonstrations)."""
    root = Path(os.environ.get(CACHE_ENV) or DEFAULT_CACHE)
    return root / f"starts{num_starts}-seed{seed}-{_source_digest()}.npz"


@functools.lru_cache(maxsize=4)
def scenario_demonstrations(num_starts: int, seed: int = DEMONSTRATION_SEED,
                            progress=print) -> Demonstrations:
    """Both scenarios' planner demonstrations, leaves (2, D, H, ...): index 0 without sharing
    (the "none" level's policies, observations without the intent), 1 with (the "intent"
    level's). Searched on first use (minutes on 2 cores: `progress` says so) and then read
    from `cache_path` (and kept in memory for the process)."""
    path = cache_path(num_starts, seed)
    fields = [f.name for f in dataclasses.fields(Demonstrations)]
    if path.exists():
        with np.load(path) as data:
            return Demonstrations(**{name: jnp.asarray(data[name]) for name in fields})
    progress(f"planner demonstrations: searching {num_starts + 1} starts x 10 cases in both "
             f"scenarios (once; kept in {path.parent})")
    started = time.perf_counter()
    pair = [planner_demonstrations(sharing, num_starts, seed) for sharing in (False, True)]
    demos = jax.tree.map(lambda *xs: jnp.stack(xs), *pair)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial.npz")
    np.savez(partial, **{name: np.asarray(getattr(demos, name)) for name in fields})
    partial.replace(path)  # an interrupted search leaves no file that looks complete
    progress(f"planner demonstrations: {time.perf_counter() - started:.0f} s; mean return "
             f"without sharing {float(pair[0].returns.mean()):.3f}, with "
             f"{float(pair[1].returns.mean()):.3f}")
    return demos
