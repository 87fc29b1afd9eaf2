"""`python -m train.dqn`: train DQN policies on the intent-merge scenario, evaluate, save.

    python -m train.dqn --n-envs 4096                 # fast preset, both scenarios
    python -m train.dqn --preset paper --seeds 5      # the paper's hyperparameters, one env
    python -m train.dqn --help

Every run (a seed in a scenario) is trained by the same jitted, vmapped scan
(`train.agents.dqn.train`); with several devices, runs and envs are sharded over them
(`train.sharding`). See `train.experiment` for the files written to `--out`.

The library entry points are re-exported here: `make_train(config, env) -> train(key)`,
`make_trainer`, `DQNConfig` and the presets.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from train.agents.dqn import config as presets
from train.agents.dqn.config import DQNConfig
from train.agents.dqn.train import make_train, make_trainer
from train.evaluation import EvalConfig
from train.experiment import ExperimentConfig, run_experiment

__all__ = ["DQNConfig", "make_train", "make_trainer", "build_parser", "main"]

SHARING_CHOICES = {"on": (True,), "off": (False,), "both": (True, False)}


def parse_seeds(text: str) -> tuple[int, ...]:
    """"5" -> seeds 0..4; "0,3,7" -> those seeds; "10-14" -> 10..14."""
    text = text.strip()
    try:
        if "," in text:
            seeds = tuple(int(s) for s in text.split(",") if s.strip())
        elif "-" in text[1:]:
            lo, hi = text.split("-", 1)
            seeds = tuple(range(int(lo), int(hi) + 1))
        else:
            count = int(text)
            if count < 1:
                raise ValueError
            seeds = tuple(range(count))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--seeds takes a count (5), a list (0,3,7) or a range (10-14), got {text!r}"
        ) from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise argparse.ArgumentTypeError(f"--seeds must be distinct non-negative ints: {text!r}")
    return seeds


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.dqn",
        description="Train DQN receivers (AV 1) on the intent-aware merge scenario in JAX, "
                    "evaluate them on the 10 intent cases (JAX env and highway-env), and write "
                    "config.json, metrics.csv, eval.json, checkpoint.msgpack, "
                    "learning_curves.png and run.json to --out.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--preset", choices=presets.PRESETS, default=None,
                        help="hyperparameters: 'paper' (the paper's SB3 DQN, one env) or "
                             "'fast' (parallel envs, 4 updates per iteration, 3.3x fewer "
                             "updates; see train/README.md); default: fast when --n-envs > 1, "
                             "else paper")
    parser.add_argument("--n-envs", type=_positive, default=None,
                        help="parallel envs per run (default: the preset's: paper 1, fast "
                             f"{presets.FAST_N_ENVS}); above {presets.FAST_N_ENVS} the fast "
                             "preset keeps its env steps and updates over fewer iterations "
                             f"(at least {presets.FAST_MIN_ITERATIONS})")
    parser.add_argument("--seeds", type=parse_seeds, default=(0,),
                        help="a count (5: seeds 0-4), a list (0,3,7) or a range (10-14)")
    parser.add_argument("--sharing", choices=sorted(SHARING_CHOICES), default="both",
                        help="train with intent sharing on, off, or both scenarios")
    parser.add_argument("--total-steps", type=_positive, default=None,
                        help="env steps per run (SB3's total_timesteps); default: the preset's")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default: runs/dqn-<preset>-<time>)")
    parser.add_argument("--eval-starts", type=int, default=EvalConfig.num_starts,
                        help="jittered starts per case and run in the evaluation (0: none)")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip the evaluation in the highway-env reference simulator")
    parser.add_argument("--no-eval", action="store_true", help="skip the evaluation")
    parser.add_argument("--progress-reports", type=_positive, default=20,
                        help="about how many progress lines (chunks of the scan) to print")
    return parser


def config_from_args(args: argparse.Namespace) -> DQNConfig:
    name = args.preset or ("fast" if (args.n_envs or 1) > 1 else "paper")
    config = presets.preset(name, args.n_envs)
    if args.total_steps is not None:
        config = config.replace(total_steps=args.total_steps, preset=config.preset)
    return config


def experiment_from_args(args: argparse.Namespace) -> ExperimentConfig:
    config = config_from_args(args)
    out = args.out or Path("runs") / f"dqn-{config.preset}-{time.strftime('%Y%m%d-%H%M%S')}"
    evaluation = None if args.no_eval else EvalConfig(num_starts=args.eval_starts,
                                                      reference=not args.no_reference)
    return ExperimentConfig(dqn=config, seeds=args.seeds, sharing=SHARING_CHOICES[args.sharing],
                            out=out, evaluation=evaluation,
                            progress_reports=args.progress_reports)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        experiment = experiment_from_args(args)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    result = run_experiment(experiment, log=lambda line: print(line, flush=True))
    return 0 if result.status == "complete" else 130


if __name__ == "__main__":
    sys.exit(main())
