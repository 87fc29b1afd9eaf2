"""The sub-step locator and the failure message: they must name where a divergence starts.

The locator re-runs one policy step sub-step by sub-step in both simulators. Its reference side
replicates `IntentMergeEnv.step` by hand, so the first test holds that replica to the real
`step`; the others inject a fault into the JAX side at a known sub-step and check that it is
found there, with its field and vehicle. JAX runs in float32 here (this process's mode); the
located float64 divergences of the parity tests use the same code in the float64 child.
"""

from __future__ import annotations

import numpy as np
import pytest

from jaxmerge import scenario as sc
from parity_tests import harness as h
from parity_tests import translate as tr


@pytest.fixture(scope="module")
def episode(fast_episodes) -> h.Episode:
    """A merging episode of the fast set with a human lane change (MOBIL) in it."""
    return next(e for e in fast_episodes
                if {"merge", "human_lane_change"} <= e.events and e.steps > 6)


def test_reference_substeps_reproduce_env_step(fast_episodes):
    """The hand-made sub-steps end exactly where `IntentMergeEnv.step` ends, at every policy
    step of a few episodes (crashes and the sender's action included)."""
    checked = 0
    for e in fast_episodes[:5]:
        env = h.new_reference_env(e.spec)
        for k, action in enumerate(e.actions):
            last = h.reference_substeps(env, action)[-1]
            env.step(action)
            now = tr.snapshot_reference(env)
            diffs = tr.field_errors(now, last, tr.VEHICLE_FIELDS)
            assert all(d.error == 0 for d in diffs.values()), (e.spec.name, k)
            checked += 1
    assert checked > 40


def test_locate_clean_step_finds_nothing(runner32, episode):
    k = episode.steps // 2
    substep, diffs = h.locate(runner32, episode.spec, episode.actions, k,
                              runner32.state(episode.before[k]), h.FLOAT32_TOLERANCES)
    assert (substep, diffs) == (None, [])


@pytest.mark.parametrize("fault_substep, field, slot", [(7, "speed", 3), (0, "target_lane", 2),
                                                         (14, "position", 0)])
def test_locate_finds_an_injected_fault(runner32, episode, fault_substep, field, slot):
    def faulty(vehicles, j):
        out = runner32.substep(vehicles)
        if j != fault_substep:
            return out
        value = np.array(getattr(out, field), copy=True)
        if field == "target_lane":
            value[slot] = (value[slot] + 1) % sc.NUM_LANES
        else:
            value[slot] += 0.5
        return out.replace(**{field: value})

    k = episode.steps // 2
    substep, diffs = h.locate(runner32, episode.spec, episode.actions, k,
                              runner32.state(episode.before[k]), h.FLOAT32_TOLERANCES,
                              jax_substep_fn=faulty)
    assert substep == fault_substep
    assert diffs[0].field == field and diffs[0].index[0] == slot


def test_divergence_message_names_scenario_step_substep_field(runner32, fast32):
    """A divergence found by the whole pipeline (a corrupted JAX trajectory) is reported with
    the scenario, the policy step, the sub-step and the field."""
    run = fast32
    i = next(i for i, e in enumerate(run.episodes) if e.steps > 5)
    episode, comparison = run.episodes[i], run.one_step[i]
    k = 4
    broken = h.EpisodeComparison(comparison.spec, comparison.reset, list(comparison.steps))
    diffs = dict(broken.steps[k])
    diffs["speed"] = tr.FieldDiff("speed", 0.5, (2,), 30.0, 30.5)
    broken.steps[k] = diffs
    before = [runner32.state(snap) for snap in episode.before]
    before[k] = runner32.state({**episode.before[k], "speed": episode.before[k]["speed"]
                                + np.array([0, 0, 0.5, 0, 0, 0])})
    d = h.divergence(runner32, episode, broken, h.FLOAT32_TOLERANCES, before, "one step")
    assert (d.step, d.substep) == (k, 0)
    message = d.message()
    for text in (f"episode {episode.spec.index}", episode.spec.scenario.intent,
                 "policy step 4", "sub-step 0", "speed of vehicle 2", "Scenario(",
                 "one step parity"):
        assert text in message, (text, message)


def test_reference_ties(fast_episodes):
    """The tie finder flags a crashed vehicle's exact contact and nothing at a plain start."""
    crash = next(e for e in fast_episodes if "obstacle_crash" in e.events)
    k = crash.steps - 1
    env = h._reference_before(crash.spec, crash.actions[:k])
    ties = [h.reference_ties(env, crash.actions[k], j) for j in range(sc.SUBSTEPS)]
    crashed_at = next(j for j, snap in enumerate(h.reference_substeps(env, crash.actions[k]))
                      if snap["crashed"][0])
    assert all(tie == [] for tie in ties[:crashed_at + 1])  # nothing before the crash
    assert any("crashed vehicle 0's contact with the obstacle" in t for tie in ties for t in tie)
    start = h.new_reference_env(fast_episodes[0].spec)
    assert h.reference_ties(start, fast_episodes[0].actions[0], 0) == []
