"""Properties of the JAX env: traced resets equal explicit ones, and random episodes stay valid.

- `reset_case` with the case index traced (one compiled program for the ten cases) builds
  exactly the state `reset_to` builds for the same `Scenario`, with and without jitter;
- property tests (hypothesis): random valid scenarios (case, humans jittered within
  +-HUMAN_S_JITTER m and +-HUMAN_SPEED_JITTER m/s, sharing on or off) and random actions for
  20 policy steps through `transition` keep every value finite, crashes sticky, speeds
  within what the controllers allow, and end the episode by step 20.

The compiled functions are module-level, so hypothesis's examples reuse them.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxmerge import kinematics, traffic
from jaxmerge import scenario as sc
from jaxmerge.dynamics import DT
from jaxmerge.env import IntentMerge
from jaxmerge.state import EnvParams

ENV = IntentMerge()
STEPS = sc.MAX_EPISODE_STEPS  # 20 policy steps: the longest an episode can last
_LANE_X0 = np.array([lane.x0 for lane in sc.LANES])

# Traced case index, traced params: one trace serves every case, jitter on and off.
_RESET_CASE = jax.jit(chex.assert_max_traces(ENV.reset_case, n=1))


def _rollout(state, actions):
    """STEPS policy steps of `transition` (no auto-reset) from `state`; outputs stacked."""
    def body(state, action):
        obs, state, reward, terminated, truncated, info = ENV.transition(state, action)
        return state, (obs, state, reward, terminated, truncated, info["sender_reward"])

    return jax.lax.scan(body, state, actions)[1]


_ROLLOUT = jax.jit(chex.assert_max_traces(_rollout, n=1))


def _assert_same(a, b, what: str) -> None:
    """Two pytrees with the same structure, dtypes and values (bitwise; nan == nan)."""
    paths_a, tree_a = jax.tree_util.tree_flatten_with_path(a)
    paths_b, tree_b = jax.tree_util.tree_flatten_with_path(b)
    assert tree_a == tree_b, what
    for (path, x), (_, y) in zip(paths_a, paths_b, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        name = f"{what}: {jax.tree_util.keystr(path)}"
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def _scenario(case: int, sharing: bool, ds=(0.0,) * 4, dv=(0.0,) * 4) -> sc.Scenario:
    """CASES[case]'s nominal start with the humans moved by ds (m) and dv (m/s)."""
    base = sc.Scenario.nominal(*sc.CASES[case], sharing=sharing)
    return sc.Scenario(base.intent, base.trigger, sharing, base.lanes,
                       base.longitudinal[:2] + tuple(s + d for s, d in
                                                     zip(base.longitudinal[2:], ds, strict=True)),
                       base.speeds[:2] + tuple(v + d for v, d in
                                               zip(base.speeds[2:], dv, strict=True)))


# ------------------------------------------------------------------------------ resets
@pytest.mark.parametrize("sharing", [True, False])
def test_traced_case_equals_reset_to_nominal(sharing):
    """jitter off: reset_case(key, i) under jit, i a traced int32, is reset_to of
    Scenario.nominal(CASES[i]) in every state field and the observation, for every case."""
    params = EnvParams(sharing=jnp.asarray(sharing), jitter=jnp.asarray(False))
    for i, (intent, trigger) in enumerate(sc.CASES):
        got = _RESET_CASE(jax.random.key(i), jnp.asarray(i, jnp.int32), params)
        want = ENV.reset_to(sc.Scenario.nominal(intent, trigger, sharing))
        _assert_same(got, want, f"case {sc.CASES[i]}, sharing={sharing}")


def test_traced_jittered_case_equals_reset_to_of_its_starts():
    """jitter on: a jitted reset_case is reset_to of the Scenario with the same (jittered)
    human starts, read back from its state (s = x - the lane's x0, exact: the humans' lanes
    start at x = 0), and the jitter is within MergeEnv's bounds."""
    params = EnvParams(sharing=jnp.asarray(True), jitter=jnp.asarray(True))
    nominal = sc.Scenario.nominal("IDLE")
    moved = 0
    for k in range(2 * len(sc.CASES)):
        i = k % len(sc.CASES)
        obs, state = _RESET_CASE(jax.random.key(100 + k), jnp.asarray(i, jnp.int32), params)
        lanes = np.asarray(state.lane)
        s = np.asarray(state.position[:, 0], np.float64) - _LANE_X0[lanes]
        speeds = np.asarray(state.speed, np.float64)
        assert tuple(lanes) == nominal.lanes
        ds, dv = s[2:] - nominal.longitudinal[2:], speeds[2:] - nominal.speeds[2:]
        assert np.all(np.abs(ds) <= sc.HUMAN_S_JITTER) and np.all(
            np.abs(dv) <= sc.HUMAN_SPEED_JITTER)
        assert tuple(s[:2]) == nominal.longitudinal[:2] and tuple(speeds[:2]) == nominal.speeds[:2]
        moved += int(np.all(ds != 0) and np.all(dv != 0))
        scenario = sc.Scenario(*sc.CASES[i], sharing=True, lanes=nominal.lanes,
                               longitudinal=tuple(s), speeds=tuple(speeds))
        _assert_same((obs, state), ENV.reset_to(scenario), f"key {100 + k}, case {sc.CASES[i]}")
    assert moved == 2 * len(sc.CASES)  # the jitter is on


