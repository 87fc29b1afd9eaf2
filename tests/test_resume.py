"""Runs that lose nothing: SIGTERM is handled as Ctrl-C, a second signal while saving loses
nothing saved, and `--resume` continues an interrupted training to the numbers of an
uninterrupted one, bit for bit (on the stand-in env here; on the real env in
test_train_intent_merge)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from test_pqn import CONFIG as PQN_CONFIG
from test_train_experiment import CONFIG as DQN_CONFIG
from test_train_experiment import InterruptAfter
from test_train_toy_env import ChainEnv

from train import interrupts
from train.checkpoint import load_checkpoint
from train.experiment import ExperimentConfig, run_experiment
from train.run_folder import RunFolderError, read_json
from train.snapshot import SNAPSHOT_NAME, load_snapshot

ROOT = Path(__file__).resolve().parents[1]


def experiment(config, out: Path, **changes) -> ExperimentConfig:
    return ExperimentConfig(learner=config, seeds=(0, 1), sharing=(True, False), out=out,
                            evaluation=None, progress_reports=5, **changes)


def quiet(line: str) -> None:
    pass


def metrics_rows(out: Path) -> list[dict]:
    """metrics.csv's rows without the run id (which differs between two runs)."""
    return [{k: v for k, v in row.items() if k != "run_id"}
            for row in csv.DictReader((out / "metrics.csv").open())]


def same_params(a: Path, b: Path) -> bool:
    pa = jax.tree.leaves(load_checkpoint(a / "checkpoint.msgpack").params)
    pb = jax.tree.leaves(load_checkpoint(b / "checkpoint.msgpack").params)
    return all(np.array_equal(x, y) for x, y in zip(pa, pb, strict=True))


@pytest.mark.parametrize("config", [DQN_CONFIG, PQN_CONFIG], ids=["dqn", "pqn"])
def test_interrupted_then_resumed_equals_uninterrupted(tmp_path, config):
    whole = run_experiment(experiment(config, tmp_path / "whole"), env=ChainEnv(), log=quiet)
    cut = run_experiment(experiment(config, tmp_path / "cut"), env=ChainEnv(),
                         log=InterruptAfter(2))
    assert cut.status == "interrupted" and 0 < cut.iterations_done < whole.iterations_done
    assert read_json(tmp_path / "cut" / "run.json")["status"] == "interrupted"
    resumed = run_experiment(experiment(config, tmp_path / "cut"), env=ChainEnv(), log=quiet,
                             existing="resume")
    assert resumed.status == "complete" and resumed.iterations_done == whole.iterations_done
    assert same_params(tmp_path / "whole", tmp_path / "cut")
    assert metrics_rows(tmp_path / "whole") == metrics_rows(tmp_path / "cut")
    for name in whole.metrics:
        np.testing.assert_array_equal(whole.metrics[name], resumed.metrics[name])
    run = read_json(tmp_path / "cut" / "run.json")
    assert run["resumed_from"] == cut.iterations_done
    assert run["run_id"] == read_json(tmp_path / "cut" / "config.json")["run_id"]


def test_a_complete_run_is_read_back_and_other_settings_refused(tmp_path):
    out = tmp_path / "done"
    first = run_experiment(experiment(DQN_CONFIG, out), env=ChainEnv(), log=quiet)
    lines = []
    again = run_experiment(experiment(DQN_CONFIG, out), env=ChainEnv(), log=lines.append,
                           existing="resume")
    assert any("complete already" in line for line in lines)
    assert not any(line.startswith("[") for line in lines)  # no chunk trained again
    for a, b in zip(jax.tree.leaves(first.params), jax.tree.leaves(again.params), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(first.metrics["return_sum"], again.metrics["return_sum"])
    with pytest.raises(RunFolderError, match=r"another learner config \(learning_rate"):
        run_experiment(experiment(DQN_CONFIG.replace(learning_rate=1e-3), out),
                       env=ChainEnv(), log=quiet, existing="resume")
    with pytest.raises(RunFolderError, match="another set of runs"):
        run_experiment(ExperimentConfig(learner=DQN_CONFIG, seeds=(5,), out=out,
                                        evaluation=None, progress_reports=5),
                       env=ChainEnv(), log=quiet, existing="resume")
    with pytest.raises(RunFolderError, match="no run to resume"):
        run_experiment(experiment(DQN_CONFIG, tmp_path / "empty"), env=ChainEnv(),
                       log=quiet, existing="resume")


def test_signals_are_held_while_saving():
    before = signal.getsignal(signal.SIGTERM)
    with interrupts.held() as record:
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGINT)
    assert record.signum == signal.SIGTERM  # the first one, and no exception
    with pytest.raises(interrupts.Interrupted) as error, interrupts.terminate_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
    assert error.value.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) == before  # restored


