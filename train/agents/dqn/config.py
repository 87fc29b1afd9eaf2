"""The DQN's configuration: one typed, frozen, hashable dataclass, and its presets.

Every count is in Stable-Baselines3's units, so that the `paper` preset reads exactly as the
paper's `DQN(...)` call: `total_steps`, `buffer_size`, `learning_starts` and
`target_update_interval` count environment transitions (summed over the parallel envs, SB3's
`num_timesteps`), `train_freq` counts iterations (one iteration steps every env once, SB3's
"vectorised step"), `gradient_steps` counts updates per training call.

The derived properties (`num_iterations`, `buffer_rows`, ...) translate these to iterations of
the scanned loop with SB3's arithmetic (`OffPolicyAlgorithm.learn`, `DQN._on_step`,
`ReplayBuffer.__init__`); `train.agents.dqn.train` uses only those.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

from train.agents.config_base import (
    AT_LEAST_ONE,
    NON_NEGATIVE,
    POSITIVE,
    SHARE,
    UNIT,
    LearnerConfig,
)

PRESETS = ("paper", "fast")

# Fields added after the first config.json / checkpoint files were written, with the value that
# those runs had (they behaved as these defaults do).
ADDED_FIELDS = {"target_update_gradient_steps": 0, "tau": 1.0,
                "learning_rate_final": None}


@dataclasses.dataclass(frozen=True)
class DQNConfig(LearnerConfig):
    """Hyperparameters of one DQN run (SB3 `DQN` semantics, MLP policy).

    Attributes:
        hidden_sizes: widths of the MLP's hidden layers (ReLU), as SB3's `net_arch`.
        learning_rate: Adam's step size (at the start, and throughout unless
            `learning_rate_final` is set).
        learning_rate_final: None (SB3's default): a constant learning rate. A float: SB3's
            linear schedule (`get_linear_fn(learning_rate, learning_rate_final, 1.0)`), read at
            each training call with SB3's progress, num_timesteps / total_steps after that
            iteration's env step.
        buffer_size: replay capacity in transitions (SB3 keeps `buffer_size // n_envs` rows of
            `n_envs` transitions each).
        learning_starts: transitions collected with uniformly random actions before the first
            update; updates start once more than this many have been collected.
        batch_size: transitions per gradient step, drawn uniformly with replacement.
        gamma: discount factor.
        train_freq: iterations between training calls.
        gradient_steps: gradient steps per training call, each on a fresh batch.
        target_update_interval: transitions between hard copies of the online parameters to the
            target network (SB3: every `max(target_update_interval // n_envs, 1)` iterations).
        target_update_gradient_steps: if > 0, copy the target every this many gradient steps
            instead, inside the training call (not SB3, whose copy is in `_on_step`, at most once
            per iteration: with many envs an iteration holds many updates); 0: SB3's rule.
        tau: SB3's soft update coefficient: at each target update the target becomes
            (1 - tau) target + tau online (`polyak_update`); 1 (SB3's DQN default): a copy.
        total_steps: transitions collected in the whole run (SB3's `total_timesteps`).
        n_envs: environments stepped in parallel (one iteration collects `n_envs` transitions).
        exploration_fraction: share of `total_steps` over which epsilon decays linearly.
        exploration_initial_eps: epsilon at the start.
        exploration_final_eps: epsilon after the decay.
        max_grad_norm: global gradient-norm clip (SB3 `clip_grad_norm_`).
        huber_delta: the Huber loss's threshold (SB3 `F.smooth_l1_loss`, beta = 1).
        adam_eps: Adam's epsilon (torch's default; SB3's DQN policy keeps it).
        preset: the preset this config was made from (informative; "custom" otherwise).
    """

    hidden_sizes: tuple[int, ...] = (512, 512)
    learning_rate: float = 5e-4
    learning_rate_final: float | None = None
    buffer_size: int = 15_000
    learning_starts: int = 1_000
    batch_size: int = 32
    gamma: float = 0.95
    train_freq: int = 1
    gradient_steps: int = 1
    target_update_interval: int = 50
    target_update_gradient_steps: int = 0
    tau: float = 1.0
    total_steps: int = 40_000
    n_envs: int = 1
    exploration_fraction: float = 0.1
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.05
    max_grad_norm: float = 10.0
    huber_delta: float = 1.0
    adam_eps: float = 1e-8
    preset: str = "custom"

    algorithm: ClassVar[str] = "dqn"
    ADDED_FIELDS: ClassVar[dict[str, Any]] = ADDED_FIELDS

    # Each field's range (`LearnerConfig` checks them, and every field's type).
    RULES: ClassVar[dict] = {
        "hidden_sizes": AT_LEAST_ONE, "learning_rate": POSITIVE,
        "learning_rate_final": NON_NEGATIVE, "buffer_size": AT_LEAST_ONE,
        "learning_starts": NON_NEGATIVE, "batch_size": AT_LEAST_ONE, "gamma": UNIT,
        "train_freq": AT_LEAST_ONE, "gradient_steps": AT_LEAST_ONE,
        "target_update_interval": AT_LEAST_ONE, "target_update_gradient_steps": NON_NEGATIVE,
        "tau": SHARE, "total_steps": AT_LEAST_ONE, "n_envs": AT_LEAST_ONE,
        "exploration_fraction": SHARE, "exploration_initial_eps": UNIT,
        "exploration_final_eps": UNIT, "max_grad_norm": POSITIVE, "huber_delta": POSITIVE,
        "adam_eps": POSITIVE}

    def __post_init__(self):
        super().__post_init__()  # every field's type and rule
        if self.learning_starts >= self.total_steps:
            raise ValueError(f"learning_starts ({self.learning_starts}) must be below "
                             f"total_steps ({self.total_steps}): no update would ever run")

    # ---------------------------------------------------------------- derived, in iterations
    @property
    def layer_norm(self) -> bool:
        """SB3's Q-network has no LayerNorm (`train.networks.QNetwork`)."""
        return False

    @property
    def env_steps_per_iteration(self) -> int:
        """Transitions per env per iteration (SB3's vectorised step: one)."""
        return 1

    @property
    def num_iterations(self) -> int:
        """Iterations of the loop: SB3 steps until `num_timesteps >= total_timesteps`."""
        return math.ceil(self.total_steps / self.n_envs)

    @property
    def buffer_rows(self) -> int:
        """Rows of `n_envs` transitions in the replay buffer (SB3 `ReplayBuffer.__init__`)."""
        return max(self.buffer_size // self.n_envs, 1)

    @property
    def target_every(self) -> int:
        """Iterations between target copies (SB3 `DQN._on_step`)."""
        return max(self.target_update_interval // self.n_envs, 1)

    @property
    def num_updates(self) -> int:
        """Gradient steps in the whole run (see `train.agents.dqn.train` for when they happen)."""
        first = self.learning_starts // self.n_envs  # first iteration t with (t+1)*n_envs > ls
        return sum(self.gradient_steps for t in range(first, self.num_iterations)
                   if (t + 1) % self.train_freq == 0)

    def derived(self) -> dict[str, int]:
        """The loop's counts, for config.json."""
        return {"num_iterations": self.num_iterations, "num_updates_per_run": self.num_updates,
                "buffer_rows": self.buffer_rows, "target_every_iterations": self.target_every}

    def static_key(self) -> tuple:
        """The fields the compiled program is built from (its shapes, and `tau`, which
        `Trainer._target_update` reads at trace time); configs equal here share one program
        (the others are traced inputs, `train.agents.dqn.train.Hyper`)."""
        return (self.hidden_sizes, self.n_envs, self.batch_size, self.buffer_rows,
                self.gradient_steps, self.target_update_gradient_steps, self.tau)


# ------------------------------------------------------------------------------ presets
def paper() -> DQNConfig:
    """The paper's hyperparameters ("RL Algorithm Details"), SB3 defaults elsewhere."""
    return DQNConfig(preset="paper")


# The fast preset, at its reference scale of FAST_N_ENVS envs per run, in iterations (one
# iteration steps every env once). How these numbers were chosen: docs/presets.md, "Tuning the
# fast preset" (`python -m train.agents.dqn.tune_fast`).
FAST_N_ENVS = 16  # envs per run
FAST_ITERATIONS = 3000  # iterations of the loop
FAST_WARMUP_ITERATIONS = 60  # iterations of random actions before the first update
FAST_BUFFER_ROWS = 1000  # iterations of data in the replay buffer (16,000 transitions)
FAST_TARGET_EVERY = 12  # iterations between target copies (48 updates)
FAST_BATCH_SIZE = 32
FAST_GRADIENT_STEPS = 4  # updates per iteration
FAST_LEARNING_RATE = 1e-3
FAST_EXPLORATION_FRACTION = 0.1
# With more envs per run, iterations are fewer (the env steps stay FAST_ITERATIONS *
# FAST_N_ENVS) but never below FAST_MIN_ITERATIONS, and the updates per iteration grow so that
# the number of updates stays; the target is copied after the same number of updates
# (FAST_TARGET_EVERY * FAST_GRADIENT_STEPS), inside the training call when an iteration holds
# more updates than that (SB3 copies in `_on_step`, once per iteration at most; copying once per
# iteration of 119 updates trained weak policies at 4096 envs, docs/presets.md, "Many envs").
# The buffer keeps at least FAST_MIN_BUFFER_ROWS iterations of data, so that it mixes several
# past policies.
FAST_MIN_ITERATIONS = 100
FAST_MIN_BUFFER_ROWS = 25


def fast(n_envs: int = FAST_N_ENVS) -> DQNConfig:
    """Parallel envs, 4 updates per iteration, 3.4x fewer updates than the paper: the default
    when n_envs > 1.

    At `n_envs` <= FAST_N_ENVS: FAST_ITERATIONS iterations of the constants above. Above it,
    the same env steps and updates over fewer iterations (at least FAST_MIN_ITERATIONS); e.g.
    4096 envs run 100 iterations of 119 updates each, the target copied every 48 updates.

    Args:
        n_envs: parallel envs per run.
    """
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    scale = max(1.0, n_envs / FAST_N_ENVS)  # env steps per iteration, relative
    iterations = max(FAST_MIN_ITERATIONS, round(FAST_ITERATIONS / scale))
    warmup = max(1, round(FAST_WARMUP_ITERATIONS / scale))
    updates = (FAST_ITERATIONS - FAST_WARMUP_ITERATIONS) * FAST_GRADIENT_STEPS
    gradient_steps = max(1, math.ceil(updates / (iterations - warmup)))
    target_updates = FAST_TARGET_EVERY * FAST_GRADIENT_STEPS
    target_every = max(1, round(target_updates / gradient_steps))
    rows = max(FAST_MIN_BUFFER_ROWS if scale > 1 else 1, round(FAST_BUFFER_ROWS / scale))
    return DQNConfig(
        learning_rate=FAST_LEARNING_RATE,
        buffer_size=rows * n_envs,
        learning_starts=warmup * n_envs,
        batch_size=FAST_BATCH_SIZE,
        train_freq=1,
        gradient_steps=gradient_steps,
        target_update_interval=target_every * n_envs,
        target_update_gradient_steps=target_updates if gradient_steps > target_updates else 0,
        total_steps=iterations * n_envs,
        n_envs=n_envs,
        exploration_fraction=FAST_EXPLORATION_FRACTION,
        preset="fast",
    )


def preset(name: str, n_envs: int | None = None) -> DQNConfig:
    """A preset by name. `paper` with `n_envs` > 1 keeps the paper's numbers in SB3's units."""
    if name == "paper":
        config = paper()
        return config if n_envs is None else dataclasses.replace(config, n_envs=n_envs)
    if name == "fast":
        return fast(FAST_N_ENVS if n_envs is None else n_envs)
    raise ValueError(f"unknown preset {name!r}; choose one of {PRESETS}")
