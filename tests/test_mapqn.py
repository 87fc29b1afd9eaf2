"""The multi-agent PQN (`train.agents.mapqn`): masked actions, the independent and VDN
targets and the VDN loss against loops written from their definitions, determinism and
independent seeds, a tiny run on `two_by_two` over 2 seeds x 2 scenarios in one vmapped
program, its greedy evaluation (who crashed included) and the same policies replayed in
highway-env, and that both mixers learn a stand-in two-agent chain whose receivers need
their agent id (the mixers differ only in targets and loss, which do not depend on the
env: one compiled `two_by_two` run keeps the file's time down)."""

from __future__ import annotations

import json

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_pqn import lambda_returns_by_loop, leaves_equal, run_slice

from jaxmerge import scenario as sc
from train import agents, dqn
from train.agents.mapqn.config import MAPQNConfig
from train.agents.mapqn.evaluate import summarise
from train.agents.mapqn.losses import mixed_loss, mixed_targets
from train.agents.mapqn.reference import policy_inputs, reference_episodes
from train.agents.mapqn.train import Trainer, make_train
from train.batched import stack_trees
from train.checkpoint import load_checkpoint
from train.episodes import PER_EPISODE, PER_RECEIVER, Evaluator, available_actions, greedy_episode

TINY = MAPQNConfig(layout="two_by_two", hidden_sizes=(32, 32), n_envs=16, rollout_steps=4,
                   num_iterations=3, epochs=1, minibatches=2, replay_rollouts=2)
SEEDS, SHARING = (0, 1, 0, 1), (True, True, False, False)  # runs: seed x scenario


# ------------------------------------------------------------------ a tiny layout run
@pytest.fixture(scope="module")
def tiny():
    """`TINY` on `two_by_two`, 4 runs (seeds 0, 1 x sharing on, off) in one program."""
    trainer = Trainer(TINY)
    env_params = stack_trees([trainer.env.default_params.replace(sharing=jnp.asarray(s))
                              for s in SHARING])
    keys = jnp.stack([jax.random.key(s) for s in SEEDS])
    train = jax.jit(jax.vmap(make_train(TINY)))
    state, metrics = jax.device_get(train(keys, env_params))
    return trainer, train, keys, env_params, state, metrics


# ------------------------------------------------------------------ masks
def test_masked_actions_are_never_chosen(tiny):
    """In a `two_by_two` state of the tiny run (a receiver on the ramp: no lane to its
    right, LANE_LEFT out of reach before the merge lane), the unavailable actions get the
    largest Q-values, yet neither the greedy nor any of 4096 random actions is one; inactive
    receivers IDLE."""
    trainer, state = tiny[0], tiny[4]
    env = trainer.env
    avails = np.asarray(jax.jit(jax.vmap(env.avail_actions))(run_slice(state.env_state, 0)))
    avail = avails[np.argmax((~avails).sum(axis=(1, 2)))]  # (K, 5), the most masked env
    assert not avail.all() and avail.any(axis=-1).all()
    n = 4096
    q = jnp.asarray(np.where(avail, 0.0, 10.0) + np.arange(5) * 0.1, jnp.float32)
    q, avail_n = jnp.broadcast_to(q, (n, *q.shape)), jnp.broadcast_to(avail, (n, *avail.shape))
    active = jnp.ones((n, env.num_agents), bool)
    act = jax.jit(trainer.act)
    for epsilon in (0.0, 1.0):
        action, greedy = act(q, avail_n, active, jnp.full((n,), epsilon), jax.random.key(1))
        action = np.asarray(action)
        assert np.take_along_axis(avail_n, action[..., None], axis=-1).all()
        if epsilon == 0.0:  # the best available action: the highest index among them
            want = np.array([np.flatnonzero(row).max() for row in avail])
            np.testing.assert_array_equal(action, np.broadcast_to(want, action.shape))
            assert np.asarray(greedy).all()
        else:  # uniform over the available ones: each drawn, about equally
            for k in range(env.num_agents):
                counts = np.bincount(action[:, k], minlength=5)
                assert (counts[~avail[k]] == 0).all()
                assert counts[avail[k]].min() > 0.8 * n / avail[k].sum()
    inactive = act(q, avail_n, ~active, jnp.ones((n,)), jax.random.key(2))[0]
    assert (np.asarray(inactive) == sc.ACTION_ID["IDLE"]).all()


