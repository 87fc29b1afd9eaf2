"""The gymnasium adapters of the JAX simulator (`jaxmerge.gym_adapter`): parity with the
highway-env reference through the gymnasium API, gymnasium's and SB3's checkers, the vector
env's SAME_STEP auto-reset, seeding, and refusals of bad input.

Tolerances of the parity with the reference (JAX in float32 against highway-env in float64):
docs/parity.md (float32) measured, over 210 episodes, at most 2.8e-5 in the
observation (normalised), 3.3e-5 in the reward, 2.7e-3 m in positions and 5.8e-5 m/s in speeds
(outside the one excused contact tie, which these episodes do not hold). The tolerances are ten
times those maxima, so that another CPU's rounding passes, while any error of the adapter
(a step off, a wrong field, a term missing) is orders of magnitude larger: a policy step moves
AV 1 by >= 0.2 in the observation, and the smallest reward term is 0.1. The errors measured on
these episodes: `test_parity_with_reference` prints them (-s).
"""

from __future__ import annotations

import contextlib
import math
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import jaxmerge  # noqa: F401  (registers the gymnasium ids)
from jaxmerge import scenario as sc
from jaxmerge.gym_adapter import IntentMergeGymEnv, IntentMergeVectorEnv
from jaxmerge.reference import IntentMergeEnv
from parity_tests import harness

OBS_ATOL = 3e-4  # normalised; measured max 2.8e-5 (docs/parity.md)
REWARD_ATOL = 3e-4  # measured max 3.3e-5
GAP_ATOL = 3e-2  # m, merge gaps: position errors, measured max 2.7e-3 m
SPEED_ATOL = 1e-3  # m/s, measured max 5.8e-5 m/s
NUM_ENVS = 8
AV1_START_X_OBS = sc.AV1_START[1] / sc.OBS_X_SCALE  # AV 1's first observation entry (x0 = 0)


