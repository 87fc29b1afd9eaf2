"""PQN (`train.agents.pqn`) on the stand-in `ChainEnv`: the Q(lambda) targets against a loop
written from their definition, determinism, independent seeds, chunked == whole, the
schedules, the best-policy selection, and that it learns."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_train_toy_env import LENGTH, STEP_COST, ChainEnv, ChainState

from train import agents
from train.agents.dqn.config import DQNConfig
from train.agents.pqn.config import PQNConfig
from train.agents.pqn.losses import q_lambda_targets
from train.agents.pqn.train import Hyper, Trainer, make_train
from train.batched import stack_trees
from train.episodes import greedy_gymnax_episode

CONFIG = PQNConfig(hidden_sizes=(32, 32), n_envs=8, rollout_steps=4, num_iterations=120,
                   epochs=2, minibatches=2, learning_rate=3e-3, learning_rate_final=0.0,
                   lam=0.7, exploration_fraction=0.3, select_every=20, select_starts=2)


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
    """Bitwise equal leaves (NaN, the metrics' "no selection score here", equals NaN)."""
    return all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def run_slice(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def lambda_returns_by_loop(reward, terminated, truncated, next_value, gamma, lam,
                           next_greedy=None):
    """The Q(lambda) return from its definition, per env: a lambda-weighted mixture of n-step
    returns inside each episode's part of the rollout, bootstrapped with max Q of the next
    state, with the rollout's end and a truncation bootstrapping fully (and, Watkins's, an
    exploratory next action)."""
    steps, envs = reward.shape
    out = np.zeros((steps, envs))
    for e in range(envs):
        later = 0.0
        for t in reversed(range(steps)):
            cut = next_greedy is not None and not next_greedy[t, e]
            if terminated[t, e]:
                g = reward[t, e]
            elif truncated[t, e] or t == steps - 1 or cut:
                g = reward[t, e] + gamma * next_value[t, e]
            else:
                g = reward[t, e] + gamma * ((1 - lam) * next_value[t, e] + lam * later)
            out[t, e] = g
            later = g
    return out


@pytest.mark.parametrize("lam", [0.0, 0.65, 1.0])
def test_q_lambda_targets_follow_their_definition(lam):
    rng = np.random.default_rng(0)
    steps, envs = 7, 5
    reward = rng.normal(size=(steps, envs)).astype(np.float32)
    next_value = rng.normal(size=(steps, envs)).astype(np.float32)
    ends = rng.random((steps, envs))
    terminated, truncated = ends < 0.15, (ends >= 0.15) & (ends < 0.3)
    got = q_lambda_targets(jnp.asarray(reward), jnp.asarray(terminated),
                           jnp.asarray(terminated | truncated), jnp.asarray(next_value),
                           jnp.float32(0.95), jnp.float32(lam))
    want = lambda_returns_by_loop(reward, terminated, truncated, next_value, 0.95, lam)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)


def test_watkins_trace_is_cut_after_exploratory_actions():
    rng = np.random.default_rng(1)
    steps, envs = 6, 4
    reward = rng.normal(size=(steps, envs)).astype(np.float32)
    next_value = rng.normal(size=(steps, envs)).astype(np.float32)
    terminated = rng.random((steps, envs)) < 0.1
    truncated = np.zeros_like(terminated)
    next_greedy = rng.random((steps, envs)) < 0.6
    got = q_lambda_targets(jnp.asarray(reward), jnp.asarray(terminated),
                           jnp.asarray(terminated), jnp.asarray(next_value), jnp.float32(0.95),
                           jnp.float32(0.8), jnp.asarray(next_greedy))
    want = lambda_returns_by_loop(reward, terminated, truncated, next_value, 0.95, 0.8,
                                  next_greedy)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)


def test_lambda_one_without_episode_ends_is_the_discounted_return_plus_bootstrap():
    reward = jnp.asarray([[1.0], [2.0], [3.0]])
    no = jnp.zeros((3, 1), bool)
    next_value = jnp.asarray([[10.0], [20.0], [30.0]])
    got = q_lambda_targets(reward, no, no, next_value, jnp.float32(0.5), jnp.float32(1.0))
    # G_2 = 3 + 0.5 * 30; G_1 = 2 + 0.5 G_2; G_0 = 1 + 0.5 G_1
    g2 = 3 + 0.5 * 30
    np.testing.assert_allclose(np.asarray(got)[:, 0], [1 + 0.5 * (2 + 0.5 * g2),
                                                       2 + 0.5 * g2, g2], rtol=1e-6)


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