# ------------------------------------------------------------------ targets and loss
def hand_made_rollout(seed: int, steps: int = 7, envs: int = 3, k: int = 3):
    """Per-receiver flags with the env's structure: a receiver is terminal when it crashes or
    arrives; the episode terminates when one crashes or all have arrived, or is truncated;
    a terminal receiver is inactive until its episode ends."""
    rng = np.random.default_rng(seed)
    reward = rng.normal(size=(steps, envs, k)).astype(np.float32)
    next_value = rng.normal(size=(steps, envs, k)).astype(np.float32)
    arrive = rng.random((steps, envs, k)) < 0.2
    crash = rng.random((steps, envs, k)) < 0.05
    truncate = rng.random((steps, envs)) < 0.1
    active = np.ones((steps, envs, k), bool)
    terminated = np.zeros((steps, envs, k), bool)
    truncated = np.zeros((steps, envs, k), bool)
    ep_terminated, ep_done = np.zeros((steps, envs), bool), np.zeros((steps, envs), bool)
    now = np.ones((envs, k), bool)
    arrived = np.zeros((envs, k), bool)
    for t in range(steps):
        active[t] = now
        arrived = arrived | (arrive[t] & now)
        crashed = crash[t] & now
        ep_terminated[t] = crashed.any(axis=-1) | arrived.all(axis=-1)
        ep_done[t] = ep_terminated[t] | truncate[t]
        terminated[t] = arrived | crashed | ep_terminated[t][:, None]
        truncated[t] = truncate[t][:, None] & ~terminated[t]
        now = np.where(ep_done[t][:, None], True, now & ~terminated[t])
        arrived = np.where(ep_done[t][:, None], False, arrived)
    continuing = active & ~terminated
    return dict(reward=reward, terminated=terminated, truncated=truncated, active=active,
                continuing=continuing, episode_terminated=ep_terminated, episode_done=ep_done,
                next_value=next_value)


def vdn_targets_by_loop(r, gamma, lam, next_greedy=None):
    """The team's Q(lambda) return from its definition, per env: team reward = the active
    receivers' rewards summed, team value of the next state = the continuing receivers' values
    summed; a termination of the episode stops the bootstrap, its truncation or the
    rollout's end (or, Watkins's, any receiver's exploratory next action) bootstraps fully,
    otherwise the lambda-mixture with the later return."""
    steps, envs, k = r["reward"].shape
    out = np.zeros((steps, envs))
    for e in range(envs):
        later = 0.0
        for t in reversed(range(steps)):
            reward = sum(r["reward"][t, e, i] for i in range(k) if r["active"][t, e, i])
            value = sum(r["next_value"][t, e, i] for i in range(k) if r["continuing"][t, e, i])
            cut = next_greedy is not None and not all(next_greedy[t, e])
            if r["episode_terminated"][t, e]:
                g = reward
            elif r["episode_done"][t, e] or t == steps - 1 or cut:
                g = reward + gamma * value
            else:
                g = reward + gamma * ((1 - lam) * value + lam * later)
            out[t, e] = later = g
    return out


@pytest.mark.parametrize("lam, trace", [(0.0, "peng"), (0.7, "peng"), (1.0, "peng"),
                                        (0.7, "watkins")])
