"""Unit tests of the DQN's parts: targets and loss, epsilon, replay buffer, config, network,
checkpoint, learning-curve binning. No environment is compiled here."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from train.agents.dqn import config as presets
from train.agents.dqn.buffer import Transition, buffer_add, buffer_init, buffer_sample
from train.agents.dqn.config import DQNConfig
from train.agents.dqn.losses import dqn_loss, linear_epsilon, td_targets
from train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from train.experiment import bin_metrics, chunk_length
from train.networks import flops_per_update, init_params, make_q_network

GAMMA = 0.9


def linear_q(params, obs):
    """A linear 'network' (B, 2) -> (B, 3), so that the expected loss is computed by hand."""
    return obs @ params["w"]


def hand_batch():
    """Three transitions: terminated, truncated (not terminated), ordinary."""
    return Transition(
        obs=jnp.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]),
        action=jnp.array([0, 2, 1], jnp.int32),
        reward=jnp.array([1.0, -0.5, 0.25]),
        next_obs=jnp.array([[0.0, 1.0], [1.0, 0.0], [2.0, 0.0]]),
        terminated=jnp.array([True, False, False]),
    )


# ------------------------------------------------------------------ targets and loss
def test_td_targets_bootstrap_through_truncation_not_termination():
    next_q = jnp.array([[5.0, 7.0, 1.0], [2.0, -1.0, 3.0], [0.5, 0.25, 0.0]])
    reward = jnp.array([1.0, -0.5, 0.25])
    terminated = jnp.array([True, False, False])  # row 1 is a time-limit truncation
    targets = td_targets(next_q, reward, terminated, GAMMA)
    np.testing.assert_allclose(targets, [1.0, -0.5 + GAMMA * 3.0, 0.25 + GAMMA * 0.5],
                               rtol=1e-6)


def test_dqn_loss_is_mean_huber_against_target_network():
    batch = hand_batch()
    online = {"w": jnp.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 4.0]])}
    target = {"w": jnp.array([[0.5, 0.0, 1.0], [2.0, -3.0, 0.0]])}
    loss, aux = dqn_loss(online, target, linear_q, batch, GAMMA, huber_delta=1.0)

    obs, next_obs = np.asarray(batch.obs), np.asarray(batch.next_obs)
    q = (obs @ np.asarray(online["w"]))[np.arange(3), np.asarray(batch.action)]
    next_v = (next_obs @ np.asarray(target["w"])).max(axis=1)
    targets = np.asarray(batch.reward) + GAMMA * next_v * (1 - np.asarray(batch.terminated))
    err = q - targets
    huber = np.where(np.abs(err) <= 1.0, 0.5 * err**2, np.abs(err) - 0.5)
    assert np.abs(err).max() > 1.0 and np.abs(err).min() < 1.0  # both Huber branches used
    np.testing.assert_allclose(aux["target"], targets, rtol=1e-6)
    np.testing.assert_allclose(aux["q"], q, rtol=1e-6)
    np.testing.assert_allclose(loss, huber.mean(), rtol=1e-6)


def test_dqn_loss_gradient_flows_to_online_only():
    batch = hand_batch()
    online = {"w": jnp.ones((2, 3))}
    target = {"w": jnp.full((2, 3), 2.0)}
    g_online, g_target = jax.grad(
        lambda o, t: dqn_loss(o, t, linear_q, batch, GAMMA)[0], argnums=(0, 1))(online, target)
    assert float(jnp.abs(g_target["w"]).sum()) == 0.0
    assert float(jnp.abs(g_online["w"]).sum()) > 0.0
    # Only the taken actions' columns receive gradient.
    taken = np.zeros((2, 3), bool)
    for o, a in zip(np.asarray(batch.obs), np.asarray(batch.action), strict=True):
        taken[o != 0, a] = True
    assert np.all(np.asarray(g_online["w"])[~taken] == 0.0)


def test_terminated_and_truncated_rows_differ_only_by_bootstrap():
    batch = hand_batch()
    params = {"w": jnp.array([[0.0, 1.0, 0.0], [1.0, 0.0, 2.0]])}
    flipped = dataclasses.replace(batch, terminated=~batch.terminated)
    _, aux = dqn_loss(params, params, linear_q, batch, GAMMA)
    _, aux_flipped = dqn_loss(params, params, linear_q, flipped, GAMMA)
    next_v = np.asarray((batch.next_obs @ params["w"]).max(axis=1))
    np.testing.assert_allclose(np.asarray(aux_flipped["target"]) - np.asarray(aux["target"]),
                               GAMMA * next_v * np.where(batch.terminated, 1, -1), rtol=1e-6)


# ------------------------------------------------------------------ epsilon
def test_linear_epsilon_matches_sb3_get_linear_fn():
    progress = jnp.array([0.0, 0.025, 0.05, 0.1, 0.1000001, 0.5, 1.0])
    eps = linear_epsilon(progress, 1.0, 0.05, 0.1)
    expected = [1.0, 1.0 - 0.25 * 0.95, 1.0 - 0.5 * 0.95, 0.05, 0.05, 0.05, 0.05]
    np.testing.assert_allclose(eps, expected, rtol=1e-5)


def test_paper_epsilon_reaches_final_at_four_thousand_steps():
    from test_train_toy_env import ChainEnv

    from train.agents.dqn.train import Trainer

    trainer = Trainer(presets.paper(), ChainEnv())
    eps = np.array([float(trainer.epsilon(jnp.int32(t))) for t in (0, 1000, 2000, 4000, 39999)])
    np.testing.assert_allclose(eps, [1.0, 1.0 - 0.25 * 0.95, 0.525, 0.05, 0.05], rtol=1e-5)
    # With 4 envs an iteration is 4 steps: the decay ends at iteration 1000.
    trainer4 = Trainer(presets.paper().replace(n_envs=4), ChainEnv())
    assert float(trainer4.epsilon(jnp.int32(500))) == pytest.approx(0.525, rel=1e-5)
    assert float(trainer4.epsilon(jnp.int32(1000))) == pytest.approx(0.05, rel=1e-5)


# ------------------------------------------------------------------ replay buffer
def _row(i: int, n_envs: int = 2, obs_dim: int = 3) -> Transition:
    return Transition(obs=jnp.full((n_envs, obs_dim), float(i)),
                      action=jnp.full((n_envs,), i, jnp.int32),
                      reward=jnp.full((n_envs,), float(i)),
                      next_obs=jnp.full((n_envs, obs_dim), float(i) + 0.5),
                      terminated=jnp.full((n_envs,), i % 2 == 0))


def test_buffer_wraps_around_and_overwrites_oldest_row():
    buffer = buffer_init(rows=3, n_envs=2, obs_dim=3)
    add = jax.jit(buffer_add)
    for i in range(5):
        buffer = add(buffer, _row(i))
    assert int(buffer.pos) == 2 and bool(buffer.full)
    # Rows 0, 1 were overwritten by items 3, 4; row 2 still holds item 2.
    np.testing.assert_array_equal(np.asarray(buffer.data.action[:, 0]), [3, 4, 2])
    np.testing.assert_array_equal(np.asarray(buffer.data.next_obs[:, 1, 0]), [3.5, 4.5, 2.5])
    np.testing.assert_array_equal(np.asarray(buffer.data.terminated[:, 0]), [False, True, True])
    assert int(buffer.num_filled_rows()) == 3


def test_buffer_samples_only_filled_rows_before_full():
    buffer = buffer_init(rows=10, n_envs=2, obs_dim=3)
    for i in range(1, 4):  # items 1, 2, 3 in rows 0, 1, 2
        buffer = buffer_add(buffer, _row(i))
    assert int(buffer.num_filled_rows()) == 3 and not bool(buffer.full)
    batch = buffer_sample(buffer, jax.random.key(0), 4096)
    values = set(np.asarray(batch.action).tolist())
    assert values == {1, 2, 3}  # never the empty (zero) rows
    # Each sampled transition is consistent across fields.
    np.testing.assert_array_equal(np.asarray(batch.obs[:, 0]), np.asarray(batch.reward))
    counts = np.bincount(np.asarray(batch.action), minlength=4)[1:]
    assert counts.min() > 4096 / 3 * 0.85  # uniform over the filled rows


def test_buffer_sample_draws_every_env_column():
    buffer = buffer_init(rows=2, n_envs=4, obs_dim=1)
    row = Transition(obs=jnp.arange(4.0)[:, None], action=jnp.arange(4, dtype=jnp.int32),
                     reward=jnp.zeros(4), next_obs=jnp.zeros((4, 1)),
                     terminated=jnp.zeros(4, bool))
    buffer = buffer_add(buffer, row)
    batch = buffer_sample(buffer, jax.random.key(1), 2000)
    assert set(np.asarray(batch.action).tolist()) == {0, 1, 2, 3}


# ------------------------------------------------------------------ config
def test_paper_preset_is_the_papers_hyperparameters():
    c = presets.paper()
    assert (c.hidden_sizes, c.learning_rate, c.buffer_size, c.learning_starts, c.batch_size,
            c.gamma, c.train_freq, c.gradient_steps, c.target_update_interval, c.total_steps,
            c.n_envs) == ((512, 512), 5e-4, 15_000, 1_000, 32, 0.95, 1, 1, 50, 40_000, 1)
    assert (c.exploration_fraction, c.exploration_initial_eps, c.exploration_final_eps,
            c.max_grad_norm) == (0.1, 1.0, 0.05, 10.0)
    # SB3: updates once num_timesteps > learning_starts, i.e. at steps 1001..40000.
    assert c.num_updates == 39_000 and c.target_every == 50 and c.buffer_rows == 15_000


def test_config_is_frozen_hashable_and_round_trips():
    c = presets.fast(32)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.batch_size = 1  # type: ignore[misc]
    assert hash(c) == hash(DQNConfig.from_dict(c.to_dict()))
    assert DQNConfig.from_dict(c.to_dict()) == c
    assert c.diff(c.replace(batch_size=64)) == {"batch_size": (c.batch_size, 64)}
    with pytest.raises(ValueError, match="unknown fields"):
        DQNConfig.from_dict({**c.to_dict(), "lr": 1.0})
    # files written before a field was added load with the value those runs had
    older = {k: v for k, v in c.to_dict().items() if k not in presets.ADDED_FIELDS}
    assert DQNConfig.from_dict(older) == c
    assert c.learning_rate_final is None  # no preset schedules the learning rate


def test_fast_preset_keeps_updates_and_target_rhythm_across_n_envs():
    small, ref, big = presets.fast(4), presets.fast(presets.FAST_N_ENVS), presets.fast(4096)
    assert small.num_iterations == ref.num_iterations == presets.FAST_ITERATIONS
    assert small.num_updates == ref.num_updates
    assert ref.gradient_steps == presets.FAST_GRADIENT_STEPS
    assert ref.target_every == presets.FAST_TARGET_EVERY
    assert ref.batch_size == big.batch_size == presets.FAST_BATCH_SIZE
    # 4096 envs: fewer, fatter iterations; about the same updates; the target copied after as
    # many updates as at 16 envs, inside the training call (an iteration holds several periods).
    assert big.num_iterations == presets.FAST_MIN_ITERATIONS
    assert big.total_steps >= ref.total_steps
    assert abs(big.num_updates - ref.num_updates) <= 0.05 * ref.num_updates
    period = presets.FAST_TARGET_EVERY * presets.FAST_GRADIENT_STEPS
    assert big.gradient_steps > period and big.target_update_gradient_steps == period
    assert ref.target_update_gradient_steps == small.target_update_gradient_steps == 0
    assert big.buffer_rows == presets.FAST_MIN_BUFFER_ROWS


@pytest.mark.parametrize("bad", [dict(batch_size=0), dict(gamma=1.5), dict(n_envs=0),
                                 dict(learning_starts=50_000), dict(hidden_sizes=()),
                                 dict(exploration_fraction=0.0), dict(total_steps=2.5)])
def test_config_rejects_bad_values(bad):
    with pytest.raises(ValueError):
        DQNConfig(**bad)


def test_derived_counts_follow_sb3_with_several_envs():
    c = DQNConfig(n_envs=8, total_steps=1000, learning_starts=100, target_update_interval=50,
                  buffer_size=1000, train_freq=2, gradient_steps=3)
    assert c.num_iterations == 125  # ceil(1000 / 8)
    assert c.target_every == 6  # 50 // 8
    assert c.buffer_rows == 125
    # Train at iterations t with (t + 1) * 8 > 100 and (t + 1) even: t + 1 in 14, 16, .., 124.
    assert c.num_updates == 3 * len(range(14, 126, 2))


# ------------------------------------------------------------------ network
def test_network_init_is_torch_default_uniform():
    net = make_q_network(5, (512, 512))
    params = init_params(net, jax.random.key(0), 29)["params"]
    for name, fan_in in (("Dense_0", 29), ("Dense_1", 512), ("Dense_2", 512)):
        bound = 1 / math.sqrt(fan_in)
        for leaf in (params[name]["kernel"], params[name]["bias"]):
            leaf = np.asarray(leaf)
            assert np.abs(leaf).max() <= bound
            if leaf.size >= 500:
                assert np.abs(leaf).max() > 0.99 * bound
    kernel = np.asarray(params["Dense_1"]["kernel"])
    assert kernel.std() == pytest.approx(1 / math.sqrt(512) / math.sqrt(3), rel=0.02)
    q = net.apply({"params": params}, jnp.zeros((7, 29)))
    assert q.shape == (7, 5)


def test_flops_per_update_near_the_quoted_72_mflop():
    assert flops_per_update(29, 5, (512, 512), 32) == pytest.approx(72e6, rel=0.03)


# ------------------------------------------------------------------ checkpoint
def _stacked_params(config: DQNConfig, runs: int, obs_dim=29, num_actions=5):
    net = make_q_network(num_actions, config.hidden_sizes)
    keys = jax.random.split(jax.random.key(3), runs)
    return jax.vmap(lambda k: init_params(net, k, obs_dim))(keys)


def test_checkpoint_round_trip(tmp_path):
    config = presets.fast(8)
    params = _stacked_params(config, 2)
    runs = [{"run": 0, "seed": 0, "sharing": True}, {"run": 1, "seed": 0, "sharing": False}]
    path = save_checkpoint(tmp_path / "ck.msgpack", config, params, runs, 29, 5)
    ck = load_checkpoint(path, config=config, obs_dim=29, num_actions=5)
    assert ck.config == config and list(ck.runs) == runs
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(ck.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jax.tree.leaves(ck.run_params(1))[0].shape == jax.tree.leaves(params)[0].shape[1:]


def test_checkpoint_of_another_config_or_shape_is_a_clear_error(tmp_path):
    config = presets.fast(8)
    params = _stacked_params(config, 1)
    runs = [{"run": 0, "seed": 0, "sharing": True}]
    path = save_checkpoint(tmp_path / "ck.msgpack", config, params, runs, 29, 5)
    with pytest.raises(CheckpointError, match="batch_size"):
        load_checkpoint(path, config=config.replace(batch_size=64))
    with pytest.raises(CheckpointError, match="obs_dim = 29"):
        load_checkpoint(path, obs_dim=30)
    # Parameters of a smaller network saved under this config: the shapes do not fit.
    small = _stacked_params(config.replace(hidden_sizes=(64, 64)), 1)
    bad = save_checkpoint(tmp_path / "bad.msgpack", config, small, runs, 29, 5)
    with pytest.raises(CheckpointError, match=r"Dense_1.*kernel.*\(1, 64, 64\).*\(1, 512, 512\)"):
        load_checkpoint(bad)
    (tmp_path / "junk.msgpack").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path / "junk.msgpack")


# ------------------------------------------------------------------ learning-curve bins
def test_bin_metrics_averages_per_episode_and_skips_empty_bins():
    t = 6
    metrics = {name: np.zeros((1, t)) for name in ("episodes", "return_sum", "length_sum",
                                                   "crashes", "merges", "loss", "q_mean",
                                                   "epsilon", "updates")}
    metrics["episodes"][0] = [0, 0, 2, 1, 0, 1]
    metrics["return_sum"][0] = [0, 0, 3.0, 1.5, 0, -1.0]
    metrics["crashes"][0] = [0, 0, 1, 0, 0, 1]
    metrics["updates"][0] = [0, 0, 0, 1, 2, 3]
    metrics["loss"][0] = [0, 0, 0, 0.5, 0.25, 0.75]
    rows = bin_metrics(metrics, env_steps_per_iteration=4, points=3)[0]
    assert [r["env_steps"] for r in rows] == [8, 16, 24]
    assert math.isnan(rows[0]["mean_return"]) and math.isnan(rows[0]["loss"])
    assert rows[1]["mean_return"] == pytest.approx(4.5 / 3)
    assert rows[1]["crash_rate"] == pytest.approx(1 / 3)
    assert rows[1]["loss"] == pytest.approx(0.5)  # only the iteration that updated
    assert rows[2]["loss"] == pytest.approx(0.5) and rows[2]["updates"] == 3


def test_chunk_length_prefers_divisors():
    assert chunk_length(40_000, 20) == 2000
    assert chunk_length(400, 20) == 20
    assert chunk_length(97, 10) == 10  # prime: no divisor near 10, a remainder chunk follows


# ------------------------------------------------------------------ bench
def test_bench_update_times_the_training_call():
    """`python -m train.agents.dqn.bench --update` runs the trainer's training call on its own
    (a smoke test: the timing itself depends on the machine)."""
    from train.agents.dqn.bench import timed_update

    out = timed_update(repeats=2, steps=2, runs=2)
    assert 0.0 < out["s_per_update"] <= out["s_per_update_median"]


def test_tune_fast_aggregates_standard_error_is_over_seeds():
    """The sweep's nominal figures per scenario: the mean over (seed, case) pairs, the standard
    error of the per-seed means, and the crashing pairs; checked on a hand-made evaluation."""
    from train.agents.dqn.tune_fast import aggregates

    returns = [[1.0, 3.0], [3.0, 5.0], [0.0, 0.0], [2.0, 2.0], [-1.0, -1.0]]
    crashed = [[False, True], [False, False], [True, True], [False, False], [True, False]]
    evaluation = {"runs": [{"seed": s, "sharing": sh} for s, sh in
                           ((0, True), (1, True), (0, False), (1, False), (2, False))],
                  "nominal": {"return": returns, "crashed": crashed}}
    out = aggregates(evaluation)
    assert out["sharing_nominal_return"] == 3.0  # per-seed means 2 and 4
    assert out["sharing_nominal_return_se"] == pytest.approx(1.0)  # std sqrt(2), 2 seeds
    assert out["sharing_nominal_crashes"] == 1
    assert out["no_sharing_nominal_return"] == pytest.approx(1 / 3)  # per seed 0, 2, -1
    assert out["no_sharing_nominal_return_se"] == pytest.approx(
        np.std([0.0, 2.0, -1.0], ddof=1) / math.sqrt(3))
    assert out["no_sharing_nominal_crashes"] == 3
