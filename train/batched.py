"""What both learners' loops share: keys, env sharding, the trainer's common part
(`TrainerBase`), and the jitted, vmapped-over-runs wrapper of a trainer's `init` and `run`
(`BatchedTrainer`).

A trainer (`train.agents.dqn.train.Trainer`, `train.agents.pqn.train.Trainer`) has
`init(key, env_params) -> state`, `step(state, t, env_params, hyper) -> (state, metrics)`,
and from `TrainerBase`: `run` (a chunk of steps in one `lax.scan`), `train` (a whole run),
`apply` (its Q-network), a `hyper` (its traced hyperparameters) and a `mesh` (or None).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P


def default_env():
    """The scenario's JAX env (imported lazily: the trainers themselves are env-agnostic)."""
    import jaxmerge

    return jaxmerge.IntentMerge()


def as_key(key: jax.Array) -> jax.Array:
    """Typed PRNG keys pass through; legacy uint32 (2,) keys are wrapped."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return key
    return jax.random.wrap_key_data(key)


def constrain_env(mesh, tree):
    """Shard env-indexed leaves over the mesh's "env" axis (no-op without a mesh)."""
    if mesh is None or mesh.shape.get("env", 1) == 1:
        return tree
    sharding = NamedSharding(mesh, P("env"))
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, sharding), tree)


def stack_trees(trees):
    """Stack pytrees with equal structure along a new leading axis."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


class TrainerBase:
    """A learner's functions for one config and env (all pure; jit/vmap them as you like).

    Args:
        config: the learner's config (its `hidden_sizes`, `layer_norm`, `num_iterations`).
        env: a gymnax-style env (default `jaxmerge.IntentMerge()`).
        env_params: the env's params used when none are passed (default `env.default_params`).
        mesh: a ("run", "env") `jax.sharding.Mesh` to shard over, or None (`train.sharding`);
            with a mesh the env-indexed arrays are constrained to the "env" axis in the loop.

    A subclass sets `Hyper` (its traced hyperparameters' class, with `Hyper.of(config)`) and
    `metric_names`, and defines `init` and `step`.
    """

    Hyper: type
    metric_names: tuple[str, ...]

    def __init__(self, config, env=None, env_params=None, mesh=None):
        from train.networks import make_q_network

        self.config = config
        self.env = default_env() if env is None else env
        self.env_params = self.env.default_params if env_params is None else env_params
        self.mesh = mesh
        self.network = make_q_network(self.env.num_actions, config.hidden_sizes,
                                      config.layer_norm)
        self.hyper = self.Hyper.of(config)

    @property
    def input_dim(self) -> int:
        """Features of the Q-network's input (the env's `obs_dim`; a learner that builds its
        inputs from the observations says its own)."""
        return self.env.obs_dim

    def apply(self, params, obs: jax.Array) -> jax.Array:
        """Q-values (..., num_actions) of obs (..., obs_dim)."""
        return self.network.apply(params, obs)

    def run(self, state, t0: jax.Array, length: int, env_params=None, hyper=None):
        """Iterations t0 .. t0 + length - 1 in one `lax.scan`.

        Returns:
            (state, metrics) with metrics {name: (length,)} per iteration (`metric_names`).
        """
        ts = jnp.asarray(t0, jnp.int32) + jnp.arange(length, dtype=jnp.int32)
        return jax.lax.scan(lambda s, t: self.step(s, t, env_params, hyper), state, ts)

    def train(self, key: jax.Array, env_params=None):
        """The whole run from one key: `init` then all `config.num_iterations` iterations.

        Returns:
            (final state, metrics {name: (num_iterations,)}).
        """
        state = self.init(key, env_params)
        return self.run(state, 0, self.config.num_iterations, env_params)

    def batched(self) -> BatchedTrainer:
        """Jitted, vmapped (over runs) `init` and `run`, sharded over `self.mesh` if set."""
        return BatchedTrainer(self)


class BatchedTrainer:
    """`init(keys (R,), env_params (R, ...))` and `run(state, t0, length, env_params)`, both
    jitted and vmapped over R runs; with a mesh, run-indexed arrays are sharded over "run"."""

    def __init__(self, trainer):
        self.trainer = trainer
        mesh = trainer.mesh
        spmd = "run" if mesh is not None else None
        self._init = jax.jit(jax.vmap(trainer.init, in_axes=(0, 0), spmd_axis_name=spmd))
        self._run = jax.jit(
            jax.vmap(trainer.run, in_axes=(0, None, None, 0, None), spmd_axis_name=spmd),
            static_argnums=(2,), donate_argnums=(0,))

    def _put(self, tree):
        mesh = self.trainer.mesh
        if mesh is None:
            return tree
        return jax.device_put(tree, NamedSharding(mesh, P("run")))

    def init(self, keys: jax.Array, env_params):
        return self._init(self._put(keys), self._put(env_params))

    def run(self, state, t0: int, length: int, env_params, hyper=None):
        hyper = self.trainer.hyper if hyper is None else hyper
        return self._run(state, jnp.int32(t0), length, self._put(env_params), hyper)

    def compile_run(self, state, length: int, env_params) -> CompiledChunk:
        """The chunk compiled ahead of time (timed apart from training)."""
        compiled = self._run.lower(state, jnp.int32(0), length, self._put(env_params),
                                   self.trainer.hyper).compile()
        return CompiledChunk(compiled, self._put)


class CompiledChunk:
    """A compiled chunk of iterations: `chunk(state, t0, env_params, hyper) -> (state,
    metrics)`; `peak_bytes` is XLA's estimate of its peak memory (arguments, outputs and
    temporaries; None where the backend does not say)."""

    def __init__(self, compiled, put: Callable):
        self._compiled, self._put = compiled, put
        stats = compiled.memory_analysis()
        self.peak_bytes = getattr(stats, "peak_memory_in_bytes", None) if stats else None

    def __call__(self, state, t0: int, env_params, hyper):
        return self._compiled(state, jnp.int32(t0), self._put(env_params), hyper)
