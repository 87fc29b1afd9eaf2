"""The scenario's constants and the `Scenario` value: geometry against highway-env, validation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from highway_env.envs.merge_env import MergeEnv

from jaxmerge import scenario as sc


@pytest.fixture(scope="module")
def merge_road():
    """highway-env's own merge road (`MergeEnv._make_road`), the geometry's reference."""
    env = MergeEnv()
    env.reset(seed=0)
    return env.road


def nominal_fields(**changes):
    """The nominal IDLE start's fields, with some replaced."""
    fields = dataclasses.asdict(sc.Scenario.nominal("IDLE"))
    fields.update(changes)
    return fields


# ------------------------------------------------------------------------------ road geometry
def test_lane_order_is_highway_envs(merge_road):
    # `get_closest_lane_index` breaks distance ties by this order, so both simulators need it.
    order = [(f, t, i) for f, tos in merge_road.network.graph.items()
             for t, lanes in tos.items() for i in range(len(lanes))]
    assert tuple(order) == sc.LANE_INDICES


@pytest.mark.parametrize("lane_id", range(sc.NUM_LANES))
def test_lanes_match_highway_env(merge_road, lane_id):
    lane = merge_road.network.get_lane(sc.LANE_INDICES[lane_id])
    spec = sc.LANES[lane_id]
    assert spec.length == pytest.approx(lane.length, abs=1e-12)
    assert spec.forbidden == lane.forbidden
    for s in np.linspace(0.0, spec.length, 7):
        for lateral in (-1.5, 0.0, 2.0):
            np.testing.assert_allclose(sc.lane_position(lane_id, s, lateral),
                                       lane.position(s, lateral), atol=1e-12)


def test_obstacle_and_merge_lane(merge_road):
    (obstacle,) = merge_road.objects
    np.testing.assert_allclose(sc.OBSTACLE_POSITION, obstacle.position, atol=1e-12)
    assert sc.MERGE_LANE_Y == pytest.approx(8.0, abs=1e-9)  # 14.5 - 2 * 3.25
    assert sc.MERGE_ZONE == (230.0, 310.0)


# ------------------------------------------------------------------------------ intents
def test_intent_vectors_are_the_papers():
    assert sc.INTENT_VECTORS == {"IDLE": (1, 0, 0, 0, 0), "LANE_LEFT": (1, 1, 0, 0, 0),
                                 "FASTER": (1, 0, 0, 1, 0), "SLOWER": (1, 0, 0, 0, 1)}
    assert len(sc.CASES) == 10
    assert sc.CASES[0] == ("IDLE", None)
    assert sc.cases_for(("SLOWER",)) == (("SLOWER", 160.0), ("SLOWER", 190.0),
                                         ("SLOWER", 220.0))


def test_observed_intent_is_zero_without_sharing():
    shared = sc.Scenario.nominal("FASTER", 220.0, sharing=True)
    hidden = sc.Scenario.nominal("FASTER", 220.0, sharing=False)
    assert shared.observed_intent == (1.0, 0.0, 0.0, 1.0, 0.0)
    assert hidden.observed_intent == (0.0,) * 5
    assert hidden.intent_vector == shared.intent_vector
    assert sc.Scenario.nominal("IDLE").trigger_x == math.inf


# ------------------------------------------------------------------------------ starts
def test_nominal_start_is_the_constants():
    scenario = sc.Scenario.nominal("SLOWER", 190.0)
    starts = (sc.AV1_START, sc.AV2_START) + sc.HUMAN_STARTS
    assert scenario.lanes == tuple(start[0] for start in starts)
    assert scenario.longitudinal == tuple(start[1] for start in starts)
    assert scenario.speeds == tuple(start[2] for start in starts)
    # The paper's: AV 1 on the ramp at 20 m/s, AV 2 on highway lane 1 at s = 30 m, 30 m/s.
    assert sc.LANE_INDICES[sc.AV1_START[0]] == ("j", "k", 0) and sc.AV1_START[2] == 20.0
    assert sc.AV2_START == (sc.LANE_ID[("a", "b", 1)], 30.0, 30.0)


