"""The highway-env reference `IntentMergeEnv`: reward terms on constructed situations, the sender
rule, the gymnasium API, rendering and its refusals of bad input.

Constructed situations place vehicles directly on the road after a reset (`place`), then ask
the env for its reward terms (`_reward_terms`, what `step` sums) or step it. The expected values
are written out by hand from the paper's formulas with the coefficients of docs/scenario.md:
r^s = 0.275 (v - 20) / 10, r^l = 0.1 on highway lane 1, r^c = -5, and at the merge step
r^q = 2 / t_m, r^f = 0.5 min(ln(gap_f / (1.2 v_1)), 0), r^r = 0.5 min(ln(gap_r / (1.2 v_r)), 0),
r^e = -|30 - v_1| / 30.
"""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import jaxmerge  # noqa: F401  (registers the gymnasium id)
from jaxmerge import scenario as sc
from jaxmerge.reference import IntentMergeEnv
from jaxmerge.reward import TERM_NAMES, reward_terms

A = sc.ACTION_ID
L = sc.LANE_ID


def place(env: IntentMergeEnv, slot: int, lane: tuple[str, str, int], s: float,
          speed: float) -> None:
    """Put vehicle `slot` on `lane` at longitudinal s (m), centred, along the lane, at `speed`."""
    vehicle = env.road.vehicles[slot]
    road_lane = env.road.network.get_lane(lane)
    vehicle.position = road_lane.position(s, 0.0)
    vehicle.heading = road_lane.heading_at(s)
    vehicle.speed = speed
    vehicle.on_state_update()  # the lane from the position, as every sub-step sets it
    vehicle.target_lane_index = vehicle.lane_index
    assert vehicle.lane_index == lane


def fresh_env(intent: str = "IDLE", trigger: float | None = None, **kwargs) -> IntentMergeEnv:
    env = IntentMergeEnv(scenario=sc.Scenario.nominal(intent, trigger), **kwargs)
    env.reset(seed=0)
    return env


def park_humans_on_lane_0(env: IntentMergeEnv, slots=(2, 3, 4, 5)) -> None:
    """Move humans out of AV 1's way: highway lane 0, well behind the merge zone."""
    for k, slot in enumerate(slots):
        place(env, slot, ("a", "b", 0), 20.0 + 30.0 * k, 30.0)


# ------------------------------------------------------------------------------ reward arithmetic
def test_reward_terms_arithmetic_by_hand():
    terms = reward_terms(np, speed=25.0, on_right_lane=True, crashed=False, merged_now=True,
                         merge_step=8, has_front=True, front_gap=18.0, has_rear=True,
                         rear_gap=24.0, rear_speed=28.0)
    expected = {
        "speed": 0.1375,  # 0.275 * (25 - 20) / 10
        "right_lane": 0.1,
        "collision": 0.0,
        "quick_merge": 0.25,  # 2 / 8
        "front_gap": -0.2554128118829953,  # 0.5 ln(18 / 30) = 0.5 ln 0.6
        "rear_gap": -0.16823611831060645,  # 0.5 ln(24 / 33.6)
        "merge_speed": -0.16666666666666666,  # -|30 - 25| / 30
    }
    assert set(terms) == set(TERM_NAMES) == set(expected)
    for name, value in expected.items():
        assert float(terms[name]) == pytest.approx(value, abs=1e-12), name


def test_reward_terms_caps_floors_and_masks():
    # Gaps beyond the 1.2 s headway cost nothing (min with 0); a gap under 0.1 m is floored.
    terms = reward_terms(np, speed=20.0, on_right_lane=False, crashed=True, merged_now=True,
                         merge_step=1, has_front=True, front_gap=0.0, has_rear=True,
                         rear_gap=40.0, rear_speed=30.0)
    assert float(terms["front_gap"]) == pytest.approx(0.5 * math.log(0.1 / 24.0), abs=1e-12)
    assert float(terms["rear_gap"]) == 0.0  # 40 m > 1.2 s * 30 m/s = 36 m
    assert float(terms["speed"]) == 0.0 and float(terms["right_lane"]) == 0.0
    assert float(terms["collision"]) == -5.0
    assert float(terms["quick_merge"]) == 2.0
    assert float(terms["merge_speed"]) == pytest.approx(-1.0 / 3.0, abs=1e-12)
    # Not the merge step: no merge term, whatever the gaps; r^s is not clipped.
    terms = reward_terms(np, speed=np.array([15.0, 32.0]), on_right_lane=np.array([True, False]),
                         crashed=np.array([False, False]), merged_now=np.array([False, False]),
                         merge_step=np.array([3, 3]), has_front=np.array([True, True]),
                         front_gap=np.array([1.0, 1.0]), has_rear=np.array([True, True]),
                         rear_gap=np.array([1.0, 1.0]), rear_speed=np.array([30.0, 30.0]))
    np.testing.assert_allclose(terms["speed"], [-0.1375, 0.33], atol=1e-12)
    np.testing.assert_array_equal(terms["right_lane"], [0.1, 0.0])
    for name in ("quick_merge", "front_gap", "rear_gap", "merge_speed"):
        np.testing.assert_array_equal(terms[name], [0.0, 0.0])


