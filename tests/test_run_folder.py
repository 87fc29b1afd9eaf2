"""Run folders that cannot be mixed (`train.run_folder`), and sealed checkpoints: a folder of
another run is refused, two writers on one folder are refused, stale locks are taken over,
readers refuse files of two runs and name the file they cannot read, a flipped byte in a
checkpoint is a one-line `CheckpointError`."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from test_train_experiment import CONFIG
from test_train_toy_env import ChainEnv

from train import reproduce
from train.checkpoint import (
    FORMAT,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
    write_sealed,
)
from train.experiment import ExperimentConfig, run_experiment
from train.run_folder import (
    LOCK_NAME,
    RunFolder,
    RunFolderError,
    atomic_write,
    check_same_run,
    read_json,
)

ROOT = Path(__file__).resolve().parents[1]


def toy_experiment(out: Path, **changes) -> ExperimentConfig:
    return ExperimentConfig(learner=CONFIG, seeds=(0,), sharing=(True,), out=out,
                            evaluation=None, progress_reports=2, **changes)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A complete toy run's folder."""
    out = tmp_path_factory.mktemp("finished")
    result = run_experiment(toy_experiment(out), env=ChainEnv(), log=lambda line: None)
    assert result.status == "complete"
    return out


def test_every_file_carries_the_run_id(finished):
    run_id = read_json(finished / "config.json")["run_id"]
    assert len(run_id) == 12
    assert read_json(finished / "run.json")["run_id"] == run_id
    assert load_checkpoint(finished / "checkpoint.msgpack", run_id=run_id).run_id == run_id
    rows = (finished / "metrics.csv").read_text().splitlines()
    assert rows[0].endswith(",run_id") and all(r.endswith(run_id) for r in rows[1:])
    from PIL import Image

    assert Image.open(finished / "learning_curves.png").text["run_id"] == run_id
    assert not (finished / LOCK_NAME).exists()  # released at the end


def test_a_folder_of_another_run_is_refused_then_overwritten(finished, tmp_path):
    out = tmp_path / "reused"
    run_experiment(toy_experiment(out), env=ChainEnv(), log=lambda line: None)
    first = read_json(out / "config.json")["run_id"]
    with pytest.raises(RunFolderError, match="holds another run's files.*--overwrite"):
        run_experiment(toy_experiment(out), env=ChainEnv(), log=lambda line: None)
    assert read_json(out / "config.json")["run_id"] == first  # nothing was touched
    (out / "notes.txt").write_text("mine")
    run_experiment(toy_experiment(out), env=ChainEnv(), log=lambda line: None,
                   existing="overwrite")
    second = read_json(out / "config.json")["run_id"]
    assert second != first
    assert check_same_run(out, ("config.json", "run.json"))["run.json"]["run_id"] == second
    assert (out / "notes.txt").read_text() == "mine"  # only the run's own files are replaced


def test_a_second_writer_is_refused_and_a_stale_lock_taken_over(tmp_path):
    holder = RunFolder.claim(tmp_path / "busy")
    with pytest.raises(RunFolderError, match=f"in use by pid {os.getpid()}"):
        RunFolder.claim(tmp_path / "busy")
    holder.release()
    RunFolder.claim(tmp_path / "busy").release()  # free again
    # A lock left by a process that is gone (killed before it could drop it) is stale.
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    lock = tmp_path / "stale" / LOCK_NAME
    lock.parent.mkdir()
    lock.write_text(json.dumps({"pid": int(dead.stdout), "host": socket.gethostname()}))
    RunFolder.claim(tmp_path / "stale").release()
    # On another host the holder cannot be checked: refused, naming the lock to delete.
    lock.write_text(json.dumps({"pid": 1, "host": "elsewhere"}))
    with pytest.raises(RunFolderError, match=f"elsewhere.*delete {lock}"):
        RunFolder.claim(tmp_path / "stale")


def test_two_processes_on_one_folder(tmp_path):
    """A second process started on a folder a running training holds refuses in one line."""
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT / 'tests')!r})
        from train.run_folder import RunFolder
        folder = RunFolder.claim({str(tmp_path)!r})
        print("claimed", flush=True)
        time.sleep(60)
    """)
    first = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert first.stdout.readline().strip() == "claimed"
        code = subprocess.run(
            [sys.executable, "-m", "train.dqn", "--preset", "fast", "--out", str(tmp_path),
             "--no-compile-cache"], capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert code.returncode == 2
        lines = code.stderr.strip().splitlines()
        assert len(lines) == 1 and f"in use by pid {first.pid}" in lines[0], code.stderr
    finally:
        first.kill()
        first.wait()


def test_readers_refuse_files_of_two_runs_and_name_bad_files(finished, tmp_path, capsys):
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for name in ("config.json", "run.json"):
        (mixed / name).write_bytes((finished / name).read_bytes())
    (mixed / "eval.json").write_text(json.dumps({"run_id": "0123456789ab", "runs": []}))
    assert reproduce.main(["--from-run", str(mixed), "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mixes files of different runs" in err[0]
    (mixed / "eval.json").write_text('{"runs": [1, 2,')
    assert reproduce.main(["--from-run", str(mixed), "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{mixed / 'eval.json'} is not valid JSON" in err[0]
    run_id = read_json(finished / "config.json")["run_id"]
    with pytest.raises(CheckpointError, match="belongs to run .* not to run abc"):
        load_checkpoint(finished / "checkpoint.msgpack", run_id="abc")
    assert load_checkpoint(finished / "checkpoint.msgpack", run_id=run_id).runs


def test_atomic_write_leaves_no_partial_file(tmp_path):
    path = tmp_path / "f.json"
    atomic_write(path, "old")
    atomic_write(path, "new")
    assert path.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["f.json"]  # no temporary left


def _checkpoint(tmp_path) -> Path:
    from train.networks import init_params, make_q_network

    network = make_q_network(5, CONFIG.hidden_sizes, CONFIG.layer_norm)
    params = jax.tree.map(lambda x: np.asarray(x)[None],
                          init_params(network, jax.random.key(0), 29))
    return save_checkpoint(tmp_path / "checkpoint.msgpack", CONFIG, params,
                           [{"seed": 0, "sharing": True}], 29, 5)


@pytest.mark.parametrize("where", [0.2, 0.5, 0.9])
def test_a_flipped_byte_is_a_checkpoint_error(tmp_path, where):
    path = _checkpoint(tmp_path)
    assert load_checkpoint(path, CONFIG).runs == ({"seed": 0, "sharing": True},)
    data = bytearray(path.read_bytes())
    data[int(where * len(data))] ^= 0x40
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=str(path)) as error:
        load_checkpoint(path, CONFIG)
    assert "\n" not in str(error.value)


def test_a_cut_or_incomplete_checkpoint_is_a_checkpoint_error(tmp_path):
    path = _checkpoint(tmp_path)
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(CheckpointError, match="corrupt|cut short"):
        load_checkpoint(path)
    write_sealed(path, FORMAT, {"config": CONFIG.to_dict(), "obs_dim": 29, "num_actions": 5,
                                "runs": []})
    with pytest.raises(CheckpointError, match="lacks params"):
        load_checkpoint(path)


def test_lock_is_released_when_a_run_fails(tmp_path):
    """A run that raises (here: an env without the trainer's API) leaves no lock behind."""
    with pytest.raises(AttributeError):
        run_experiment(toy_experiment(tmp_path), env=object(), log=lambda line: None)
    assert not (tmp_path / LOCK_NAME).exists()
    RunFolder.claim(tmp_path, "overwrite").release()  # claimable again