def test_targets_follow_their_definitions(lam, trace):
    r = hand_made_rollout(int(lam * 10))
    assert r["episode_done"].any() and (~r["active"]).any()  # the cases are exercised
    args = {name: jnp.asarray(v) for name, v in r.items()}
    gamma = 0.9
    next_greedy = None
    if trace == "watkins":
        next_greedy = np.random.default_rng(9).random(r["reward"].shape) < 0.8

    def targets(mixer):
        return np.asarray(mixed_targets(
            mixer, args["reward"], args["terminated"], args["truncated"], args["active"],
            args["continuing"], args["episode_terminated"], args["episode_done"],
            args["next_value"], jnp.float32(gamma), jnp.float32(lam),
            None if next_greedy is None else jnp.asarray(next_greedy)))

    independent = targets("independent")
    for i in range(r["reward"].shape[-1]):  # receiver i alone: PQN's single-agent return
        want = lambda_returns_by_loop(r["reward"][..., i], r["terminated"][..., i],
                                      r["truncated"][..., i], r["next_value"][..., i],
                                      gamma, lam,
                                      None if next_greedy is None else next_greedy[..., i])
        np.testing.assert_allclose(independent[..., i], want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(targets("vdn"), vdn_targets_by_loop(r, gamma, lam, next_greedy),
                               rtol=1e-5, atol=1e-5)


def test_vdn_loss_regresses_the_active_receivers_summed_q():
    rng = np.random.default_rng(3)
    b, k, d, a = 5, 3, 4, 5
    weights = jnp.asarray(rng.normal(size=(d, a)), jnp.float32)
    obs = jnp.asarray(rng.normal(size=(b, k, d)), jnp.float32)
    action = jnp.asarray(rng.integers(0, a, (b, k)), jnp.int32)
    active = np.array(rng.random((b, k)) < 0.7)
    active[-1] = False  # an unwritten replay row: out of the mean
    target = jnp.asarray(rng.normal(size=(b,)), jnp.float32)
    loss, q_tot = mixed_loss(weights, lambda w, x: x @ w, obs, action, jnp.asarray(active),
                             target, "mse", "vdn")
    q = np.asarray(obs) @ np.asarray(weights)
    want_tot = [sum(q[i, j, int(action[i, j])] for j in range(k) if active[i, j])
                for i in range(b)]
    np.testing.assert_allclose(np.asarray(q_tot), want_tot, rtol=1e-5, atol=1e-6)
    want = np.mean([0.5 * (want_tot[i] - float(target[i])) ** 2 for i in range(b - 1)])
    assert float(loss) == pytest.approx(want, rel=1e-5)


# ------------------------------------------------------------------ the tiny run
def test_tiny_run_on_two_by_two_is_finite(tiny):
    trainer, _, _, _, state, metrics = tiny
    c = trainer.config
    assert set(metrics) == set(trainer.metric_names)
    for name, values in metrics.items():
        assert values.shape == (len(SEEDS), c.num_iterations), name
        assert np.isfinite(values).all(), name
    assert metrics["episodes"].sum() > 0  # episodes ended (epsilon 1 at first: crashes)
    np.testing.assert_array_equal(metrics["updates"][:, -1], c.num_updates)
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(state.params))


def test_same_seed_same_result_different_seeds_differ(tiny):
    _, train, keys, env_params, state, metrics = tiny
    again_state, again_metrics = jax.device_get(train(keys, env_params))
    assert leaves_equal(again_state.params, state.params)
    assert leaves_equal(again_metrics, metrics)
    for other in (1, 2):  # another seed; the same seed without sharing
        for a, b in zip(jax.tree.leaves(run_slice(state.params, 0)),
                        jax.tree.leaves(run_slice(state.params, other)), strict=True):
            assert not np.allclose(a, b)


@pytest.fixture(scope="module")
def tiny_evaluation(tiny):
    """The tiny runs' greedy evaluation: (evaluator, nominal, jittered), 1 jittered start."""
    trainer, _, _, env_params, state, _ = tiny
    evaluator = Evaluator(trainer.env, trainer.greedy_policy, num_starts=1)
    return (evaluator, *evaluator(state.params, env_params))


