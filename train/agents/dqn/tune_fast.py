"""`python -m train.agents.dqn.tune_fast`: how the fast preset was chosen (a small, recorded sweep).

Each candidate is trained exactly as `train.reproduce` trains (both scenarios x 5 seeds in one
vmapped run) and evaluated the same way (nominal and jittered starts, JAX env); its wall-clock
(compilation, training, evaluation) and its evaluation aggregates are appended to
`--out/tuning.csv`. The aggregates compared with the paper preset's run (`--baseline`, an
`eval.json` of `python -m train.dqn --preset paper --seeds 5`):

- nominal: mean over the 10 cases of the mean reward over seeds, its standard error over the
  seeds (each seed's mean over the cases is one sample: the seeds are the independent runs),
  and the number of (seed, case) pairs that crash, per scenario;
- jittered: mean reward and mean per-episode crash rate over cases and seeds, per scenario.

    python -m train.agents.dqn.tune_fast --out train/results/fast/tuning
        --baseline runs/paper/eval.json    # (one command)
    python -m train.agents.dqn.tune_fast --only B256-G2-T4     # one candidate
    python -m train.agents.dqn.tune_fast --only E4096 --seeds 1  # main job's candidates, seed 0
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from train.agents.dqn.config import DQNConfig
from train.evaluation import EvalConfig
from train.experiment import ExperimentConfig, run_experiment


@dataclasses.dataclass(frozen=True)
class Candidate:
    """A fast-preset candidate in per-iteration units (see `train.agents.dqn.config.fast`)."""

    n_envs: int = 64
    iterations: int = 400
    batch_size: int = 256
    gradient_steps: int = 2
    target_every: int = 4
    learning_rate: float = 5e-4
    exploration_fraction: float = 0.25
    warmup_iterations: int = 10
    buffer_rows: int = 100
    target_every_updates: int = 0  # > 0: copy the target every this many updates instead
    hidden_sizes: tuple[int, ...] = (512, 512)
    tau: float = 1.0  # < 1: SB3's soft target update
    learning_rate_final: float | None = None  # a float: SB3's linear schedule down to it
    final_eps: float = 0.05  # epsilon after the decay (SB3's exploration_final_eps)

    @property
    def name(self) -> str:
        return (f"E{self.n_envs}-I{self.iterations}-B{self.batch_size}-G{self.gradient_steps}"
                f"-T{self.target_every}-LR{self.learning_rate:g}-X{self.exploration_fraction:g}"
                f"-R{self.buffer_rows}-W{self.warmup_iterations}"
                + ("" if not self.target_every_updates else f"-TU{self.target_every_updates}")
                + ("" if self.hidden_sizes == (512, 512) else
                   "-H" + "x".join(map(str, self.hidden_sizes)))
                + ("" if self.tau == 1.0 else f"-TAU{self.tau:g}")
                + ("" if self.learning_rate_final is None
                   else f"-LRF{self.learning_rate_final:g}")
                + ("" if self.final_eps == 0.05 else f"-EF{self.final_eps:g}"))

    def config(self) -> DQNConfig:
        n = self.n_envs
        return DQNConfig(hidden_sizes=self.hidden_sizes, learning_rate=self.learning_rate,
                         learning_rate_final=self.learning_rate_final,
                         buffer_size=self.buffer_rows * n,
                         learning_starts=self.warmup_iterations * n, batch_size=self.batch_size,
                         gradient_steps=self.gradient_steps,
                         target_update_interval=self.target_every * n,
                         target_update_gradient_steps=self.target_every_updates, tau=self.tau,
                         total_steps=self.iterations * n, n_envs=n,
                         exploration_fraction=self.exploration_fraction,
                         exploration_final_eps=self.final_eps, preset="candidate")


def _grid(base: Candidate, **axes) -> tuple[Candidate, ...]:
    """Every combination of the given fields' values on top of `base`."""
    out = [base]
    for name, values in axes.items():
        out = [dataclasses.replace(c, **{name: v}) for c in out for v in values]
    return tuple(out)


# Candidates of one group share their shapes (n_envs, batch, gradient steps, buffer), hence one
# compiled program; learning rate, target interval (in iterations), exploration and warm-up are
# traced inputs.
_BASE = Candidate(n_envs=16, iterations=3000, batch_size=32, gradient_steps=4, target_every=12,
                  learning_rate=1e-3, exploration_fraction=0.1, warmup_iterations=60,
                  buffer_rows=1000)
# Many envs: 100 iterations (the env steps of 1024-4096 envs cost most), updates per iteration.
_WIDE = Candidate(n_envs=1024, iterations=100, batch_size=32, gradient_steps=119, target_every=1,
                  learning_rate=1e-3, exploration_fraction=0.1, warmup_iterations=1,
                  buffer_rows=25)
