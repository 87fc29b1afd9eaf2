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

The learners' copy (`scenario_demonstrations`) ships with the code as the planner's actions,
`train/data/planner_demonstrations.json` (`python -m train.demonstrations` searches and writes
it, in minutes): a run replays them in the simulator in seconds, and searches again (once,
cached) if the simulator no longer replays them to the returns the planner found.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import planning
from jaxmerge import scenario as sc
from jaxmerge.env import IntentMerge, MultiAgentMerge, as_single_state
from jaxmerge.layout import PAPER_SINGLE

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
        intent: (D,) int32, AV 2's intent in each episode (`scenario.INTENTS` index).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    done: jax.Array
    next_obs: jax.Array
    valid: jax.Array
    returns: jax.Array
    intent: jax.Array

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
            jnp.float32),
        intent=states.intent.astype(jnp.int32))


def demonstration_starts(num_starts: int, seed: int = DEMONSTRATION_SEED):
    """The demonstrations' start states, leaves (num_starts + 1, 10, ...) as the planner
    searches them (`MultiAgentMerge(PAPER_SINGLE)`'s): the nominal start and `num_starts`
    jittered ones (`planning.jittered_starts`) of every case."""
    return planning.start_states(MultiAgentMerge(PAPER_SINGLE),
                                 planning.jittered_starts(num_starts, seed),
                                 tuple(range(len(sc.CASES))))


def planner_actions(sharing: bool, num_starts: int, seed: int = DEMONSTRATION_SEED
                    ) -> np.ndarray:
    """(D, H) int32 the planner's actions (-1 after an episode's end) from the nominal start and
    `num_starts` jittered ones of every case (`planning.search_starts`): the "intent" level's
    policies with sharing, the "none" level's without. D = (num_starts + 1) x 10, the case
    varying fastest."""
    states = demonstration_starts(num_starts, seed)
    result = planning.search_starts("intent" if sharing else "none", states,
                                    chunk=max(num_starts, 1))
    return np.asarray(result.actions).reshape(-1, result.actions.shape[-1]).astype(np.int32)


def replay_demonstrations(actions: np.ndarray, sharing: bool, num_starts: int,
                          seed: int = DEMONSTRATION_SEED,
                          env: IntentMerge | None = None) -> Demonstrations:
    """The episodes of `planner_actions`' actions, replayed in the JAX simulator from their
    starts, with the observations the run sees (the intent vector with sharing, zeros
    without)."""
    env = env or IntentMerge()
    states = as_single_state(demonstration_starts(num_starts, seed))
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), states)
    flat = flat.replace(sharing=jnp.full(flat.sharing.shape, sharing))
    return record(env, flat, jnp.asarray(actions, jnp.int32))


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
# The learners' copy: both scenarios' demonstrations, shipped with the code as the planner's
# actions (replayed in seconds), else searched once and kept on disk.
# --------------------------------------------------------------------------------------------
SHIPPED = Path(__file__).parent / "data" / "planner_demonstrations.json"
CACHE_ENV = "JAXMERGE_DEMONSTRATIONS_CACHE"
DEFAULT_CACHE = Path.home() / ".cache" / "jaxmerge" / "demonstrations"
SCENARIOS = ("no_sharing", "sharing")  # index int(sharing)
# The shipped actions must replay to the returns the planner found: float32 sums of 20
# rewards (measured here: equal); a larger difference means the simulator changed since the
# search, and the demonstrations are searched again.
REPLAY_TOLERANCE = 1e-4


