"""End to end on the real JAX env (`jaxmerge.IntentMerge`): `python -m train.dqn` (PQN, the
default learner) on a small budget learns measurably and writes files that load back; the
evaluation's nominal starts are the `Scenario.nominal` starts; Table 1 is built from its
output; bad input gives a one-line error.

One CLI run (module fixture) serves every test here; the budget is small so that CI stays
within its time (compiling the env's step dominates).
"""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmerge
from jaxmerge import scenario as sc
from train import dqn, interrupts
from train import reproduce as rep
from train.agents.dqn.config import DQNConfig
from train.checkpoint import CheckpointError, load_checkpoint
from train.evaluation import CASE_LABELS, Evaluator, reference_episodes
from train.experiment import read_learner_config, run_experiment

N_ENVS = 16  # PQN's preset at 16 envs: rollouts of 16 steps (256 transitions per iteration)
ITERATIONS = 40


CLI_ARGS = ["--n-envs", str(N_ENVS), "--total-steps", str(256 * ITERATIONS), "--seeds", "1",
            "--sharing", "both", "--eval-starts", "8", "--progress-reports", "4",
            "--no-compile-cache"]


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("dqn")
    code = dqn.main([*CLI_ARGS, "--out", str(out)])
    return code, out


def test_cli_writes_every_file(cli_run):
    code, out = cli_run
    assert code == 0
    for name in ("config.json", "metrics.csv", "eval.json", "checkpoint.msgpack",
                 "learning_curves.png", "run.json"):
        assert (out / name).stat().st_size > 0, name
    config = json.loads((out / "config.json").read_text())
    assert config["learner"]["preset"] == "pqn-planner"  # the default learner
    assert config["learner"]["n_envs"] == N_ENVS and config["learner"]["demo_starts"] > 0
    assert config["algorithm"] == "pqn"
    assert [r["sharing"] for r in config["runs"]] == [True, False]
    assert json.loads((out / "run.json").read_text())["status"] == "complete"


