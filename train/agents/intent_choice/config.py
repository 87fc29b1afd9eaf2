"""The joint learner's configuration: the receiver's PQN config and the sender's bandit.

`IntentChoiceConfig` is what `train.experiment`, `train.checkpoint` and the agent registry
(`train.agents`) see as a learner's config: the loop's counts are the receiver's (one
iteration = one PQN iteration, then one bandit update), the compiled program is fixed by the
receiver's static fields, and every bandit number is traced (`train.agents.intent_choice.
train.Hyper`).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from train.agents.config_base import POSITIVE, SHARE, UNIT, LearnerConfig
from train.agents.mapqn.config import MAPQNConfig  # noqa: F401 (a receiver `from_dict` may name)
from train.agents.pqn.config import PQNConfig, pqn


@dataclasses.dataclass(frozen=True)
class IntentChoiceConfig(LearnerConfig):
    """Attributes:
        receiver: the receivers' learner: PQN (`train.agents.pqn`) for the paper's AV 1,
            default the `pqn(64)` preset (64 envs, 160 iterations of 4-step rollouts: 40,960
            env steps per run); or the multi-agent PQN (`MAPQNConfig`, `train.agents.mapqn`)
            for a layout's receivers, whose `layout` is then the scenario's.
        sender_epsilon_initial, sender_epsilon_final: the sender's exploration rate at the
            start and after its decay (linear over the first `sender_exploration_fraction` of
            the iterations); an explored case is uniform over the 10.
        sender_exploration_fraction: share of the iterations over which it decays.
        ridge: the ridge penalty of the context weights (`bandit.solve`).
        forgetting: per-iteration weight of the bandit's older episodes (1: no forgetting;
            0.98 keeps ~50 iterations' worth).
        preset: a label ("intent_choice" by default; "custom" after `replace`).
    """

    receiver: PQNConfig = dataclasses.field(default_factory=pqn)
    sender_epsilon_initial: float = 1.0
    sender_epsilon_final: float = 0.1
    sender_exploration_fraction: float = 0.5
    ridge: float = 1.0
    forgetting: float = 0.98
    preset: str = "intent_choice"

    algorithm: ClassVar[str] = "intent_choice"
    NESTED: ClassVar[dict[str, type]] = {"receiver": PQNConfig}
    # Each field's range (`LearnerConfig` checks them, and every field's type).
    RULES: ClassVar[dict] = {"sender_epsilon_initial": UNIT, "sender_epsilon_final": UNIT,
                             "sender_exploration_fraction": SHARE, "ridge": POSITIVE,
                             "forgetting": UNIT}

    def __post_init__(self):
        super().__post_init__()  # every field's type (the receiver a PQNConfig) and rule
        if self.receiver.select_every:
            # PQN's selection scores the greedy receiver on uniform cases, not on the cases the
            # sender chooses, so it would select for another problem.
            raise ValueError("the receiver's best-policy selection (select_every) is not "
                             "supported with a choosing sender; set it to 0")

    # ---------------------------------------------------------------- the loop's counts
    @property
    def n_envs(self) -> int:
        return self.receiver.n_envs

    @property
    def env_steps_per_iteration(self) -> int:
        return self.receiver.env_steps_per_iteration

    @property
    def num_iterations(self) -> int:
        return self.receiver.num_iterations

    @property
    def total_steps(self) -> int:
        return self.receiver.total_steps

    @property
    def num_updates(self) -> int:
        return self.receiver.num_updates

    @property
    def batch_size(self) -> int:
        return self.receiver.batch_size

    @property
    def hidden_sizes(self) -> tuple[int, ...]:
        return self.receiver.hidden_sizes

    @property
    def layer_norm(self) -> bool:
        return self.receiver.layer_norm

    def derived(self) -> dict[str, int]:
        return self.receiver.derived()

    def static_key(self) -> tuple:
        """The receivers' static fields (the bandit's shapes follow their layout)."""
        return ("intent_choice", self.receiver.static_key())

    def with_iterations(self, num_iterations: int) -> IntentChoiceConfig:
        """The same config with the receiver trained for `num_iterations` (a traced count:
        the same compiled program)."""
        return self.replace(receiver=self.receiver.replace(num_iterations=num_iterations,
                                                           preset=self.receiver.preset),
                            preset=self.preset)

    def params_template(self, obs_dim: int, num_actions: int):
        """The shapes of one run's policy, `Trainer`'s `result_params` (`train.checkpoint`;
        `obs_dim` is the receivers' network input). The bandit's: the paper's 10 cases and 8
        context values, or those of the receivers' layout."""
        import jax

        from jaxmerge.layout import LAYOUTS
        from train.agents.intent_choice import bandit
        from train.networks import init_params, make_q_network

        layout = getattr(self.receiver, "layout", None)  # a multi-agent receiver's
        sizes = (() if layout is None else
                 (len(LAYOUTS[layout].cases), 2 * LAYOUTS[layout].num_humans))
        network = make_q_network(num_actions, self.hidden_sizes, self.layer_norm)
        return jax.eval_shape(lambda: {
            "receiver": init_params(network, jax.random.key(0), obs_dim),
            "sender": bandit.init(*sizes).params})
