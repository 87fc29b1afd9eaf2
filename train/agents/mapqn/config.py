"""The multi-agent PQN's configuration: PQN's fields, the layout, the mixer, the agent id.

`MAPQNConfig` is a `PQNConfig` (the same loop counts, schedules, optimiser and Q(lambda)
numbers, read by the same code: `train.agents.pqn.train`) with three fields more: the
`jaxmerge.layout.LAYOUTS` name of the scenario, the `mixer` (how the receivers' values make
the regressed quantity) and `agent_id` (a one-hot receiver index appended to each
receiver's observation). PQN's best-policy selection, demonstrations and temporally-extended
exploration are single-agent features: they must stay off (0). docs/multi_agent_learning.md.

Counts are in env steps: an *iteration* is one rollout of `rollout_steps` steps of all
`n_envs` envs (each env step is one transition per receiver) followed by its updates; a
minibatch holds `batch_size` env steps, that is `batch_size * K` receiver rows.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from jaxmerge.layout import LAYOUTS
from train.agents.pqn.config import PQNConfig

MIXERS = ("independent", "vdn")
MAPQN_N_ENVS = 256
DEFAULT_LAYOUT = "two_by_two"


@dataclasses.dataclass(frozen=True)
class MAPQNConfig(PQNConfig):
    """Hyperparameters of one multi-agent PQN run (the PQN fields: `PQNConfig`).

    Attributes:
        layout: the scenario, a key of `jaxmerge.layout.LAYOUTS` (K receivers).
        mixer: "independent" (each receiver's own reward, termination and Q(lambda) target;
            the K receivers' rows pooled into PQN's batch) or "vdn" (value decomposition:
            the sum of the active receivers' chosen Q-values regressed on one team target
            from the sum of their rewards; Sunehag et al. 2018, purejaxql's PQN-VDN).
        agent_id: append a one-hot of the receiver's index (K features) to its observation.
    """

    layout: str = DEFAULT_LAYOUT
    mixer: str = "independent"
    agent_id: bool = True
    n_envs: int = MAPQN_N_ENVS
    exploration_duration_mu: float = 0.0
    preset: str = "custom"

    algorithm: ClassVar[str] = "mapqn"
    LEGACY_ALGORITHM: ClassVar[str] = "mapqn"
    ADDED_FIELDS: ClassVar[dict] = {}
    # PQN's ranges, and the choices of the layout (read when checked) and the mixer.
    RULES: ClassVar[dict] = {**PQNConfig.RULES, "layout": LAYOUTS, "mixer": MIXERS}

    def __post_init__(self):
        super().__post_init__()
        for name in ("select_every", "demo_starts", "exploration_duration_mu"):
            if getattr(self, name):
                raise ValueError(f"{name} is a single-agent PQN feature; the multi-agent "
                                 f"learner needs it 0, got {getattr(self, name)!r}")

    @property
    def num_receivers(self) -> int:
        return LAYOUTS[self.layout].num_receivers

    def derived(self) -> dict[str, int]:
        """The loop's counts, for config.json (receiver rows: env steps x K)."""
        return {**super().derived(),
                "receiver_rows_per_batch": self.batch_size * self.num_receivers}

    def static_key(self) -> tuple:
        """The fields the compiled program is built from (PQN's, the layout, mixer, id)."""
        return ("mapqn", self.layout, self.mixer, self.agent_id, *super().static_key()[1:])


def mapqn(n_envs: int = MAPQN_N_ENVS, layout: str = DEFAULT_LAYOUT,
          mixer: str = "independent") -> MAPQNConfig:
    """The `mapqn` preset: `n_envs` envs (default 256) of rollouts of 4 steps, 150
    iterations (153,600 env steps per run at 256 envs: at least 7,680 episodes of <= 20 steps),
    2 passes over the last 2 rollouts in minibatches of 256 env steps (2,400 updates at 256
    envs), epsilon 1 -> 0.05 over the first 50 % (purejaxql's PQN-VDN MPE runs: 0.1 over
    10 %), and the single-agent PQN's gamma 0.95 (the paper's) and lambda 0.65.
    The 50 % was chosen on two_by_two's tuning seeds 1000-1004 among 7 settings, the only one
    whose worst receiver crashed in under 1 % of jittered episodes in both scenarios (the
    first version had 30 %): docs/multi_agent_learning.md, "How the preset was chosen"."""
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    rollout_steps = 4
    transitions = rollout_steps * n_envs
    batch = min(256, transitions)
    while transitions % batch:  # minibatches must cut a rollout evenly
        batch -= 1
    return MAPQNConfig(layout=layout, mixer=mixer, n_envs=n_envs, rollout_steps=rollout_steps,
                       num_iterations=150, epochs=2, minibatches=transitions // batch,
                       replay_rollouts=2, learning_rate=1e-3, learning_rate_final=0.0,
                       exploration_fraction=0.5, preset="mapqn")
