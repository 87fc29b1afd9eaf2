"""`benchmarks.sb3_baseline` at a tiny budget (skipped without the optional `baselines` extra):
the three runs' result structure, positive per-step costs, the 10-case evaluation, and the
RESULTS.md section written once and replaced on a second write."""

from __future__ import annotations

import json
import math

import pytest

from jaxmerge import scenario as sc
from train.agents.dqn.config import paper
from train.evaluation import CASE_LABELS

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from benchmarks import sb3_baseline  # noqa: E402  (after the skips: needs SB3 and torch)

# The paper's config at a tiny budget and network, so that the test is quick; the structure
# and the timing logic are those of the full benchmark.
TINY = paper().replace(total_steps=200, learning_starts=100, buffer_size=500,
                       hidden_sizes=(32, 32), target_update_interval=20)


@pytest.fixture(scope="module")
def result():
    return sb3_baseline.benchmark(TINY, sharing=True, seed=0, command="pytest",
                                  log=lambda _: None)


def test_sb3_kwargs_mirror_the_config():
    kwargs = sb3_baseline.sb3_kwargs(paper())
    assert kwargs["policy_kwargs"]["net_arch"] == [512, 512]
    assert (kwargs["learning_rate"], kwargs["buffer_size"], kwargs["learning_starts"],
            kwargs["batch_size"], kwargs["gamma"], kwargs["target_update_interval"]) == (
        5e-4, 15_000, 1_000, 32, 0.95, 50)
    with pytest.raises(ValueError, match="n_envs"):
        sb3_baseline.sb3_kwargs(paper().replace(n_envs=4))


def test_runs_and_costs(result):
    assert set(result["runs"]) == set(sb3_baseline.RUN_LABELS)
    for name, run in result["runs"].items():
        assert run["collect_steps"] == TINY.learning_starts, name
        assert run["train_steps"] == TINY.total_steps - TINY.learning_starts, name
        for key in ("collect_s_per_step", "train_s_per_step", "s_per_step",
                    "full_run_s_extrapolated"):
            assert math.isfinite(run[key]) and run[key] > 0, (name, key)
        assert run["wall_s"] >= run["setup_s"] + run["learn_s"] * 0.99, name
        assert len(run["load_before"]) == len(run["load_after"]) == 3, name
    json.dumps(result)  # JSON-ready


def test_evaluation_covers_the_ten_cases(result):
    for name, run in result["runs"].items():
        evaluation = run["evaluation"]
        assert [row["case"] for row in evaluation["cases"]] == list(CASE_LABELS), name
        assert len(evaluation["cases"]) == len(sc.CASES) == 10
        for row in evaluation["cases"]:
            assert 1 <= row["length"] == len(row["actions"]) <= sc.MAX_EPISODE_STEPS
            assert all(0 <= a < len(sc.ACTIONS) for a in row["actions"])
        assert 0 <= evaluation["crashes"] <= 10 and 0 <= evaluation["merges"] <= 10


def test_results_section_is_replaced(result, tmp_path):
    path = tmp_path / "RESULTS.md"
    path.write_text("# Results\n\n## Parity\n\nkept\n")
    sb3_baseline.write_results(result, path)
    sb3_baseline.write_results(result, path)
    text = path.read_text()
    assert text.count(sb3_baseline.SECTION) == 1
    assert "## Parity\n\nkept" in text and "extrapolated" in text
    assert all(label in text for label in CASE_LABELS)
