"""The sender's choice of intent (`train.agents.intent_choice`, `python -m train.intent_choice`):
the bandit finds the better arm of hand-made problems (plain and contextual); the wrapper env's
reset with a fixed case is `IntentMerge.reset_case` (the choice a traced input) and its other
modes draw as documented; same seed, same result; a tiny end-to-end CLI run writes every file,
whose checkpoint loads back and refuses another learner's config; the summaries' statistics on
synthetic data; bad input gives a one-line error.

One tiny CLI run (module fixture) serves the file tests and, with its compiled program reused,
the determinism test; the budget is tiny so that CI stays within its time.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmerge
from jaxmerge import scenario as sc
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import LAYOUTS, case_label
from train import intent_choice as cli
from train.agents.intent_choice import bandit, summary
from train.agents.intent_choice import evaluate as ev
from train.agents.intent_choice.config import IntentChoiceConfig
from train.agents.intent_choice.env import IntentChoice
from train.agents.mapqn.config import MAPQNConfig
from train.agents.pqn.config import PQNConfig
from train.batched import stack_trees
from train.checkpoint import CheckpointError, load_checkpoint
from train.evaluation import CASE_LABELS
from train.experiment import ExperimentConfig, read_learner_config, run_experiment

TINY = ["--omega", "0,1", "--seeds", "2", "--n-envs", "16", "--iterations", "6",
        "--fixed-iterations", "2", "--eval-starts", "6", "--validation-starts", "3",
        "--reference-starts", "1", "--progress-reports", "2", "--no-compile-cache"]


# ------------------------------------------------------------------------------ the bandit
def bandit_loop(returns, iterations: int = 60, episodes: int = 32, omega: float = 0.0,
                seed: int = 0) -> bandit.BanditState:
    """Epsilon-greedy (1 -> 0.05 over half the iterations) on a hand-made problem:
    `returns(context (E, 8), arm (E,), key) -> (E, 2)` [sender's, receiver's] returns."""
    hyper = bandit.BanditHyper(epsilon_initial=jnp.float32(1.0),
                               epsilon_final=jnp.float32(0.05),
                               exploration_fraction=jnp.float32(0.5), ridge=jnp.float32(1.0),
                               forgetting=jnp.float32(0.98), num_iterations=jnp.int32(iterations))

    def one(state, t):
        key = jax.random.fold_in(jax.random.key(seed), t)
        context_key, choice_key, noise_key = jax.random.split(key, 3)
        context = jax.random.uniform(context_key, (episodes, bandit.CONTEXT_DIM), minval=-1.0,
                                     maxval=1.0)
        arm = jax.vmap(bandit.choose, in_axes=(0, None, 0, None, None))(
            jax.random.split(choice_key, episodes), state.params, context, jnp.float32(omega),
            bandit.epsilon(t, hyper))
        target = returns(context, arm, noise_key)
        return bandit.update(state, context, arm, target, jnp.ones(episodes), hyper), None

    state, _ = jax.jit(lambda s: jax.lax.scan(one, s, jnp.arange(iterations)))(bandit.init())
    return state


def two_arms(context, arm, key):
    """Arm 0 pays the sender 1, arm 1 pays the receiver 1.5, every other arm -3 to the
    sender; noise 0.5 on each."""
    sender = jnp.where(arm == 0, 1.0, jnp.where(arm == 1, 0.0, -3.0))
    receiver = jnp.where(arm == 1, 1.5, 0.0)
    return jnp.stack([sender, receiver], -1) + 0.5 * jax.random.normal(key, (arm.size, 2))


@pytest.mark.parametrize("omega, better", [(0.0, 0), (1.0, 1)])
def test_bandit_finds_the_better_arm(omega, better):
    state = bandit_loop(two_arms, omega=omega)
    context = jax.random.uniform(jax.random.key(9), (200, bandit.CONTEXT_DIM), minval=-1,
                                 maxval=1)
    chosen = np.asarray(bandit.greedy(state.params, context, jnp.float32(omega)))
    assert np.all(chosen == better)
    predicted = np.asarray(bandit.predict(state.params, jnp.zeros(bandit.CONTEXT_DIM)))
    np.testing.assert_allclose(predicted[:2], [[1.0, 0.0], [0.0, 1.5]], atol=0.25)


def test_contextual_bandit_follows_the_context():
    """Arm 0 is better where the first context value is > 0, arm 1 where it is < 0."""
    def returns(context, arm, key):
        x = context[:, 0]
        sender = jnp.where(arm == 0, x, jnp.where(arm == 1, -x, -3.0))
        return jnp.stack([sender + 0.3 * jax.random.normal(key, x.shape),
                          jnp.zeros_like(x)], -1)

    state = bandit_loop(returns, iterations=80)
    context = jax.random.uniform(jax.random.key(3), (400, bandit.CONTEXT_DIM), minval=-1,
                                 maxval=1)
    chosen = np.asarray(bandit.greedy(state.params, context, jnp.float32(0.0)))
    x = np.asarray(context[:, 0])
    clear = np.abs(x) > 0.2
    assert np.mean(chosen[clear] == np.where(x[clear] > 0, 0, 1)) > 0.95


def test_restricted_arms_are_never_chosen():
    """With `allowed`, exploration is uniform over the allowed arms and greedy picks the best
    of them; with every arm allowed, the draw is the unrestricted one."""
    allowed = jnp.zeros(bandit.NUM_ARMS, bool).at[jnp.array([1, 4, 7])].set(True)
    params = bandit.BanditParams(jnp.zeros((bandit.NUM_ARMS, bandit.NUM_FEATURES, 2))
                                 .at[0, -1, 0].set(5.0).at[4, -1, 0].set(1.0))  # arm 0 best
    keys = jax.random.split(jax.random.key(2), 3000)
    context = jnp.zeros(bandit.CONTEXT_DIM)
    choose = jax.jit(jax.vmap(bandit.choose, in_axes=(0, None, None, None, None, None)))
    explored = np.asarray(choose(keys, params, context, 0.0, 1.0, allowed))
    assert set(np.unique(explored)) == {1, 4, 7}
    np.testing.assert_allclose(np.bincount(explored, minlength=10)[[1, 4, 7]] / 3000, 1 / 3,
                               atol=0.03)
    assert np.all(np.asarray(choose(keys, params, context, 0.0, 0.0, allowed)) == 4)
    assert np.all(np.asarray(choose(keys, params, context, 0.0, 0.0, None)) == 0)
    np.testing.assert_array_equal(choose(keys, params, context, 0.0, 0.5, None),
                                  choose(keys, params, context, 0.0, 0.5, bandit.all_arms()))


def test_bandit_is_deterministic_and_seeded():
    a, b, c = (bandit_loop(two_arms, seed=s) for s in (0, 0, 1))
    np.testing.assert_array_equal(a.params.weights, b.params.weights)
    assert not np.array_equal(a.params.weights, c.params.weights)


# ------------------------------------------------------------------------------ the env
@pytest.fixture(scope="module")
def env():
    return IntentChoice()


def test_fixed_choice_is_reset_case_with_a_traced_case(env):
    """The wrapper's reset in mode `fixed` is `IntentMerge.reset_case` with the same key and
    case, for every case, from one compiled function (the case a traced input)."""
    keys = jax.random.split(jax.random.key(4), len(sc.CASES))
    cases = jnp.arange(len(sc.CASES))
    for sharing in (True, False):
        params = stack_trees([env.params("fixed", case=k, sharing=sharing)
                              for k in range(len(sc.CASES))])
        obs, state = jax.jit(jax.vmap(env.reset))(keys, params)
        want_obs, want = jax.jit(jax.vmap(env.env.reset_case, in_axes=(0, 0, None)))(
            keys, cases, params.env.replace(sharing=params.env.sharing[0],
                                            jitter=params.env.jitter[0]))
        np.testing.assert_array_equal(obs, want_obs)
        for a, b in zip(jax.tree.leaves(state.env), jax.tree.leaves(want), strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(state.case, cases)
        np.testing.assert_array_equal(state.context, jax.vmap(env.context_of)(want))


def test_modes_draw_as_documented(env):
    keys = jax.random.split(jax.random.key(5), 4000)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))

    def shares(params):
        _, state = reset(keys, params)
        return np.bincount(np.asarray(state.case), minlength=len(sc.CASES)) / len(keys)

    paper_draw = [1 / 4] + [1 / 12] * 9  # IDLE, then each of the 9 (intent, trigger) cases
    np.testing.assert_allclose(env.case_probabilities, paper_draw)
    np.testing.assert_allclose(shares(env.params("paper")), paper_draw, atol=0.03)
    np.testing.assert_allclose(shares(env.params("learn", omega=0.5)), 0.1, atol=0.03)
    restricted = env.run_params({"sharing": True, "mode": "learn", "omega": 0.5,
                                 "cases": "LANE_LEFT@220+SLOWER@160"})
    np.testing.assert_allclose(shares(restricted)[[1, 7]], 0.5, atol=0.03)
    assert shares(restricted)[[1, 7]].sum() == 1.0
    # Greedy (epsilon 0) on an untrained bandit: every arm predicts 0, ties go to case 0.
    greedy = env.params("learn", omega=0.5).replace(epsilon=jnp.float32(0.0))
    assert shares(greedy)[0] == 1.0
    # The context is the humans' jitter, scaled to [-1, 1]; the nominal start is 0.
    _, state = reset(keys[:200], env.params("paper"))
    assert np.all(np.abs(np.asarray(state.context)) <= 1.0 + 1e-5)
    _, nominal = jax.jit(env.reset)(keys[0], env.params("paper").replace(
        env=env.env.default_params.replace(jitter=jnp.asarray(False))))
    np.testing.assert_allclose(nominal.context, 0.0, atol=1e-5)


def test_params_refuse_bad_runs(env):
    with pytest.raises(ValueError, match="omega"):
        env.params("learn", omega=1.5)
    with pytest.raises(ValueError, match="case is given"):
        env.params("fixed")
    with pytest.raises(ValueError, match="mode"):
        env.params("random")
    with pytest.raises(ValueError, match="learning sender only"):
        env.params("paper", cases=[0, 1])
    with pytest.raises(ValueError, match="non-empty list"):
        env.params("learn", omega=0.5, cases=[10])
    with pytest.raises(ValueError, match="select_every"):
        IntentChoiceConfig(receiver=PQNConfig(select_every=10))


# ------------------------------------------------------------------------------ the CLI
@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("intent_choice")
    return cli.main([*TINY, "--out", str(out)]), out


def test_cli_writes_every_file(cli_run):
    code, out = cli_run
    assert code == 0
    for name in ("config.json", "eval.json", "intent_choice.md", "choices.png",
                 "sender_learning.png", "trajectory.png", "run.json"):
        assert (out / name).stat().st_size > 0, name
    for phase in ("joint", "fixed"):
        for name in ("config.json", "metrics.csv", "checkpoint.msgpack", "learning_curves.png",
                     "run.json"):
            assert (out / phase / name).stat().st_size > 0, (phase, name)
    assert json.loads((out / "run.json").read_text())["status"] == "complete"
    rows = list(csv.DictReader((out / "joint" / "metrics.csv").open()))
    assert {r["group"] for r in rows} == {"omega=0", "omega=1", "paper"}
    assert {"mode", "omega", "case", "mean_sender_return"} <= set(rows[0])
    text = (out / "intent_choice.md").read_text()
    for heading in ("What the sender learns", "against the baselines", "Every fixed case",
                    "Targets", "highway-env"):
        assert heading in text


def test_evaluation_covers_every_run_and_agrees_with_highway_env(cli_run):
    _, out = cli_run
    evaluation = json.loads((out / "eval.json").read_text())
    runs = evaluation["runs"]
    assert len(runs) == 2 * 3 + 2 * len(sc.CASES)
    block = evaluation["summary"]["sharing"]["omegas"]
    assert set(block) == {"0.0", "1.0"}
    for row in block.values():
        assert np.isclose(sum(row["choice_shares"]), 1.0)
        assert set(row["fixed"]) == set(CASE_LABELS)
        assert row["best_fixed"] in CASE_LABELS and "paper" in row
        learned = row["learned"]
        assert learned["objective"]["mean"] == pytest.approx(
            learned["sender_return"]["mean"] + row["omega"] * learned["receiver_return"]["mean"])
    for r, cases in evaluation["cases_played"].items():
        if runs[int(r)]["mode"] == "fixed":
            assert set(cases) == {runs[int(r)]["case"]}
    reference = evaluation["reference"]
    assert reference["count"] == 2 * 3  # one start per learning and paper run
    # Same greedy actions from the same start and case in both simulators (parity_tests/
    # holds the simulators together; a crash step's gap terms may differ by float32 rounding).
    assert reference["same_actions_share"] == 1.0
    jax_returns = np.array([e["jax_receiver_return"] for e in reference["episodes"]])
    ref_returns = np.array([e["reference_receiver_return"] for e in reference["episodes"]])
    assert np.median(np.abs(jax_returns - ref_returns)) < 1e-3


def test_checkpoint_loads_back_and_refuses_another_learner(cli_run):
    _, out = cli_run
    config = read_learner_config(out / "joint")
    assert isinstance(config, IntentChoiceConfig)
    ck = load_checkpoint(out / "joint" / "checkpoint.msgpack", config=config,
                         obs_dim=sc.OBS_DIM, num_actions=len(sc.ACTIONS))
    assert isinstance(ck.params["sender"], bandit.BanditParams)
    assert ck.params["sender"].weights.shape == (6, bandit.NUM_ARMS, bandit.NUM_FEATURES, 2)
    assert [r["group"] for r in ck.runs] == ["omega=0"] * 2 + ["omega=1"] * 2 + ["paper"] * 2
    with pytest.raises(CheckpointError, match="holds INTENT_CHOICE policies, expected PQN"):
        load_checkpoint(out / "joint" / "checkpoint.msgpack", config=config.receiver)
    with pytest.raises(CheckpointError, match="another config"):
        load_checkpoint(out / "joint" / "checkpoint.msgpack",
                        config=config.replace(forgetting=0.5))


def test_report_rebuilds_from_the_files(cli_run):
    _, out = cli_run
    (out / "intent_choice.md").unlink()
    assert cli.main(["--report", str(out)]) == 0
    assert "What the sender learns" in (out / "intent_choice.md").read_text()
    assert cli.main(["--report", str(out / "missing")]) == 2


def test_same_seed_same_result(cli_run, tmp_path):
    """The CLI's joint phase again (its compiled program reused): the same policies, bit for
    bit."""
    _, out = cli_run
    plan = cli.phases(cli.build_parser().parse_args(TINY), IntentChoice())
    phase = plan[0]
    result = run_experiment(ExperimentConfig(
        learner=phase["config"], seeds=(0, 1), sharing=(True,), out=tmp_path, evaluation=None,
        progress_reports=2, variants=tuple(phase["variants"])), env=IntentChoice(),
        log=lambda _: None)
    first = load_checkpoint(out / "joint" / "checkpoint.msgpack")
    for a, b in zip(jax.tree.leaves(first.params), jax.tree.leaves(result.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Different seeds, different runs.
    weights = np.asarray(result.params["sender"].weights)
    assert not np.array_equal(weights[0], weights[1])


# ------------------------------------------------------------------------------ a layout
LAYOUT_CASES = ("IDLE+FASTER@190", "LANE_LEFT@220+FASTER@190")
TINY_LAYOUT = ["--layout", "two_by_two", "--omega", "0,1", "--seeds", "1", "--sharing", "on",
               "--n-envs", "8", "--iterations", "4", "--fixed-iterations", "1",
               "--eval-starts", "3", "--validation-starts", "2", "--reference-starts", "1",
               "--cases", ",".join(LAYOUT_CASES), "--progress-reports", "1",
               "--no-compile-cache"]


@pytest.fixture(scope="module")
def layout_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("intent_choice_layout")
    return cli.main([*TINY_LAYOUT, "--out", str(out)]), out


def test_layout_fixed_choice_is_its_reset_case():
    """On a layout the wrapper's `fixed` reset is `MultiAgentMerge.reset_case` (the senders'
    case of `Layout.cases`), and the context reads the layout's humans."""
    base = MultiAgentMerge(LAYOUTS["two_by_two"])
    env = IntentChoice(base)
    assert env.num_arms == len(base.layout.cases) and env.context_dim == 2 * 4
    key = jax.random.key(2)
    for case in (0, 7, env.num_arms - 1):
        obs, state = jax.jit(env.reset)(key, env.params("fixed", case=case))
        want_obs, want = jax.jit(base.reset_case)(key, case, base.default_params)
        np.testing.assert_array_equal(obs, want_obs)
        np.testing.assert_array_equal(state.env.intent, want.intent)
        np.testing.assert_array_equal(state.env.trigger_x, want.trigger_x)
    nominal = base.default_params.replace(jitter=jnp.asarray(False))
    np.testing.assert_allclose(env.context_of(base.reset_case(key, 0, nominal)[1]), 0.0,
                               atol=1e-5)
    with pytest.raises(ValueError, match="no senders"):
        IntentChoice(MultiAgentMerge(dataclasses.replace(LAYOUTS["two_by_two"], senders=())))


