"""`train.stats` (statistics over seeds) on known cases, and the CI columns of Table 1
(`train.reproduce`) on a hand-made evaluation. Pure numpy / scipy: no JAX compilation.
`train.reproduce` (which imports the trainer) is imported by the Table 1 tests only, so that
`train.stats`' tests stand on their own."""

from __future__ import annotations

import csv
import itertools
import json
import time
import warnings

import numpy as np
import pytest

from train import stats


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


# ------------------------------------------------------------------------------ train.stats
@pytest.mark.parametrize("n", [2, 5, 20])
def test_constant_samples_give_a_zero_width_interval(n):
    v = 0.1  # not exactly representable: the bounds must still be v itself
    for interval in (stats.mean_ci(np.full(n, v)), stats.mean_ci(np.full(n, v), method="BCa"),
                     stats.mean_ci(np.full(n, v), method="percentile")):
        assert (interval.estimate, interval.low, interval.high) == (v, v, v)
        assert interval.method == "constant"
    diff = stats.difference_ci(np.full(n, 3.0), np.full(n + 1, 1.0))
    assert (diff.estimate, diff.low, diff.high) == (2.0, 2.0, 2.0)
    same = stats.probability_of_improvement(np.full(n, 1.0), np.full(n, 1.0))
    assert (same.estimate, same.low, same.high) == (0.5, 0.5, 0.5)


def test_one_seed_has_no_interval():
    interval = stats.mean_ci([1.5])
    assert interval.estimate == 1.5 and np.isnan(interval.low) and np.isnan(interval.high)
    assert interval.side() == 0
    assert np.isnan(stats.difference_ci([1.0], [0.0, 2.0]).low)


def test_mean_interval_covers_the_true_mean_in_most_repeats():
    rng = np.random.default_rng(123)
    repeats, n, true_mean = 200, 20, 1.0
    covered = 0
    for r in range(repeats):
        interval = stats.mean_ci(rng.normal(true_mean, 2.0, n), seed=r)
        assert interval.method == "BCa" and interval.low < interval.estimate < interval.high
        covered += interval.low <= true_mean <= interval.high
    # 95 % nominal; the bootstrap at 20 values covers ~93 %. 200 repeats: s.e. ~1.7 %.
    assert 0.87 <= covered / repeats <= 0.99


def test_probability_of_improvement_known_cases():
    low, high = np.array([0.0, 0.5, 1.0, 1.5]), np.array([5.0, 6.0, 7.0])
    assert stats.probability_of_improvement(high, low).estimate == 1.0
    assert stats.probability_of_improvement(low, high).estimate == 0.0
    separated = stats.probability_of_improvement(high, low)
    assert (separated.low, separated.high) == (1.0, 1.0)
    x = np.array([1.0, 2.0, 3.0])
    assert stats.probability_of_improvement(x, x).estimate == 0.5


def test_probability_of_improvement_is_the_count_over_all_pairs():
    rng = np.random.default_rng(7)
    a = rng.integers(0, 4, 6).astype(float)  # ties within and between the samples
    b = rng.integers(0, 4, 5).astype(float)
    pairs = list(itertools.product(a, b))
    brute = sum((x > y) + 0.5 * (x == y) for x, y in pairs) / len(pairs)
    interval = stats.probability_of_improvement(a, b)
    assert interval.estimate == pytest.approx(brute, abs=1e-12)
    assert interval.low <= interval.estimate <= interval.high
    assert stats.probability_of_improvement(b, a).estimate == pytest.approx(1 - brute)


def test_difference_is_the_difference_of_means():
    rng = np.random.default_rng(3)
    a, b = rng.normal(1.0, 1.0, 12), rng.normal(0.0, 2.0, 9)
    interval = stats.difference_ci(a, b)
    assert interval.estimate == pytest.approx(a.mean() - b.mean(), abs=1e-12)
    assert interval.low < interval.estimate < interval.high
    # Far apart: the interval excludes 0, on the right side.
    assert stats.difference_ci(a + 10, b).side() == 1
    assert stats.difference_ci(b, a + 10).side() == -1