# ------------------------------------------------------------------------------ reward extraction
def merge_situation(env: IntentMergeEnv, with_rear: bool = True) -> None:
    """AV 1 just merged into b-c 1 at x = 260 m, 25 m/s, at its 8th policy step; AV 2 18 m
    ahead at 30 m/s; a human 24 m behind at 28 m/s (or no one behind)."""
    park_humans_on_lane_0(env, slots=(3, 4, 5))
    place(env, 0, ("b", "c", 1), 30.0, 25.0)
    place(env, 1, ("b", "c", 1), 48.0, 30.0)
    if with_rear:
        place(env, 2, ("b", "c", 1), 6.0, 28.0)
    else:
        place(env, 2, ("a", "b", 0), 5.0, 28.0)
    env.policy_steps = 8


def test_merge_with_known_gaps_and_speeds():
    env = fresh_env()
    merge_situation(env)
    terms, info = env.receiver_terms(0)
    assert terms == pytest.approx({
        "speed": 0.1375, "right_lane": 0.1, "collision": 0.0, "quick_merge": 0.25,
        "front_gap": -0.2554128118829953, "rear_gap": -0.16823611831060645,
        "merge_speed": -0.16666666666666666}, abs=1e-12)
    assert info == pytest.approx({"front_gap": 18.0, "rear_gap": 24.0, "front_speed": 30.0,
                                  "rear_speed": 28.0, "speed_at_merge": 25.0}, abs=1e-12)
    assert env.merged[0] and env.merge_step[0] == 8
    # The merge is paid once: the same situation a step later earns no merge term.
    env.policy_steps = 9
    terms, info = env.receiver_terms(0)
    assert terms["quick_merge"] == terms["front_gap"] == terms["rear_gap"] == 0.0
    assert terms["merge_speed"] == 0.0 and info["front_gap"] is None


def test_merge_with_no_rear_vehicle():
    env = fresh_env()
    merge_situation(env, with_rear=False)
    terms, info = env.receiver_terms(0)
    assert terms["rear_gap"] == 0.0
    assert terms["front_gap"] == pytest.approx(-0.2554128118829953, abs=1e-12)
    assert terms["quick_merge"] == pytest.approx(0.25, abs=1e-12)
    assert info["rear_gap"] is None and info["rear_speed"] is None
    assert info["front_gap"] == pytest.approx(18.0, abs=1e-12)


def test_merge_sees_a_leader_across_a_segment_boundary():
    # Decision: neighbours on connected lanes. AV 1 at x = 300 on b-c 1, AV 2 at x = 320 on c-d 1.
    env = fresh_env()
    park_humans_on_lane_0(env)
    place(env, 0, ("b", "c", 1), 70.0, 30.0)
    place(env, 1, ("c", "d", 1), 10.0, 30.0)
    env.policy_steps = 5
    terms, info = env.receiver_terms(0)
    assert info["front_gap"] == pytest.approx(20.0, abs=1e-12)
    assert terms["front_gap"] == pytest.approx(0.5 * math.log(20.0 / 36.0), abs=1e-12)
    assert terms["merge_speed"] == 0.0 and terms["quick_merge"] == pytest.approx(0.4)


def test_crash_into_the_obstacle():
    env = fresh_env()
    park_humans_on_lane_0(env)
    place(env, 0, ("b", "c", 2), 70.0, 25.0)  # x = 300 m; the obstacle is at x = 310 m
    _, reward, terminated, truncated, info = env.step(A["IDLE"])
    terms = info["rewards"]
    assert info["av1_crashed"] and terminated and not truncated
    assert terms["collision"] == -5.0
    assert terms["right_lane"] == 0.0 and not info["merged"]
    assert all(terms[name] == 0.0 for name in ("quick_merge", "front_gap", "rear_gap",
                                               "merge_speed"))
    # r^s from the end-of-step speed, unclipped: a crashed vehicle brakes below 20 m/s.
    assert env.vehicle.speed < 20.0
    assert terms["speed"] == pytest.approx(0.275 * (env.vehicle.speed - 20.0) / 10.0, abs=1e-12)
    assert reward == pytest.approx(sum(terms.values()), abs=1e-12)


