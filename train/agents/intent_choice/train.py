"""The joint loop: the senders' bandit and the receivers' PQN learning at the same time, the
whole run one `lax.scan`, vmapped over runs (seeds x omegas x sharing x modes). The receivers'
learner is PQN on the paper's scenario (one receiver) and the multi-agent PQN
(`train.agents.mapqn`) on a layout, as the config's receiver says.

One iteration t:

1. the env params get the sender's current bandit and its epsilon at t
   (`bandit.epsilon`); every env that starts an episode in this iteration's rollout picks
   its case with them (`IntentChoice.reset`);
2. one iteration of the receivers' learner on that env (`step_with_rollout` of PQN's or the
   multi-agent PQN's `Trainer`: rollout, Q(lambda) targets, replay, updates), unchanged;
3. the episodes that finished in the rollout (their context, case, the sender's and the
   receiver's returns) update the bandit (`bandit.update`), in runs whose mode is `LEARN`
   (the baselines' bandits stay untrained: their choice does not read it).

A run's mode, omega and fixed case are its env params (`IntentChoiceParams`), so the
baselines (the paper's random intent; one fixed case) are the same program as the learning
runs. The sender's objective, own return + omega x receiver's return, is formed inside the
bandit's values (`bandit.values`); the bandit fits the two returns.

Keys: the receiver's are PQN's (the run's key split into its streams); the sender draws its
choices from each env's reset key (`IntentChoice.reset`), so the whole run is a function of
the run's key: same seed, same result.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import LAYOUTS
from train import agents
from train.agents.intent_choice import bandit
from train.agents.intent_choice.config import IntentChoiceConfig
from train.agents.intent_choice.env import EPISODE_INFO, LEARN, ChoiceParams, IntentChoice
from train.agents.mapqn.config import MAPQNConfig
from train.agents.pqn import train as pqn_train
from train.batched import TrainerBase

SENDER_METRIC_NAMES = ("sender_return_sum", "sender_crashes", "sender_epsilon", "case_counts")
# The paper's (a PQN receiver); a multi-agent receiver's run has its learner's names first.
METRIC_NAMES = pqn_train.METRIC_NAMES + SENDER_METRIC_NAMES


@flax.struct.dataclass
class JointState:
    """Attributes:
        receiver: PQN's state (its envs are `IntentChoice`'s).
        sender: the bandit's state.
    """

    receiver: pqn_train.PQNState
    sender: bandit.BanditState

    @property
    def result_params(self):
        """The run's policies: {"receiver": Q-network params, "sender": BanditParams}."""
        return {"receiver": self.receiver.result_params, "sender": self.sender.params}


@flax.struct.dataclass
class Hyper:
    """The traced numbers: the receiver's (PQN's `Hyper`) and the sender's."""

    receiver: pqn_train.Hyper
    sender: bandit.BanditHyper

    @classmethod
    def of(cls, config: IntentChoiceConfig) -> Hyper:
        return cls(receiver=pqn_train.Hyper.of(config.receiver), sender=bandit.BanditHyper(
            epsilon_initial=jnp.float32(config.sender_epsilon_initial),
            epsilon_final=jnp.float32(config.sender_epsilon_final),
            exploration_fraction=jnp.float32(config.sender_exploration_fraction),
            ridge=jnp.float32(config.ridge), forgetting=jnp.float32(config.forgetting),
            num_iterations=jnp.int32(config.num_iterations)))