def test_greedy_evaluation_on_every_case(tiny, tiny_evaluation):
    trainer, _, _, env_params, state, _ = tiny
    evaluator, nominal, jittered = tiny_evaluation
    layout = trainer.env.layout
    runs, cases, k = len(SEEDS), len(evaluator.labels), trainer.num_agents
    assert cases == 40  # two_by_two: 10 cases of AV 2 x 4 of the second sender
    assert nominal["return"].shape == (runs, cases, k)
    assert jittered["return"].shape == (runs, cases, 1, k)
    assert nominal["any_crash"].shape == (runs, cases)
    assert nominal["vehicle_crashed"].shape == (runs, cases, layout.num_vehicles)
    assert nominal["actions"].shape == (runs, cases, sc.MAX_EPISODE_STEPS, k)
    for episodes in (nominal, jittered):
        assert np.isfinite(episodes["return"]).all()
        assert not (episodes["merged"] & episodes["crashed"]).any()
        slots = episodes["vehicle_crashed"]
        np.testing.assert_array_equal(episodes["any_crash"], slots.any(axis=-1))
        assert (slots[..., :k] >= episodes["crashed"]).all()  # a crashed receiver's own slot
        assert ((1 <= episodes["length"]) & (episodes["length"] <= sc.MAX_EPISODE_STEPS)).all()
        # Actions are recorded while the episode runs (until its last receiver is done).
        played = (episodes["actions"] >= 0).all(axis=-1).sum(axis=-1)
        np.testing.assert_array_equal(played, episodes["length"].max(axis=-1))
        np.testing.assert_allclose(episodes["team_return"], episodes["return"].sum(axis=-1),
                                   rtol=1e-5)
        figures = summarise(episodes, layout)
        assert 0.0 <= figures["merge_rate"] <= 1.0
        assert figures["receivers_crashed"] + figures["senders_crashed"] + figures[
            "humans_crashed"] == pytest.approx(slots.sum(axis=-1).mean())
        assert len(figures["slot_crash_rate"]) == len(layout.slot_names()) == layout.num_vehicles
    # Untrained receivers crash, and into others: some senders' or humans' slots crash too.
    assert nominal["crashed"].any() and nominal["vehicle_crashed"][..., k:].any()
    # The same seed's runs of one scenario evaluate alike, from the same starts.
    again, _ = evaluator(state.params, env_params)
    np.testing.assert_array_equal(again["return"], nominal["return"])


def test_a_recorded_episode_is_the_evaluated_one_with_its_vehicles(tiny, tiny_evaluation):
    trainer, _, _, _, state, _ = tiny
    evaluator, nominal, _ = tiny_evaluation
    layout = trainer.env.layout
    params = jax.tree.map(lambda x: x[0], state.params)  # run 0: seed 0 with sharing
    case = 26  # a case whose untrained receivers crash or not: the figures must agree
    names, triggers = zip(*evaluator.cases[case], strict=True)
    obs, start = trainer.env.reset_to(layout.nominal(names, triggers, True))
    episode = jax.device_get(greedy_episode(trainer.env, trainer.greedy_policy, params, obs,
                                            start, record=True))
    np.testing.assert_array_equal(episode["return"], nominal["return"][0, case])
    np.testing.assert_array_equal(episode["actions"], nominal["actions"][0, case])
    path, n = episode["trajectory"], layout.num_vehicles
    assert path["position"].shape == (sc.MAX_EPISODE_STEPS, n, 2)
    assert path["heading"].shape == path["crashed"].shape == (sc.MAX_EPISODE_STEPS, n)
    # The recorded crashes are the evaluation's, and the vehicles stand still after the end.
    np.testing.assert_array_equal(path["crashed"].any(axis=0), episode["vehicle_crashed"])
    end = int((episode["actions"] >= 0).any(axis=1).sum())
    np.testing.assert_array_equal(path["position"][end - 1:], np.broadcast_to(
        path["position"][end - 1], path["position"][end - 1:].shape))
    # A receiver that merged reached the highway at a step of the episode.
    merge_step = episode["merge_step"]
    assert merge_step.shape == (layout.num_receivers,) and np.all(merge_step <= end)
    assert np.all(merge_step[episode["merged"]] >= 1)