def test_layout_run_writes_its_files_and_agrees_with_highway_env(layout_run):
    """`--layout two_by_two`: the senders choose among the given cases of the layout (labels
    joined by ","), the multi-agent PQN receivers; every run evaluated, the learned ones
    replayed in highway-env with the same actions; the checkpoint loads back."""
    code, out = layout_run
    assert code == 0
    for name in ("config.json", "eval.json", "intent_choice.md", "choices.png", "run.json"):
        assert (out / name).stat().st_size > 0, name
    assert not (out / "trajectory.png").exists()  # the picture is the paper's two cars
    evaluation = json.loads((out / "eval.json").read_text())
    layout = LAYOUTS["two_by_two"]
    assert evaluation["layout"] == "two_by_two"
    assert evaluation["cases"] == [case_label(c) for c in layout.cases]
    assert len(evaluation["context_labels"]) == 2 * layout.num_humans
    runs = evaluation["runs"]
    assert len(runs) == 3 + len(layout.cases)  # omega 0, 1 and paper; every fixed case
    allowed = {evaluation["cases"].index(label) for label in LAYOUT_CASES}
    for r, cases in evaluation["cases_played"].items():
        if runs[int(r)]["mode"] == "learn":
            assert set(cases) <= allowed
    for row in evaluation["summary"]["sharing"]["omegas"].values():
        learned = row["learned"]
        assert learned["objective"]["mean"] == pytest.approx(
            learned["sender_return"]["mean"] + row["omega"] * learned["receiver_return"]["mean"])
        assert set(row["fixed"]) == set(evaluation["cases"])
    reference = evaluation["reference"]
    assert reference["count"] == 3  # one start per learning and paper run
    # Measured 1e-6 (float32 against float64); a crash step's gap terms may differ more.
    assert reference["same_actions_share"] == 1.0
    assert reference["median_abs_receiver_difference"] < 1e-3
    assert "(layout two_by_two)" in (out / "intent_choice.md").read_text()
    config = read_learner_config(out / "joint")
    assert isinstance(config.receiver, MAPQNConfig) and config.receiver.layout == "two_by_two"
    ck = load_checkpoint(out / "joint" / "checkpoint.msgpack", config=config)
    assert ck.params["sender"].weights.shape == (3, len(layout.cases), 2 * layout.num_humans + 1,
                                                 2)


