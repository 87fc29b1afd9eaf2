"""`python -m train.reproduce --layout NAME` (and `--layout A B ...`, the summary across
layouts): the writers on hand-made evaluations, the CLI's one-line errors, one tiny end-to-end
run."""

from __future__ import annotations

import csv
import json
import types

import numpy as np
import pytest

from benchmarks import layout_sweep
from jaxmerge.layout import LAYOUTS
from train import layout_results, reproduce, stats
from train.dqn import build_parser, config_from_args, multi_agent

# Two senders, two intents each: 4 cases.
CASES = [(("IDLE", None), ("IDLE", None)), (("IDLE", None), ("FASTER", 190.0)),
         (("FASTER", 190.0), ("IDLE", None)), (("FASTER", 190.0), ("FASTER", 190.0))]
LABELS = ["IDLE+IDLE", "IDLE+FASTER@190", "FASTER@190+IDLE", "FASTER@190+FASTER@190"]
SEEDS = 6
SLOTS = ["receiver 1", "receiver 2", "sender 1", "sender 2", "human 1", "human 2", "human 3",
         "human 4"]


def hand_made_evaluation(effect=(0.5, 0.2, 0.0, -0.1)) -> dict:
    """SEEDS runs per scenario; without sharing returns 2 + noise; with sharing `effect`
    more per case. Without sharing, seed 0 crashes (a receiver, and so any vehicle) in case
    0; with sharing nothing crashes; a human crashes in case 3 of seed 1 without sharing."""
    rng = np.random.default_rng(0)
    runs, returns, receiver, anyc, merged = [], [], [], [], []
    for sharing in (True, False):
        for seed in range(SEEDS):
            runs.append({"run": len(runs), "seed": seed, "sharing": sharing})
            ret = 2.0 + 0.05 * rng.standard_normal(4) + (np.array(effect) if sharing else 0)
            crash = np.zeros(4)
            other = np.zeros(4)
            if not sharing and seed == 0:
                crash[0] = other[0] = 1.0
            if not sharing and seed == 1:
                other[3] = 1.0
            returns.append(ret.tolist())
            receiver.append(crash.tolist())
            anyc.append(other.tolist())
            merged.append((1.0 - 0.5 * crash).tolist())
    figures = {"return": returns, "merged": merged, "receiver_crash": receiver,
               "any_crash": anyc, "team_return": (2 * np.array(returns)).tolist()}
    jittered = {k: (np.array(v) * 0.9).tolist() for k, v in figures.items()}
    # Who crashed: receiver 1 in the receiver crash, human 3 in the other (8 slots).
    slot = np.zeros((len(runs), 4, len(SLOTS)))
    slot[:, :, 0], slot[:, :, 6] = receiver, np.array(anyc) - np.array(receiver)
    for kind in (figures, jittered):
        kind.update(slot_crash=slot.tolist(), receivers_crashed=slot[..., :2].sum(-1).tolist(),
                    senders_crashed=slot[..., 2:4].sum(-1).tolist(),
                    humans_crashed=slot[..., 4:].sum(-1).tolist())
    return {"layout": "two_by_two", "cases": LABELS, "slots": SLOTS, "num_starts": 4,
            "runs": runs, "summary": {},
            "per_run_case": {"nominal": figures, "jittered": jittered}}