REPLAYED_CASES = (0, 13, 26, 39)  # of two_by_two's 40: each of AV 2's intents once


def test_policy_sees_in_highway_env_what_it_sees_in_jax(tiny, tiny_evaluation):
    """At every replayed start (nominal and jittered, sharing on and off), highway-env's
    observation as the policy takes it (`policy_inputs`) is the JAX env's from the same
    start, intent columns included, within 1e-6 (float32 rounding: 1.2e-7 measured), and
    its action masks are the JAX env's."""
    from jaxmerge.reference import MultiAgentMergeEnv

    trainer = tiny[0]
    evaluator, env = tiny_evaluation[0], trainer.env
    reference = MultiAgentMergeEnv(env.layout)
    filled = 0
    for sharing in (True, False):
        episodes = evaluator.start_episodes(sharing, num_starts=1)
        for c in REPLAYED_CASES:
            for episode in episodes[c]:
                obs, _ = reference.reset(options={"episode": episode})
                inputs, mask = policy_inputs(obs, env.obs_shape), available_actions(reference)
                want, state = env.reset_to(episode)
                np.testing.assert_allclose(inputs, want, atol=1e-6)
                np.testing.assert_array_equal(mask, env.avail_actions(state))
                assert sharing or not inputs[..., 5:].any()
                filled += bool(inputs[..., 5:].any())
    assert filled == 2 * len(REPLAYED_CASES)  # with sharing, a sender's row carries its intent
    with pytest.raises(ValueError, match=r"trained on \(5, 9\)"):
        policy_inputs(obs, (5, 9))
    reference.close()


def test_replay_in_highway_env_is_the_jax_evaluation(tiny, tiny_evaluation):
    """Seed 0's runs (with and without sharing) replayed in highway-env from the JAX
    evaluation's starts (4 cases, nominal and jittered) take the same actions and crash
    the same vehicles. Returns agree within 1e-3: float32 JAX against float64 highway-env
    differ by at most 1.4e-4 over all 160 episodes of these two runs (40 cases, nominal and
    jittered; measured: every one with the same actions and crashed slots)."""
    trainer, _, _, _, state, _ = tiny
    evaluator, nominal, jittered = tiny_evaluation
    runs = [0, 2]  # seed 0 with sharing, seed 0 without
    episodes = [[e for c in REPLAYED_CASES
                 for e in evaluator.start_episodes(SHARING[r], num_starts=1)[c]] for r in runs]
    params = jax.tree.map(lambda x: x[np.array(runs)], state.params)
    replayed = reference_episodes(trainer, params, episodes)
    assert replayed["simulated_steps"] == int(replayed["length"].max(axis=-1).sum())
    cases = np.array(REPLAYED_CASES)
    for key in PER_RECEIVER + PER_EPISODE:
        jax_values = np.stack([nominal[key][runs][:, cases], jittered[key][runs][:, cases, 0]],
                              axis=2)  # (runs, cases, 2 starts, ...), the replay's order
        jax_values = jax_values.reshape(len(runs), -1, *jax_values.shape[3:])
        if key in ("return", "team_return"):
            np.testing.assert_allclose(replayed[key], jax_values, atol=1e-3)
        else:
            np.testing.assert_array_equal(replayed[key], jax_values, err_msg=key)
    assert replayed["vehicle_crashed"].any()


# ------------------------------------------------------------------ learning: a stand-in
CHAIN, CHAIN_K, CHAIN_STEPS = 5, 2, 12
FORWARD = (sc.ACTION_ID["FASTER"], sc.ACTION_ID["SLOWER"])  # receiver k's way to its goal
TRAP = sc.ACTION_ID["LANE_LEFT"]  # unavailable everywhere; taking it would crash


