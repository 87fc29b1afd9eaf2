"""`benchmarks.ippo_peer` (skipped without jaxmarl, the optional `ippo-peer` extra in its own
venv): the JaxMARL adapter steps, observes and masks as `MultiAgentMerge` does, with
flattened observations; JaxMARL's own `step` auto-resets it; the sequential orthogonal
initialiser draws flax's values; the greedy and sampled policies respect the masks. With a JaxMARL
checkout in `$JAXMARL_REPO`, upstream's IPPO trains on a tiny budget (2 runs, 64 env steps;
~1 min, mostly compiling) and goes through the project's evaluator."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("jaxmarl")
distrax = pytest.importorskip("distrax")

from benchmarks import ippo_peer  # noqa: E402  (needs jaxmarl)
from jaxmerge import scenario as sc  # noqa: E402
from jaxmerge.env import MultiAgentMerge  # noqa: E402
from jaxmerge.layout import LAYOUTS  # noqa: E402

LAYOUT = "two_by_two"


@pytest.fixture(scope="module")
def env():
    return ippo_peer.JaxMARLMerge(LAYOUT, sharing=True)


def test_spaces_are_flat(env):
    ours = MultiAgentMerge(LAYOUTS[LAYOUT])
    assert env.agents == list(ours.agents) == ["receiver_0", "receiver_1"]
    assert env.num_agents == ours.num_agents == 2
    for agent in env.agents:
        assert env.observation_space(agent).shape == (int(np.prod(ours.obs_shape)),) == (50,)
        assert env.action_space(agent).n == len(sc.ACTIONS) == 5
    assert env.name == "jaxmerge/two_by_two"
    assert ippo_peer.make_env("jaxmerge/one_by_three").num_agents == 3


def test_steps_observes_and_masks_as_the_project_env(env):
    ours = MultiAgentMerge(LAYOUTS[LAYOUT])
    params = ours.default_params.replace(sharing=jnp.asarray(True))
    key = jax.random.PRNGKey(3)
    actions = [sc.ACTION_ID["FASTER"], sc.ACTION_ID["LANE_LEFT"]]

    @jax.jit
    def both(key):
        obs, state = env.reset(key)
        their_obs, their_state = ours.reset(key, params)
        masks = env.get_avail_actions(state)
        stepped = env.step_env(key, state, dict(zip(env.agents, actions, strict=True)))
        expected = ours.transition(their_state, jnp.asarray(actions, jnp.int32))
        return obs, their_obs, masks, ours.avail_actions(their_state), stepped, expected

    obs, their_obs, masks, their_masks, stepped, expected = both(key)
    next_obs, _, rewards, dones, info = stepped
    e_obs, _, e_reward, e_terminated, e_truncated, e_info = expected
    assert info == {}  # upstream reshapes every info leaf to NUM_ACTORS
    for k, agent in enumerate(env.agents):
        np.testing.assert_array_equal(obs[agent], np.asarray(their_obs[k]).reshape(-1))
        np.testing.assert_array_equal(masks[agent], their_masks[k])
        np.testing.assert_array_equal(next_obs[agent], np.asarray(e_obs[k]).reshape(-1))
        assert float(rewards[agent]) == float(e_reward[k])
        assert bool(dones[agent]) == bool(e_terminated[k] | e_truncated[k])
    assert bool(dones["__all__"]) == bool(e_info["episode_terminated"]
                                          | e_info["episode_truncated"])
    assert masks["receiver_0"].dtype == jnp.bool_ and masks["receiver_0"].shape == (5,)
    assert bool(masks["receiver_0"][sc.ACTION_ID["IDLE"]])


def test_jaxmarl_step_resets_at_the_episode_end(env):
    """JaxMARL's inherited `step`: IDLE for 20 steps ends the episode (at the latest by
    truncation); the state after it is a fresh start."""

    @jax.jit
    def run(key):
        obs, state = env.reset(key)
        idle = {a: jnp.asarray(sc.ACTION_ID["IDLE"]) for a in env.agents}

        def body(state, key):
            _, state, _, dones, _ = env.step(key, state, idle)
            return state, dones["__all__"]

        return jax.lax.scan(body, state, jax.random.split(key, sc.MAX_EPISODE_STEPS))

    state, ended = run(jax.random.PRNGKey(0))
    assert bool(ended.any())
    assert int(state.step_count) < sc.MAX_EPISODE_STEPS


def test_sequential_orthogonal_draws_flax_values():
    from flax.linen.initializers import orthogonal

    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    init = ippo_peer.sequential_orthogonal(np.sqrt(2))
    batched = jax.jit(jax.vmap(lambda k: init(k, (50, 64))))(keys)
    one_by_one = np.stack([orthogonal(np.sqrt(2))(k, (50, 64)) for k in keys])
    np.testing.assert_array_equal(np.asarray(batched), one_by_one)
    assert batched.dtype == jnp.float32


def test_greedy_policy_respects_the_masks():
    policy = ippo_peer.IPPOPolicy(LAYOUT, ippo_peer.ConstantLogits())
    assert policy.num_agents == 2 and policy.config.layout == LAYOUT
    logits = jnp.asarray([5.0, 1.0, 0.0, 3.0, 0.0])  # LANE_LEFT first, then FASTER
    obs = jnp.zeros((2, *policy.env.obs_shape))
    avail = jnp.asarray([[True, True, True, True, True],
                         [False, True, True, True, True]])
    np.testing.assert_array_equal(policy.greedy_policy(logits, obs, avail),
                                  [sc.ACTION_ID["LANE_LEFT"], sc.ACTION_ID["FASTER"]])
    sampled = ippo_peer.IPPOPolicy(LAYOUT, ippo_peer.ConstantLogits(), sample_seed=0)
    only_idle = jnp.zeros((2, 5), bool).at[:, sc.ACTION_ID["IDLE"]].set(True)
    np.testing.assert_array_equal(sampled.greedy_policy(logits, obs, only_idle),
                                  [sc.ACTION_ID["IDLE"]] * 2)
    draws = jax.vmap(lambda o: sampled.greedy_policy(logits, o, avail))(
        jax.random.normal(jax.random.PRNGKey(0), (64, *obs.shape)))
    assert np.all(np.asarray(draws)[:, 1] != sc.ACTION_ID["LANE_LEFT"])  # masked
    assert len(np.unique(np.asarray(draws))) > 1  # a sample, not the argmax


def test_peer_config_keeps_upstreams_hyperparameters(tmp_path):
    yaml = tmp_path / ippo_peer.UPSTREAM_CONFIG
    yaml.parent.mkdir(parents=True)
    yaml.write_text('"LR": 2.5e-4\n"NUM_ENVS": 16\n"NUM_STEPS": 128\n"GAMMA": 0.99\n'
                    '"ENV_NAME": "MPE_simple_spread_v3"\n"ENV_KWARGS": {}\n'
                    '"TOTAL_TIMESTEPS": 1e7\n')
    config = ippo_peer.peer_config(tmp_path, LAYOUT, 153_600, 0.95)
    assert config["LR"] == 2.5e-4 and config["NUM_ENVS"] == 16
    assert config["ENV_NAME"] == "jaxmerge/two_by_two"
    assert config["TOTAL_TIMESTEPS"] == 153_600 and config["GAMMA"] == 0.95
    with pytest.raises(ValueError, match="sets these itself"):
        ippo_peer.peer_config(tmp_path, LAYOUT, 153_600, 0.95, TOTAL_TIMESTEPS=1)
    with pytest.raises(ValueError, match="not keys"):
        ippo_peer.peer_config(tmp_path, LAYOUT, 153_600, 0.95, NOT_A_KEY=1)
    with pytest.raises(ValueError, match="whole updates"):
        ippo_peer.peer_config(tmp_path, LAYOUT, 1000, 0.95)
    assert ippo_peer.mapqn_budget(LAYOUT) == {"env_steps": 153_600, "gamma": 0.95}


@pytest.mark.skipif(not os.environ.get("JAXMARL_REPO"),
                    reason="set JAXMARL_REPO to a JaxMARL checkout to train upstream's IPPO")
def test_upstream_ippo_trains_and_evaluates():
    repo = os.environ["JAXMARL_REPO"]
    peer = ippo_peer.train_ippo(repo, LAYOUT, [0], total_timesteps=64, NUM_ENVS=4,
                                NUM_STEPS=8, NUM_MINIBATCHES=2)
    assert peer.env_steps_per_run == 64 and len(peer.runs) == 2
    assert [run["sharing"] for run in peer.runs] == [True, False]
    assert peer.config["NUM_ACTORS"] == 8 and peer.config["NUM_UPDATES"] == 2
    leaves = jax.tree.leaves(peer.params)
    assert all(leaf.shape[0] == 2 for leaf in leaves)
    assert peer.metrics["returned_episode_returns"].shape == (2, 2)
    evaluation = ippo_peer.evaluate_peer(peer, num_starts=1)
    assert len(evaluation["cases"]) == 40 and len(evaluation["runs"]) == 2
    assert np.asarray(evaluation["per_run_case"]["nominal"]["return"]).shape == (2, 40)
    figures = ippo_peer.layout_figures(evaluation)  # one seed per scenario: CIs are nan
    assert figures["aggregate"]["cases"] == 40 and len(figures["groups"]) == 6
    constants = ippo_peer.constant_policies(LAYOUT, num_starts=0)
    assert sorted(constants) == sorted(sc.ACTIONS)
    counts = ippo_peer.collapsed_runs(evaluation, constants)  # a run may match two
    assert sorted(counts) == sorted(sc.ACTIONS) and all(0 <= n <= 2 for n in counts.values())
    record = ippo_peer.layout_record(peer, evaluation)
    assert record["env_steps_per_run"] == 64 and record["peer"]["aggregate"]["cases"] == 40
    source = ippo_peer.upstream_source(repo)
    assert source["script"] == str(ippo_peer.UPSTREAM_SCRIPT)