def _source_digest() -> str:
    """A digest of the simulator's and the planner's source (jaxmerge/**/*.py) and this
    module: demonstrations searched by other code are searched again."""
    digest = hashlib.sha256()
    package = Path(planning.__file__).parents[1]
    for path in sorted(package.rglob("*.py")) + [Path(__file__)]:
        digest.update(str(path.relative_to(package.parent)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_path(num_starts: int, seed: int = DEMONSTRATION_SEED) -> Path:
    """Where searched demonstrations are kept (`$JAXMERGE_DEMONSTRATIONS_CACHE` or
    ~/.cache/jaxmerge/demonstrations): their actions, a JSON file like `SHIPPED`."""
    root = Path(os.environ.get(CACHE_ENV) or DEFAULT_CACHE)
    return root / f"starts{num_starts}-seed{seed}-{_source_digest()}.json"


def search(num_starts: int, seed: int = DEMONSTRATION_SEED, progress=print) -> dict:
    """Both scenarios' planner actions and their returns as a JSON-ready dict (the file
    format of `SHIPPED` and the cache)."""
    started = time.perf_counter()
    out = {"num_starts": num_starts, "seed": seed, "source_digest": _source_digest(),
           "searched": time.strftime("%Y-%m-%d %H:%M"), "scenarios": {}}
    for sharing, name in enumerate(SCENARIOS):
        actions = planner_actions(bool(sharing), num_starts, seed)
        demos = replay_demonstrations(actions, bool(sharing), num_starts, seed)
        out["scenarios"][name] = {"actions": actions.tolist(),
                                  "returns": np.asarray(demos.returns).round(6).tolist()}
        progress(f"planner demonstrations, {name}: mean return "
                 f"{float(np.mean(demos.returns)):.3f}")
    out["search_s"] = round(time.perf_counter() - started, 1)
    return out


def _from_file(data: dict, progress) -> Demonstrations | None:
    """The file's demonstrations replayed (leaves (2, D, H, ...)), or None where they no
    longer replay to their returns."""
    pair = []
    for sharing, name in enumerate(SCENARIOS):
        scenario = data["scenarios"][name]
        demos = replay_demonstrations(np.asarray(scenario["actions"]), bool(sharing),
                                      data["num_starts"], data["seed"])
        error = float(np.max(np.abs(np.asarray(demos.returns) - np.asarray(
            scenario["returns"]))))
        if error > REPLAY_TOLERANCE:
            progress(f"planner demonstrations ({name}): the simulator changed since they were "
                     f"searched (returns differ by up to {error:.2g}); searching again")
            return None
        pair.append(demos)
    return jax.tree.map(lambda *xs: jnp.stack(xs), *pair)


@functools.lru_cache(maxsize=4)
def scenario_demonstrations(num_starts: int, seed: int = DEMONSTRATION_SEED,
                            progress=print) -> Demonstrations:
    """Both scenarios' planner demonstrations, leaves (2, D, H, ...): index 0 without sharing
    (the "none" level's policies, observations without the intent), 1 with (the "intent"
    level's). From the shipped actions where they were searched with these settings
    (`SHIPPED`, `python -m train.demonstrations`), else from the cache, else searched (minutes
    on 2 cores; `progress` says so) and cached. Kept in memory for the process."""
    for path in (SHIPPED, cache_path(num_starts, seed)):
        if path.exists():
            data = json.loads(path.read_text())
            if (data["num_starts"], data["seed"]) == (num_starts, seed):
                demos = _from_file(data, progress)
                if demos is not None:
                    return demos
    path = cache_path(num_starts, seed)
    progress(f"planner demonstrations: searching {num_starts + 1} starts x 10 cases in both "
             f"scenarios (once; kept in {path.parent})")
    data = search(num_starts, seed, progress)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial")
    partial.write_text(json.dumps(data))
    partial.replace(path)  # an interrupted search leaves no file that looks complete
    progress(f"planner demonstrations: searched in {data['search_s']:.0f} s")
    return _from_file(data, progress)


def main(argv: list[str] | None = None) -> int:
    """`python -m train.demonstrations`: search the planner's demonstrations and write them
    (the shipped file by default)."""
    parser = argparse.ArgumentParser(
        prog="python -m train.demonstrations",
        description="Search the planner's demonstrations (both scenarios) and write their "
                    "actions and returns as JSON.")
    parser.add_argument("--starts", type=int, default=8,
                        help="jittered starts per case besides the nominal one")
    parser.add_argument("--seed", type=int, default=DEMONSTRATION_SEED)
    parser.add_argument("--out", type=Path, default=SHIPPED)
    args = parser.parse_args(argv)
    if args.starts < 0:
        parser.error(f"--starts must be >= 0, got {args.starts}")
    data = search(args.starts, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(data, separators=(",", ":")) + "\n")
    print(f"wrote {args.out} ({data['search_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