def test_deterministic_for_a_seed():
    rng = np.random.default_rng(11)
    a, b = rng.normal(0, 1, 15), rng.normal(0.3, 1, 15)
    for fn, args in ((stats.mean_ci, (a,)), (stats.difference_ci, (a, b)),
                     (stats.probability_of_improvement, (a, b))):
        assert fn(*args, seed=5) == fn(*args, seed=5)
        assert fn(*args, seed=5) != fn(*args, seed=6)  # the bounds move a little


def test_proportion_interval():
    wilson = stats.proportion_ci(0, 20)
    assert (wilson.estimate, wilson.low) == (0.0, 0.0)
    assert wilson.high == pytest.approx(0.1611, abs=1e-4)
    exact = stats.proportion_ci(0, 20, method="exact")
    assert exact.high == pytest.approx(1 - 0.025 ** (1 / 20))  # Clopper-Pearson at k = 0
    middle = stats.proportion_ci(1, 5)
    assert middle.low < 0.2 < middle.high and middle.method == "wilson"
    assert stats.proportion_ci(5, 5).high == 1.0
    for bad in ((6, 5), (-1, 5), (0, 0), (1.5, 5)):
        with pytest.raises(ValueError):
            stats.proportion_ci(*bad)


def test_rejects_what_is_not_a_sample():
    with pytest.raises(ValueError):
        stats.mean_ci([])
    with pytest.raises(ValueError):
        stats.mean_ci(np.zeros((3, 2)))
    with pytest.raises(ValueError):
        stats.mean_ci([1.0, np.nan])


# ------------------------------------------------------------------------------ Table 1
SEEDS = 4


@pytest.fixture(scope="module")
def rep():
    from train import reproduce

    return reproduce


def hand_made_evaluation() -> dict:
    """4 seeds x 2 scenarios: sharing better in SLOWER@160, worse in LANE_LEFT@250, with ties
    (seeds scoring alike) and a constant case."""
    from train.evaluation import CASE_LABELS, summarise

    rng = np.random.default_rng(0)
    runs = [{"run": r, "seed": r % SEEDS, "sharing": r < SEEDS} for r in range(2 * SEEDS)]
    returns = np.round(rng.normal(2.5, 0.3, (2 * SEEDS, len(CASE_LABELS))), 1)
    crashed = np.zeros_like(returns, bool)
    slower, lane = CASE_LABELS.index("SLOWER@160"), CASE_LABELS.index("LANE_LEFT@250")
    returns[SEEDS:, slower] = [-3.0, -2.5, 2.0, -3.5]  # without sharing: 3 of 4 crash
    crashed[SEEDS:, slower] = [True, True, False, True]
    returns[:SEEDS, lane] = [-1.5, 3.0, -1.5, 3.1]  # with sharing: 2 of 4 crash
    crashed[:SEEDS, lane] = [True, False, True, False]
    returns[:, 0] = 2.75  # IDLE: every run alike
    nominal = {"return": returns.astype(np.float32), "crashed": crashed,
               "merged": ~crashed}
    return {"runs": runs, "summary": summarise(runs, nominal, None, None),
            "nominal": {k: v.tolist() for k, v in nominal.items()}}