# The main job's shapes (`python -m train.dqn --n-envs 4096`): fast(4096) before the retuning;
# its variant with target_every_updates=48 is fast(4096) after it (tuning7.csv).
_MAIN = dataclasses.replace(_WIDE, n_envs=4096)
CANDIDATES = (
    _BASE,
    dataclasses.replace(_BASE, n_envs=8),
    _WIDE,
    dataclasses.replace(_WIDE, exploration_fraction=0.3),
    dataclasses.replace(_WIDE, learning_rate=5e-4),
    _MAIN,
    dataclasses.replace(_MAIN, buffer_rows=100),
    dataclasses.replace(_MAIN, batch_size=128, gradient_steps=60),
    dataclasses.replace(_MAIN, target_every_updates=48),
    dataclasses.replace(_MAIN, target_every_updates=48, learning_rate=5e-4),
    dataclasses.replace(_MAIN, target_every_updates=4, tau=0.1),
    dataclasses.replace(_MAIN, target_every_updates=24, tau=0.5),
    dataclasses.replace(_MAIN, target_every_updates=24),
    dataclasses.replace(_MAIN, iterations=200, gradient_steps=60),
    # 20 iterations of random actions before the first update (the iterations grow to 120, so
    # that the updates stay 11,900): random episodes end at scattered times, which spreads the
    # envs' episode phases (with one warm-up iteration all 4096 envs start together and,
    # under one greedy policy, keep ending their episodes together).
    dataclasses.replace(_MAIN, target_every_updates=48, iterations=120, warmup_iterations=20),
    dataclasses.replace(_MAIN, target_every_updates=48, batch_size=128),
    # SB3's linear learning-rate schedule, to 0 at the end: the last updates move the policy
    # less, so the final policy depends less on where the last iteration's updates left it.
    dataclasses.replace(_MAIN, target_every_updates=48, learning_rate_final=0.0),
    dataclasses.replace(_MAIN, target_every_updates=48, learning_rate=2e-3,
                        learning_rate_final=0.0),
    # Twice the updates (23,562): the decaying rate's runs learned too slowly to converge.
    dataclasses.replace(_MAIN, target_every_updates=48, gradient_steps=238),
    # More iterations of fewer updates (the same ~11,900 updates): more rounds of acting on
    # the improved policy and learning from what it did (100 iterations are ~8 episodes).
    dataclasses.replace(_MAIN, target_every_updates=48, iterations=200, gradient_steps=60),
    dataclasses.replace(_MAIN, target_every_updates=48, iterations=300, gradient_steps=40),
    # More exploration after the decay: at 4096 envs each iteration's data comes from one
    # near-greedy policy acting in every env, where 16 envs x 1000 iterations mix ~1000 policies.
    dataclasses.replace(_MAIN, target_every_updates=48, final_eps=0.2),
    # Over 5 seeds, 100 -> 200 -> 300 iterations (119 -> 60 -> 40 updates each, the buffer 25
    # iterations) got worse step by step: the buffer then spans 2975 -> 1500 -> 1000 updates
    # of policies. A buffer of the whole run; 300 iterations with a buffer of 3000 updates.
    dataclasses.replace(_MAIN, target_every_updates=48, buffer_rows=100),
    dataclasses.replace(_MAIN, target_every_updates=48, iterations=300, gradient_steps=40,
                        buffer_rows=75),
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
        per_seed = nominal_return[mask].mean(axis=1)
        out[f"{name}_nominal_return_se"] = (
            float(per_seed.std(ddof=1) / np.sqrt(per_seed.size)) if per_seed.size > 1
            else float("nan"))
        out[f"{name}_nominal_crashes"] = int(nominal_crash[mask].sum())
        if evaluation.get("jittered"):
            out[f"{name}_jittered_return"] = float(
                np.array(evaluation["jittered"]["return_mean"])[mask].mean())
            out[f"{name}_jittered_crash_rate"] = float(
                np.array(evaluation["jittered"]["crash_rate"])[mask].mean())
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.agents.dqn.tune_fast",
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("train/results/fast/tuning"))
    parser.add_argument("--baseline", type=Path, default=None,
                        help="eval.json of the paper preset's 10 runs")
    parser.add_argument("--only", default=None, help="run the candidates whose name contains it")
    parser.add_argument("--eval-starts", type=int, default=32)
    parser.add_argument("--seeds", type=int, default=5, help="seeds per scenario")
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
        exp = ExperimentConfig(learner=candidate.config(), seeds=tuple(range(args.seeds)),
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
