"""The experiment driver on the stand-in env: files written, and Ctrl-C keeps finished chunks."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from test_train_toy_env import ChainEnv

from train.agents.dqn.config import DQNConfig
from train.agents.pqn.config import PQNConfig
from train.checkpoint import load_checkpoint
from train.experiment import (
    CSV_COLUMNS,
    ExperimentConfig,
    learner_config,
    read_learner_config,
    run_experiment,
    write_metrics_csv,
)

ROOT = Path(__file__).resolve().parents[1]

CONFIG = DQNConfig(hidden_sizes=(32, 32), buffer_size=800, learning_starts=80, batch_size=16,
                   target_update_interval=32, total_steps=4 * 200, n_envs=4)


class InterruptAfter:
    """A log function that raises KeyboardInterrupt at the n-th progress line, as Ctrl-C."""

    def __init__(self, n: int):
        self.n, self.progress_lines, self.lines = n, 0, []

    def __call__(self, line: str) -> None:
        self.lines.append(line)
        if line.startswith("["):
            self.progress_lines += 1
            if self.progress_lines == self.n:
                raise KeyboardInterrupt


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("interrupted")
    log = InterruptAfter(2)
    exp = ExperimentConfig(learner=CONFIG, seeds=(0, 1), sharing=(True, False), out=out,
                           evaluation=None, progress_reports=5)
    return run_experiment(exp, env=ChainEnv(), log=log), log


def test_interrupt_keeps_the_finished_chunks(interrupted):
    result, log = interrupted
    out = result.out
    assert result.status == "interrupted"
    assert result.iterations_done == 2 * CONFIG.num_iterations // 5
    assert any("progress" not in line and "interrupted" in line for line in log.lines)
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted" and run["iterations_done"] == result.iterations_done
    ck = load_checkpoint(out / "checkpoint.msgpack", config=CONFIG)
    assert ck.extra["iterations_done"] == result.iterations_done
    assert [r["sharing"] for r in ck.runs] == [True, True, False, False]
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert {int(r["run"]) for r in rows} == {0, 1, 2, 3}
    assert max(int(r["iteration"]) for r in rows) == result.iterations_done
    assert (out / "learning_curves.png").stat().st_size > 1000
    config = json.loads((out / "config.json").read_text())
    assert config["learner"] == CONFIG.to_dict()


def test_complete_run_writes_every_file(tmp_path):
    exp = ExperimentConfig(learner=CONFIG, seeds=(3,), sharing=(True,), out=tmp_path,
                           evaluation=None, progress_reports=4, curve_points=10)
    lines = []
    result = run_experiment(exp, env=ChainEnv(), log=lines.append)
    assert result.status == "complete" and result.iterations_done == CONFIG.num_iterations
    assert lines[1].startswith("compiling") and lines[2].startswith("compiled in")
    assert any(line.startswith("memory:") for line in lines[:4])
    progress = [line for line in lines if "env steps/s" in line]
    assert len(progress) >= 1 and "return" in progress[0]
    for name in ("config.json", "metrics.csv", "checkpoint.msgpack", "learning_curves.png",
                 "run.json"):
        assert (tmp_path / name).exists(), name
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert len(rows) == 10 and rows[-1]["updates"] == str(CONFIG.num_updates)
    returns = np.array([float(r["mean_return"]) for r in rows])
    assert np.isfinite(returns[-3:]).all()
    timing = json.loads((tmp_path / "run.json").read_text())["timing"]
    assert timing["compile_s"] > 0 and timing["env_steps_per_s"] > 0


def test_metrics_csv_holds_every_variant_key(tmp_path):
    """Runs whose variants carry different keys: every key a column, blank where a run has
    none."""
    runs = [{"run": 0, "seed": 0, "sharing": True, "mode": "learn", "cases": "IDLE+FASTER@190"},
            {"run": 1, "seed": 0, "sharing": True, "mode": "paper"}]
    row = {k: 0 for k in CSV_COLUMNS[3:]}
    write_metrics_csv(tmp_path / "m.csv", runs, [[row], [row]])
    rows = list(csv.DictReader((tmp_path / "m.csv").open()))
    assert [r["mode"] for r in rows] == ["learn", "paper"]
    assert [r["cases"] for r in rows] == ["IDLE+FASTER@190", ""]


def test_config_json_of_older_runs_still_reads():
    # Runs written before the learner's key was named for what it holds store it as "dqn"
    # (the committed main job is one); `train.reproduce --from-run` reads them.
    old = json.loads((ROOT / "train/results/main-job/config.json").read_text())
    assert "dqn" in old and "learner" not in old
    config = read_learner_config(ROOT / "train/results/main-job")
    assert isinstance(config, PQNConfig) and config.n_envs == 4096
    assert learner_config({"learner": old["dqn"]}) == config
    with pytest.raises(ValueError, match="no learner's config"):
        learner_config({"algorithm": "pqn"})
