"""The Q-network both learners use: an MLP in flax, with torch's default initialisation.

SB3's `MlpPolicy` for DQN is `create_mlp(obs_dim, num_actions, net_arch, nn.ReLU)`: Linear
layers with ReLU between them and none after the last. Its Linear layers keep torch's default
initialisation (DQN, unlike SB3's actor-critic policies, applies no orthogonal init): weight and
bias both uniform in +-1/sqrt(fan_in) (`nn.Linear.reset_parameters`). That is the network with
`layer_norm=False` (the SB3-shaped DQN's). With `layer_norm=True` each hidden layer is
Dense -> LayerNorm -> ReLU, PQN's network (Gallici et al. 2024; purejaxql's `QNetwork` with
`norm_type="layer_norm"`), which keeps Q-learning without a target network stable.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

# Kaiming-uniform with a = sqrt(5), torch's `nn.Linear` default: bound = 1 / sqrt(fan_in).
torch_kernel_init = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


def torch_bias_init(fan_in: int):
    """torch's `nn.Linear` bias init: uniform in +-1/sqrt(fan_in)."""
    bound = 1.0 / jnp.sqrt(float(fan_in))

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


LAYER_NORM_EPSILON = 1e-6  # flax's `nn.LayerNorm` default


class QNetwork(nn.Module):
    """obs (..., obs_dim) float32 -> Q-values (..., num_actions) float32.

    Parameters are named `Dense_0` .. `Dense_{L}` (and `LayerNorm_0` .. `LayerNorm_{L-1}` with
    `layer_norm`), as `numpy_q_values` reads them.
    """

    num_actions: int
    hidden_sizes: Sequence[int] = (512, 512)
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = obs
        for size in self.hidden_sizes:
            x = nn.Dense(size, kernel_init=torch_kernel_init,
                         bias_init=torch_bias_init(x.shape[-1]))(x)
            if self.layer_norm:
                x = nn.LayerNorm(epsilon=LAYER_NORM_EPSILON)(x)
            x = nn.relu(x)
        return nn.Dense(self.num_actions, kernel_init=torch_kernel_init,
                        bias_init=torch_bias_init(x.shape[-1]))(x)


def make_q_network(num_actions: int, hidden_sizes: Sequence[int],
                   layer_norm: bool = False) -> QNetwork:
    return QNetwork(num_actions=num_actions, hidden_sizes=tuple(hidden_sizes),
                    layer_norm=layer_norm)


def init_params(network: QNetwork, key: jax.Array, obs_dim: int):
    """Parameters of `network` for observations of `obs_dim` features."""
    return network.init(key, jnp.zeros((1, obs_dim), jnp.float32))


def num_params(params) -> int:
    return sum(int(x.size) for x in jax.tree.leaves(params))


def flops_per_update(obs_dim: int, num_actions: int, hidden_sizes: Sequence[int],
                     batch_size: int) -> float:
    """Matmul FLOPs of one DQN gradient step: online forward + target forward + backward.

    The backward pass costs two matmuls per layer (weights and inputs), except the input
    gradient of the first layer, which is not needed; one multiply-add is two FLOPs.
    """
    sizes = (obs_dim, *hidden_sizes, num_actions)
    macs = [a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    forward = 2 * batch_size * sum(macs)
    backward = 2 * batch_size * (2 * sum(macs) - macs[0])
    return float(2 * forward + backward)


def numpy_q_values(params, obs: np.ndarray) -> np.ndarray:
    """`QNetwork.apply` in numpy, for host-side simulators: obs (..., obs_dim) -> (..., A).

    Walks the Dense_0 .. Dense_{n-1} layers of `params` (one run's, no run axis), with the
    LayerNorm_i after each hidden Dense_i where the parameters have one (flax's `LayerNorm`:
    biased variance over the features, epsilon inside the square root).
    """
    layers = params["params"]
    num_dense = sum(name.startswith("Dense_") for name in layers)
    x = np.asarray(obs, np.float32)
    for i in range(num_dense):
        dense = layers[f"Dense_{i}"]
        x = x @ np.asarray(dense["kernel"], np.float32) + np.asarray(dense["bias"], np.float32)
        if i < num_dense - 1:
            norm = layers.get(f"LayerNorm_{i}")
            if norm is not None:
                mean = x.mean(axis=-1, keepdims=True)
                var = np.square(x - mean).mean(axis=-1, keepdims=True)
                x = (x - mean) / np.sqrt(var + np.float32(LAYER_NORM_EPSILON))
                x = x * np.asarray(norm["scale"], np.float32) + np.asarray(norm["bias"],
                                                                           np.float32)
            x = np.maximum(x, 0.0)
    return x
