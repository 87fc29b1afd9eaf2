"""Sharding of runs (seeds x scenarios) and environments over the visible devices.

With D > 1 devices (GPUs, or CPU devices made with
`XLA_FLAGS=--xla_force_host_platform_device_count=D`), `make_mesh` lays them out as a 2-D
`jax.sharding.Mesh` with axes ("run", "env"): runs are split over "run" as far as their count
allows (gcd(num_runs, D) devices), the remaining factor splits each run's envs over "env".
`train.batched.BatchedTrainer` puts the run-indexed arrays on the "run" axis and
constrains the env-indexed ones (observations, env states) to "env"; parameters, optimiser
state and replay buffer are replicated along "env". A run's arithmetic does not depend on the
layout, so a sharded run equals the one-device run (tests/test_train_sharding.py).
"""

from __future__ import annotations

import math

import jax
import numpy as np
from jax.sharding import Mesh


def make_mesh(num_runs: int, n_envs: int, devices=None) -> Mesh | None:
    """A ("run", "env") mesh over `devices` (default all), or None when only one would be used.

    Args:
        num_runs: runs trained together (the vmapped axis).
        n_envs: envs per run.
        devices: the devices to use; default `jax.devices()`.
    """
    devices = list(jax.devices() if devices is None else devices)
    run_size = math.gcd(num_runs, len(devices))
    env_size = math.gcd(n_envs, len(devices) // run_size)
    used = run_size * env_size
    if used <= 1:
        return None
    grid = np.array(devices[:used], dtype=object).reshape(run_size, env_size)
    return Mesh(grid, ("run", "env"))


def describe(mesh: Mesh | None) -> str:
    if mesh is None:
        return f"one device ({jax.devices()[0].platform})"
    return (f"{mesh.devices.size} {mesh.devices.flat[0].platform} devices: "
            f"runs over {mesh.shape['run']}, envs over {mesh.shape['env']}")