def test_chunked_run_matches_one_call(env):
    """The CLI's chunks of the scan (`t0` traced) give the one-call run: the same keys, so the
    same episodes; the floats of two XLA programs agree to rounding (a short run: Adam's
    normalised steps let rounding-level differences on near-zero gradients grow to about one
    step per update, so over the preset-sized run above they reach ~1e-3)."""
    config = CONFIG.replace(num_iterations=8, select_every=4)
    keys = jnp.stack([jax.random.key(0), jax.random.key(1)])
    state, metrics = jax.device_get(jax.jit(jax.vmap(make_train(config, env)))(keys))
    batched = Trainer(config, env).batched()
    params = stack_trees([env.default_params] * 2)
    chunked = batched.init(keys, params)
    parts = []
    for t0 in range(0, config.num_iterations, 4):
        chunked, m = batched.run(chunked, t0, 4, params)
        parts.append(jax.device_get(m))
    joined = {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}
    np.testing.assert_array_equal(joined["episodes"], metrics["episodes"])
    np.testing.assert_array_equal(joined["crashes"], metrics["crashes"])
    for a, b in zip(jax.tree.leaves(jax.device_get(chunked.params)),
                    jax.tree.leaves(state.params), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)


def test_schedules_and_update_count(env, trained):
    _, _, state, metrics = trained
    c = CONFIG
    eps = metrics["epsilon"][0]
    decay = int(c.num_iterations * c.exploration_fraction)
    assert eps[0] == pytest.approx(c.exploration_initial_eps)
    assert np.all(np.diff(eps[:decay]) < 0)
    np.testing.assert_allclose(eps[decay:], c.exploration_final_eps)
    np.testing.assert_array_equal(metrics["updates"][0],
                                  c.updates_per_iteration * np.arange(1, c.num_iterations + 1))
    assert int(state.num_updates[0]) == c.num_updates
    trainer = Trainer(c, env)
    hyper = Hyper.of(c)
    assert float(trainer.learning_rate(jnp.int32(0), hyper)) == pytest.approx(c.learning_rate)
    assert float(trainer.learning_rate(jnp.int32(c.num_updates - 1), hyper)) == pytest.approx(
        c.learning_rate_final, abs=1e-9)
    # Every env's episodes are counted: each env steps rollout_steps times per iteration.
    assert metrics["episodes"][0].sum() <= c.n_envs * c.rollout_steps * c.num_iterations


def test_selection_keeps_the_best_scoring_parameters(env, trained):
    _, _, state, metrics = trained
    scores = metrics["select_score"][0]
    taken = ~np.isnan(scores)
    due = np.zeros(CONFIG.num_iterations, bool)
    due[CONFIG.select_every - 1::CONFIG.select_every] = True
    due[-1] = True
    np.testing.assert_array_equal(taken, due)
    assert metrics["best_score"][0, -1] == pytest.approx(np.max(scores[taken]))
    # The kept parameters score what was recorded for them (same starts: same iteration key).
    trainer = Trainer(CONFIG, env)
    best_t = int(np.flatnonzero(taken)[np.argmax(scores[taken])])
    rescored = trainer.selection_score(run_slice(state.result_params, 0),
                                       jax.random.fold_in(state.select_key[0], best_t),
                                       env.default_params)
    assert float(rescored) == pytest.approx(float(np.max(scores[taken])), abs=1e-5)


def test_without_selection_the_result_is_the_last_parameters(env):
    config = CONFIG.replace(select_every=0, num_iterations=4)
    state, metrics = jax.jit(make_train(config, env))(jax.random.key(3))
    assert leaves_equal(state.result_params, state.params)
    assert np.all(np.isnan(np.asarray(metrics["select_score"])))


