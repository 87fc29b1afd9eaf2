"""The translation of reference states into JAX states, and the comparison that judges parity.

These run in float32 (this process's JAX mode); float32 holds every snapshot value that the
checks below need exactly or states its tolerance.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from jaxmerge import scenario as sc
from jaxmerge.reference import IntentMergeEnv
from jaxmerge.state import EnvState, VehicleState
from parity_tests import harness as h
from parity_tests import translate as tr


def test_snapshot_covers_every_state_field():
    """A field added to `EnvState` / `VehicleState` must be translated and compared."""
    vehicle_fields = {f.name for f in dataclasses.fields(VehicleState)}
    episode_fields = {f.name for f in dataclasses.fields(EnvState)} - {"vehicles"}
    assert vehicle_fields == set(tr.VEHICLE_FIELDS)
    assert episode_fields == set(tr.EPISODE_CONTINUOUS + tr.EPISODE_DISCRETE + tr.CONSTANT)
    assert set(tr.FIELDS) == vehicle_fields | episode_fields


@pytest.fixture(scope="module")
def crash_episode(fast_episodes) -> h.Episode:
    """An episode of the fast set with a crash between vehicles (impacts, crashed flags)."""
    return next(e for e in fast_episodes if "av1_vehicle_crash" in e.events)


def test_snapshot_reference_reads_the_env():
    scenario = sc.Scenario.sample(3, intent="SLOWER", trigger=190.0, sharing=False)
    env = IntentMergeEnv(scenario)
    env.reset()
    snap = tr.snapshot_reference(env, episode_return=1.25)
    np.testing.assert_array_equal(snap["position"], scenario.positions())
    np.testing.assert_array_equal(snap["speed"], scenario.speeds)
    assert snap["lane"].tolist() == list(scenario.lanes)
    assert snap["target_lane"].tolist() == list(scenario.lanes)
    assert snap["target_speed"][:2].tolist() == [20.0, 30.0]  # MDP targets snapped
    np.testing.assert_array_equal(snap["target_speed"][2:], scenario.speeds[2:])
    assert snap["timer"][:2].tolist() == [0.0, 0.0]
    assert np.all((0 <= snap["timer"][2:]) & (snap["timer"][2:] < 1))
    assert not snap["has_impact"].any() and not snap["crashed"].any()
    assert snap["intent"] == sc.INTENT_ID["SLOWER"] and snap["trigger_x"] == 190.0
    assert not snap["sharing"] and snap["episode_return"] == 1.25
    assert snap["step_count"] == 0 and snap["merge_step"] == -1


def test_round_trip_along_an_episode(runner32, crash_episode):
    """reference snapshot -> EnvState -> snapshot: discrete fields exact, floats to float32."""
    saw_crash = False
    for snap in crash_episode.before + crash_episode.after:
        state = runner32.state(snap)
        assert jax.tree.leaves(state)[0].dtype == np.float32
        back = tr.snapshot_jax(state)
        diffs = tr.field_errors(snap, back)
        for name in tr.DISCRETE:
            assert diffs[name].error == 0, diffs[name].describe()
        for name in tr.CONTINUOUS:
            # float32 rounding of values up to 500 m (ulp 3e-5 m): relative 6e-8.
            bound = 6e-8 * max(1.0, float(np.max(np.abs(snap[name]))))
            assert diffs[name].error <= bound, diffs[name].describe()
        saw_crash |= bool(snap["crashed"].any())
    assert saw_crash


def test_translated_reset_equals_reset_to(runner32):
    """`reset_to(scenario)` builds the state highway-env builds for the same Scenario."""
    for spec in h.parity_set(10):
        env = h.new_reference_env(spec)
        _, state = runner32.reset(spec)
        diffs = tr.field_errors(tr.snapshot_reference(env), tr.snapshot_jax(state))
        assert not [d for d in diffs.values() if d.field in tr.DISCRETE and d.error], spec.name
        assert diffs["position"].error < 1e-4  # float32 rounding of x up to 130 m


def test_field_errors_find_each_perturbation(crash_episode):
    """Each field, perturbed at one slot, is reported with that field and slot, and only it."""
    snap = crash_episode.after[-1]
    for name in tr.FIELDS:
        other = {key: np.array(value, copy=True) for key, value in snap.items()}
        value = other[name]
        index = (3,) + (1,) * (value.ndim - 1) if value.ndim else ()
        if value.dtype == bool:
            value[index] = ~value[index]
        elif np.issubdtype(value.dtype, np.integer):
            value[index] += 1
        elif np.isfinite(value[index]):
            value[index] += 1e-3
        else:  # IDLE's trigger, inf
            value[index] = 0.0
        diffs = tr.field_errors(snap, other)
        bad = tr.failures(diffs, {n: 1e-6 for n in tr.CONTINUOUS})
        assert [d.field for d in bad] == [name]
        assert bad[0].index == tuple(int(i) for i in index)
        if name in tr.VEHICLE_FIELDS:
            assert "of vehicle 3" in bad[0].describe()


def test_field_errors_nan_and_inf():
    ref = {"speed": np.array([np.nan, np.inf, 1.0])}
    assert tr.field_errors(ref, {"speed": np.array([np.nan, np.inf, 1.0])},
                           ["speed"])["speed"].error == 0
    assert tr.field_errors(ref, {"speed": np.array([0.0, np.inf, 1.0])},
                           ["speed"])["speed"].error == np.inf
    with pytest.raises(KeyError, match="no tolerance"):
        tr.failures(tr.field_errors(ref, ref, ["speed"]), {})
