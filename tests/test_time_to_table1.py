"""`benchmarks.time_to_table1`'s bookkeeping on hand-made timings (no training): per-run
times, the paper's-stack ratios, the quality figures of an evaluation, the RESULTS.md table."""

from __future__ import annotations

import argparse
import sys
import types

import pytest

import benchmarks
from benchmarks import time_to_table1 as t1

LOAD = {"load_before": [1.0, 1.0, 1.0], "load_after": [2.0, 1.5, 1.0]}
QUALITY = {"sharing_nominal_reward": 1.5, "sharing_crashing_pairs": 3, "sharing_pairs": 20,
           "sharing_jittered_crash_share": 0.25, "no_sharing_nominal_reward": -0.5,
           "no_sharing_crashing_pairs": 7, "no_sharing_pairs": 20,
           "no_sharing_jittered_crash_share": 0.4}


def learners() -> dict:
    """Two seeds x 2 scenarios: a measured default (cold and warm), a fast preset at one seed,
    and the paper's stack extrapolated to 1,000 s per run."""
    timing = {"compile_s": 30.0, "train_s": 50.0, "eval_s": 15.0, "wall_s": 95.0}
    return {
        "default_cold": {"runs": 4, "wall_s": 100.0, "compile_s": 30.0, "timing": timing,
                         "quality": QUALITY, "env_steps_per_run": 102_400, **LOAD},
        "default_warm": {"runs": 4, "wall_s": 50.0, "compile_s": 2.0, "timing": timing,
                         "quality": QUALITY, "env_steps_per_run": 102_400, **LOAD},
        "fast": {"runs": 2, "wall_s": 250.0, "compile_s": 40.0, "timing": timing,
                 "quality": QUALITY, "env_steps_per_run": 48_000, **LOAD},
        "sb3": {"runs": 1, "per_run_s": 1000.0, "extrapolated": True, "compile_s": None,
                "measured_steps": 3000, "quality": None, "env_steps_per_run": 40_000,
                "timing": {"setup_s": 1.0, "collect_s_per_step": 0.01,
                           "train_s_per_step": 0.02, "full_run_steps": 40_000,
                           "full_run_s_extrapolated": 990.0, "eval_s": 9.0,
                           "jittered_eval_s_extrapolated": 900.0}, **LOAD},
    }


def test_per_run_times_and_ratios():
    rows = {row["name"]: row for row in t1.table_rows(learners(), table_runs=4)}
    assert list(rows) == ["default_cold", "default_warm", "fast", "sb3"]
    assert rows["default_cold"]["per_run_s"] == pytest.approx(25.0)
    assert rows["default_warm"]["per_run_s"] == pytest.approx(12.5)
    assert rows["fast"]["per_run_s"] == pytest.approx(125.0)  # wall / (2 M), M = 1
    # The extrapolated row: a Table 1's runs and per run x runs.
    assert rows["sb3"]["runs"] == 4 and rows["sb3"]["wall_s"] == pytest.approx(4000.0)
    assert rows["default_cold"]["paper_stack_ratio"] == pytest.approx(40.0)
    assert rows["default_warm"]["paper_stack_ratio"] == pytest.approx(80.0)
    assert rows["fast"]["paper_stack_ratio"] == pytest.approx(8.0)
    assert rows["sb3"]["paper_stack_ratio"] == pytest.approx(1.0)


def test_no_ratio_without_the_paper_stack():
    data = learners()
    del data["sb3"]
    assert all(row["paper_stack_ratio"] is None for row in t1.table_rows(data, table_runs=4))


def test_quality_of_an_evaluation():
    # Runs scenario-major: 2 seeds with sharing, then the same 2 without; 10 cases each.
    runs = [{"run": i, "seed": i % 2, "sharing": i < 2} for i in range(4)]
    returns = [[1.0] * 10, [3.0] * 10, [0.0] * 10, [-2.0] * 10]
    crashed = [[False] * 10, [True] + [False] * 9, [True] * 3 + [False] * 7, [False] * 10]
    crash_rate = [[0.0] * 10, [0.5] * 10, [0.1] * 10, [0.3] * 10]
    q = t1.quality({"runs": runs, "nominal": {"return": returns, "crashed": crashed},
                    "jittered": {"crash_rate": crash_rate}})
    assert q["sharing_nominal_reward"] == pytest.approx(2.0)
    assert q["no_sharing_nominal_reward"] == pytest.approx(-1.0)
    assert (q["sharing_crashing_pairs"], q["no_sharing_crashing_pairs"]) == (1, 3)
    assert q["sharing_pairs"] == q["no_sharing_pairs"] == 20
    assert q["sharing_jittered_crash_share"] == pytest.approx(0.25)
    assert q["no_sharing_jittered_crash_share"] == pytest.approx(0.2)
    assert "sharing_jittered_crash_share" not in t1.quality(
        {"runs": runs, "nominal": {"return": returns, "crashed": crashed}, "jittered": None})


