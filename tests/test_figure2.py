"""`scripts/figure2.py`: Figure 2 from a training output folder, the paper's or a layout's.

Runs on checkpoints of untrained Q-networks (made here, no training): the figure's layout and
file, its episodes against the evaluation's highway-env episodes of the same policies (same
greedy rule, same starts), the snapshot at the merge, a layout's checkpoint, and the refusal of
a missing seed or an unknown case.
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
from jaxmerge.layout import LAYOUTS
from train.agents.dqn.config import DQNConfig
from train.agents.mapqn.config import MAPQNConfig
from train.agents.mapqn.train import Trainer
from train.checkpoint import load_checkpoint, save_checkpoint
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
    assert [t.split(" -- ")[0] for t in titles[::2]] == list(figure2.FIGURE2_CASES)
    assert [("with sharing" in t, "without sharing" in t) for t in titles[:2]] == [
        (True, False), (False, True)]


def test_episodes_are_the_evaluations(run_dir):
    """The greedy IDLE episode of each run: the same return as the evaluation's highway-env
    episodes of the same policies, to the parity's float32 reward tolerance per step, the same
    length, merge and crash; the panel ends at the merge."""
    figure2 = load_script()
    checkpoint = load_checkpoint(run_dir / "checkpoint.msgpack")
    env, policy, _ = figure2.policy_of(checkpoint)
    reference = reference_episodes(checkpoint.params, [True, False], cases=1)
    for index, sharing in enumerate((True, False)):
        obs, state = env.reset_to(env.layout.nominal(("IDLE",), (None,), sharing))
        episode = jax.device_get(figure2.greedy_episode(
            env, policy, checkpoint.run_params(index), obs, state, record=True))
        length = int(np.sum(np.any(episode["actions"] >= 0, axis=1)))
        assert length == reference["length"][index, 0]
        assert episode["return"][0] == pytest.approx(reference["return"][index, 0],
                                                     abs=3e-4 * length)
        merge_step = int(episode["merge_step"][0])
        assert (merge_step >= 0) == reference["merged"][index, 0]
        assert episode["crashed"][0] == reference["crashed"][index, 0]
        panel = figure2.panel(episode, state, "IDLE", sharing)
        # The start and the states up to the merge (to the end without one).
        assert panel["positions"].shape == (
            (merge_step if merge_step >= 0 else length) + 1, sc.NUM_VEHICLES, 2)
        np.testing.assert_array_equal(panel["positions"][0], state.vehicles.position)


def test_panel_snapshot_at_merge():
    figure2 = load_script()
    start = type("Start", (), {"vehicles": type("V", (), {
        "position": np.zeros((6, 2)), "heading": np.zeros(6), "crashed": np.zeros(6, bool)})})
    actions = np.full((20, 1), -1)
    actions[:8] = 0
    episode = {"trajectory": {"position": np.ones((20, 6, 2)), "heading": np.zeros((20, 6)),
                              "crashed": np.zeros((20, 6), bool)},
               "actions": actions, "merge_step": np.array([3]), "return": np.array([1.5]),
               "crashed": np.array([False])}
    panel = figure2.panel(episode, start, "SLOWER@190", True)
    assert len(panel["positions"]) == 4 and "merges at step 3, return 1.500" in panel["title"]
    assert panel["title"].startswith("SLOWER@190 -- with sharing")
    unmerged = figure2.panel(dict(episode, merge_step=np.array([-1]), crashed=np.array([True])),
                             start, "IDLE", False)
    assert len(unmerged["positions"]) == 9 and "no merge, crashes at step 8" in unmerged["title"]


def test_a_layouts_checkpoint(tmp_path, capsys):
    """A layout's checkpoint (`train.reproduce --layout`'s training/ folder) draws its
    receivers, one merge step and return each, in its default cases."""
    figure2 = load_script()
    config = MAPQNConfig(layout="two_by_two", hidden_sizes=(16, 16))
    trainer = Trainer(config)
    params = jax.vmap(lambda key: init_params(trainer.network, key, trainer.input_dim))(
        jnp.stack([jax.random.key(1), jax.random.key(2)]))
    (tmp_path / "training").mkdir()
    save_checkpoint(tmp_path / "training" / "checkpoint.msgpack", config, params, RUNS,
                    trainer.input_dim, len(sc.ACTIONS))
    assert figure2.main([str(tmp_path)]) == 0
    assert (tmp_path / "training" / "figure2.png").stat().st_size > 10_000
    titles = [line for line in capsys.readouterr().out.splitlines() if " -- " in line]
    labels = figure2.default_cases([figure2.case_label(c) for c in LAYOUTS["two_by_two"].cases])
    assert [t.split(" -- ")[0] for t in titles[::2]] == labels
    assert all(t.count("return") == 2 for t in titles)  # two receivers


def test_missing_seed_and_unknown_case_are_refused(run_dir, capsys):
    figure2 = load_script()
    assert figure2.main([str(run_dir), "--seed", "0"]) == 2
    assert "no pair of runs with seed 0" in capsys.readouterr().err
    assert figure2.main([str(run_dir), "--cases", "IDLE+IDLE"]) == 2
    assert "unknown case 'IDLE+IDLE'" in capsys.readouterr().err
