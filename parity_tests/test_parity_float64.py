"""The JAX simulator in float64 against highway-env: the issue's parity claims.

(a) one step from each state of each reference episode, translated; (b) whole episodes open
loop, from `reset_to(scenario)` with the reference's actions; (c) at every policy step every
continuous field within 1e-6 (m, rad, m/s, s, reward) and every discrete field identical.

The default run (CI) checks the fast set (28 episodes); ``python -m pytest parity_tests -m
slow`` the full set (210 episodes, >= 200). JAX runs in a float64 child process
(`parity_tests.float64`); a failure names the episode, scenario, policy step, sub-step and field.

One kind of divergence is told apart rather than failed: when the located sub-step is one
where the reference's own decision is a tie (`harness.reference_ties`: a crashed vehicle
left exactly touching what it hit, SAT margin < 1e-9 m), rounding alone decides it in either
simulator. Such episodes must still match in every discrete field at every step; their count
is in benchmarks/RESULTS.md.
"""

from __future__ import annotations

import pytest

from jaxmerge import scenario as sc
from parity_tests import figures as fg
from parity_tests import harness as h
from parity_tests.conftest import FULL_EPISODES


def check_float64(result, episodes) -> list[h.Divergence]:
    """Assert the float64 claims on a `float64_parity` result; return the tie divergences."""
    run, divergences, _ = result
    assert [e.spec for e in run.episodes] == [e.spec for e in episodes]
    for episode, open_loop, one_step in zip(run.episodes, run.open_loop, run.one_step,
                                            strict=True):
        assert len(open_loop.steps) == len(one_step.steps) == episode.steps
    real = [d for d in divergences if not d.at_tie]
    assert not real, "\n".join(d.message() for d in real[:5])
    discrete = fg.mismatches(run, "open loop") + fg.mismatches(run, "one step")
    assert not discrete, "\n".join(m.describe() for m in discrete[:10])
    failing = {(mode, i) for mode, comparisons in (("one step", run.one_step),
                                                   ("open loop", run.open_loop))
               for i, c in enumerate(comparisons) if c.first_failure(h.FLOAT64_TOLERANCES)}
    assert len(failing) == len(divergences)  # every failing episode was located
    return divergences


def check_coverage(episodes, minimum: int) -> None:
    assert len(episodes) >= minimum
    missing = h.missing_coverage(episodes)
    assert not missing, f"no episode of the set has: {missing}"
    assert {(e.spec.scenario.intent, e.spec.scenario.trigger) for e in episodes} == set(sc.CASES)


def test_fast_set_covers_every_event_case_and_plan(fast_episodes):
    check_coverage(fast_episodes, 28)


def test_float64_parity_fast(fast64, fast_episodes):
    ties = check_float64(fast64, fast_episodes)
    assert len(ties) <= 2  # measured: none in the fast set, 1 episode of 210 in the full one


@pytest.mark.slow
def test_full_set_covers_every_event_case_and_plan(full_episodes):
    check_coverage(full_episodes, 200)
    assert len(full_episodes) == FULL_EPISODES


@pytest.mark.slow
def test_float64_parity_full(full64, full_episodes):
    ties = check_float64(full64, full_episodes)
    # Measured: 1 episode of 210 (seen in both modes) diverges at such a tie.
    assert len({d.spec.index for d in ties}) <= 3, "\n".join(d.message() for d in ties)