def test_it_learns_the_chain(env, trained):
    _, _, state, metrics = trained
    trainer = Trainer(CONFIG, env)
    params = env.default_params
    for run in (0, 2):
        run_params = run_slice(state.result_params, run)
        for start in (0, 1):
            obs, env_state = env.reset_case(jax.random.key(0), start, params)
            episode = greedy_gymnax_episode(env, trainer.apply, run_params, obs, env_state, params,
                                     jax.random.key(1), 12)
            assert bool(episode["merged"]) and not bool(episode["crashed"])  # reached the goal
            assert int(episode["length"]) == LENGTH - 1 - start


@pytest.mark.parametrize("changes, message", [
    ({"minibatches": 3}, "must divide"),
    ({"n_envs": 0}, "n_envs must be >= 1"),
    ({"lam": 1.5}, r"\[0, 1\]"),
    ({"loss": "l1"}, "loss must be"),
    ({"select_every": -1}, ">= 0"),
])
def test_config_rejects_bad_values(changes, message):
    with pytest.raises(ValueError, match=message):
        CONFIG.replace(**changes)


def test_config_round_trips_through_its_dict():
    assert PQNConfig.from_dict(CONFIG.to_dict()) == CONFIG
    with pytest.raises(ValueError, match="not a PQN config"):
        PQNConfig.from_dict({**CONFIG.to_dict(), "algorithm": "dqn"})


def test_presets_at_the_two_measured_scales():
    small, large = agents.preset("pqn", 64), agents.preset("pqn", 4096)
    assert (small.rollout_steps, small.num_iterations, small.batch_size, small.num_updates,
            small.total_steps) == (4, 160, 256, 2560, 40_960)
    assert (large.rollout_steps, large.num_iterations, large.batch_size, large.num_updates,
            large.total_steps) == (1, 100, 512, 3200, 409_600)
    assert agents.preset("pqn").n_envs == 64
    assert isinstance(agents.preset("fast", 16), DQNConfig)
    assert agents.preset("paper") == DQNConfig(preset="paper")  # the paper preset, unchanged
    with pytest.raises(ValueError, match="unknown preset"):
        agents.preset("rainbow")


def test_total_steps_round_up_to_whole_iterations():
    config = agents.with_total_steps(agents.preset("pqn", 64), 1000)
    assert config.num_iterations == 4 and config.total_steps == 1024
    assert config.preset == "pqn"
    dqn = agents.with_total_steps(agents.preset("fast", 16), 1000)
    assert dqn.total_steps == 1000 and dqn.preset == "fast"


def test_configs_load_by_their_algorithm():
    for config in (agents.preset("pqn", 64), agents.preset("paper")):
        assert agents.config_from_dict(config.to_dict()) == config
    legacy = agents.preset("paper").to_dict()
    del legacy["algorithm"]  # config files written before PQN
    assert agents.config_from_dict(legacy) == agents.preset("paper")


# ------------------------------------------------------------------ planner demonstrations
def chain_demonstrations(env, action: int):
    """Two hand-made demonstrated episodes of the chain from cells 0 and 1, rows (2, 5):
    `action` 3 walks to the goal (the optimum; the episode from cell 1 ends a row early), 2
    stays put (never optimal)."""
    from train.demonstrations import Demonstrations

    def observe(position, time):
        return env.observe(ChainState(position=jnp.int32(position), time=jnp.int32(time),
                                      episode_return=jnp.float32(0.0)))

    steps = LENGTH - 1
    rows = {"obs": [], "next_obs": [], "reward": [], "terminated": [], "valid": []}
    for start, t in itertools.product((0, 1), range(steps)):
        position = start + t if action == 3 else start
        moved = position + 1 if action == 3 else position
        rows["obs"].append(observe(position, t))
        rows["next_obs"].append(observe(moved, t + 1))
        rows["reward"].append(-STEP_COST + (1.0 if moved == LENGTH - 1 else 0.0))
        rows["terminated"].append(moved == LENGTH - 1)
        rows["valid"].append(position < LENGTH - 1)
    rows = {name: np.array(value).reshape((2, steps) + np.shape(value[0]))
            for name, value in rows.items()}
    return Demonstrations(
        obs=jnp.asarray(rows["obs"], jnp.float32), action=jnp.full((2, steps), action),
        reward=jnp.asarray(rows["reward"], jnp.float32),
        terminated=jnp.asarray(rows["terminated"]), done=jnp.asarray(rows["terminated"]),
        next_obs=jnp.asarray(rows["next_obs"], jnp.float32), valid=jnp.asarray(rows["valid"]),
        returns=jnp.zeros((2,), jnp.float32), intent=jnp.zeros((2,), jnp.int32))


