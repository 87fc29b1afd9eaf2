"""jaxmerge: intent-aware highway merging, on highway-env and as pure JAX functions.

- `jaxmerge.scenario`: the scenario's constants and the `Scenario` value.
- `jaxmerge.reference`: `IntentMergeEnv`, the scenario on highway-env (the reference).
- `jaxmerge.IntentMerge`: the same scenario as jittable, vmappable JAX functions.

Importing the package registers the gymnasium id ``jaxmerge/IntentMerge-highway-v0``.
The JAX parts are imported lazily, so using only the reference does not import JAX.
"""

import gymnasium

from jaxmerge.scenario import CASES, INTENTS, TRIGGERS, Scenario

gymnasium.register(
    id="jaxmerge/IntentMerge-highway-v0",
    entry_point="jaxmerge.reference:IntentMergeEnv",
)

__all__ = ["CASES", "INTENTS", "TRIGGERS", "Scenario"]
