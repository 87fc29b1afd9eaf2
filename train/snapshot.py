"""A training's resumable state: everything `--resume` needs to go on bit for bit.

`train.experiment` writes `SNAPSHOT_NAME` in the run folder after chunks of training (at most
every `ExperimentConfig.snapshot_every_s` seconds, on an interrupt, and when training ends):
the trainer's whole carried state (parameters, optimiser state, replay, the envs' states, every
PRNG key, the update count), the per-iteration metrics so far and the iteration reached. A run
resumed from it runs the same compiled chunks from the same state, so on the same machine and
code it ends with the same numbers as a run never interrupted.

The file is sealed like a checkpoint (`train.checkpoint.write_sealed`: a sha256 over the
payload), and stamped with its run's id. PRNG keys are stored as their raw data and wrapped
again with the implementation of the template's keys.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import jax
import numpy as np

from train.checkpoint import CheckpointError, read_sealed, write_sealed

SNAPSHOT_NAME = "resume.msgpack"
FORMAT = "jaxmerge-training-snapshot-v1"


def _is_key(leaf) -> bool:
    return jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key)


def save_snapshot(path: str | os.PathLike, state, metrics: dict[str, np.ndarray],
                  iterations_done: int, stamp: dict[str, Any],
                  extra: dict[str, Any] | None = None) -> Path:
    """Write a training's state (a pytree; leaves (R, ...), typed PRNG keys allowed), its
    metrics so far ({name: (R, iterations_done, ...)}) and the iteration reached."""
    leaves = jax.tree.leaves(state)
    stored = {str(i): np.asarray(jax.random.key_data(x) if _is_key(x) else x)
              for i, x in enumerate(jax.device_get(leaves))}
    return write_sealed(path, FORMAT, {
        **stamp, "iterations_done": int(iterations_done), "num_leaves": len(leaves),
        "leaves": stored, "metrics": {k: np.asarray(v) for k, v in metrics.items()},
        "extra": dict(extra or {})})


def load_snapshot(path: str | os.PathLike, template, run_id: str | None):
    """Read a snapshot into the structure, dtypes and placement of `template` (a freshly
    initialised state of the same trainer and runs).

    Returns:
        (state, metrics {name: (R, T)}, iterations_done, extra).

    Raises:
        FileNotFoundError: no snapshot.
        CheckpointError: corrupt, another run's, or leaves that do not fit `template` (another
            config or number of runs).
    """
    path = Path(path)
    _, payload = read_sealed(path, (FORMAT,))
    if run_id is not None and payload.get("run_id") != run_id:
        raise CheckpointError(f"{path} belongs to run {payload.get('run_id') or '(none)'}, "
                              f"not to run {run_id} of its folder's config.json")
    leaves, treedef = jax.tree.flatten(template)
    stored = payload.get("leaves", {})
    if payload.get("num_leaves") != len(leaves) or len(stored) != len(leaves):
        raise CheckpointError(f"{path} holds {payload.get('num_leaves')} state arrays, this "
                              f"trainer carries {len(leaves)}: another learner or config")
    restored = []
    for i, leaf in enumerate(leaves):
        value = np.asarray(stored[str(i)])
        want = jax.random.key_data(leaf) if _is_key(leaf) else leaf
        if value.shape != want.shape or value.dtype != want.dtype:
            raise CheckpointError(f"{path}: state array {i} is {value.dtype}{list(value.shape)}"
                                  f", this trainer's is {want.dtype}{list(want.shape)}")
        if _is_key(leaf):
            value = jax.random.wrap_key_data(value, impl=jax.random.key_impl(leaf))
        restored.append(jax.device_put(value, leaf.sharding))
    metrics = {name: np.asarray(v) for name, v in payload.get("metrics", {}).items()}
    return (jax.tree.unflatten(treedef, restored), metrics, int(payload["iterations_done"]),
            dict(payload.get("extra", {})))


__all__ = ["SNAPSHOT_NAME", "load_snapshot", "save_snapshot"]