DEMO_CONFIG = CONFIG.replace(num_iterations=40, select_every=0, demo_starts=1, demo_batch=16,
                             demo_weight=5.0, demo_margin=0.5)


def test_demonstrations_make_their_scenarios_actions_greedy(env):
    # Without sharing the demonstrations stay put (action 2), with sharing they walk right (3):
    # each run learns its own scenario's, and the margin loss makes them greedy on their
    # states even where the rollouts say another action is better.
    pair = [chain_demonstrations(env, action) for action in (2, 3)]
    demos = jax.tree.map(lambda *xs: jnp.stack(xs), *pair)
    trainer = Trainer(DEMO_CONFIG, env, demonstrations=demos)
    params = stack_trees([env.default_params.replace(sharing=jnp.bool_(s)) for s in (False, True)])
    state, _ = jax.jit(jax.vmap(trainer.train))(
        jnp.stack([jax.random.key(5), jax.random.key(5)]), params)
    for run, demo in enumerate(pair):
        greedy = np.argmax(np.asarray(trainer.apply(run_slice(state.params, run), demo.obs)), -1)
        valid = np.asarray(demo.valid)
        assert np.all(greedy[valid] == np.asarray(demo.action)[valid]), (run, greedy)


def test_demonstrations_of_weight_zero_change_nothing(env):
    demos = jax.tree.map(lambda *xs: jnp.stack(xs),
                         *[chain_demonstrations(env, 2), chain_demonstrations(env, 2)])
    base = CONFIG.replace(num_iterations=10, select_every=0)
    plain, _ = jax.jit(make_train(base, env))(jax.random.key(2))
    weightless = Trainer(base.replace(demo_starts=1, demo_weight=0.0), env,
                         demonstrations=demos)
    state, _ = jax.jit(weightless.train)(jax.random.key(2))
    # The demonstrations' losses enter with weight 0: the same run, up to the float
    # reassociation of a differently fused program (measured: equal or within 1e-7).
    for a, b in zip(jax.tree.leaves(plain.params), jax.tree.leaves(state.params), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_planner_preset_is_the_pqn_preset_with_demonstrations():
    planner, plain = agents.preset("pqn-planner", 4096), agents.preset("pqn", 4096)
    assert planner.diff(plain) == {"demo_starts": (8, 0)}
    assert planner.preset == "pqn-planner"
    old = plain.to_dict()
    for name in ("demo_starts", "demo_batch", "demo_weight", "demo_margin"):
        del old[name]  # runs written before the demonstrations
    assert PQNConfig.from_dict(old) == plain


def test_run_demonstrations_put_their_scenarios_allowed_rows_first():
    # The rows each gradient step draws from: the run's scenario (sharing picks its half),
    # restricted to the intents its env params allow, valid rows first and counted.
    from jaxmerge import IntentMerge
    from jaxmerge import scenario as sc
    from jaxmerge.state import intents_mask
    from train.demonstrations import scenario_demonstrations

    env = IntentMerge()
    config = agents.preset("pqn-planner", 64)
    pair = scenario_demonstrations(config.demo_starts)  # the shipped ones: replayed, not searched
    trainer = Trainer(config, env, demonstrations=pair)
    params = env.default_params.replace(sharing=jnp.bool_(True),
                                        intents=jnp.asarray(intents_mask(["SLOWER"])))
    rows = trainer._run_demonstrations(trainer.init(jax.random.key(0), params).params,
                                       params, trainer.hyper)
    slower = np.asarray(pair.intent[1]) == sc.INTENT_ID["SLOWER"]
    valid = np.asarray(pair.valid[1])[slower]
    count = int(rows["count"])
    assert count == valid.sum() > 0
    kept = np.asarray(pair.obs[1])[slower][valid]  # (count, obs_dim), in episode order
    np.testing.assert_array_equal(np.asarray(rows["obs"][:count]), kept)
    np.testing.assert_array_equal(np.asarray(rows["action"][:count]),
                                  np.asarray(pair.action[1])[slower][valid])