# ------------------------------------------------------------------------------ summaries
def test_start_dependence_is_cross_validated():
    rng = np.random.default_rng(0)
    seeds, starts = 10, 40
    noise = 0.1 * rng.normal(size=(3, seeds, starts))
    # Case 0 is best on the first half of the starts, case 1 on the second: the start matters.
    objective = np.zeros((3, seeds, starts)) + noise
    objective[0, :, :20] += 1.0
    objective[1, :, 20:] += 1.0
    assert summary.start_dependence(objective)["gain"] > 0.4
    # One case best everywhere, the rest noise: no gain beyond the noise.
    flat = noise.copy()
    flat[2] += 1.0
    assert abs(summary.start_dependence(flat)["gain"]) < 0.05


def test_context_dependence_finds_the_feature():
    rng = np.random.default_rng(1)
    context = rng.uniform(-1, 1, size=(300, bandit.CONTEXT_DIM))
    choices = np.where(context[:, 5] > 0, 4, 1)[None].repeat(3, axis=0)
    dep = summary.context_dependence(choices, context, CASE_LABELS,
                                     IntentChoice().context_labels)
    assert dep["feature"] == 5 and dep["off_modal_share"] > 0.3
    assert dep["shares_by_bin"][0][1] == 1.0 and dep["shares_by_bin"][2][4] == 1.0