@flax.struct.dataclass
class ChainParams:
    sharing: jax.Array  # () bool, unused (the layouts' params have it)


@flax.struct.dataclass
class ChainState:
    position: jax.Array  # (K,) int32
    time: jax.Array  # () int32


class TwoChains:
    """K = 2 receivers, each in its own corridor of `CHAIN` cells starting in cell 0 or 1;
    receiver 0 moves on with FASTER, receiver 1 with SLOWER (the other goes back), so one
    shared network needs the agent id; the last cell is its goal (+1, terminal); every step
    costs 0.05; LANE_LEFT is masked out, and crashes (-1, the episode terminates). The
    episode terminates when both are home or one crashed, truncated after `CHAIN_STEPS`.
    The observation (K, 1, CHAIN + 1): one-hot cell, time / CHAIN_STEPS."""

    num_agents, num_actions, obs_shape = CHAIN_K, 5, (1, CHAIN + 1)
    default_params = ChainParams(sharing=jnp.asarray(True))

    def observe(self, state):
        cells = jax.nn.one_hot(state.position, CHAIN, dtype=jnp.float32)
        time = jnp.broadcast_to(state.time / CHAIN_STEPS, (CHAIN_K, 1)).astype(jnp.float32)
        return jnp.concatenate([cells, time], axis=-1)[:, None]

    def start(self, position):
        state = ChainState(position=jnp.asarray(position, jnp.int32), time=jnp.int32(0))
        return self.observe(state), state

    def reset(self, key, params):
        return self.start(jax.random.randint(key, (CHAIN_K,), 0, 2))

    def avail_actions(self, state):
        return jnp.ones((CHAIN_K, 5), bool).at[:, TRAP].set(False)

    def step(self, key, state, actions, params):
        home_before = state.position == CHAIN - 1
        forward = jnp.asarray(FORWARD)
        back = jnp.asarray(FORWARD[::-1])
        move = jnp.where(actions == forward, 1, jnp.where(actions == back, -1, 0))
        position = jnp.where(home_before, state.position,
                             jnp.clip(state.position + move, 0, CHAIN - 1))
        crashed = actions == TRAP
        home = position == CHAIN - 1
        reward = (-0.05 + jnp.where(home & ~home_before, 1.0, 0.0)
                  - jnp.where(crashed, 1.0, 0.0)).astype(jnp.float32)
        stepped = ChainState(position=position, time=state.time + 1)
        ep_terminated = jnp.any(crashed) | jnp.all(home)
        ep_truncated = (stepped.time >= CHAIN_STEPS) & ~ep_terminated
        terminated = crashed | home | ep_terminated
        truncated = ep_truncated & ~terminated
        done = ep_terminated | ep_truncated
        final_obs = self.observe(stepped)
        reset_obs, reset_state = self.reset(key, params)
        info = {"done": done, "final_obs": final_obs,
                "final_avail_actions": self.avail_actions(stepped),
                "episode_terminated": ep_terminated, "episode_length": stepped.time,
                "episode_crashed": crashed, "episode_merged": home}
        new_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, stepped)
        return (jnp.where(done, reset_obs, final_obs), new_state, reward, terminated,
                truncated, info)


CHAIN_CONFIG = MAPQNConfig(hidden_sizes=(32, 32), n_envs=16, rollout_steps=4,
                           num_iterations=80, epochs=2, minibatches=2, replay_rollouts=2,
                           learning_rate=3e-3, lam=0.7, exploration_fraction=0.3)