def test_rows_give_the_sharing_effect_its_sign_cis_and_the_mean_row():
    evaluation = hand_made_evaluation()
    rows, groups, mean = layout_results.layout_rows(evaluation, CASES, n_resamples=500)
    assert [r["case"] for r in rows] == LABELS
    assert rows[0]["effect_reward_diff"] > 0.3 and rows[0]["effect_reward_diff_ci_low"] > 0
    assert rows[3]["effect_reward_diff"] < 0
    for r in [*rows, *groups, mean]:
        assert r["effect_reward_diff_ci_low"] <= r["effect_reward_diff"] \
            <= r["effect_reward_diff_ci_high"]
        assert r["sharing_seeds"] == r["no_sharing_seeds"] == SEEDS
    # The mean row: each seed's mean over the cases, then over seeds.
    assert mean["effect_reward_diff"] == pytest.approx(
        np.mean([r["effect_reward_diff"] for r in rows]))
    assert mean["cases"] == 4 and mean["sharing_reward_mean"] == pytest.approx(
        np.mean([r["sharing_reward_mean"] for r in rows]))
    # A case's crash share: Wilson over seeds (1 of 6 seeds crashed without sharing).
    wilson = stats.proportion_ci(1, SEEDS)
    assert rows[0]["no_sharing_receiver_crash_pct"] == pytest.approx(100 / SEEDS)
    assert rows[0]["no_sharing_receiver_crash_pct_ci_high"] == pytest.approx(100 * wilson.high)
    assert rows[0]["sharing_receiver_crash_pct"] == 0.0
    assert rows[3]["no_sharing_any_crash_pct"] == pytest.approx(100 / SEEDS)
    assert rows[3]["no_sharing_receiver_crash_pct"] == 0.0
    assert mean["no_sharing_any_crash_pct"] == pytest.approx(100 * 2 / (4 * SEEDS))
    assert rows[0]["effect_receiver_crash_pct_diff"] == pytest.approx(-100 / SEEDS)
    # Groups: per sender and intent, the cases in which that sender has that intent.
    assert [g["case"] for g in groups] == ["sender 1 IDLE", "sender 1 FASTER",
                                           "sender 2 IDLE", "sender 2 FASTER"]
    assert groups[0]["effect_reward_diff"] == pytest.approx(
        np.mean([rows[0]["effect_reward_diff"], rows[1]["effect_reward_diff"]]))
    assert rows[0]["sharing_jittered_reward_mean"] == pytest.approx(
        0.9 * rows[0]["sharing_reward_mean"])


def test_who_crashes_names_the_crashed_vehicles_per_case():
    who = layout_results.who_crashes(hand_made_evaluation())
    # Without sharing: seed 0 crashed receiver 1 in case 0, seed 1 human 3 in case 3.
    assert [(r["case"], r["scenario"]) for r in who] == [(LABELS[0], "no_sharing"),
                                                         (LABELS[3], "no_sharing")]
    assert who[0]["nominal_slots"] == {"receiver 1": pytest.approx(1 / SEEDS)}
    assert who[1]["nominal_slots"] == {"human 3": pytest.approx(1 / SEEDS)}
    assert who[1]["nominal_humans_crashed"] == pytest.approx(1 / SEEDS)
    assert who[1]["nominal_receivers_crashed"] == 0.0
    lines = layout_results.crash_markdown(who, ["nominal", "jittered"])
    assert f"| {LABELS[3]} | no sharing | 0.00 / 0.00 / 0.17 | human 3 17 % |" in "\n".join(lines)
    assert layout_results.who_crashes({**hand_made_evaluation(), "per_run_case": {
        "nominal": {"return": []}}}) == []  # an eval.json from before


def test_writers_make_every_file_and_the_summary(tmp_path):
    evaluation = hand_made_evaluation()
    text = layout_results.write_layout_results(
        tmp_path, evaluation, CASES, "hand-made", {"reproduce_wall_s": 60.0}, "complete",
        {"seeds_per_scenario": SEEDS})
    for label in [*LABELS, "sender 2 FASTER", "**mean over cases**"]:
        assert f"| {label} |" in text
    for name in ("table.md", "table.csv", "summary.json", "sharing_effect.png"):
        assert (tmp_path / name).stat().st_size > 0
    with (tmp_path / "table.csv").open() as f:
        assert len(list(csv.DictReader(f))) == 4 + 4 + 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["cases"] == LABELS and summary["aggregate"]["case"] == "mean over cases"

    # The driver's summary over it, the paper's Table 1 row beside it.
    line = layout_results.layout_line("two_by_two", summary)
    paper = {"aggregate": {**{f"{s}_{k}": 3.0 for s in ("sharing", "no_sharing") for k in
                              ("reward_mean", "reward_ci_low", "reward_ci_high")},
                           **{f"{s}_crash_pct{t}": 0.0 for s in ("sharing", "no_sharing")
                              for t in ("", "_ci_low", "_ci_high")},
                           "sharing_seeds": 20, "effect_reward_diff": 0.293,
                           "effect_reward_diff_ci_low": 0.293,
                           "effect_reward_diff_ci_high": 0.293},
             "rows": [{}] * 10}
    out = tmp_path / "summary"
    out.mkdir()
    md = layout_results.write_summary(
        out, [line], layout_results.table1_line(paper, tmp_path / "paper.json"))
    assert "| paper (Table 1) |" in md and "+0.293" in md and "| two_by_two |" in md
    assert f"**{line['effect_reward_diff']:+.3f}" in md and "1.0 min" in md
    assert (out / "sharing_by_layout.png").stat().st_size > 0