class SignalsAt:
    """A log function that sends this process real signals: SIGTERM at the 2nd progress line
    (the first stop), SIGINT when the resumable files are being written (a second stop)."""

    def __init__(self):
        self.progress, self.lines = 0, []

    def __call__(self, line: str) -> None:
        self.lines.append(line)
        if line.startswith("["):
            self.progress += 1
            if self.progress == 2:
                os.kill(os.getpid(), signal.SIGTERM)
        if line.startswith("wrote "):
            os.kill(os.getpid(), signal.SIGINT)


def test_a_second_signal_while_saving_loses_nothing(tmp_path):
    log = SignalsAt()
    result = run_experiment(experiment(DQN_CONFIG, tmp_path), env=ChainEnv(), log=log)
    assert result.status == "interrupted" and result.signum == signal.SIGTERM
    assert any("Ctrl-C while saving: saved" in line for line in log.lines)
    run_id = read_json(tmp_path / "config.json")["run_id"]
    assert read_json(tmp_path / "run.json")["iterations_done"] == result.iterations_done
    assert load_checkpoint(tmp_path / "checkpoint.msgpack", run_id=run_id)
    _, _, done, _ = load_snapshot(tmp_path / SNAPSHOT_NAME,
                                  run_experiment_template(tmp_path), run_id)
    assert done == result.iterations_done
    assert not (tmp_path / "learning_curves.png").exists()  # the optional work was skipped


def run_experiment_template(out: Path):
    """A fresh state of `experiment(DQN_CONFIG, out)`'s trainer (the snapshot's template)."""
    import jax.numpy as jnp

    from train.agents import make_trainer
    from train.batched import stack_trees
    from train.experiment import default_run_params

    exp = experiment(DQN_CONFIG, out)
    env = ChainEnv()
    trainer = make_trainer(DQN_CONFIG, env)
    keys = jnp.stack([jax.random.key(run["seed"]) for run in exp.runs])
    params = stack_trees([default_run_params(env, run) for run in exp.runs])
    return trainer.batched().init(keys, params)


SIGTERM_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from test_train_toy_env import ChainEnv
    from test_train_experiment import CONFIG
    from train.experiment import ExperimentConfig, run_experiment
    from train.dqn import exit_status
    config = CONFIG.replace(total_steps=4 * 200_000)  # long: it is stopped long before the end
    exp = ExperimentConfig(learner=config, seeds=(0,), sharing=(True,), out={out!r},
                           evaluation=None, progress_reports=400)
    sys.exit(exit_status(run_experiment(exp, env=ChainEnv(),
                                        log=lambda line: print(line, flush=True))))
""")


def test_sigterm_keeps_every_finished_chunk(tmp_path):
    """What SLURM, Kubernetes and `timeout` send: the chunk in flight is finished, metrics,
    checkpoint, snapshot and run.json written, and the exit status is 128 + 15."""
    script = SIGTERM_SCRIPT.format(tests=str(ROOT / "tests"), out=str(tmp_path))
    process = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    lines = []
    for line in process.stdout:
        lines.append(line)
        if line.startswith("[") and sum(x.startswith("[") for x in lines) == 3:
            process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=120) == 128 + signal.SIGTERM, "".join(lines)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["status"] == "interrupted" and run["iterations_done"] >= 3 * 500
    checkpoint = load_checkpoint(tmp_path / "checkpoint.msgpack", run_id=run["run_id"])
    assert checkpoint.extra["iterations_done"] == run["iterations_done"]
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert max(int(r["iteration"]) for r in rows) == run["iterations_done"]
    assert (tmp_path / SNAPSHOT_NAME).exists()
