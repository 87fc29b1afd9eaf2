"""The JAX simulator in float64 against highway-env: the parity claims.

(a) one step from each state of each reference episode, translated; (b) whole episodes open
loop, from `reset_to(scenario)` with the reference's actions; (c) at every policy step every
continuous field within 1e-6 (m, rad, m/s, s, reward) and every discrete field identical.

The default run (CI) checks the fast set (28 episodes); ``python -m pytest parity_tests -m
slow`` the full set (210 episodes, >= 200). JAX runs in a float64 child process
(`parity_tests.float64`); a failure names the episode, scenario, policy step, sub-step and field.

One kind of divergence is excused rather than failed (`harness.Divergence.excused`): in the
episode's last policy step, at a sub-step where the reference's own decision is a tie
(`harness.reference_ties`, margin < 1e-9 m). Every one seen is a crashed AV 1 left exactly
touching what it hit by highway-env's impact (SAT margin 0 to 1e-15 m), where the last bit
of a heading decides the next collision test. They are listed in docs/parity.md.
"""

from __future__ import annotations

import pytest

from jaxmerge import scenario as sc
from parity_tests import harness as h
from parity_tests.conftest import FULL_EPISODES


def check_float64(result, episodes) -> list[h.Divergence]:
    """Assert the float64 claims on a `float64_parity` result; return the divergences (all
    excused)."""
    run, divergences, _ = result
    assert [e.spec for e in run.episodes] == [e.spec for e in episodes]
    failures = h.parity_failures(run, divergences, h.FLOAT64_TOLERANCES)
    assert not failures, "\n".join(failures[:5])
    return divergences


def check_coverage(episodes, minimum: int) -> None:
    assert len(episodes) >= minimum
    missing = h.missing_coverage(episodes)
    assert not missing, f"no episode of the set has: {missing}"
    assert {(e.spec.scenario.intent, e.spec.scenario.trigger) for e in episodes} == set(sc.CASES)


def test_no_truncation_from_a_real_start():
    """Why the `truncation` plans start the step count late: with AV 1 at its lowest speed
    from its start, x = 370 m (termination) comes before the 20-step limit. If the scenario
    changes so that real episodes can be truncated, the offset is no longer needed."""
    av1_x = sc.LANES[sc.AV1_START[0]].x0 + sc.AV1_START[1]
    slowest = min(sc.AV1_TARGET_SPEEDS)  # m/s; AV 1 can never be slower
    assert (sc.TERMINAL_X - av1_x) / slowest < sc.MAX_EPISODE_STEPS / sc.POLICY_FREQUENCY


def test_fast_set_covers_every_event_case_and_plan(fast_episodes):
    check_coverage(fast_episodes, 28)


def test_float64_parity_fast(fast64, fast_episodes):
    excused = check_float64(fast64, fast_episodes)
    # Measured: none in the fast set. More than one would mean ties are no longer rare.
    assert len({d.spec.index for d in excused}) <= 1, "\n".join(d.message() for d in excused)


@pytest.mark.slow
def test_full_set_covers_every_event_case_and_plan(full_episodes):
    check_coverage(full_episodes, 200)
    assert len(full_episodes) == FULL_EPISODES


@pytest.mark.slow
def test_float64_parity_full(full64, full_episodes):
    excused = check_float64(full64, full_episodes)
    # Measured: 0 or 1 episode of 210 (docs/parity.md). More would mean ties are no
    # longer rare, and the excuse would need a second look.
    assert len({d.spec.index for d in excused}) <= 3, "\n".join(d.message() for d in excused)