def test_lane_term_before_and_after_the_merge():
    env = fresh_env()
    park_humans_on_lane_0(env)
    place(env, 1, ("a", "b", 1), 5.0, 30.0)  # AV 2 out of the way
    env.policy_steps = 6
    expected = [  # (AV 1's lane, s, r^l, merge now?)
        (("k", "b", 0), 40.0, 0.0, False),   # the converging ramp
        (("b", "c", 2), 20.0, 0.0, False),   # the merge lane: a ramp lane, not highway lane 1
        (("b", "c", 1), 40.0, 0.1, True),    # merged into highway lane 1
        (("c", "d", 1), 20.0, 0.1, False),   # lane 1 of the next edge: still r^l, no new merge
        (("c", "d", 0), 40.0, 0.0, False),   # the left lane
    ]
    for lane, s, right_lane, merge_now in expected:
        place(env, 0, lane, s, 25.0)
        terms, _ = env.receiver_terms(0)
        assert terms["right_lane"] == right_lane, lane
        assert (terms["quick_merge"] != 0.0) == merge_now, lane


def test_one_merge_reward_per_episode():
    # An episode that merges: the merge terms appear at one step only, r^q = 2 / t_m there.
    env = fresh_env("SLOWER", 160.0)
    plan = {1: A["FASTER"], 2: A["FASTER"]}
    merge_steps = []
    for step in range(1, sc.MAX_EPISODE_STEPS + 1):
        x = env.vehicle.position[0]
        in_zone = sc.MERGE_ZONE[0] <= x and env.vehicle.lane_index == ("b", "c", 2)
        action = A["LANE_LEFT"] if in_zone and not merge_steps and not env.merged[0] else plan.get(
            step, A["IDLE"])
        _, reward, terminated, truncated, info = env.step(action)
        assert reward == pytest.approx(sum(info["rewards"].values()), abs=1e-12)
        if info["rewards"]["quick_merge"] != 0.0:
            merge_steps.append(step)
            assert info["rewards"]["quick_merge"] == pytest.approx(2.0 / step, abs=1e-12)
            assert info["merge_step"] == step and sc.LANE_ID[env.vehicle.lane_index] in (
                sc.HIGHWAY_LANE_IDS)
        if terminated or truncated:
            break
    assert len(merge_steps) == 1


def test_termination_and_truncation():
    env = fresh_env()
    park_humans_on_lane_0(env)
    place(env, 1, ("a", "b", 1), 5.0, 30.0)
    place(env, 0, ("c", "d", 1), 55.0, 30.0)  # x = 365 m: past 370 m within the step
    _, _, terminated, truncated, _ = env.step(A["IDLE"])
    assert terminated and not truncated
    env = fresh_env()
    env.policy_steps = sc.MAX_EPISODE_STEPS - 1
    _, _, terminated, truncated, _ = env.step(A["IDLE"])
    assert truncated and not terminated


# ------------------------------------------------------------------------------ sender rule
def sender_actions(case, sharing=True, steps=12):
    """AV 2's action and x at the start of each policy step, AV 1 held on the ramp."""
    env = IntentMergeEnv(scenario=sc.Scenario.nominal(*case, sharing=sharing))
    env.reset(seed=0)
    actions, xs, effects = [], [], []
    for _ in range(steps):
        xs.append(float(env.sender.position[0]))
        _, _, _, _, info = env.step(A["SLOWER"])
        actions.append(info["sender_action"])
        effects.append((env.sender.target_speed, env.sender.target_lane_index))
    return actions, xs, effects, env


@pytest.mark.parametrize("case", sc.CASES, ids=[f"{i}@{t}" for i, t in sc.CASES])
def test_sender_takes_its_committed_action_once_past_the_trigger(case):
    intent, trigger = case
    actions, xs, effects, _ = sender_actions(case)
    if intent == "IDLE":
        assert actions == [A["IDLE"]] * len(actions)
        return
    first = next(k for k, x in enumerate(xs) if x >= trigger)  # first step starting past it
    assert xs[first - 1] < trigger
    expected = [A["IDLE"]] * len(actions)
    expected[first] = A[intent]
    assert actions == expected
    # ... and it took effect then (AV 2's target speeds are 20..40 m/s, it starts at 30 m/s).
    target_speed, target_lane = effects[first]
    before_speed, before_lane = effects[first - 1]
    assert before_speed == 30.0 and before_lane[2] == 1
    if intent == "FASTER":
        assert target_speed == 35.0
    elif intent == "SLOWER":
        assert target_speed == 25.0
    else:
        assert target_lane[2] == 0


