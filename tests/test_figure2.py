"""`scripts/figure2.py`: the paper's Figure 2 from a training output folder.

Runs on a checkpoint of untrained Q-networks (made here, no training): the figure's layout and
file, its episodes against the evaluation's highway-env episodes of the same policies (same
greedy rule, same starts), the snapshot at the merge, and the refusal of a missing seed.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib.image
import numpy as np
import pytest

from jaxmerge import scenario as sc
from train.agents.dqn.config import DQNConfig
from train.checkpoint import save_checkpoint
from train.evaluation import reference_episodes
from train.networks import init_params, make_q_network

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "figure2.py"
CONFIG = DQNConfig(hidden_sizes=(16, 16), total_steps=100, learning_starts=10)
RUNS = ({"run": 0, "seed": 4, "sharing": True}, {"run": 1, "seed": 4, "sharing": False})


def load_script():
    spec = importlib.util.spec_from_file_location("figure2", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """An output folder holding only a checkpoint of two untrained runs (seed 4, on / off).

    Initialised from keys 7 and 9, whose greedy policies differ from the nominal IDLE start:
    the first merges at step 11 and reaches the end of the road, the second crashes at
    step 13 without merging."""
    out = tmp_path_factory.mktemp("run")
    network = make_q_network(len(sc.ACTIONS), CONFIG.hidden_sizes)
    params = [init_params(network, jax.random.key(k), sc.OBS_DIM) for k in (7, 9)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *params)
    save_checkpoint(out / "checkpoint.msgpack", CONFIG, stacked, RUNS, sc.OBS_DIM,
                    len(sc.ACTIONS))
    return out


def test_figure2_png(run_dir, capsys):
    figure2 = load_script()
    assert figure2.main([str(run_dir)]) == 0
    image = matplotlib.image.imread(run_dir / "figure2.png")
    assert image.shape[1] == 2 * 8 * 130  # two columns of `render.figure2`'s 8-inch panels
    titles = [line for line in capsys.readouterr().out.splitlines() if " -- " in line]
    assert len(titles) == 2 * len(figure2.FIGURE2_CASES)
    assert [("with intent" in t, "without intent" in t) for t in titles[:2]] == [
        (True, False), (False, True)]


def test_episodes_are_the_evaluations(run_dir):
    """The greedy IDLE episode of each run: the same return as the evaluation's (c), the same
    policies on highway-env, to the parity's float32 reward tolerance per step."""
    figure2 = load_script()
    checkpoint = figure2.load_checkpoint(run_dir / "checkpoint.msgpack")
    reference = reference_episodes(checkpoint.params, [True, False], cases=1)
    for index, sharing in enumerate((True, False)):
        params = jax.device_get(checkpoint.run_params(index))
        episode = figure2.greedy_episode(params, sc.Scenario.nominal("IDLE", sharing=sharing))
        assert episode["length"] == reference["length"][index, 0]
        assert episode["return"] == pytest.approx(reference["return"][index, 0],
                                                  abs=3e-4 * episode["length"])
        assert episode["positions"].shape == (episode["length"] + 1, sc.NUM_VEHICLES, 2)
        assert (episode["merge_step"] >= 0) == reference["merged"][index, 0]
        assert episode["crashed_av1"] == reference["crashed"][index, 0]


def test_panel_snapshot_at_merge():
    figure2 = load_script()
    episode = {"positions": np.zeros((9, 6, 2)), "headings": np.zeros((9, 6)),
               "crashed": np.zeros((9, 6), bool), "return": 1.5, "merge_step": 3, "length": 8,
               "crashed_av1": False}
    panel = figure2.panel(episode, "SLOWER", 190.0, True)
    assert len(panel["positions"]) == 4 and "merges at step 3" in panel["title"]
    assert "SLOWER at 190 m -- with intent sharing" in panel["title"]
    unmerged = figure2.panel(dict(episode, merge_step=-1, crashed_av1=True), "IDLE", None, False)
    assert len(unmerged["positions"]) == 9 and "no merge, crashes at step 8" in unmerged["title"]


def test_missing_seed_is_refused(run_dir):
    with pytest.raises(SystemExit):
        load_script().main([str(run_dir), "--seed", "0"])
