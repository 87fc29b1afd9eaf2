"""Checkpoints of trained Q-networks: one msgpack file, with the config that made them.

The file is a sealed envelope (`write_sealed`): a format tag, the sha256 of the payload and
the payload, so that a flipped byte or a file cut short is a `CheckpointError` naming the
file, never parameters loaded wrong. The payload holds the learner's config (a `PQNConfig`,
`DQNConfig` or `IntentChoiceConfig` as a dict, with its "algorithm"), the env's observation
and action sizes,
the runs' metadata (seed, sharing, ...), the run folder's stamp (`train.run_folder`: run id,
commit, code digest) and each run's policy parameters, stacked along a leading run axis.
`load_checkpoint` rebuilds the parameter tree from the stored config, checks every array's
shape against it (and, when given, the expected config and env sizes) and raises
`CheckpointError` naming what does not match (another learner's checkpoint included, or
another run's with `run_id`). Files of the earlier formats (`FORMAT_V2`, unsealed; `FORMAT_V1`,
DQN only) still load, without the digest's check.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from train.agents import AgentConfig, config_from_dict
from train.networks import init_params, make_q_network
from train.run_folder import atomic_write

FORMAT = "jaxmerge-q-checkpoint-v3"
FORMAT_V2 = "jaxmerge-q-checkpoint-v2"  # unsealed payloads, written before the digest: read
FORMAT_V1 = "jaxmerge-dqn-checkpoint-v1"  # DQN checkpoints written before PQN: still read
PAYLOAD_KEYS = ("config", "obs_dim", "num_actions", "runs", "params")


class CheckpointError(ValueError):
    """A checkpoint that is not one, is corrupt, or does not fit the config / env / run it is
    loaded for. The message is one line naming the file."""


def write_sealed(path: str | os.PathLike, format_tag: str, payload: dict[str, Any]) -> Path:
    """Write `payload` (msgpack-able: flax's serialization handles numpy arrays) as a sealed
    envelope {"format", "sha256", "payload": bytes}, atomically."""
    body = flax.serialization.msgpack_serialize(payload)
    envelope = {"format": format_tag, "sha256": hashlib.sha256(body).hexdigest(),
                "payload": body}
    return atomic_write(Path(path), flax.serialization.msgpack_serialize(envelope))


def read_sealed(path: str | os.PathLike, format_tags: tuple[str, ...]) -> tuple[str, dict]:
    """(format tag, payload) of a sealed file whose tag is one of `format_tags`, its digest
    checked; files of the unsealed checkpoint formats (v1, v2) come back as they are.

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: not msgpack, another format, a digest that does not match (corrupt).
    """
    path = Path(path)
    try:
        outer = flax.serialization.msgpack_restore(path.read_bytes())
    except FileNotFoundError:
        raise
    except Exception as error:  # msgpack raises several unrelated types
        raise CheckpointError(f"{path} is not a msgpack file (corrupt or cut short: "
                              f"{type(error).__name__})") from None
    tag = outer.get("format") if isinstance(outer, dict) else None
    if tag in (FORMAT_V1, FORMAT_V2) and tag in format_tags:
        return tag, outer
    if tag not in format_tags:
        raise CheckpointError(f"{path} is not a {' or '.join(format_tags)} file (format "
                              f"{tag!r})")
    body = outer.get("payload")
    if not isinstance(body, bytes) or hashlib.sha256(body).hexdigest() != outer.get("sha256"):
        raise CheckpointError(f"{path} is corrupt: its payload does not match its sha256 "
                              "digest (changed or cut short after it was written)")
    try:
        payload = flax.serialization.msgpack_restore(body)
    except Exception as error:
        raise CheckpointError(f"{path}: its payload is not msgpack "
                              f"({type(error).__name__})") from None
    return tag, payload


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """Attributes:
        config: the config the runs were trained with.
        obs_dim, num_actions: the env's sizes.
        runs: one dict per run (e.g. {"seed": 0, "sharing": True}).
        params: the online parameters, leaves (num_runs, ...).
        extra: any other JSON-ready metadata saved with it.
        run_id: the run folder's id it was written under (None for files without one).
    """

    config: AgentConfig
    obs_dim: int
    num_actions: int
    runs: tuple[dict[str, Any], ...]
    params: Any
    extra: dict[str, Any]
    run_id: str | None = None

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
                    num_actions: int, extra: dict[str, Any] | None = None,
                    stamp: dict[str, Any] | None = None) -> Path:
    """Write `params` (leaves (num_runs, ...)) of `runs` trained with `config` to `path`
    (sealed, atomically); `stamp`: the run folder's (`RunFolder.stamp`), if any."""
    params = jax.device_get(params)
    runs = [dict(run) for run in runs]
    leading = {np.shape(x)[0] for x in jax.tree.leaves(params)}
    if leading != {len(runs)}:
        raise CheckpointError(f"params have leading sizes {sorted(leading)}, expected one run "
                              f"axis of {len(runs)} (one per run)")
    payload = {
        **dict(stamp or {}),
        "config": config.to_dict(),
        "obs_dim": int(obs_dim),
        "num_actions": int(num_actions),
        "runs": runs,
        "extra": dict(extra or {}),
        "params": flax.serialization.to_state_dict(
            jax.tree.map(lambda x: np.asarray(x, np.float32), params)),
    }
    return write_sealed(path, FORMAT, payload)


def _flat_shapes(tree) -> dict[str, tuple[int, ...]]:
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(path): tuple(np.shape(x)) for path, x in flat}


def load_checkpoint(path: str | os.PathLike, config: AgentConfig | None = None,
                    obs_dim: int | None = None, num_actions: int | None = None,
                    run_id: str | None = None) -> Checkpoint:
    """Read a checkpoint, checking its digest, and it against the stored (and the expected)
    config, sizes and run.

    Args:
        path: the file written by `save_checkpoint`.
        config: if given, the stored config must equal it (the `preset` label aside).
        obs_dim, num_actions: if given, the stored env sizes must equal them.
        run_id: if given, the checkpoint must carry this run id (its folder's config.json's):
            a checkpoint of another run beside it is refused.

    Raises:
        CheckpointError: not a checkpoint, corrupt, a key missing, another config, other env
            sizes, another run, or a parameter array whose shape does not fit the config.
    """
    path = Path(path)
    _, payload = read_sealed(path, (FORMAT, FORMAT_V2, FORMAT_V1))
    missing = [key for key in PAYLOAD_KEYS if key not in payload]
    if missing:
        raise CheckpointError(f"{path} lacks {', '.join(missing)}: not a whole checkpoint")
    if run_id is not None and payload.get("run_id") != run_id:
        raise CheckpointError(f"{path} belongs to run {payload.get('run_id') or '(none)'}, "
                              f"not to run {run_id} of its folder's config.json")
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
                      runs=runs, params=params, extra=dict(payload.get("extra", {})),
                      run_id=payload.get("run_id"))