def test_human_starts_leave_room_for_jitter():
    # docs/scenario.md, constraint 3: a jittered start (+-5 m) must stay on the human's lane.
    for lane, s, _ in sc.HUMAN_STARTS:
        assert sc.LANE_INDICES[lane][:2] == ("a", "b")
        assert sc.HUMAN_S_JITTER <= s <= sc.LANES[lane].length - sc.HUMAN_S_JITTER


def test_sample_is_seeded_and_jitters_humans_only():
    first = sc.Scenario.sample(7, intent="LANE_LEFT", trigger=250.0)
    assert first == sc.Scenario.sample(7, intent="LANE_LEFT", trigger=250.0)
    assert first != sc.Scenario.sample(8, intent="LANE_LEFT", trigger=250.0)
    nominal = sc.Scenario.nominal("LANE_LEFT", 250.0)
    assert first.lanes == nominal.lanes
    assert first.longitudinal[:2] == nominal.longitudinal[:2]
    assert first.speeds[:2] == nominal.speeds[:2]
    ds = np.subtract(first.longitudinal[2:], nominal.longitudinal[2:])
    dv = np.subtract(first.speeds[2:], nominal.speeds[2:])
    assert np.all(np.abs(ds) <= sc.HUMAN_S_JITTER) and np.any(ds != 0)
    assert np.all(np.abs(dv) <= sc.HUMAN_SPEED_JITTER) and np.any(dv != 0)


def test_sample_draws_every_case():
    rng = np.random.default_rng(0)
    drawn = {(s.intent, s.trigger) for s in (sc.Scenario.sample(rng) for _ in range(300))}
    assert drawn == set(sc.CASES)


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize(("intent", "trigger", "message"), [
    ("MERGE", None, "unknown intent 'MERGE'"),
    ("LANE_RIGHT", None, "unknown intent"),
    ("FASTER", 160.0, "trigger 160.0 is not listed for intent 'FASTER'"),
    ("SLOWER", 250.0, "is not listed"),
    ("IDLE", 220.0, "intent 'IDLE' takes no trigger"),
    ("LANE_LEFT", None, "needs a trigger"),
])
def test_bad_intent_or_trigger_is_refused(intent, trigger, message):
    with pytest.raises(ValueError, match=message):
        sc.Scenario.nominal(intent, trigger)
    with pytest.raises(ValueError, match=message):
        sc.Scenario(**nominal_fields(intent=intent, trigger=trigger))


def test_sample_refuses_a_trigger_without_its_intent():
    with pytest.raises(ValueError, match="together with its intent"):
        sc.Scenario.sample(0, trigger=220.0)
    with pytest.raises(ValueError, match="unknown intent"):
        sc.Scenario.sample(0, intent="LEFT")


@pytest.mark.parametrize(("slot", "lane", "s", "message"), [
    (0, sc.LANE_ID[("j", "k", 0)], -1.0, r"s = -1.0 m is off lane \('j', 'k', 0\)"),
    (2, sc.LANE_ID[("a", "b", 0)], 231.0, r"runs over s in \[0, 230.0\] m"),
    (3, sc.LANE_ID[("b", "c", 2)], 80.5, "is off lane"),
    (4, 9, 10.0, "lane id 9 is not one of 0..8"),
    (5, -1, 10.0, "lane id -1"),
    (1, 1.5, 10.0, "lane id 1.5 is not an integer"),
    (1, math.nan, 10.0, "lane id nan is not an integer"),
    (1, "1", 10.0, "lane id '1' is not an integer"),
])
def test_vehicle_off_its_lane_is_refused(slot, lane, s, message):
    fields = nominal_fields()
    lanes, longitudinal = list(fields["lanes"]), list(fields["longitudinal"])
    lanes[slot], longitudinal[slot] = lane, s
    with pytest.raises(ValueError, match=message):
        sc.Scenario(**{**fields, "lanes": lanes, "longitudinal": longitudinal})


@pytest.mark.parametrize("speed", [math.nan, math.inf, 41.0])
def test_bad_speed_is_refused(speed):
    speeds = list(nominal_fields()["speeds"])
    speeds[2] = speed
    with pytest.raises(ValueError, match="speed"):
        sc.Scenario(**nominal_fields(speeds=speeds))


def test_wrong_vehicle_count_is_refused():
    with pytest.raises(ValueError, match="lanes needs 6 entries, got 5"):
        sc.Scenario(**nominal_fields(lanes=nominal_fields()["lanes"][:5]))