def test_table1_rows_carry_consistent_intervals(rep):
    evaluation = hand_made_evaluation()
    start = time.perf_counter()
    rows = rep.table_rows(evaluation)
    aggregate = rep.aggregate_row(evaluation)
    elapsed = time.perf_counter() - start
    assert elapsed < 2.0, elapsed  # the real table (5-20 seeds) takes ~0.2-0.3 s
    returns = np.array(evaluation["nominal"]["return"])
    crashed = np.array(evaluation["nominal"]["crashed"])
    on, off = returns[:SEEDS], returns[SEEDS:]
    for c, r in enumerate(rows):
        for s in ("sharing", "no_sharing"):
            assert r[f"{s}_reward_ci_low"] <= r[f"{s}_reward_mean"] <= r[f"{s}_reward_ci_high"]
            assert (0 <= r[f"{s}_crash_pct_ci_low"] <= r[f"{s}_crash_pct"]
                    <= r[f"{s}_crash_pct_ci_high"] <= 100)
            assert r[f"{s}_seeds"] == SEEDS
        assert r["effect_reward_diff"] == pytest.approx(
            r["sharing_reward_mean"] - r["no_sharing_reward_mean"], abs=1e-9)
        assert r["effect_reward_diff"] == pytest.approx(on[:, c].mean() - off[:, c].mean())
        assert r["effect_crash_pct_diff"] == pytest.approx(
            r["sharing_crash_pct"] - r["no_sharing_crash_pct"])
        for key in ("effect_reward_diff", "effect_p_better", "effect_crash_pct_diff"):
            assert r[f"{key}_ci_low"] <= r[key] <= r[f"{key}_ci_high"], (c, key)
    idle = rows[0]
    assert idle["sharing_reward_ci_low"] == idle["sharing_reward_ci_high"] == pytest.approx(2.75)
    assert idle["effect_p_better"] == 0.5 and idle["effect_reward_diff"] == 0.0
    slower = rows[rep.CASE_LABELS.index("SLOWER@160")]
    assert slower["no_sharing_crash_pct"] == 75.0 and slower["effect_reward_diff_ci_low"] > 0
    lane = rows[rep.CASE_LABELS.index("LANE_LEFT@250")]
    assert lane["sharing_crash_pct"] == 50.0 and lane["effect_p_better"] < 0.5
    # All cases: each seed's mean over the cases, then over seeds.
    assert aggregate["sharing_reward_mean"] == pytest.approx(on.mean())
    assert aggregate["effect_reward_diff"] == pytest.approx(on.mean() - off.mean())
    assert aggregate["sharing_crash_pct"] == pytest.approx(100 * crashed[:SEEDS].mean())
    for key in ("sharing_reward", "no_sharing_reward", "effect_reward_diff", "effect_p_better"):
        mean = aggregate[key if key.startswith("effect") else f"{key}_mean"]
        assert aggregate[f"{key}_ci_low"] <= mean <= aggregate[f"{key}_ci_high"]

    verdict = rep.checks(rows, aggregate)
    assert verdict["sharing_crash_free_cases"] == 9 and verdict["cases"] == 10
    assert verdict["reward_diff_ci_above_0_cases"] >= 1  # SLOWER@160
    assert verdict["seeds_per_scenario"] == [SEEDS]
    assert verdict["sharing_crash_free_upper_pct_max"] == pytest.approx(
        100 * stats.proportion_ci(0, SEEDS).high)


