"""jaxmerge: intent-aware highway merging, on highway-env and as pure JAX functions.

- `jaxmerge.scenario`: the scenario's constants and the `Scenario` value.
- `jaxmerge.layout`: a scenario as data (`Layout`: receivers, senders, humans); the paper's
  and the shipped ones.
- `jaxmerge.reference`: a layout on highway-env (the reference); `IntentMergeEnv` the paper's.
- `jaxmerge.env`: the same as jittable, vmappable JAX functions (`MultiAgentMerge`);
  `jaxmerge.IntentMerge` its paper's single-receiver view.

Importing the package registers the gymnasium ids ``jaxmerge/IntentMerge-highway-v0`` (the
reference) and ``jaxmerge/IntentMerge-v0`` (the JAX simulator, `jaxmerge.gym_adapter`), and
``jaxmerge/MultiAgentMerge-highway-v0`` (a `jaxmerge.layout.Layout` on highway-env with its
multi-agent types, `jaxmerge.reference.MultiAgentMergeEnv`; docs/layouts.md).
The JAX parts are imported lazily, so using only the reference does not import JAX.
"""

import gymnasium

from jaxmerge.scenario import CASES, INTENTS, TRIGGERS, Scenario

gymnasium.register(
    id="jaxmerge/IntentMerge-highway-v0",
    entry_point="jaxmerge.reference:IntentMergeEnv",
)
gymnasium.register(
    id="jaxmerge/MultiAgentMerge-highway-v0",
    entry_point="jaxmerge.reference:MultiAgentMergeEnv",
)
gymnasium.register(id="jaxmerge/IntentMerge-v0",
                   entry_point="jaxmerge.gym_adapter:IntentMergeGymEnv",
                   vector_entry_point="jaxmerge.gym_adapter:IntentMergeVectorEnv")

__all__ = ["CASES", "INTENTS", "TRIGGERS", "EnvParams", "EnvState", "IntentMerge", "Scenario"]


def __getattr__(name):
    # The JAX simulator is imported on first use, so the reference alone needs no JAX import.
    if name in ("IntentMerge", "EnvParams", "EnvState"):
        from jaxmerge import env, state

        return {"IntentMerge": env.IntentMerge, "EnvParams": state.EnvParams,
                "EnvState": state.EnvState}[name]
    raise AttributeError(f"module 'jaxmerge' has no attribute {name!r}")