# ------------------------------------------------------------------------------ properties
# Speed bounds (m/s), from the controllers (jaxmerge/control.py, kinematics.py, traffic.py):
# - MDP vehicles (AV 1, AV 2): `speed_control` is KP_A (target - speed) with KP_A = 1/0.6 s^-1,
#   integrated by Euler at dt = 1/15 s, so each sub-step moves the speed 1/9 of the way to the
#   target speed, which is one of the vehicle's target speeds (`MDPVehicle`): from a start in
#   their range, the speed stays within [min, max] of its target speeds. Once crashed,
#   `clip_actions` sets the acceleration to -speed: speed x 14/15 per sub-step, in [0, max].
# - IDM humans: IDM's free term 3 (1 - (v / v0)^4) with v0 <= the 30 m/s speed limit, minus a
#   non-negative interaction term, so a human accelerates only below 30 m/s, and one Euler
#   sub-step cannot carry it past 30 (v + dt 3 (1 - (v / 30)^4) is increasing in v, and is 30
#   at 30): its speed stays <= max(its start, 30). Downwards IDM is clipped at -ACC_MAX
#   (6 m/s^2), and `clip_actions` pushes back below MIN_SPEED (-40 m/s): >= -40 - 6 dt.
ROUNDING = 1e-4  # m/s: float32 rounding of speeds up to 40 m/s (ulp 4e-6) over 300 sub-steps
AV_RANGES = (sc.AV1_TARGET_SPEEDS, sc.AV2_TARGET_SPEEDS)
HUMAN_MIN_SPEED = kinematics.MIN_SPEED - traffic.ACC_MAX * DT


def check_speeds(speed, crashed, start_speeds) -> None:
    """speed, crashed: (T, 6) after each policy step; start_speeds: (6,) m/s."""
    for slot, targets in enumerate(AV_RANGES):
        v, hit = speed[:, slot], crashed[:, slot]
        low = np.where(hit, 0.0, min(targets))
        assert np.all(v >= low - ROUNDING), (slot, v)
        assert np.all(v <= max(targets) + ROUNDING), (slot, v)
    high = np.maximum(start_speeds[2:], sc.SPEED_LIMIT)
    humans = speed[:, 2:]
    assert np.all(humans <= high + ROUNDING), humans
    assert np.all(humans >= HUMAN_MIN_SPEED - ROUNDING), humans


jitter_s = st.floats(-sc.HUMAN_S_JITTER, sc.HUMAN_S_JITTER, allow_subnormal=False)
jitter_v = st.floats(-sc.HUMAN_SPEED_JITTER, sc.HUMAN_SPEED_JITTER, allow_subnormal=False)


@settings(max_examples=100, deadline=None, database=None)
@given(case=st.integers(0, len(sc.CASES) - 1),
       ds=st.lists(jitter_s, min_size=sc.NUM_HUMANS, max_size=sc.NUM_HUMANS),
       dv=st.lists(jitter_v, min_size=sc.NUM_HUMANS, max_size=sc.NUM_HUMANS),
       sharing=st.booleans(),
       actions=st.lists(st.integers(0, len(sc.ACTIONS) - 1), min_size=STEPS, max_size=STEPS))
def test_random_episodes_stay_valid(case, ds, dv, sharing, actions):
    scenario = _scenario(case, sharing, ds, dv)
    _, start = ENV.reset_to(scenario)
    obs, states, reward, terminated, truncated, sender_reward = jax.device_get(
        _ROLLOUT(start, jnp.asarray(actions, jnp.int32)))

    # Finite: every state field (IDLE's trigger is inf by design), both rewards, the obs.
    for path, leaf in jax.tree_util.tree_flatten_with_path(states)[0]:
        name = jax.tree_util.keystr(path)
        if name == ".trigger_x":
            assert np.all(np.isfinite(leaf) | (scenario.intent == "IDLE")), name
        elif np.issubdtype(leaf.dtype, np.floating):
            assert np.all(np.isfinite(leaf)), name
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
    assert np.all(np.isfinite(sender_reward))
    c = sc.SENDER_REWARD
    assert np.all((sender_reward >= c.collision) & (sender_reward <= c.speed + 1e-6))
    np.testing.assert_allclose(states.sender_return, np.cumsum(sender_reward), atol=1e-4)

    # A crashed vehicle stays crashed. AV 2's reward is negative exactly at the steps at whose
    # end it is crashed (its speed term is in [0, 0.275], its collision term -5).
    crashed = states.vehicles.crashed
    assert np.all(crashed[1:] >= crashed[:-1])
    np.testing.assert_array_equal(sender_reward < 0, crashed[:, 1])

    check_speeds(states.vehicles.speed, crashed, np.asarray(scenario.speeds))

    # The episode ends by step 20: terminated or truncated, never both.
    done = terminated | truncated
    assert not np.any(terminated & truncated)
    assert done[-1] and int(np.argmax(done)) < STEPS
    assert np.all(states.step_count == np.arange(1, STEPS + 1))