def test_training_learns_measurably(cli_run):
    """The last fifth of training episodes (epsilon 0.05) beat the first tenth's (epsilon near
    1) by a margin, in both scenarios, and crash less."""
    _, out = cli_run
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    for run in ("0", "1"):
        run_rows = [r for r in rows if r["run"] == run and int(r["episodes"]) > 0]
        n = len(run_rows)

        def pooled(part, key):
            episodes = np.array([int(r["episodes"]) for r in part])
            values = np.array([float(r[key]) for r in part])
            return float((values * episodes).sum() / episodes.sum())
        early, late = run_rows[: n // 10 + 1], run_rows[-(n // 5):]
        assert pooled(late, "mean_return") > pooled(early, "mean_return") + 1.0, run
        assert pooled(late, "crash_rate") < pooled(early, "crash_rate"), run


def test_eval_json_and_reference_agree(cli_run):
    _, out = cli_run
    evaluation = json.loads((out / "eval.json").read_text())
    assert evaluation["cases"] == [c if t is None else f"{c}@{t:g}" for c, t in sc.CASES]
    for scenario in ("sharing", "no_sharing"):
        rows = evaluation["summary"][scenario]
        assert len(rows) == 10
        for row in rows:
            assert np.isfinite(row["nominal_return_mean"])
            assert 0.0 <= row["jittered_episode_crash_rate"] <= 1.0
            assert np.isfinite(row["reference_return_mean"])
    # The same greedy policies in both simulators: the JAX env's nominal episodes should be
    # highway-env's (the simulators are held to each other by parity_tests/).
    nominal = np.array(evaluation["nominal"]["return"])
    reference = np.array(evaluation["reference"]["return"])
    assert nominal.shape == reference.shape == (2, 10)
    assert np.median(np.abs(nominal - reference)) < 1e-3


def test_checkpoint_loads_back_and_refuses_another_config(cli_run):
    _, out = cli_run
    config = read_learner_config(out)
    ck = load_checkpoint(out / "checkpoint.msgpack", config=config, obs_dim=sc.OBS_DIM,
                         num_actions=len(sc.ACTIONS))
    assert [r["sharing"] for r in ck.runs] == [True, False]
    assert jax.tree.leaves(ck.params)[0].shape[0] == 2
    with pytest.raises(CheckpointError, match="hidden_sizes"):
        load_checkpoint(out / "checkpoint.msgpack", config=config.replace(hidden_sizes=(64,)))
    with pytest.raises(CheckpointError, match="holds PQN policies, expected DQN"):
        load_checkpoint(out / "checkpoint.msgpack", config=DQNConfig())
    # The loaded parameters replay the evaluation's highway-env episodes of the first cases.
    evaluation = json.loads((out / "eval.json").read_text())
    replay = reference_episodes(ck.params, [r["sharing"] for r in ck.runs], cases=2)
    np.testing.assert_array_equal(replay["actions"],
                                  np.array(evaluation["reference"]["actions"])[:, :2])


def test_preempted_main_job_resumes_to_the_same_numbers(cli_run, tmp_path):
    """The main job stopped by SIGTERM halfway (as a cluster preempts it), then rerun with
    --resume: the checkpoint, metrics.csv and eval.json of the uninterrupted run, bit for bit
    (the same compiled programs: this process's)."""
    _, whole = cli_run

    progress = []

    def preempt_at_second_chunk(line: str) -> None:
        if line.startswith("["):
            progress.append(line)
            if len(progress) == 2:
                raise interrupts.Interrupted(signal.SIGTERM)

    experiment = dqn.experiment_from_args(dqn.build_parser().parse_args(
        [*CLI_ARGS, "--out", str(tmp_path)]))
    cut = run_experiment(experiment, log=preempt_at_second_chunk)
    assert cut.status == "interrupted" and cut.iterations_done == ITERATIONS // 2
    assert not (tmp_path / "eval.json").exists()  # SIGTERM: no evaluation, a quick exit
    assert dqn.main([*CLI_ARGS, "--out", str(tmp_path), "--resume"]) == 0
    pa, pb = (jax.tree.leaves(load_checkpoint(out / "checkpoint.msgpack").params)
              for out in (whole, tmp_path))
    assert all(np.array_equal(a, b) for a, b in zip(pa, pb, strict=True))
    rows = [[{k: v for k, v in row.items() if k != "run_id"}
             for row in csv.DictReader((out / "metrics.csv").open())] for out in (whole, tmp_path)]
    assert rows[0] == rows[1]
    run_specific = ("run_id", "commit", "code_sha256", "timing")
    evaluations = [{k: v for k, v in json.loads((out / "eval.json").read_text()).items()
                    if k not in run_specific} for out in (whole, tmp_path)]
    assert evaluations[0] == evaluations[1]


def test_nominal_starts_are_the_scenarios_nominal_starts():
    """`reset_case` with jitter off, compiled, is `reset_to(Scenario.nominal(...))` exactly;
    and the evaluation plays the paper's cases in `CASES` order (its labels)."""
    env = jaxmerge.IntentMerge()
    evaluator = Evaluator(env, lambda params, obs: obs[..., :len(sc.ACTIONS)])
    assert evaluator.episodes.labels == list(CASE_LABELS)
    reset = jax.jit(jax.vmap(env.reset_case, in_axes=(0, 0, None)))
    for sharing in (True, False):
        params = env.default_params.replace(sharing=jnp.asarray(sharing),
                                            jitter=jnp.asarray(False))
        keys = jax.random.split(jax.random.key(sharing), len(sc.CASES))
        compiled = reset(keys, jnp.arange(len(sc.CASES)), params)
        host = jax.tree.map(lambda *xs: jnp.stack(xs), *[
            env.reset_to(sc.Scenario.nominal(intent, trigger, sharing))
            for intent, trigger in sc.CASES])
        for a, b in zip(jax.tree.leaves(compiled), jax.tree.leaves(host), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_table1_from_the_cli_evaluation(cli_run, tmp_path):
    _, out = cli_run
    evaluation = json.loads((out / "eval.json").read_text())
    rows = rep.table_rows(evaluation)
    assert len(rows) == 10
    assert rows[0]["paper_sharing_reward_mean"] == 2.725
    text = rep.markdown_table(rows, 1, "t")
    assert text.count("\n| ") == 11 and "IDLE | N/A" in text
    verdict = rep.checks(rows)
    assert verdict["cases"] == 10
    assert verdict["sharing_crash_free_all"] == all(r["sharing_crash_pct"] == 0 for r in rows)
    rep.write_csv(tmp_path / "t.csv", rows)
    assert len(list(csv.DictReader((tmp_path / "t.csv").open()))) == 10


@pytest.mark.parametrize("module, args, message", [
    ("train.dqn", ["--seeds", "0"], "--seeds takes a count"),
    ("train.reproduce", ["--seeds", "0"], "--seeds takes a count"),
    ("train.dqn", ["--out", "/proc/jaxmerge-test"], "cannot write to --out"),
    ("train.dqn", ["--n-envs", "0"], "needs an int >= 1"),
])
def test_bad_input_is_a_one_line_error(module, args, message):
    proc = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].count("error") == 1


def test_help_lists_the_options():
    proc = subprocess.run([sys.executable, "-m", "train.dqn", "--help"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0
    for flag in ("--n-envs", "--seeds", "--sharing", "--preset", "--total-steps", "--out"):
        assert flag in proc.stdout