def test_markdown_table_and_section(tmp_path):
    data = learners()
    result = {"date": "2026-12-20T10:00", "machine": "test CPU", "command": "pytest",
              "versions": {"jax": "0.10.2"}, "load_start": [1.0, 1.0, 1.0],
              "load_end": [2.0, 1.5, 1.0],
              "settings": {"seeds": 2, "fast_seeds": 1, "eval_starts": 4},
              "learners": data, "skipped": {"rejax-dqn": "not installed"},
              "rows": t1.table_rows(data, table_runs=4)}
    text = t1.markdown(result)
    assert text.startswith(t1.SECTION)
    table = [line for line in text.splitlines() if line.startswith("| ")]
    assert len(table) == 1 + 4  # the header and one row per learner
    cold = next(line for line in table if "cold compile cache" in line)
    cells = [cell.strip() for cell in cold.strip("|").split("|")]
    assert cells[1:5] == ["4", "1 min 40 s", "25.0 s", "40.0x"]
    assert cells[7:10] == ["1.50 / -0.50", "3 / 7 of 20", "25 % / 40 %"]
    sb3 = next(line for line in table if "SB3 DQN on highway-env" in line)
    assert "1 h 07 min (extrapolated)" in sb3 and "1.0x" in sb3
    assert "skipped rejax-dqn: not installed" in text
    # Written as env_throughput writes its section: replaced, not appended, the second time.
    results = tmp_path / "RESULTS.md"
    results.write_text("# Benchmark results\n\n## Other\n\nkept\n")
    for _ in range(2):
        t1.write_section(t1.SECTION, text, results)
    written = results.read_text()
    assert written.count(t1.SECTION) == 1 and "## Other\n\nkept" in written


def test_durations_and_overrides():
    assert [t1.format_duration(s) for s in (None, 5.04, 65.0, 3720.0)] == [
        "-", "5.0 s", "1 min 05 s", "1 h 02 min"]
    assert t1.parse_override("pqn.num_steps=4") == ("pqn", "num_steps", 4)
    assert t1.parse_override("dqn.agent=DuelingQNetwork") == ("dqn", "agent", "DuelingQNetwork")
    with pytest.raises(argparse.ArgumentTypeError):
        t1.parse_override("ppo.num_steps=4")
    args = t1.build_parser().parse_args(["--skip", "sb3", "--skip", "fast"])
    assert args.skip == ["sb3", "fast"] and args.seeds == 20 and args.fast_seeds == 5


def test_sb3_record_from_the_baseline_machinery(monkeypatch):
    """`run_sb3` on a stand-in for `benchmarks.sb3_baseline` (SB3 itself is optional): per run
    = set-up + the extrapolated 40,000-step run + the nominal evaluation."""
    calls = {}

    def run_sb3(env_id, config, sharing, seed):
        calls.update(env_id=env_id, steps=config.total_steps, sharing=sharing, seed=seed)
        return {"setup_s": 2.0, "full_run_s_extrapolated": 600.0, "collect_s_per_step": 0.01,
                "train_s_per_step": 0.015, "full_run_steps": 40_000}, lambda obs: 1

    fake = types.SimpleNamespace(
        DEFAULT_STEPS=3_000, REFERENCE_ENV_ID="highway", run_sb3=run_sb3,
        evaluate_reference=lambda policy, sharing, seed: {"mean_return": 0.5, "crashes": 1},
        torch=types.SimpleNamespace(set_num_threads=lambda n: calls.update(threads=n)))
    monkeypatch.setitem(sys.modules, "benchmarks.sb3_baseline", fake)
    monkeypatch.setattr(benchmarks, "sb3_baseline", fake, raising=False)
    record = t1.run_sb3(1_200, eval_starts=4, log=lambda _: None)
    assert calls == {"env_id": "highway", "steps": 1_200, "sharing": True, "seed": 0,
                     "threads": 1}
    eval_s = record["timing"]["eval_s"]
    assert record["per_run_s"] == pytest.approx(602.0 + eval_s)
    assert record["timing"]["jittered_eval_s_extrapolated"] == pytest.approx(4 * eval_s)
    assert record["extrapolated"] and record["runs"] == 1 and record["quality"] is None
    with pytest.raises(ValueError, match="learning_starts"):
        t1.run_sb3(1_000, eval_starts=4, log=lambda _: None)


def test_absent_learners_are_skipped_with_their_reason(monkeypatch):
    monkeypatch.setitem(sys.modules, "benchmarks.sb3_baseline", None)  # import fails
    monkeypatch.delattr(benchmarks, "sb3_baseline", raising=False)
    args = t1.build_parser().parse_args(
        ["--seeds", "1", "--skip", "default", "--skip", "fast", "--skip", "rejax-dqn",
         "--skip", "rejax-pqn"])
    args.rejax_overrides = {}
    result = t1.benchmark(args, "pytest", log=lambda _: None)
    assert result["learners"] == {} and result["rows"] == []
    assert list(result["skipped"]) == ["sb3"]
    assert "skipped sb3" in t1.markdown(result)
