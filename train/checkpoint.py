"""Checkpoints of trained Q-networks: one msgpack file, with the config that made them.

The file holds a format tag, the learner's config (a `PQNConfig`, `DQNConfig` or
`IntentChoiceConfig` as a dict, with its "algorithm"), the env's observation and action sizes,
the runs' metadata (seed, sharing, ...) and each run's policy parameters, stacked along a
leading run axis.
`load_checkpoint` rebuilds the parameter tree from the stored config, checks every array's
shape against it (and, when given, the expected config and env sizes) and raises
`CheckpointError` naming what does not match (another learner's checkpoint included). Files of
the first format (`FORMAT_V1`, DQN only) still load.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from train.agents import AgentConfig, config_from_dict
from train.networks import init_params, make_q_network

FORMAT = "jaxmerge-q-checkpoint-v2"
FORMAT_V1 = "jaxmerge-dqn-checkpoint-v1"  # DQN checkpoints written before PQN: still read


class CheckpointError(ValueError):
    """A checkpoint that is not one, or does not fit the config / env it is loaded for."""


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """Attributes:
        config: the config the runs were trained with.
        obs_dim, num_actions: the env's sizes.
        runs: one dict per run (e.g. {"seed": 0, "sharing": True}).
        params: the online parameters, leaves (num_runs, ...).
        extra: any other JSON-ready metadata saved with it.
    """

    config: AgentConfig
    obs_dim: int
    num_actions: int
    runs: tuple[dict[str, Any], ...]
    params: Any
    extra: dict[str, Any]

    def run_params(self, index: int):
        """The parameters of run `index` (leaves without the run axis)."""
        return jax.tree.map(lambda x: x[index], self.params)


def _template(config: AgentConfig, obs_dim: int, num_actions: int):
    """The shapes of one run's policy: the config's own `params_template` where it has one
    (a learner whose policy is more than a Q-network), else its Q-network's."""
    if hasattr(config, "params_template"):
        return config.params_template(obs_dim, num_actions)
    network = make_q_network(num_actions, config.hidden_sizes, config.layer_norm)
    return jax.eval_shape(lambda: init_params(network, jax.random.key(0), obs_dim))


def save_checkpoint(path: str | os.PathLike, config: AgentConfig, params, runs, obs_dim: int,
                    num_actions: int, extra: dict[str, Any] | None = None) -> Path:
    """Write `params` (leaves (num_runs, ...)) of `runs` trained with `config` to `path`."""
    params = jax.device_get(params)
    runs = [dict(run) for run in runs]
    leading = {np.shape(x)[0] for x in jax.tree.leaves(params)}
    if leading != {len(runs)}:
        raise CheckpointError(f"params have leading sizes {sorted(leading)}, expected one run "
                              f"axis of {len(runs)} (one per run)")
    payload = {
        "format": FORMAT,
        "config": config.to_dict(),
        "obs_dim": int(obs_dim),
        "num_actions": int(num_actions),
        "runs": runs,
        "extra": dict(extra or {}),
        "params": flax.serialization.to_state_dict(
            jax.tree.map(lambda x: np.asarray(x, np.float32), params)),
    }
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(flax.serialization.msgpack_serialize(payload))
    tmp.replace(path)  # a Ctrl-C during the write leaves the previous file whole
    return path


def _flat_shapes(tree) -> dict[str, tuple[int, ...]]:
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(path): tuple(np.shape(x)) for path, x in flat}


def load_checkpoint(path: str | os.PathLike, config: AgentConfig | None = None,
                    obs_dim: int | None = None, num_actions: int | None = None) -> Checkpoint:
    """Read a checkpoint, checking it against the stored (and the expected) config and sizes.

    Args:
        path: the file written by `save_checkpoint`.
        config: if given, the stored config must equal it (the `preset` label aside).
        obs_dim, num_actions: if given, the stored env sizes must equal them.

    Raises:
        CheckpointError: not a checkpoint, another config, other env sizes, or a parameter
            array whose shape does not fit the config.
    """
    path = Path(path)
    try:
        payload = flax.serialization.msgpack_restore(path.read_bytes())
    except FileNotFoundError:
        raise
    except Exception as error:  # msgpack raises several unrelated types
        raise CheckpointError(f"{path} is not a msgpack checkpoint: {error}") from error
    if not isinstance(payload, dict) or payload.get("format") not in (FORMAT, FORMAT_V1):
        raise CheckpointError(f"{path} is not a {FORMAT} file")
    try:
        stored = config_from_dict(payload["config"])
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: its config is invalid: {error}") from error
    if config is not None and stored.algorithm != config.algorithm:
        raise CheckpointError(f"{path} holds {stored.algorithm.upper()} policies, expected "
                              f"{config.algorithm.upper()} ones")
    if config is not None and stored.diff(config):
        lines = ", ".join(f"{name}: checkpoint {a!r} vs expected {b!r}"
                          for name, (a, b) in stored.diff(config).items())
        raise CheckpointError(f"{path} was trained with another config ({lines})")
    sizes = {"obs_dim": payload["obs_dim"], "num_actions": payload["num_actions"]}
    for name, expected in (("obs_dim", obs_dim), ("num_actions", num_actions)):
        if expected is not None and sizes[name] != expected:
            raise CheckpointError(f"{path} is for an env with {name} = {sizes[name]}, "
                                  f"expected {expected}")
    runs = tuple(dict(run) for run in payload["runs"].values()) if isinstance(
        payload["runs"], dict) else tuple(dict(run) for run in payload["runs"])
    num_runs = len(runs)
    template = _template(stored, sizes["obs_dim"], sizes["num_actions"])
    # Compared as state dicts (what the file holds), so that dataclass nodes name alike.
    want = {k: (num_runs, *v) for k, v in _flat_shapes(
        flax.serialization.to_state_dict(template)).items()}
    got = _flat_shapes(payload["params"])
    bad = [f"{k}: stored {got.get(k)} vs expected {v}" for k, v in want.items()
           if got.get(k) != v]
    bad += [f"{k}: stored {got[k]} but not in the config's network" for k in got
            if k not in want]
    if bad:
        raise CheckpointError(f"{path}: parameter shapes do not fit the config ({num_runs} runs, "
                              f"hidden_sizes {stored.hidden_sizes}, obs_dim {sizes['obs_dim']}, "
                              f"num_actions {sizes['num_actions']}): " + "; ".join(bad))
    params = flax.serialization.from_state_dict(template, payload["params"])
    params = jax.tree.map(jnp.asarray, params)
    return Checkpoint(config=stored, obs_dim=sizes["obs_dim"], num_actions=sizes["num_actions"],
                      runs=runs, params=params, extra=dict(payload.get("extra", {})))
