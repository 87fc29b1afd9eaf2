"""Fingerprints of float64 rollouts, to check that a change leaves the simulator's episodes bitwise
the same.

For each layout (and `IntentMerge`, the paper's scenario), 128 envs run 60 auto-resetting
policy steps of uniformly random actions from a fixed key, in float64; the sha256 of every
array the steps return (states, observations, rewards) is printed, one line per layout. Run it in
two trees and compare the lines: equal lines mean bitwise-equal episodes.

    python -m benchmarks.trajectory_hash > after.txt
    (cd /path/to/earlier/tree && python -m benchmarks.trajectory_hash) > before.txt
    diff before.txt after.txt

(Trees older than this file lack `env_throughput.random_action_rollout`: compare against a
run saved before the change.)
"""

from __future__ import annotations

import argparse
import hashlib

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.env_throughput import random_action_rollout  # noqa: E402
from jaxmerge import IntentMerge  # noqa: E402
from jaxmerge.env import MultiAgentMerge  # noqa: E402
from jaxmerge.layout import LAYOUTS  # noqa: E402


def rollout_fingerprint(env, action_shape: tuple[int, ...], n_envs: int, steps: int) -> str:
    """sha256 (16 hex digits) of every array of `steps` random-action steps of `n_envs` copies
    of `env` (`env_throughput.random_action_rollout`, from a fixed key)."""
    trajectory = random_action_rollout(env, action_shape, n_envs, steps, record=True)(
        jax.random.key(7))
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves(trajectory):
        if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        digest.update(np.asarray(leaf).tobytes())
    return digest.hexdigest()[:16]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--layouts", default=",".join(LAYOUTS))
    parser.add_argument("--n-envs", type=int, default=128)
    parser.add_argument("--steps", type=int, default=60)
    args = parser.parse_args(argv)
    for name in args.layouts.split(","):
        env = MultiAgentMerge(LAYOUTS[name])
        print(name, rollout_fingerprint(env, (env.num_agents,), args.n_envs, args.steps),
              flush=True)
    print("IntentMerge", rollout_fingerprint(IntentMerge(), (), args.n_envs, args.steps))


if __name__ == "__main__":
    main()
