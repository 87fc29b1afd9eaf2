"""Each shipped layout is worth running: small versions of scripts/feasibility.py's JAX parts.

The full figures (100 jittered starts per case, 512 plans): results/layouts_feasibility.json.
Here one small layout, few starts and plans, so that the default run stays short."""

from __future__ import annotations

from jaxmerge.layout import LAYOUTS
from jaxmerge.planning.feasibility import receivers_can_merge, sender_crash_rates


def test_layout_cases_cover_every_combination():
    layout = LAYOUTS["two_by_two"]
    assert len(layout.cases) == 10 * 4  # the paper's ten x (IDLE + three FASTER)


def test_two_by_two_senders_never_crash_and_receivers_can_merge():
    layout = LAYOUTS["two_by_two"]
    rates = sender_crash_rates(layout, starts=4, seed=5)
    assert max(rates.values()) == 0.0
    merges = receivers_can_merge(layout, plans=32, seed=5)
    assert all(v["merging_crash_free"] > 0 for v in merges.values())