def test_sender_ignores_sharing():
    # Paper: AV 2 behaves the same whether or not it shares; only z in the observation differs.
    shared = sender_actions(("SLOWER", 190.0), sharing=True, steps=8)
    hidden = sender_actions(("SLOWER", 190.0), sharing=False, steps=8)
    assert shared[:3] == hidden[:3]
    np.testing.assert_array_equal(shared[3].sender.position, hidden[3].sender.position)
    obs_shared = shared[3].observation_type.observe()
    obs_hidden = hidden[3].observation_type.observe()
    np.testing.assert_array_equal(obs_shared[:-5], obs_hidden[:-5])
    assert tuple(obs_shared[-5:]) == (1, 0, 0, 0, 1) and tuple(obs_hidden[-5:]) == (0,) * 5


# ------------------------------------------------------------------------------ gymnasium API
def test_check_env():
    with warnings.catch_warnings():
        # The observation box is unbounded (absolute positions): check_env only warns about it.
        warnings.filterwarnings("ignore", message=".*infinity.*")
        warnings.filterwarnings("ignore", message=".*alternative render modes.*")
        check_env(IntentMergeEnv())


def test_registered_id_and_seeded_resets():
    env = gymnasium.make("jaxmerge/IntentMerge-highway-v0")
    obs_a, info_a = env.reset(seed=3)
    obs_b, info_b = env.reset(seed=3)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert info_a == info_b
    drawn = {env.reset(seed=seed)[0].tobytes() for seed in range(6)}
    assert len(drawn) > 1  # different seeds, different (jittered) starts
    assert env.observation_space.shape == (sc.OBS_DIM,)
    env.close()


def test_options_scenario_is_for_one_episode():
    fixed = sc.Scenario.nominal("FASTER", 190.0)
    env = IntentMergeEnv(scenario=fixed)
    _, info = env.reset(options={"scenario": sc.Scenario.nominal("SLOWER", 160.0)})
    assert (info["intent"], info["trigger"]) == ("SLOWER", 160.0)
    _, info = env.reset()
    assert (info["intent"], info["trigger"]) == ("FASTER", 190.0)


# ------------------------------------------------------------------------------ rendering
def test_rgb_array_render_shows_past_trajectories():
    def frame(show_trajectories: bool) -> np.ndarray:
        env = IntentMergeEnv(scenario=sc.Scenario.nominal("LANE_LEFT", 220.0),
                             render_mode="rgb_array",
                             config={"show_trajectories": show_trajectories})
        env.reset(seed=0)
        for action in (A["FASTER"], A["FASTER"], A["IDLE"]):
            env.step(action)
        image = env.render()
        env.close()
        return image

    with_trails, without = frame(True), frame(False)
    assert isinstance(with_trails, np.ndarray) and with_trails.dtype == np.uint8
    assert with_trails.shape == (200, 1200, 3)  # (screen_height, screen_width, RGB)
    assert with_trails.std() > 0  # not a blank frame
    # Same scene, same vehicles: the only difference is the drawn past trajectories (measured:
    # ~1,800 pixels differ after 3 policy steps; 100 is far above a stray pixel or two).
    assert (with_trails != without).any(axis=-1).sum() > 100


def test_rendering_records_history_by_default():
    env = IntentMergeEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(A["IDLE"])
    assert env.config["show_trajectories"]
    assert all(len(v.history) > 0 for v in env.road.vehicles)


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("action", [5, -1, 1.5, "IDLE", True, None, np.array([1])])
def test_bad_action_is_refused(action):
    env = fresh_env()
    with pytest.raises(ValueError, match="is not a meta-action: give an integer in 0..4"):
        env.step(action)


@pytest.mark.parametrize("action", [1, np.int64(3), np.array(4)])
def test_integer_actions_are_accepted(action):
    env = fresh_env()
    _, _, _, _, info = env.step(action)
    assert info["action"] == int(action)


def test_bad_construction_is_refused():
    with pytest.raises(ValueError, match="render_mode must be None or 'rgb_array'"):
        IntentMergeEnv(render_mode="human")
    with pytest.raises(TypeError, match="scenario must be a jaxmerge Scenario"):
        IntentMergeEnv(scenario=("IDLE", None))
    env = fresh_env()
    with pytest.raises(TypeError, match=r"options\['scenario'\] must be a jaxmerge Scenario"):
        env.reset(options={"scenario": "IDLE"})
    # The scenario itself refuses bad intents and placements (tests/test_scenario.py).
    with pytest.raises(ValueError, match="unknown intent"):
        IntentMergeEnv(scenario=sc.Scenario.nominal("STOP"))