@pytest.mark.parametrize("argv, message", [
    (["--layout", "nowhere"], "is not a layout"),
    (["--layout", "two_by_two", "--specialists"], "--specialists"),
    (["--layout", "two_by_two", "--preset", "fast"], "drop --preset"),
    (["--layout", "empty"], "has no receivers"),
    (["--layout", "two_by_two", "--set", "gama=0.9"], "has no field 'gama'"),
])
def test_reproduce_rejects_bad_layout_arguments_in_one_line(argv, message, capsys, tmp_path,
                                                            monkeypatch):
    monkeypatch.setitem(LAYOUTS, "empty", types.SimpleNamespace(num_receivers=0,
                                                                num_senders=1))
    assert reproduce.main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


@pytest.mark.parametrize("argv, message", [
    (["--layout", "two_by_two", "nowhere"], "'nowhere' is not a layout"),
    (["--layout", "two_by_two", "dense", "two_by_two"], "names a layout twice"),
    (["--layout", "two_by_two", "dense", "--table1", "missing.json"], "no such file"),
    (["--layout", "two_by_two", "--note", "a note"], "go with several --layout names"),
    (["--layout", "two_by_two", "dense", "--evaluate-run", "x"], "give one --layout"),
])
def test_the_sweep_over_layouts_rejects_bad_arguments_in_one_line(argv, message, capsys,
                                                                   tmp_path):
    assert reproduce.main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_paper_layout_runs_through_the_multi_agent_learner_only_when_asked():
    args = build_parser().parse_args(["--layout", "paper"])
    assert not multi_agent(args)
    args = build_parser().parse_args(["--layout", "paper", "--multi-agent"])
    assert multi_agent(args)
    config = config_from_args(args)
    assert (config.algorithm, config.layout, config.num_receivers) == ("mapqn", "paper", 1)


def test_set_changes_fields_of_the_learners_config():
    args = build_parser().parse_args(["--layout", "two_by_two", "--set", "mixer=vdn",
                                      "--set", "learning_rate=3e-4",
                                      "--set", "hidden_sizes=[64, 64]"])
    config = config_from_args(args)
    assert (config.mixer, config.learning_rate, config.hidden_sizes) == ("vdn", 3e-4, (64, 64))
    assert config.preset == "custom" and config.num_iterations == 150  # the rest: mapqn's