@pytest.mark.parametrize("mixer", ["independent", "vdn"])
def test_it_learns_two_chains_that_need_the_agent_id(mixer):
    env = TwoChains()
    trainer = Trainer(CHAIN_CONFIG.replace(mixer=mixer), env)
    state, metrics = jax.device_get(jax.jit(trainer.train)(jax.random.key(0)))
    assert metrics["crashes"].sum() == 0  # the masked action was never taken, epsilon 1 too

    def greedy_lengths(params, start):
        obs, env_state = env.start(start)
        home_at = np.full(CHAIN_K, -1)
        for t in range(CHAIN_STEPS):
            action = trainer.greedy_policy(params, obs, env.avail_actions(env_state))
            obs, env_state, _, terminated, _, info = env.step(jax.random.key(t), env_state,
                                                              action, env.default_params)
            home_at = np.where((home_at < 0) & np.asarray(info["episode_merged"]), t + 1,
                               home_at)
            if bool(info["done"]):
                break
        return home_at

    for start in ((0, 0), (1, 0), (0, 1), (1, 1)):
        want = CHAIN - 1 - np.array(start)  # straight home, each receiver its own way
        np.testing.assert_array_equal(greedy_lengths(state.params, start), want)
    # The untrained network does not: the check can fail.
    initial = trainer.init(jax.random.key(0)).params
    assert any(not np.array_equal(greedy_lengths(initial, s), CHAIN - 1 - np.array(s))
               for s in ((0, 0), (1, 1)))


# ------------------------------------------------------------------ config and registry
@pytest.mark.parametrize("changes, message", [
    ({"mixer": "qmix"}, "mixer must be"),
    ({"layout": "nowhere"}, "layout must be"),
    ({"select_every": 5}, "single-agent"),
    ({"demo_starts": 2}, "single-agent"),
    ({"exploration_duration_mu": 2.0}, "single-agent"),
])
def test_config_rejects_bad_values(changes, message):
    with pytest.raises(ValueError, match=message):
        TINY.replace(**changes)


def test_preset_registry_and_round_trip():
    config = agents.preset("mapqn")
    assert isinstance(config, MAPQNConfig) and config.n_envs == 256
    assert (config.batch_size, config.num_updates, config.total_steps) == (256, 2400, 153_600)
    assert agents.preset("mapqn", 64).batch_size == 256
    assert agents.config_from_dict(config.to_dict()) == config
    assert agents.config_from_dict(TINY.to_dict()) == TINY
    assert type(agents.make_trainer(TINY)) is Trainer
    assert agents.with_total_steps(config, 1000).num_iterations == 1


# ------------------------------------------------------------------ the CLI
@pytest.mark.parametrize("argv, message", [
    (["--layout", "nowhere"], "is not a layout; choose one of paper, two_by_two"),
    (["--layout", "two_by_two", "--preset", "fast"], "drop --preset"),
    (["--layout", "two_by_two", "--eval-starts", "2", "--reference-starts", "3"],
     "--reference-starts 3 replays jittered starts of the JAX evaluation, which has "
     "--eval-starts 2"),
    (["--reference-starts", "1"], "cross-checked on its nominal starts only"),
])
def test_cli_rejects_bad_layout_arguments_in_one_line(argv, message, capsys, tmp_path):
    assert dqn.main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_cli_trains_and_evaluates_a_layout(tmp_path):
    out = tmp_path / "run"
    assert dqn.main(["--layout", "two_by_two", "--mixer", "vdn", "--n-envs", "8",
                     "--total-steps", "64", "--seeds", "1", "--sharing", "on",
                     "--eval-starts", "0", "--no-reference", "--no-compile-cache",
                     "--progress-reports", "1",
                     "--out", str(out)]) == 0
    config = json.loads((out / "config.json").read_text())["learner"]
    assert (config["algorithm"], config["layout"], config["mixer"]) == ("mapqn", "two_by_two",
                                                                       "vdn")
    evaluation = json.loads((out / "eval.json").read_text())
    assert len(evaluation["cases"]) == 40 and list(evaluation["summary"]) == ["sharing"]
    assert set(evaluation["summary"]["sharing"]) == {"nominal"}
    assert "reference" not in evaluation  # --no-reference
    checkpoint = load_checkpoint(out / "checkpoint.msgpack")
    assert isinstance(checkpoint.config, MAPQNConfig) and checkpoint.obs_dim == 5 * 10 + 2
