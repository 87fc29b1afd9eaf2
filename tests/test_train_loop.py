"""The DQN loop on the stand-in `ChainEnv`: determinism, independent seeds, chunked == whole,
SB3's timing of targets / updates / exploration, stored transitions, and that it learns."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train_toy_env import LENGTH, MAX_STEPS, TRAP, ChainEnv

from train.agents.dqn.config import DQNConfig
from train.agents.dqn.train import Hyper, Trainer, learning_rate_at, make_train
from train.batched import stack_trees
from train.episodes import greedy_gymnax_episode

CONFIG = DQNConfig(hidden_sizes=(64, 64), learning_rate=1e-3, buffer_size=2000,
                   learning_starts=200, batch_size=32, gamma=0.95, train_freq=1,
                   gradient_steps=1, target_update_interval=40, total_steps=2400, n_envs=4)
CHUNK = 150


@pytest.fixture(scope="module")
def env():
    return ChainEnv()


@pytest.fixture(scope="module")
def trained(env):
    """Seeds [0, 0, 1] trained by the one-call `jit(vmap(train))`."""
    train = jax.jit(jax.vmap(make_train(CONFIG, env)))
    keys = jnp.stack([jax.random.key(0), jax.random.key(0), jax.random.key(1)])
    state, metrics = train(keys)
    return train, keys, jax.device_get(state), jax.device_get(metrics)


def leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def run_slice(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def test_same_seed_same_result(trained):
    train, keys, state, metrics = trained
    assert leaves_equal(run_slice(state.params, 0), run_slice(state.params, 1))
    assert leaves_equal(run_slice(metrics, 0), run_slice(metrics, 1))
    again_state, again_metrics = jax.device_get(train(keys))
    assert leaves_equal(again_state.params, state.params)
    assert leaves_equal(again_metrics, metrics)


def test_different_seeds_different_results(trained):
    _, _, state, metrics = trained
    for a, b in zip(jax.tree.leaves(run_slice(state.params, 0)),
                    jax.tree.leaves(run_slice(state.params, 2)), strict=True):
        assert not np.allclose(a, b)
    assert not np.array_equal(metrics["return_sum"][0], metrics["return_sum"][2])


def test_each_run_has_independent_key_streams(env):
    trainer = Trainer(CONFIG, env)
    states = jax.jit(jax.vmap(trainer.init))(jnp.stack([jax.random.key(0), jax.random.key(1)]))
    streams = [jax.random.key_data(k) for k in (states.explore_key, states.sample_key,
                                                 states.env_key)]
    for run in range(2):
        rows = {tuple(np.asarray(s[run]).tolist()) for s in streams}
        assert len(rows) == 3  # explore, sample, env differ within a run
    for s in streams:
        assert not np.array_equal(s[0], s[1])  # and across seeds
    first = jax.tree.leaves(states.params)[0]
    assert not np.allclose(first[0], first[1])  # initialisations differ


def test_chunked_run_matches_one_call_and_compiles_once(env, trained):
    _, keys, state, metrics = trained
    trainer = Trainer(CONFIG, env)
    run = chex.assert_max_traces(trainer.run, n=1)
    run_chunk = jax.jit(jax.vmap(run, in_axes=(0, None, None, 0)), static_argnums=(2,))
    params = stack_trees([env.default_params] * 3)
    s = jax.jit(jax.vmap(trainer.init))(keys, params)
    chunks = []
    assert CONFIG.num_iterations % CHUNK == 0
    for t0 in range(0, CONFIG.num_iterations, CHUNK):
        s, m = run_chunk(s, jnp.int32(t0), CHUNK, params)
        chunks.append(jax.device_get(m))
    chunked = {k: np.concatenate([c[k] for c in chunks], axis=1) for k in metrics}
    # XLA compiles the loop body of the two programs separately, so floats may differ in the
    # last bits; the trajectories (episodes, lengths, crashes) must be the same.
    for a, b in zip(jax.tree.leaves(jax.device_get(s.params)), jax.tree.leaves(state.params),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    for name in ("episodes", "length_sum", "crashes", "merges", "updates", "epsilon"):
        np.testing.assert_array_equal(chunked[name], metrics[name])
    np.testing.assert_allclose(chunked["return_sum"], metrics["return_sum"], atol=1e-5)


def test_updates_targets_and_exploration_follow_sb3_timing(env, trained):
    _, _, _, metrics = trained
    n = CONFIG.n_envs
    updates = metrics["updates"][0]
    first = CONFIG.learning_starts // n  # first t with (t + 1) * n > learning_starts
    assert updates[first - 1] == 0 and updates[first] == 1
    assert updates[-1] == CONFIG.num_updates
    eps = metrics["epsilon"][0]
    assert np.all(eps[:first] == 1.0)  # random actions before learning_starts
    assert eps[-1] == pytest.approx(CONFIG.exploration_final_eps)

    # Target copies: after step t, target == the params before step t's update iff
    # (t + 1) % target_every == 0, else the previous target.
    trainer = Trainer(CONFIG, env)
    step = jax.jit(trainer.step)
    state = trainer.init(jax.random.key(5))
    k = CONFIG.target_every
    for t in range(first + 2 * k + 3):
        before = state
        state, _ = step(state, jnp.int32(t))
        if (t + 1) % k == 0:
            assert leaves_equal(state.target_params, before.params)
        else:
            assert leaves_equal(state.target_params, before.target_params)
        if t >= first:
            assert not leaves_equal(state.params, before.params)


def test_soft_target_update_is_sb3_polyak_update(env):
    """With tau < 1, each target update moves the target a share tau toward the online
    parameters (SB3 `polyak_update`: target * (1 - tau) + online * tau), at the same steps as
    the copies; between them the target stays."""
    tau = 0.25
    config = CONFIG.replace(tau=tau)
    trainer = Trainer(config, env)
    step = jax.jit(trainer.step)
    state = trainer.init(jax.random.key(5))
    k = config.target_every
    first = config.learning_starts // config.n_envs
    moved = 0
    for t in range(first + 2 * k + 1):
        before = state
        state, _ = step(state, jnp.int32(t))
        if (t + 1) % k == 0:
            expected = jax.tree.map(lambda online, target: target * (1 - tau) + online * tau,
                                    before.params, before.target_params)
            for got, want in zip(jax.tree.leaves(state.target_params),
                                 jax.tree.leaves(expected), strict=True):
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-7)  # float32 rounding
            moved += not leaves_equal(before.params, before.target_params)
        else:
            assert leaves_equal(state.target_params, before.target_params)
    assert moved >= 2  # the online network had moved away from the target: a real average


def test_configs_differing_in_tau_do_not_share_a_program():
    """`tau` is read when the loop is traced, so it is part of the key under which
    `train.experiment` reuses compiled programs; traced numbers (the learning rates) are not."""
    assert CONFIG.replace(tau=0.5).static_key() != CONFIG.static_key()
    assert CONFIG.replace(learning_rate=3e-3, learning_rate_final=0.0).static_key() == \
        CONFIG.static_key()


def test_tau_must_be_a_share():
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="tau"):
            CONFIG.replace(tau=bad)


def test_learning_rate_schedule_is_sb3_linear_fn():
    """`learning_rate_final` gives SB3's `get_linear_fn(start, end, 1.0)` at the progress
    num_timesteps / total_timesteps after iteration t's env step; None keeps the rate exactly."""
    start, end = 1e-3, 1e-4
    scheduled = Hyper.of(CONFIG.replace(learning_rate=start, learning_rate_final=end))
    constant = Hyper.of(CONFIG.replace(learning_rate=start))
    n, total = CONFIG.n_envs, CONFIG.total_steps
    for t in (0, 1, 57, total // n - 1, total // n + 3):
        progress = min((t + 1) * n / total, 1.0)  # SB3: 1 - progress_remaining
        want = start + progress * (end - start)
        got = float(learning_rate_at(jnp.int32(t), n, scheduled))
        assert got == pytest.approx(want, rel=1e-6)  # float32
        assert float(learning_rate_at(jnp.int32(t), n, constant)) == np.float32(start)
    with pytest.raises(ValueError, match="learning_rate_final"):
        CONFIG.replace(learning_rate_final=-1e-4)


def test_scheduled_rate_scales_the_first_adam_step(env):
    """The trainer uses the scheduled rate: Adam's first step is lr * g / (|g| + eps), so from
    the same state and batch the scheduled run's first update is the constant run's times
    lr_t / lr, element by element."""
    config = CONFIG.replace(learning_rate_final=0.0)
    t = config.learning_starts // config.n_envs  # the first training call
    deltas = []
    for c in (CONFIG, config):
        trainer = Trainer(c, env)
        step = jax.jit(trainer.step)
        state = trainer.init(jax.random.key(3))
        for i in range(t):
            state, _ = step(state, jnp.int32(i))
        before = state.params
        state, _ = step(state, jnp.int32(t))
        assert int(state.num_updates) == c.gradient_steps
        deltas.append(jax.tree.map(lambda a, b: np.asarray(a - b, np.float64), state.params,
                                   before))
    ratio = 1.0 - (t + 1) * config.n_envs / config.total_steps  # lr_t / lr
    compared = 0
    for const, sched in zip(jax.tree.leaves(deltas[0]), jax.tree.leaves(deltas[1]),
                            strict=True):
        moved = np.abs(const) > 0.1 * CONFIG.learning_rate
        compared += int(moved.sum())
        # float32: the parameters are ~0.1 and these steps > 1e-4, so each delta carries the
        # rounding of a parameter, < 1e-8, i.e. < 1e-4 of the step
        np.testing.assert_allclose(sched[moved], ratio * const[moved], rtol=1e-3)
    assert compared > 1000  # of the 6,405 parameters (the chain's unused inputs get no step)


@pytest.mark.parametrize("every, steps", [(3, 3), (6, 3), (4, 6)])
def test_target_copies_counted_in_gradient_steps(env, every, steps):
    """With `target_update_gradient_steps`, the target is the online network as it was after
    each multiple of `every` updates, counted across training calls."""
    config = CONFIG.replace(gradient_steps=steps, target_update_gradient_steps=every)
    trainer = Trainer(config, env)
    step = jax.jit(trainer.step)
    state = trainer.init(jax.random.key(5))
    first = config.learning_starts // config.n_envs
    for t in range(first + 4):
        before = state
        state, _ = step(state, jnp.int32(t))
        done = int(state.num_updates)
        if t < first:  # no update yet: the target is the initial network
            assert leaves_equal(state.target_params, state.params)
        elif done % every == 0:  # the last update of this call was a multiple of every
            assert leaves_equal(state.target_params, state.params)
        elif done // every == (done - steps) // every:  # no multiple inside this call
            assert leaves_equal(state.target_params, before.target_params)
        else:  # a copy inside the call, then more updates
            assert not leaves_equal(state.target_params, before.target_params)
            assert not leaves_equal(state.target_params, state.params)


def test_stored_transitions_keep_final_obs_and_only_termination_as_done(trained):
    """Time (obs[LENGTH] * MAX_STEPS) must advance by one from obs to next_obs in every stored
    transition: a finished episode's s' is its last obs, not the reset's. Truncations are not
    stored as terminated; goals and crashes are."""
    _, _, state, _ = trained
    data = run_slice(state.buffer.data, 2)
    assert bool(state.buffer.full[2])
    obs, next_obs = data.obs.reshape(-1, 29), data.next_obs.reshape(-1, 29)
    terminated, action = data.terminated.reshape(-1), data.action.reshape(-1)
    time, next_time = obs[:, LENGTH] * MAX_STEPS, next_obs[:, LENGTH] * MAX_STEPS
    np.testing.assert_allclose(next_time, time + 1, atol=1e-5)
    truncated = np.isclose(next_time, MAX_STEPS) & ~terminated
    at_goal = next_obs[:, LENGTH - 1] == 1.0
    crashed = (action == 0) & (obs[:, TRAP] == 1.0)
    assert truncated.sum() > 0 and at_goal.sum() > 0 and crashed.sum() > 0
    np.testing.assert_array_equal(terminated, at_goal | crashed)


def test_it_learns_the_chain(env, trained):
    _, _, state, metrics = trained
    trainer = Trainer(CONFIG, env)
    params = run_slice(state.params, 2)

    @jax.jit
    def evaluate(params, keys):
        obs, st = jax.vmap(env.reset, in_axes=(0, None))(keys, env.default_params)
        return jax.vmap(lambda o, s, k: greedy_gymnax_episode(env, trainer.apply, params, o, s,
                                                       env.default_params, k, MAX_STEPS))(
            obs, st, keys)

    keys = jax.random.split(jax.random.key(11), 64)
    greedy = jax.device_get(evaluate(params, keys))
    untrained = jax.device_get(evaluate(trainer.init(jax.random.key(2)).params, keys))
    best = 1.0 - STEP_COST_FOR(LENGTH - 1)  # from cell 0: LENGTH - 1 steps right
    assert greedy["return"].mean() >= best - 1e-4
    assert not greedy["crashed"].any() and greedy["merged"].all()
    assert untrained["return"].mean() < best - 0.3
    # The training curve rises: the last tenth beats the random warm-up.
    ep, ret = metrics["episodes"][2], metrics["return_sum"][2]
    tenth = len(ep) // 10
    assert ret[-tenth:].sum() / ep[-tenth:].sum() > ret[:tenth].sum() / ep[:tenth].sum() + 0.3


def STEP_COST_FOR(steps: int) -> float:  # noqa: N802 - reads as the env's constant
    from test_train_toy_env import STEP_COST

    return STEP_COST * steps