def test_reproduce_layout_end_to_end(tmp_path, capsys):
    out = tmp_path / "two_by_two"
    assert reproduce.main(["--layout", "two_by_two", "--seeds", "2", "--n-envs", "8",
                           "--total-steps", "64", "--eval-starts", "1", "--reference-seeds", "1",
                           "--no-compile-cache", "--out", str(out)]) == 0
    for name in ("table.md", "table.csv", "summary.json", "learning_curves.png",
                 "sharing_effect.png", "training/eval.json", "training/metrics.csv"):
        assert (out / name).stat().st_size > 0, name
    cases = json.loads((out / "summary.json").read_text())["cases"]
    assert len(cases) == 40
    table = (out / "table.md").read_text()
    assert all(f"| {label} |" in table for label in cases)
    # Seed 0's run of each scenario replayed in highway-env from the 40 nominal starts.
    check = json.loads((out / "training/eval.json").read_text())["reference"]
    assert check["runs"] == [0, 2] and check["num_starts"] == 0
    assert len(check["summary"]["sharing"]["nominal"]["per_case"]) == 40
    assert np.shape(check["episodes"]["nominal"]["vehicle_crashed"]) == (2, 40, 8)
    rows = json.loads((out / "summary.json").read_text())["reference"]
    assert len(rows) == 2 * 41 and rows[-1]["case"] == "all cases"
    assert "### The same policies in highway-env" in table and "### Who crashes" in table
    # benchmarks.layout_sweep's figures from the same files (the subprocess's wall-clock
    # made up): highway-env's replay speed extrapolated to a run, over the JAX run's time.
    summary = json.loads((out / "summary.json").read_text())
    evaluation = json.loads((out / "training/eval.json").read_text())
    process = {"command": "python -m train.reproduce", "wall_s": 40.0,
               "load_before": [1.0], "load_after": [1.0]}
    figures = layout_sweep.sweep_figures(process, summary, evaluation)
    replay_rate = check["simulated_steps"] / check["seconds"]
    assert figures["runs"] == 4 and figures["env_steps_per_run"] == 64
    assert figures["ratio_wall"] == pytest.approx(64 / replay_rate / (40.0 / 4))
    assert figures["ratio_train"] == pytest.approx(
        64 / replay_rate / (summary["timing"]["train_s"] / 4))
    text = layout_sweep.markdown({"layout": "two_by_two", "seeds": 2, "reference_seeds": 1,
                                  "date": "today", "machine": "this one", "sweep": figures})
    assert text.startswith(layout_sweep.SECTION) and "**met** (0.7 min)" in text
    # --evaluate-run evaluates the saved checkpoint again (as after an interrupted
    # evaluation): the same greedy figures, the training's timing kept.
    again = tmp_path / "again"
    first = json.loads((out / "training/eval.json").read_text())["per_run_case"]["nominal"]
    assert reproduce.main(["--layout", "two_by_two", "--evaluate-run", str(out / "training"),
                           "--eval-starts", "1", "--no-reference", "--no-compile-cache",
                           "--out", str(again)]) == 0
    second = json.loads((out / "training/eval.json").read_text())
    assert second["per_run_case"]["nominal"]["return"] == first["return"]
    assert "reference" not in second and "--evaluate-run" in second["timing"]["note"]
    assert (again / "table.md").stat().st_size > 0
    for argv, message in ((["--layout", "dense"], "trained layout 'two_by_two', not 'dense'"),
                          (["--layout", "two_by_two", "--from-run", str(out / "training")],
                           "give one of them")):
        assert reproduce.main([*argv, "--evaluate-run", str(out / "training"),
                               "--out", str(again)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    # The sweep over layouts rebuilds each finished folder's tables (--from-run): paper has
    # none here, so it stops there, and the summary has the layout finished before it.
    assert reproduce.main(["--layout", "two_by_two", "paper", "--from-run", str(tmp_path),
                           "--out", str(tmp_path), "--note", "paper: not trained here"]) == 2
    assert "paper: exited with 2" in capsys.readouterr().err
    summary_md = (tmp_path / "summary.md").read_text()
    assert "| two_by_two |" in summary_md and "paper: not trained here" in summary_md
    assert "| two_by_two | sender 1 IDLE | 4 |" in summary_md  # the per-intent table
    assert "`python -m train.reproduce --layout two_by_two`" in summary_md


def test_tuning_table_reads_each_settings_folder(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "layout_tuning_table", "scripts/layout_tuning_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    for name, rate in (("a-preset", 1e-3), ("b-slower", 3e-4)):
        (tmp_path / name / "training").mkdir(parents=True)
        (tmp_path / name / "training" / "eval.json").write_text(
            json.dumps(hand_made_evaluation()))
        learner = {"preset": "mapqn" if name == "a-preset" else "custom",
                   "learning_rate": rate, "mixer": "independent"}
        (tmp_path / name / "summary.json").write_text(
            json.dumps({"timing": {"train_s": 10.0}, "learner": learner}))
    row = table.setting_row(tmp_path / "a-preset")
    # Without sharing seed 0 crashes (receiver 1) in 1 of 4 cases: 1 of 6 seeds not crash-free;
    # jittered, receiver 1's slot crashes in 1/4 of seed 0's cases: 100 / 24 % of the episodes.
    assert row["with"]["crash_free_seeds"] == 6 and row["without"]["crash_free_seeds"] == 5
    assert row["without"]["worst_receiver_jittered_crash_pct"] == pytest.approx(100 / 24)
    assert row["with"]["nominal"] > row["without"]["nominal"]  # the hand-made effect
    text = table.markdown([row, table.setting_row(tmp_path / "b-slower")], row["learner"])
    assert "| a-preset | - |" in text and "| b-slower | learning_rate=0.0003 |" in text
    assert table.main([str(tmp_path)]) == 0