def test_table1_markdown_csv_and_summary(rep, tmp_path):
    evaluation = hand_made_evaluation()
    text = rep.write_results(tmp_path, evaluation, "Table 1, hand-made", SEEDS,
                             {"wall_s": 1.0}, "complete")
    assert (tmp_path / "table1.md").read_text() == text
    table = rep.markdown_table(rep.table_rows(evaluation), SEEDS, "t")
    assert table.count("\n| ") == 11 and "IDLE | N/A" in table  # header + 10 cases
    assert "| 95% CI |" in table and "crash % (ours) [95% CI]" in table
    assert "| IDLE | N/A | 2.750 ± 0.000 | [2.75, 2.75] | 2.725 ± 0.087 |" in table
    assert "### The sharing effect per case" in text and "**all cases**" in text
    assert "### The paper's claims, as the figures show them" in text
    assert "statistics over seeds:" in text
    effect = text[text.index("### The sharing effect"):text.index("### The paper")]
    assert effect.count("\n| ") == 12  # header + 10 cases + all cases
    with (tmp_path / "table1.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 10 and rows[0]["case"] == "IDLE"
    for column in ("sharing_reward_ci_low", "no_sharing_crash_pct_ci_high",
                   "effect_reward_diff_ci_low", "effect_p_better_ci_high"):
        assert column in rows[0]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["aggregate"]["case"] == "all cases"
    assert summary["statistics"]["n_resamples"] == stats.N_RESAMPLES
    assert summary["checks"]["aggregate"]["effect_reward_diff"] == pytest.approx(
        summary["aggregate"]["effect_reward_diff"])
    assert summary["timing"]["statistics_s"] > 0
    assert (tmp_path / "table1.png").stat().st_size > 10_000


def test_table1_with_one_seed_has_no_intervals(rep, tmp_path):
    """One seed per scenario (the notebook's small budget): the means, and n/a for the CIs."""
    evaluation = hand_made_evaluation()
    keep = [0, SEEDS]
    evaluation["runs"] = [evaluation["runs"][r] for r in keep]
    nominal = {k: np.array(v)[keep] for k, v in evaluation["nominal"].items()}
    evaluation["nominal"] = nominal
    from train.evaluation import summarise

    evaluation["summary"] = summarise(evaluation["runs"], nominal, None, None)
    text = rep.write_results(tmp_path, evaluation, "Table 1, one seed", 1, {}, "complete")
    assert "n/a" in text
    json.loads((tmp_path / "summary.json").read_text())  # strict JSON: NaN written as null
    assert "NaN" not in (tmp_path / "summary.json").read_text()


def test_table1_refuses_a_summary_of_other_runs(rep):
    evaluation = hand_made_evaluation()
    evaluation["summary"]["sharing"][3]["nominal_return_mean"] += 1.0
    with pytest.raises(ValueError, match="LANE_LEFT@280"):
        rep.table_rows(evaluation)


def test_table1_yardsticks_the_planner_and_the_specialists(rep, tmp_path):
    """The specialists' per-case figures come from the runs of the case's intent; the
    planner's values from the yardstick file; both appear beside the trained returns."""
    from train.evaluation import CASE_LABELS

    intents = ("IDLE", "LANE_LEFT", "FASTER", "SLOWER")
    runs = [{"run": r, "seed": r % SEEDS, "sharing": True, "intents": [intents[r // SEEDS]]}
            for r in range(4 * SEEDS)]
    returns = np.zeros((4 * SEEDS, len(CASE_LABELS)))
    for r, run in enumerate(runs):  # each specialist scores 1 + its intent's index + seed/10
        returns[r] = 1.0 + intents.index(run["intents"][0]) + run["seed"] / 10
    specialists = {"runs": runs, "nominal": {"return": returns.tolist(),
                                             "crashed": np.zeros_like(returns, bool).tolist()}}
    figures = rep.specialist_figures(specialists)
    for (intent, _), row in zip(rep.sc.CASES, figures, strict=True):
        expected = 1.0 + intents.index(intent) + np.mean(range(SEEDS)) / 10
        assert row["specialist_reward_mean"] == pytest.approx(expected)
        assert row["specialist_seeds"] == SEEDS
    yardstick = tmp_path / "yardstick.json"
    yardstick.write_text(json.dumps({"summary": {"rows": [
        {"label": label, **{level: {"nominal": 3.0 + 0.1 * i + d} for level, d in
                            (("case", 0.2), ("intent", 0.1), ("none", 0.0))}}
        for i, label in enumerate(CASE_LABELS)]}}))
    planner = rep.planner_values(yardstick)
    assert planner[2]["v_intent"] == pytest.approx(3.3)
    text = rep.write_results(tmp_path, hand_made_evaluation(), "t", SEEDS, {}, "complete",
                             specialists, planner)
    assert "What the intent is worth" in text and "V_intent" in text
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["rows"][7]["specialist_reward_mean"] == pytest.approx(
        figures[7]["specialist_reward_mean"])
    assert summary["aggregate"]["v_none"] == pytest.approx(np.mean([r["v_none"]
                                                                    for r in planner]))
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"summary": {"rows": [{"label": "IDLE"}]}}))
    with pytest.raises(ValueError, match="10 of the scenario"):
        rep.planner_values(wrong)


def test_from_run_sets_only_its_own_learners_specialists_beside_it(rep, tmp_path):
    # `--from-run` finds the specialists beside the run folder, and uses them only when they
    # were trained with the run's learner (a 4096-env main job is not a 64-env Table 1).
    learner = {"preset": "pqn-planner", "n_envs": 64}
    for name, config in (("training", learner), ("specialists", learner),
                         ("main-job", dict(learner, n_envs=4096))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps({"learner": config}))
    (tmp_path / "specialists" / "eval.json").write_text(json.dumps({"runs": []}))
    assert rep.matching_specialists(tmp_path / "training") == {"runs": []}
    assert rep.matching_specialists(tmp_path / "main-job") is None
    (tmp_path / "specialists" / "eval.json").unlink()
    assert rep.matching_specialists(tmp_path / "training") is None