class Trainer(TrainerBase):
    """The joint learner (`train.batched.TrainerBase`: `run`, `train`, `batched` from it).

    Args:
        config: the receivers' config (PQN's, or the multi-agent PQN's with its layout) and
            the bandit's numbers.
        env: an `IntentChoice` (default: over `jaxmerge.IntentMerge()` for a PQN receiver,
            over the layout's `MultiAgentMerge` for a multi-agent one).
        env_params: default run params (`IntentChoice.default_params`: the paper's setting).
        mesh: a ("run", "env") mesh or None.
    """

    Hyper = Hyper
    metric_names = METRIC_NAMES
    # Per-episode means for `train.experiment`'s progress lines and metrics.csv.
    episode_metrics = {"mean_sender_return": "sender_return_sum",
                       "sender_crash_rate": "sender_crashes"}

    def __init__(self, config: IntentChoiceConfig, env: IntentChoice | None = None,
                 env_params: ChoiceParams | None = None, mesh=None):
        multi_agent = isinstance(config.receiver, MAPQNConfig)
        if env is None:
            env = IntentChoice(MultiAgentMerge(LAYOUTS[config.receiver.layout]) if multi_agent
                               else None)
        if env.multi_agent != multi_agent or (
                multi_agent and env.layout.name != config.receiver.layout):
            raise ValueError(f"the receivers' config ({config.receiver.algorithm}"
                             + (f", layout {config.receiver.layout}" if multi_agent else "")
                             + f") does not fit the env (layout {env.layout.name})")
        super().__init__(config, env, env_params, mesh)
        self.receiver = agents.make_trainer(config.receiver, self.env, self.env_params, mesh)
        if multi_agent:  # PQN's rollout keeps every "episode_..." entry; the multi-agent one's:
            self.receiver.rollout_info = EPISODE_INFO
        self.metric_names = self.receiver.metric_names + SENDER_METRIC_NAMES

    @property
    def input_dim(self) -> int:
        """The receivers' network input (the checkpoint's `obs_dim`)."""
        return self.receiver.input_dim

    def apply(self, params, obs: jax.Array) -> jax.Array:
        """The receiver's Q-values (..., num_actions) of obs (..., obs_dim); `params` is a
        run's `result_params` or its receiver's part."""
        return self.receiver.apply(params.get("receiver", params), obs)

    def _env_params(self, run_params: ChoiceParams, sender: bandit.BanditState, t,
                    hyper: Hyper) -> ChoiceParams:
        return run_params.replace(sender=sender.params,
                                  epsilon=bandit.epsilon(jnp.asarray(t), hyper.sender))

    def init(self, key: jax.Array, env_params: ChoiceParams | None = None) -> JointState:
        """A fresh run: an untrained bandit, the receiver's PQN init; the first episodes'
        cases are chosen at epsilon(0) (uniform at the default 1)."""
        run_params = self.env_params if env_params is None else env_params
        sender = bandit.init(self.env.num_arms, self.env.context_dim)
        receiver = self.receiver.init(key, self._env_params(run_params, sender, 0, self.hyper))
        return JointState(receiver=receiver, sender=sender)

    def step(self, state: JointState, t: jax.Array, env_params: ChoiceParams | None = None,
             hyper: Hyper | None = None):
        """One iteration t (module docstring). Returns (state, metrics of it): PQN's, and the
        finished episodes' senders' returns (each episode's mean over the senders) and
        episodes with a sender crash (sums), the senders' epsilon, and `case_counts` (A,),
        the finished episodes per case."""
        run_params = self.env_params if env_params is None else env_params
        h = self.hyper if hyper is None else hyper
        params = self._env_params(run_params, state.sender, t, h)
        receiver, metrics, rollout = self.receiver.step_with_rollout(state.receiver, t, params,
                                                                     h.receiver)
        done = rollout["done"].reshape(-1).astype(jnp.float32)
        case = rollout["episode_case"].reshape(-1).astype(jnp.int32)
        # Per finished episode (zero elsewhere): the senders' and the receivers' returns, each
        # the mean over them (PQN's rollout has the one receiver's; the multi-agent PQN's its K
        # receivers' returns while active, and the M senders' returns).
        receivers = (rollout["return"].mean(-1) if self.env.multi_agent
                     else rollout["episode_return"])
        senders = rollout["episode_sender_return"]
        senders = senders.mean(-1) if self.env.multi_agent else senders
        returns = jnp.stack([senders.reshape(-1), receivers.reshape(-1)], axis=-1)
        context = rollout["episode_context"].reshape(-1, self.env.context_dim)
        learn = (run_params.mode == LEARN).astype(jnp.float32)
        sender = bandit.update(state.sender, context, case, returns, done * learn, h.sender)
        metrics = dict(metrics,
                       sender_return_sum=jnp.sum(senders),
                       sender_crashes=jnp.sum(rollout["episode_sender_crashed"]),
                       sender_epsilon=params.epsilon,
                       case_counts=jnp.sum(jax.nn.one_hot(case, self.env.num_arms)
                                           * done[:, None], axis=0))
        return JointState(receiver=receiver, sender=sender), metrics


def make_train(config: IntentChoiceConfig, env: IntentChoice | None = None,
               env_params: ChoiceParams | None = None):
    """`train(key, env_params=None) -> (state, metrics)`, pure (vmap it over runs)."""
    return Trainer(config, env, env_params).train


__all__ = ["Hyper", "JointState", "METRIC_NAMES", "Trainer", "make_train"]

