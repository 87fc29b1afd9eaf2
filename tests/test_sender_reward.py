"""AV 2's (the sender's) reward: its arithmetic, and how both simulators report it.

The expected values are written out by hand from `scenario.SenderRewardCoefficients`:
r2^s = 0.275 clip((v2 - 20) / (40 - 20), 0, 1), r2^c = -5 while AV 2 is crashed. Parity of the
two simulators' values over whole episodes is in `parity_tests/` (`sender_reward*` fields).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmerge import scenario as sc
from jaxmerge.env import IntentMerge
from jaxmerge.reference import IntentMergeEnv
from jaxmerge.reward import SENDER_TERM_NAMES, sender_reward_terms

ENV = IntentMerge()
A = sc.ACTION_ID

# (AV 2's speed m/s, crashed) -> (speed term, collision term), by hand.
CASES = [
    (15.0, False, 0.0, 0.0),  # below the range: clipped to 0 (a crashed AV 2 slows to 0)
    (20.0, False, 0.0, 0.0),
    (25.0, False, 0.06875, 0.0),  # 0.275 * 5 / 20
    (30.0, True, 0.1375, -5.0),  # 0.275 * 10 / 20; crashed
    (33.5, False, 0.185625, 0.0),  # 0.275 * 13.5 / 20
    (40.0, False, 0.275, 0.0),
    (45.0, True, 0.275, -5.0),  # above the range: clipped to 1
]
SPEEDS = np.array([c[0] for c in CASES])
CRASHED = np.array([c[1] for c in CASES])
EXPECTED_SPEED = np.array([c[2] for c in CASES])
EXPECTED_COLLISION = np.array([c[3] for c in CASES])


def test_coefficients_are_the_receivers_scale():
    """beta^s and beta^c of the paper (AV 1's), over AV 2's target-speed range."""
    assert sc.SENDER_REWARD.speed == sc.REWARD.speed == 0.275
    assert sc.SENDER_REWARD.collision == sc.REWARD.collision == -5.0
    assert (sc.SENDER_REWARD.v_min, sc.SENDER_REWARD.v_max) == (20.0, 40.0)
    assert (sc.SENDER_REWARD.v_min, sc.SENDER_REWARD.v_max) == (sc.AV2_TARGET_SPEEDS[0],
                                                              sc.AV2_TARGET_SPEEDS[-1])


def test_sender_reward_by_hand_numpy():
    for speed, crashed, expected_speed, expected_collision in CASES:
        terms = sender_reward_terms(np, speed=speed, crashed=crashed)
        assert tuple(terms) == SENDER_TERM_NAMES
        assert float(terms["speed"]) == pytest.approx(expected_speed, abs=1e-15), speed
        assert float(terms["collision"]) == expected_collision, speed
    # Batched: (7,) and broadcast over a leading axis (2, 7).
    terms = sender_reward_terms(np, speed=SPEEDS, crashed=CRASHED)
    np.testing.assert_allclose(terms["speed"], EXPECTED_SPEED, atol=1e-15)
    np.testing.assert_array_equal(terms["collision"], EXPECTED_COLLISION)
    terms = sender_reward_terms(np, speed=np.stack([SPEEDS, SPEEDS]),
                                crashed=np.stack([CRASHED, ~CRASHED]))
    assert terms["speed"].shape == terms["collision"].shape == (2, len(CASES))
    np.testing.assert_array_equal(terms["collision"][1], np.where(CRASHED, 0.0, -5.0))


def test_sender_reward_by_hand_jax():
    """jax.numpy (float32 here), eager and jitted, batched: the same values and shapes."""
    for fn in (sender_reward_terms, jax.jit(sender_reward_terms, static_argnums=0)):
        terms = fn(jnp, jnp.asarray(SPEEDS, jnp.float32), jnp.asarray(CRASHED))
        assert set(terms) == set(SENDER_TERM_NAMES)  # jit returns a dict's keys sorted
        assert terms["speed"].dtype == terms["collision"].dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(terms["speed"]), EXPECTED_SPEED, atol=1e-7)
        np.testing.assert_array_equal(np.asarray(terms["collision"]), EXPECTED_COLLISION)
    terms = sender_reward_terms(jnp, jnp.float32(33.5), jnp.asarray(False))
    assert terms["speed"].shape == () and float(terms["speed"]) == pytest.approx(0.185625)


# ------------------------------------------------------------------------------ JAX env
@pytest.fixture(scope="module")
def step():
    """jit(IntentMerge.step): its info holds transition's and the finished episode's totals."""
    return jax.jit(ENV.step)


def _check_step_info(state, info):
    """info's sender reward is `sender_reward_terms` of AV 2's speed and crash after the step."""
    expected = sender_reward_terms(np, float(state.speed[1]), bool(state.crashed[1]))
    assert set(info["sender_rewards"]) == set(SENDER_TERM_NAMES)
    for name in SENDER_TERM_NAMES:
        assert float(info["sender_rewards"][name]) == pytest.approx(float(expected[name]),
                                                                    abs=1e-6), name
    assert float(info["sender_reward"]) == pytest.approx(
        sum(float(v) for v in info["sender_rewards"].values()), abs=1e-6)


def test_jax_env_reports_the_sender_reward_and_its_return(step):
    """FASTER@190: AV 2 speeds up to 35 m/s after its trigger; the running sender_return is the
    sum of info['sender_reward']; the step that ends the episode reports it as
    episode_sender_return and the new episode starts from 0."""
    params = ENV.default_params
    _, state = ENV.reset_to(sc.Scenario.nominal("FASTER", 190.0))
    assert float(state.sender_return) == 0.0
    total, receiver_total, saw_faster = 0.0, 0.0, False
    for k in range(sc.MAX_EPISODE_STEPS):
        before = state
        _, state, reward, terminated, truncated, info = step(jax.random.key(k), state,
                                                             A["FASTER"], params)
        total += float(info["sender_reward"])
        receiver_total += float(reward)
        if terminated or truncated:
            assert float(info["episode_sender_return"]) == pytest.approx(total, abs=1e-4)
            assert float(info["episode_return"]) == pytest.approx(receiver_total, abs=1e-4)
            assert float(state.sender_return) == 0.0 and int(state.step_count) == 0
            break
        _check_step_info(state, info)
        assert float(state.sender_return) == pytest.approx(
            float(before.sender_return) + float(info["sender_reward"]), abs=1e-6)
        saw_faster |= float(state.speed[1]) > 31.0
    else:
        pytest.fail("the episode did not end within 20 policy steps")
    assert saw_faster  # the speed term moved above its value at 30 m/s


def test_jax_env_pays_the_collision_term_while_av2_is_crashed(step):
    """A crashed AV 2 (set by hand) earns -5 plus its decaying speed term at every step; the
    episode goes on (docs/scenario.md: AV 2's crash alone does not end it)."""
    params = ENV.default_params
    _, state = ENV.reset_to(sc.Scenario.nominal("IDLE"))
    state = state.replace(vehicles=state.vehicles.replace(
        crashed=state.vehicles.crashed.at[1].set(True)))
    for k in range(3):
        _, state, reward, terminated, truncated, info = step(jax.random.key(k), state,
                                                             A["IDLE"], params)
        assert not (terminated or truncated) and bool(state.crashed[1])
        assert float(info["sender_rewards"]["collision"]) == -5.0
        assert float(info["rewards"]["collision"]) == 0.0  # AV 1's reward does not see it
        _check_step_info(state, info)
    # A crashed vehicle brakes at -speed per second (`clip_actions`): from 30 m/s to
    # 30 (14/15)^15 = 10.6 m/s in the first step, below the range, so the speed terms are 0.
    assert float(state.speed[1]) < 20.0
    assert float(state.sender_return) == pytest.approx(3 * -5.0, abs=1e-6)


# ------------------------------------------------------------------------------ reference
def test_reference_reports_the_sender_reward_from_its_vehicle():
    env = IntentMergeEnv(scenario=sc.Scenario.nominal("FASTER", 190.0))
    env.reset(seed=0)
    for k in range(8):
        if k == 6:
            env.sender.crashed = True  # by hand: the collision term appears at once
        *_, info = env.step(A["IDLE"])
        expected = sender_reward_terms(np, env.sender.speed, env.sender.crashed)
        assert info["sender_rewards"] == {name: float(expected[name])
                                          for name in SENDER_TERM_NAMES}
        assert info["sender_reward"] == sum(info["sender_rewards"].values())
        assert isinstance(info["sender_reward"], float)
        assert info["sender_rewards"]["collision"] == (-5.0 if k >= 6 else 0.0)
    assert info["av2_crashed"]