def test_start_scenario_is_the_jittered_start():
    """A jittered JAX start, as a `Scenario`, starts the same vehicles in `reset_to`."""
    env = jaxmerge.IntentMerge()
    starts = ev.jittered_starts(IntentChoice(env), 3, seed=11)
    for i, key in enumerate(starts["keys"]):
        _, want = env.reset_case(key, 4, env.default_params)
        scenario = ev.start_scenario(starts["s"][i], starts["speed"][i], 4, True)
        _, got = env.reset_to(scenario)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64),
                                       atol=1e-5)


@pytest.mark.parametrize("args, message", [
    (["--omega", "1.5"], "--omega takes distinct numbers in [0, 1]"),
    (["--seeds", "0"], "--seeds takes a count"),
    (["--forgetting", "2"], "forgetting must lie in [0, 1]"),
    (["--cases", "IDLE,FASTER@200"], "--cases: FASTER@200 not among layout 'paper''s cases"),
    (["--cases", "IDLE,IDLE"], "--cases takes distinct comma-separated case labels"),
    (["--layout", "nowhere"], "--layout 'nowhere' is not a layout"),
    (["--layout", "two_by_two", "--receiver", "pqn"], "--receiver pqn does not fit"),
    (["--receiver", "mapqn"], "--receiver mapqn does not fit --layout paper"),
])
def test_bad_input_is_a_one_line_error(args, message):
    proc = subprocess.run([sys.executable, "-m", "train.intent_choice", *args],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].count("error") == 1
