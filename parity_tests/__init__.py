"""Parity tests: the JAX simulator (`jaxmerge.IntentMerge`) held to highway-env rollouts.

- `translate`: a reference (`IntentMergeEnv`) state as the JAX `EnvState`, and the field-by-field
  comparison of the two simulators' states.
- `harness`: action plans, reference episodes, batched JAX rollouts, the parity check of a set
  of episodes, and the sub-step locator that names where a diverging policy step diverges.
- `report`: the full set, written to `benchmarks/parity.json` and `docs/parity.md`
  (``python -m parity_tests.report``).
"""
