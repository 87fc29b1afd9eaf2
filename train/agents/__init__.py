"""The learners, one folder each (`dqn/`: the SB3-shaped DQN; `pqn/`: PQN), and the few
functions that pick one by its config, so that what both use (`train.experiment`,
`train.evaluation`, `train.checkpoint`, the CLIs) is written once.

A config (`DQNConfig`, `PQNConfig`) names its learner (`config.algorithm`); the presets:

- `pqn`: PQN, Q(lambda) over short rollouts of many envs, no target network; here with a
  replay of the last few rollouts;
- `pqn-planner`: the `pqn` preset learning also from the planner's demonstrations
  (`jaxmerge.planning`'s best policies with the run's information; DQfD's losses; the
  default of `python -m train.dqn` and `python -m train.reproduce`);
- `fast`: the SB3-shaped DQN with parallel envs and 3.3x fewer updates than the paper;
- `paper`: the paper's SB3 DQN, exactly (one env, 40,000 steps).

Beside them, `intent_choice/`: the sender (AV 2) choosing its intent, a contextual bandit
learned jointly with a PQN receiver (`IntentChoiceConfig`, algorithm "intent_choice"; not a
receiver preset: its env is `train.agents.intent_choice.env.IntentChoice`, its CLI
`python -m train.intent_choice`).

And `mapqn/`: the multi-agent PQN for the layouts' K receivers (`MAPQNConfig`, algorithm
"mapqn", a `PQNConfig` with the layout, the mixer and the agent id; its env is
`jaxmerge.env.MultiAgentMerge`); its preset `mapqn` is in `MULTI_AGENT_PRESETS`, not
in `PRESETS` (the single-agent scenario's receivers); docs/multi_agent_learning.md.
"""

from __future__ import annotations

from typing import Any

from train.agents.dqn import config as dqn_config
from train.agents.dqn.config import DQNConfig
from train.agents.intent_choice.config import IntentChoiceConfig
from train.agents.mapqn import config as mapqn_config
from train.agents.mapqn.config import MAPQNConfig
from train.agents.pqn import config as pqn_config
from train.agents.pqn.config import PQNConfig

PRESETS = ("pqn", "pqn-planner", "fast", "paper")
MULTI_AGENT_PRESETS = ("mapqn",)
DEFAULT_PRESET = "pqn-planner"  # of `python -m train.dqn` and `python -m train.reproduce`
ALGORITHMS = {"pqn": PQNConfig, "dqn": DQNConfig, "intent_choice": IntentChoiceConfig,
              "mapqn": MAPQNConfig}
AgentConfig = DQNConfig | PQNConfig | IntentChoiceConfig | MAPQNConfig


def preset(name: str, n_envs: int | None = None) -> AgentConfig:
    """A preset by name (`PRESETS`, `MULTI_AGENT_PRESETS`) at `n_envs` envs per run (default:
    the preset's)."""
    if name == "pqn":
        return pqn_config.pqn() if n_envs is None else pqn_config.pqn(n_envs)
    if name == "pqn-planner":
        return pqn_config.pqn_planner() if n_envs is None else pqn_config.pqn_planner(n_envs)
    if name in dqn_config.PRESETS:
        return dqn_config.preset(name, n_envs)
    if name == "mapqn":
        return mapqn_config.mapqn() if n_envs is None else mapqn_config.mapqn(n_envs)
    raise ValueError(f"unknown preset {name!r}; choose one of "
                     f"{PRESETS + MULTI_AGENT_PRESETS}")


def with_total_steps(config: AgentConfig, total_steps: int) -> AgentConfig:
    """The config with about `total_steps` env steps per run (PQN: whole iterations, rounded
    up), keeping its preset's name."""
    if isinstance(config, PQNConfig):
        per_iteration = config.rollout_steps * config.n_envs
        return config.replace(num_iterations=max(1, -(-total_steps // per_iteration)),
                              preset=config.preset)
    return config.replace(total_steps=total_steps, preset=config.preset)


def config_from_dict(data: dict[str, Any]) -> AgentConfig:
    """The config a `to_dict()` wrote (files without "algorithm" are the DQN's)."""
    algorithm = data.get("algorithm", "dqn")
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; known: {sorted(ALGORITHMS)}")
    return ALGORITHMS[algorithm].from_dict(data)


def make_trainer(config: AgentConfig, env=None, env_params=None, mesh=None):
    """The learner's `Trainer` for this config."""
    if isinstance(config, MAPQNConfig):  # before PQNConfig: it is one
        from train.agents.mapqn.train import Trainer
    elif isinstance(config, PQNConfig):
        from train.agents.pqn.train import Trainer
    elif isinstance(config, IntentChoiceConfig):
        from train.agents.intent_choice.train import Trainer
    elif isinstance(config, DQNConfig):
        from train.agents.dqn.train import Trainer
    else:
        raise TypeError(f"not a learner's config: {type(config).__name__}")
    return Trainer(config, env, env_params, mesh)


def hyper_of(config: AgentConfig):
    """The config's traced hyperparameters (the compiled loop's `hyper` argument)."""
    if isinstance(config, PQNConfig):  # a MAPQNConfig too: the multi-agent PQN uses PQN's
        from train.agents.pqn.train import Hyper
    elif isinstance(config, IntentChoiceConfig):
        from train.agents.intent_choice.train import Hyper
    else:
        from train.agents.dqn.train import Hyper
    return Hyper.of(config)
