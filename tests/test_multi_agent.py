"""`MultiAgentMerge`'s functional API: shapes with agents leading, vmap, one trace, auto-reset,
masks, the observation's intent columns. Parity with highway-env: parity_tests/."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import LAYOUTS
from jaxmerge.observation import OBS_FEATURES

ENV = MultiAgentMerge(LAYOUTS["two_by_two"])
K, M, V = 2, 2, ENV.layout.observed_vehicles
BATCH = 3


@pytest.fixture(scope="module")
def batched():
    reset = jax.jit(jax.vmap(ENV.reset, in_axes=(0, None)))
    def batched_step(keys, state, actions, params):
        return jax.vmap(ENV.step, in_axes=(0, 0, 0, None))(keys, state, actions, params)

    step = jax.jit(chex.assert_max_traces(batched_step, n=1))
    avail = jax.jit(jax.vmap(ENV.avail_actions))
    return reset, step, avail


def test_shapes_under_vmap(batched):
    reset, step, avail = batched
    params = ENV.default_params
    keys = jax.random.split(jax.random.key(0), BATCH)
    obs, state = reset(keys, params)
    assert obs.shape == (BATCH, K, V, OBS_FEATURES) and obs.dtype == jnp.float32
    assert state.vehicles.position.shape == (BATCH, ENV.layout.num_vehicles, 2)
    assert state.intent.shape == (BATCH, M)
    mask = avail(state)
    assert mask.shape == (BATCH, K, len(sc.ACTIONS)) and mask.dtype == jnp.bool_
    assert bool(mask[..., sc.ACTION_ID["IDLE"]].all())
    actions = jnp.ones((BATCH, K), jnp.int32)
    obs, state, reward, terminated, truncated, info = step(keys, state, actions, params)
    assert reward.shape == terminated.shape == truncated.shape == (BATCH, K)
    assert info["sender_reward"].shape == (BATCH, M)
    assert info["done"].shape == (BATCH,)
    chex.assert_tree_all_finite((obs, reward))
    step(keys, state, actions, params)  # a second call does not re-trace


def test_different_keys_give_different_starts(batched):
    reset, _, _ = batched
    _, state = reset(jax.random.split(jax.random.key(1), BATCH), ENV.default_params)
    position = np.asarray(state.vehicles.position)
    assert not np.allclose(position[0], position[1])


def test_auto_reset_after_the_time_limit(batched):
    reset, step, _ = batched
    params = ENV.default_params
    keys = jax.random.split(jax.random.key(2), BATCH)
    _, state = reset(keys, params)
    hold = jnp.full((BATCH, K), sc.ACTION_ID["SLOWER"], jnp.int32)  # stay on the ramp
    done = np.zeros(BATCH, bool)
    for t in range(sc.MAX_EPISODE_STEPS):
        keys = jax.vmap(lambda k, t=t: jax.random.fold_in(k, t))(keys)
        _, state, _, terminated, truncated, info = step(keys, state, hold, params)
        done |= np.asarray(info["done"])
        if np.asarray(info["done"]).all():
            break
    assert done.all()
    assert (np.asarray(state.step_count) <= sc.MAX_EPISODE_STEPS).all()


def test_sharing_fills_the_senders_rows_only():
    env = MultiAgentMerge(LAYOUTS["one_by_three"])
    episode = env.layout.nominal(("SLOWER",), (190.0,), sharing=True)
    obs, state = env.reset_to(episode)
    obs = np.asarray(obs)
    columns = obs[..., 5:]
    assert (columns[:, 0] == 0).all()  # a receiver's own row
    vector = np.array(sc.INTENT_VECTORS["SLOWER"], np.float32)
    rows = columns.reshape(-1, 5)
    assert all((r == 0).all() or (r == vector).all() for r in rows)
    assert any((r == vector).all() for r in rows)
    off = env.observe(state.replace(sharing=jnp.asarray(False)))
    assert (np.asarray(off)[..., 5:] == 0).all()
    np.testing.assert_array_equal(np.asarray(off)[..., :5], obs[..., :5])


def test_receiver_on_the_ramp_cannot_change_lane_and_faster_is_masked_at_the_top():
    env = MultiAgentMerge(LAYOUTS["paper"])
    _, state = env.reset_to(env.layout.nominal(("IDLE",)))
    mask = np.asarray(env.avail_actions(state))[0]
    assert not mask[sc.ACTION_ID["LANE_LEFT"]] and not mask[sc.ACTION_ID["LANE_RIGHT"]]
    assert mask[sc.ACTION_ID["FASTER"]] and not mask[sc.ACTION_ID["SLOWER"]]  # at 20 m/s


def test_a_layout_without_senders_and_one_with_fixed_intents():
    from jaxmerge.layout import PAPER, Layout, Sender

    quiet = Layout("quiet", receivers=PAPER.receivers, senders=(), humans=PAPER.humans)
    env = MultiAgentMerge(quiet)
    obs, state = env.reset(jax.random.key(0), env.default_params)
    assert obs.shape == (1, V, OBS_FEATURES) and state.intent.shape == (0,)
    obs, state, reward, *_ , info = env.transition(state, jnp.array([sc.ACTION_ID["IDLE"]]))
    assert reward.shape == (1,) and info["sender_reward"].shape == (0,)
    assert (np.asarray(obs)[..., 5:] == 0).all()

    fixed = Layout("fixed", receivers=PAPER.receivers,
                   senders=(Sender(*sc.AV2_START, intent="SLOWER", trigger=190.0),),
                   humans=PAPER.humans)
    env = MultiAgentMerge(fixed)
    for seed in range(3):
        _, state = env.reset(jax.random.key(seed), env.default_params)
        assert int(state.intent[0]) == sc.INTENT_ID["SLOWER"]
        assert float(state.trigger_x[0]) == 190.0


def test_start_episode_is_the_jittered_start_as_an_episode():
    """`start_episode` is `jittered_start`'s start as a `layout.Episode` (what highway-env's
    reference replays): `reset_to` of it gives the jitted start's vehicles up to float32
    rounding of the positions (XLA sums the jitted start in another order: 1 ulp, at most
    3.1e-5 m over 200 starts, measured; the tolerance is 6x that, far below a car length)
    and the same speeds (equal in all 200), and without jitter it is the layout's nominal
    episode."""
    intents, triggers = ("LANE_LEFT", "FASTER"), (250.0, 190.0)
    ids = jnp.array([sc.INTENT_ID[name] for name in intents])
    params = ENV.default_params
    start = jax.jit(ENV.jittered_start)
    nominal = ENV.layout.nominal(intents, triggers, sharing=True)
    for seed in range(4):
        key = jax.random.key(seed)
        episode = ENV.start_episode(key, intents, triggers, sharing=True)
        assert episode.longitudinal != nominal.longitudinal  # the humans are jittered
        _, want = start(key, ids, jnp.array(triggers), params)
        _, got = ENV.reset_to(episode)
        np.testing.assert_allclose(got.vehicles.position, want.vehicles.position, atol=2e-4)
        np.testing.assert_array_equal(got.vehicles.speed, want.vehicles.speed)
        np.testing.assert_array_equal(got.vehicles.lane, want.vehicles.lane)
        np.testing.assert_array_equal(got.intent, want.intent)
        np.testing.assert_array_equal(got.trigger_x, want.trigger_x)
    assert ENV.start_episode(key, intents, triggers, True, jitter=False) == nominal