@contextlib.contextmanager
def warnings_as_errors():
    """Any warning fails the test, but gymnasium's about the unbounded observation box (the
    observation holds absolute positions, by the scenario's decision)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*infinity.*")
        yield


# ------------------------------------------------------------------------------ parity
def _compare_info(ref: dict, ours: dict, where: str) -> None:
    assert set(ours) == set(ref), where
    for key, value in ref.items():
        if key in ("rewards", "sender_rewards"):
            assert set(ours[key]) == set(value), (where, key)
            for name in value:
                assert ours[key][name] == pytest.approx(value[name], abs=REWARD_ATOL), (where, name)
        elif key == "sender_reward":
            # AV 2's (the sender's) reward; parity measured in parity_tests (far below REWARD_ATOL).
            assert ours[key] == pytest.approx(value, abs=REWARD_ATOL), (where, key)
        elif key in ("front_gap", "rear_gap"):
            assert (ours[key] is None) == (value is None), (where, key)
            if value is not None:
                assert ours[key] == pytest.approx(value, abs=GAP_ATOL), (where, key)
        elif key in ("front_speed", "rear_speed", "speed_at_merge", "speed"):
            assert (ours[key] is None) == (value is None), (where, key)
            if value is not None:
                assert ours[key] == pytest.approx(value, abs=SPEED_ATOL), (where, key)
        else:
            assert ours[key] == value, (where, key)


# The parity set's first 14 episodes but its truncation plans (which start the policy-step
# count at 7-10, a state no reset reaches): every case, merges, lane changes, crashes.
PARITY_SPECS = [spec for spec in harness.parity_set(14) if spec.kind != "truncation"]


def test_parity_with_reference():
    """Same Scenario, same actions (the parity set's plans, chosen on the reference's state):
    observations, rewards, flags and infos agree at every step, and neither env resets."""
    worst = {"obs": 0.0, "reward": 0.0}
    events = set()
    for spec in PARITY_SPECS:
        reference = IntentMergeEnv(scenario=spec.scenario)
        ours = IntentMergeGymEnv(scenario=spec.scenario)
        ref_obs, ref_info = reference.reset()
        obs, info = ours.reset()
        assert info == ref_info
        np.testing.assert_allclose(obs, ref_obs, atol=OBS_ATOL)
        policy = harness.make_policy(spec)
        for k in range(sc.MAX_EPISODE_STEPS):
            action = policy(reference, k)
            ref_step = reference.step(action)
            step = ours.step(action)
            where = f"{spec.name}, policy step {k}"
            np.testing.assert_allclose(step[0], ref_step[0], atol=OBS_ATOL, err_msg=where)
            assert step[1] == pytest.approx(ref_step[1], abs=REWARD_ATOL), where
            assert step[2:4] == ref_step[2:4], where
            _compare_info(ref_step[4], step[4], where)
            worst["obs"] = max(worst["obs"], float(np.max(np.abs(step[0] - ref_step[0]))))
            worst["reward"] = max(worst["reward"], abs(step[1] - ref_step[1]))
            if ref_step[2] or ref_step[3]:
                break
        events |= {"merge"} if step[4]["merged"] else set()
        events |= {"crash"} if step[4]["crashed"] else {"end_of_road"}
        # Gymnasium semantics: the last observation is the episode's end, not a new start.
        assert step[2] and step[0][0] != pytest.approx(AV1_START_X_OBS)
    print(f"\nadapter vs reference, {len(PARITY_SPECS)} episodes: max |obs error| "
          f"{worst['obs']:.1e}, max |reward error| {worst['reward']:.1e}")
    assert events == {"merge", "crash", "end_of_road"}  # the episodes cover each ending


def test_seeded_reset_draws_the_reference_scenario():
    """reset(seed=k) draws the scenario from np_random as the reference does: same episode."""
    ours, reference = IntentMergeGymEnv(sharing=False), IntentMergeEnv(sharing=False)
    for seed in (0, 1, 2):
        obs, info = ours.reset(seed=seed)
        ref_obs, ref_info = reference.reset(seed=seed)
        assert ours.scenario == reference.scenario and info == ref_info
        np.testing.assert_allclose(obs, ref_obs, atol=OBS_ATOL)
    again, _ = ours.reset(seed=2)
    np.testing.assert_array_equal(again, obs)
    assert not np.allclose(ours.reset(seed=3)[0], obs)


def test_spaces_match_the_reference():
    ours, reference = gymnasium.make("jaxmerge/IntentMerge-v0"), IntentMergeEnv()
    assert ours.observation_space == reference.observation_space
    assert ours.action_space == reference.action_space
    assert isinstance(ours.unwrapped, IntentMergeGymEnv)


def test_sharing_and_scenario_kwargs():
    shared = gymnasium.make("jaxmerge/IntentMerge-v0", sharing=True).reset(seed=0)[0]
    hidden = gymnasium.make("jaxmerge/IntentMerge-v0", sharing=False).reset(seed=0)[0]
    assert shared[-5:].sum() > 0 and not hidden[-5:].any()
    scenario = sc.Scenario.nominal("SLOWER", 190.0, sharing=True)
    env = gymnasium.make("jaxmerge/IntentMerge-v0", scenario=scenario, sharing=False)
    obs, info = env.reset(seed=5)
    assert env.unwrapped.scenario == scenario and info["trigger"] == 190.0
    np.testing.assert_allclose(obs[-5:], scenario.observed_intent)
    other = sc.Scenario.nominal("FASTER", 220.0)
    env.reset(options={"scenario": other})
    assert env.unwrapped.scenario == other


# ------------------------------------------------------------------------------ checkers
def test_gymnasium_check_env():
    with warnings_as_errors():
        check_env(gymnasium.make("jaxmerge/IntentMerge-v0").unwrapped)  # renders rgb_array too


def test_stable_baselines3_check_env():
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings_as_errors():
        sb3_checker.check_env(IntentMergeGymEnv(), warn=True)


# ------------------------------------------------------------------------------ vector env
@pytest.fixture(scope="module")
def vector_env() -> IntentMergeVectorEnv:
    return gymnasium.make_vec("jaxmerge/IntentMerge-v0", num_envs=NUM_ENVS)


def test_make_vec_builds_the_vector_env(vector_env):
    assert isinstance(vector_env, IntentMergeVectorEnv) and vector_env.num_envs == NUM_ENVS
    assert vector_env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    single = IntentMergeEnv()
    assert vector_env.single_observation_space == single.observation_space
    assert vector_env.single_action_space == single.action_space
    assert vector_env.action_space == gymnasium.spaces.MultiDiscrete([5] * NUM_ENVS)
    hidden = gymnasium.make_vec("jaxmerge/IntentMerge-v0", num_envs=NUM_ENVS, sharing=False)
    assert not hidden.reset(seed=0)[0][:, -5:].any()


def test_vector_seeding(vector_env):
    first, info = vector_env.reset(seed=7)
    assert first.shape == (NUM_ENVS, sc.OBS_DIM) and first.dtype == np.float32 and info == {}
    assert first in vector_env.observation_space
    np.testing.assert_array_equal(vector_env.reset(seed=7)[0], first)
    actions = np.full(NUM_ENVS, sc.ACTION_ID["FASTER"])
    stepped = [vector_env.step(actions)[0] for _ in range(3)]
    vector_env.reset(seed=7)
    np.testing.assert_array_equal([vector_env.step(actions)[0] for _ in range(3)], stepped)
    assert not np.allclose(vector_env.reset(seed=8)[0], first)
    assert len({row.tobytes() for row in first}) == NUM_ENVS  # every env its own start


def _scenarios_of(state) -> list[sc.Scenario]:
    """The Scenario of each start of a batched JAX state (slot lanes, s = x - lane x0)."""
    lanes = np.asarray(state.lane)
    s = np.asarray(state.position[..., 0]) - np.array([lane.x0 for lane in sc.LANES])[lanes]
    return [sc.Scenario(intent=sc.INTENTS[int(state.intent[i])],
                        trigger=None if math.isinf(float(state.trigger_x[i]))
                        else float(state.trigger_x[i]),
                        sharing=bool(state.sharing[i]), lanes=tuple(lanes[i]),
                        longitudinal=tuple(s[i]), speeds=tuple(np.asarray(state.speed[i])))
            for i in range(len(lanes))]


def test_vector_same_step_autoreset(vector_env):
    """Each sub-env runs the episode the single env runs from its start with its actions; at
    the end it restarts in the same step, with the last observation in `final_obs` and the
    episode's totals in `final_info`, as gymnasium's RecordEpisodeStatistics counts them."""
    envs = gymnasium.wrappers.vector.RecordEpisodeStatistics(vector_env)
    obs, _ = envs.reset(seed=11)
    singles = []
    for scenario in _scenarios_of(vector_env.state):
        single = IntentMergeGymEnv(scenario=scenario)
        np.testing.assert_allclose(single.reset()[0], obs[len(singles)], atol=1e-5)
        singles.append(single)
    rng = np.random.default_rng(0)
    returns, lengths = np.zeros(NUM_ENVS), np.zeros(NUM_ENVS, int)
    sender_returns = np.zeros(NUM_ENVS)  # AV 2's, from the single envs' infos
    first_episode = np.ones(NUM_ENVS, bool)
    episodes = 0
    for _ in range(sc.MAX_EPISODE_STEPS + 5):  # every env ends at least one episode
        actions = rng.integers(0, 5, NUM_ENVS)
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        assert rewards.dtype == np.float64 and terminated.dtype == bool
        returns += rewards
        lengths += 1
        done = terminated | truncated
        for i in np.flatnonzero(first_episode):
            single = singles[i].step(int(actions[i]))
            last = infos["final_obs"][i] if done[i] else obs[i]
            np.testing.assert_allclose(last, single[0], atol=1e-4)
            assert single[1] == pytest.approx(rewards[i], abs=1e-4)
            assert single[2:4] == (terminated[i], truncated[i])
            sender_returns[i] += single[4]["sender_reward"]
        if not done.any():
            assert "final_obs" not in infos
            continue
        np.testing.assert_array_equal(infos["_final_obs"], done)
        np.testing.assert_array_equal(infos["_final_info"], done)
        final = infos["final_info"]
        for i in range(NUM_ENVS):
            if not done[i]:
                assert infos["final_obs"][i] is None and final["episode_return"][i] == 0
                continue
            episodes += 1
            last = infos["final_obs"][i]
            assert final["crashed"][i] or last[0] > sc.TERMINAL_X / sc.OBS_X_SCALE or (
                final["episode_length"][i] == sc.MAX_EPISODE_STEPS)
            assert obs[i][0] == pytest.approx(AV1_START_X_OBS)  # already the next episode
            assert final["episode_length"][i] == lengths[i] == infos["episode"]["l"][i]
            assert final["episode_return"][i] == pytest.approx(returns[i], abs=1e-4)
            assert infos["episode"]["r"][i] == pytest.approx(returns[i])
            if first_episode[i]:  # AV 2's return, against the single env's episode
                assert final["sender_return"][i] == pytest.approx(sender_returns[i], abs=1e-4)
        returns[done], lengths[done] = 0.0, 0
        first_episode &= ~done
    assert not first_episode.any() and episodes >= NUM_ENVS


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("num_envs", [0, -3, 2.0, True, "4"])
def test_vector_rejects_bad_num_envs(num_envs):
    with pytest.raises(ValueError, match="num_envs"):
        IntentMergeVectorEnv(num_envs=num_envs)


def test_unknown_kwargs_are_refused():
    with pytest.raises(TypeError, match="shareing"):
        gymnasium.make("jaxmerge/IntentMerge-v0", shareing=False)
    with pytest.raises(TypeError, match="scenario"):
        gymnasium.make_vec("jaxmerge/IntentMerge-v0", num_envs=2,
                           scenario=sc.Scenario.nominal("IDLE"))
    with pytest.raises(TypeError, match="Scenario"):
        IntentMergeGymEnv(scenario={"intent": "IDLE"})
    with pytest.raises(ValueError, match="render_mode"):
        IntentMergeGymEnv(render_mode="human")
    env = IntentMergeGymEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(1)
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"config": {}})
    with pytest.raises(TypeError, match="Scenario"):
        env.reset(options={"scenario": "IDLE"})


@pytest.mark.parametrize("action", [5, -1, 1.0, True, np.bool_(False), "1", [1], None])
def test_single_env_rejects_bad_actions(action):
    env = IntentMergeGymEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="meta-action"):
        env.step(action)


@pytest.mark.parametrize("actions", [np.ones(NUM_ENVS - 1, int), np.ones((NUM_ENVS, 1), int),
                                     np.ones(NUM_ENVS), np.full(NUM_ENVS, 5),
                                     np.ones(NUM_ENVS, bool), 1])
def test_vector_env_rejects_bad_actions(vector_env, actions):
    vector_env.reset(seed=0)
    with pytest.raises(ValueError, match="meta-action"):
        vector_env.step(actions)


def test_vector_env_needs_a_reset():
    with pytest.raises(RuntimeError, match="reset"):
        IntentMergeVectorEnv(num_envs=2).step(np.ones(2, int))
