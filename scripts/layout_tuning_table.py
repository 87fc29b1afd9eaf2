"""The multi-agent PQN's tuning runs side by side: one Markdown row per setting.

    python scripts/layout_tuning_table.py train/results/layouts/tuning/two_by_two

Each sub-folder of the given folder is one `python -m train.reproduce --layout NAME
--seeds 1000-1004 --set ...` run (the tuning seeds, never reported on). Per setting: the
changed fields, the training time, per scenario the mean return per receiver (nominal
starts, and jittered), the seeds whose nominal episodes are crash-free in every case, and the
jittered crash share of the worst receiver slot. The choice rule (docs/multi_agent_learning.md,
"How the preset was chosen"): among the settings whose worst receiver crashes in at most 1 %
of jittered episodes in both scenarios, the best mean return over both scenarios and both
kinds of start.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def setting_row(folder: Path) -> dict:
    """The figures of one tuning run folder (its summary.json and training/eval.json)."""
    summary = json.loads((folder / "summary.json").read_text())
    evaluation = json.loads((folder / "training" / "eval.json").read_text())
    sharing = np.array([run["sharing"] for run in evaluation["runs"]])
    receivers = sum(name.startswith("receiver") for name in evaluation["slots"])
    row = {"setting": folder.name, "train_s": summary["timing"]["train_s"],
           "learner": summary["learner"]}
    for scenario, mask in (("with", sharing), ("without", ~sharing)):
        nominal = evaluation["per_run_case"]["nominal"]
        jittered = evaluation["per_run_case"]["jittered"]
        slot = np.asarray(jittered["slot_crash"])[mask][..., :receivers]  # (R, C, K)
        row[scenario] = {
            "nominal": float(np.mean(np.asarray(nominal["return"])[mask])),
            "jittered": float(np.mean(np.asarray(jittered["return"])[mask])),
            "crash_free_seeds": int((np.asarray(nominal["receiver_crash"])[mask].max(1)
                                     == 0).sum()),
            "seeds": int(mask.sum()),
            "worst_receiver_jittered_crash_pct": float(100 * slot.mean((0, 1)).max())}
    row["score"] = float(np.mean([row[s][k] for s in ("with", "without")
                                  for k in ("nominal", "jittered")]))
    return row


def markdown(rows: list[dict], preset: dict) -> str:
    """The table; `preset`'s learner fields are the baseline the changes are read against."""
    lines = ["| setting | changed | train (s) | return with: nominal / jittered | without: "
             "nominal / jittered | mean of the four | crash-free seeds with / without "
             "(nominal) | worst receiver's jittered crash % with / without |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        changed = {k: v for k, v in r["learner"].items()
                   if k != "preset" and preset.get(k) != v}
        w, o = r["with"], r["without"]
        lines.append(
            f"| {r['setting']} | {', '.join(f'{k}={v}' for k, v in changed.items()) or '-'} "
            f"| {r['train_s']:.0f} | {w['nominal']:.3f} / {w['jittered']:.3f} | "
            f"{o['nominal']:.3f} / {o['jittered']:.3f} | {r['score']:.3f} | "
            f"{w['crash_free_seeds']}/{w['seeds']} / {o['crash_free_seeds']}/{o['seeds']} | "
            f"{w['worst_receiver_jittered_crash_pct']:.2f} / "
            f"{o['worst_receiver_jittered_crash_pct']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1 or not Path(argv[0]).is_dir():
        print("usage: python scripts/layout_tuning_table.py FOLDER_OF_TUNING_RUNS",
              file=sys.stderr)
        return 2
    folders = sorted(p for p in Path(argv[0]).iterdir() if (p / "summary.json").exists())
    rows = [setting_row(folder) for folder in folders]
    preset = next((r["learner"] for r in rows if r["learner"]["preset"] == "mapqn"),
                  rows[0]["learner"])
    print(markdown(rows, preset))
    return 0


if __name__ == "__main__":
    sys.exit(main())
