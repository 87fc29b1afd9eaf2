"""`python -m train.tune_fast`: how the fast preset was chosen (a small, recorded sweep).

Each candidate is trained exactly as `train.reproduce` trains (both scenarios x 5 seeds in one
vmapped run) and evaluated the same way (nominal and jittered starts, JAX env); its wall-clock
(compilation, training, evaluation) and its evaluation aggregates are appended to
`--out/tuning.csv`. The aggregates compared with the paper preset's run (`--baseline`, an
`eval.json` of `python -m train.dqn --preset paper --seeds 5`):

- nominal: mean over the 10 cases of the mean reward over seeds, and the number of
  (seed, case) pairs that crash, per scenario;
- jittered: mean reward and mean per-episode crash rate over cases and seeds, per scenario.

    python -m train.tune_fast --out train/results/tuning --baseline runs/paper/eval.json
    python -m train.tune_fast --only B256-G2-T4     # one candidate
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from train.config import DQNConfig
from train.evaluation import EvalConfig
from train.experiment import ExperimentConfig, run_experiment


@dataclasses.dataclass(frozen=True)
class Candidate:
    """A fast-preset candidate in per-iteration units (see `train.config.fast`)."""

    n_envs: int = 64
    iterations: int = 400
    batch_size: int = 256
    gradient_steps: int = 2
    target_every: int = 4
    learning_rate: float = 5e-4
    exploration_fraction: float = 0.25
    warmup_iterations: int = 10
    buffer_rows: int = 100

    @property
    def name(self) -> str:
        return (f"E{self.n_envs}-I{self.iterations}-B{self.batch_size}-G{self.gradient_steps}"
                f"-T{self.target_every}-LR{self.learning_rate:g}-X{self.exploration_fraction:g}"
                f"-R{self.buffer_rows}")

    def config(self) -> DQNConfig:
        n = self.n_envs
        return DQNConfig(learning_rate=self.learning_rate, buffer_size=self.buffer_rows * n,
                         learning_starts=self.warmup_iterations * n, batch_size=self.batch_size,
                         gradient_steps=self.gradient_steps,
                         target_update_interval=self.target_every * n,
                         total_steps=self.iterations * n, n_envs=n,
                         exploration_fraction=self.exploration_fraction, preset="candidate")


CANDIDATES = (
    Candidate(),
    Candidate(batch_size=128),
    Candidate(gradient_steps=4, batch_size=128),
    Candidate(target_every=8),
    Candidate(learning_rate=1e-3),
    Candidate(n_envs=32, iterations=600),
    Candidate(n_envs=16, iterations=800, gradient_steps=1),
    Candidate(exploration_fraction=0.1),
    Candidate(buffer_rows=200),
)


def aggregates(evaluation: dict[str, Any]) -> dict[str, float]:
    """The comparison figures of one evaluation (see the module docstring)."""
    out: dict[str, float] = {}
    runs = evaluation["runs"]
    sharing = np.array([bool(r["sharing"]) for r in runs])
    nominal_return = np.array(evaluation["nominal"]["return"])
    nominal_crash = np.array(evaluation["nominal"]["crashed"])
    for name, mask in (("sharing", sharing), ("no_sharing", ~sharing)):
        out[f"{name}_nominal_return"] = float(nominal_return[mask].mean())
        out[f"{name}_nominal_crashes"] = int(nominal_crash[mask].sum())
        if evaluation.get("jittered"):
            out[f"{name}_jittered_return"] = float(
                np.array(evaluation["jittered"]["return_mean"])[mask].mean())
            out[f"{name}_jittered_crash_rate"] = float(
                np.array(evaluation["jittered"]["crash_rate"])[mask].mean())
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.tune_fast", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("train/results/tuning"))
    parser.add_argument("--baseline", type=Path, default=None,
                        help="eval.json of the paper preset's 10 runs")
    parser.add_argument("--only", default=None, help="run the candidates whose name contains it")
    parser.add_argument("--eval-starts", type=int, default=32)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    table = args.out / "tuning.csv"
    rows = []
    if args.baseline is not None:
        baseline = json.loads(args.baseline.read_text())
        rows.append({"candidate": "paper preset (baseline)", **aggregates(baseline)})
    for candidate in CANDIDATES:
        if args.only and args.only not in candidate.name:
            continue
        exp = ExperimentConfig(dqn=candidate.config(), seeds=tuple(range(5)),
                               sharing=(True, False), out=args.out / candidate.name,
                               evaluation=EvalConfig(num_starts=args.eval_starts,
                                                     reference=False), progress_reports=4)
        result = run_experiment(exp, log=lambda line: print(line, flush=True))
        if result.evaluation is None:
            break
        timing = result.timing
        rows.append({"candidate": candidate.name, **aggregates(result.evaluation),
                     "compile_s": round(timing.get("compile_s", float("nan")), 1),
                     "train_s": round(timing.get("train_s", float("nan")), 1),
                     "eval_s": round(timing.get("eval_s", float("nan")), 1),
                     "wall_s": round(timing.get("wall_s", float("nan")), 1)})
        fields = sorted({k for row in rows for k in row}, key=lambda k: (k != "candidate", k))
        with table.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows(rows)
        print(json.dumps(rows[-1], indent=1), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
