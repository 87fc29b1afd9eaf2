"""`python -m train.intent_choice`: the sender chooses its intent (the paper's open question
Q3), learned jointly with the receiver, against the baselines; writes the answer.

    python -m train.intent_choice --omega 0,0.5,1 --seeds 10 --out train/results/intent_choice
    python -m train.intent_choice --cases IDLE,LANE_LEFT@220,FASTER@190,SLOWER@160  # a subset
    python -m train.intent_choice --layout two_by_two --seeds 5  # a layout's M senders
    python -m train.intent_choice --help

On the paper's scenario (the default, `--layout paper`) the sender is AV 2 and the receiver
AV 1, learnt by PQN; on another layout the senders choose one case of the layout's
(`Layout.cases`: an intent and trigger per sender) for their mean return + omega x the
receivers' mean return, and the layout's K receivers learn with the multi-agent PQN
(`--receiver mapqn`).

Two training phases, each one jitted, vmapped program over its runs (`train.experiment`: the
compilation, progress lines, Ctrl-C and files of `python -m train.dqn`):

1. `DIR/joint/`: the learning runs (every omega x seed x scenario: the sender's bandit and
   its PQN receiver learning together) and baseline (a), the paper's setting (intent drawn
   at random; one receiver per seed x scenario), at the PQN preset's budget;
2. `DIR/fixed/`: baseline (b), one receiver per fixed case x seed x scenario, at
   `--fixed-iterations` (one case is learnt in fewer iterations; docs/intent_choice.md).

Then the evaluation (`train.agents.intent_choice.evaluate`, `.summary`, `.report`) writes
`DIR/eval.json`,
`DIR/intent_choice.md` (the tables), `DIR/choices.png` (the chosen cases per omega, the
objective against the baselines, the choice against the start), `DIR/sender_learning.png`
(the cases chosen during training), `DIR/trajectory.png` (one start's episode under the
selfish and the cooperative choice, in highway-env) and `DIR/run.json` (status, timings).
Each phase folder holds config.json, metrics.csv, checkpoint.msgpack (loads back with
`train.checkpoint.load_checkpoint`), learning_curves.png and run.json. Ctrl-C finishes the
chunk in flight, keeps what is done, skips the phases not started and evaluates what was
trained.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import signal
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import LAYOUTS
from train import agents
from train.agents.intent_choice import evaluate as ev
from train.agents.intent_choice import report, summary
from train.agents.intent_choice.config import IntentChoiceConfig
from train.agents.intent_choice.env import IntentChoice, cases_separator
from train.agents.intent_choice.train import Trainer
from train.checkpoint import CheckpointError
from train.dqn import (
    SHARING_CHOICES,
    _non_negative,
    _positive,
    add_compile_cache_arguments,
    add_run_folder_arguments,
    check_writable,
    existing_mode,
    parse_seeds,
    setup_compile_cache,
)
from train.experiment import ExperimentConfig, env_source_hash, run_experiment, write_json
from train.interrupts import exit_code, stops_cleanly
from train.run_folder import RunFolderError, claimed, read_json

__all__ = ["build_parser", "main", "parse_cases", "parse_omegas"]

RECEIVER_PRESETS = ("pqn", "pqn-planner", "mapqn")
DEFAULT_RECEIVER = "pqn-planner"  # on the paper's scenario; "mapqn" on any other layout
PAPER_LAYOUT = "paper"
# Iterations of the fixed-case receivers (baseline b): one case is learnt in fewer iterations
# than ten (measured: docs/intent_choice.md, "Budget and adaptation, measured").
FIXED_ITERATIONS = 96
# ms per run and iteration of the PQN preset (64 envs) on the paper's scenario, measured on
# the project's 2-core CPU with no other job (docs/intent_choice.md): the estimate printed
# before training (none on a layout: the progress lines measure it).
MS_PER_RUN_ITERATION = 22.0


def parse_omegas(text: str) -> tuple[float, ...]:
    """"0,0.5,1" -> (0.0, 0.5, 1.0): distinct values in [0, 1]."""
    try:
        omegas = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--omega takes comma-separated numbers in [0, 1] (0,0.5,1), got {text!r}") from None
    if not omegas or len(set(omegas)) != len(omegas) or not all(0.0 <= w <= 1.0 for w in omegas):
        raise argparse.ArgumentTypeError(
            f"--omega takes distinct numbers in [0, 1] (0: selfish, 1: fully cooperative), "
            f"got {text!r}")
    return omegas


def parse_cases(text: str) -> tuple[str, ...]:
    """"IDLE,LANE_LEFT@220" -> the distinct case labels (checked against the layout's cases
    by `check_cases`)."""
    labels = tuple(x.strip() for x in text.split(",") if x.strip())
    if not labels or len(set(labels)) != len(labels):
        raise argparse.ArgumentTypeError(
            f"--cases takes distinct comma-separated case labels (IDLE,LANE_LEFT@220); got "
            f"{text!r}")
    return labels


def check_cases(cases: tuple[str, ...], env: IntentChoice) -> None:
    """A one-line `ValueError` for `--cases` labels that are not the layout's cases."""
    unknown = [x for x in cases if x not in env.labels]
    if unknown:
        raise ValueError(f"--cases: {', '.join(unknown)} not among layout "
                         f"{env.layout.name!r}'s cases {', '.join(env.labels)}")


def make_env(layout: str) -> IntentChoice:
    """The paper's scenario (`IntentMerge`) or a layout's `MultiAgentMerge`, with the choice."""
    if layout not in LAYOUTS:
        raise ValueError(f"--layout {layout!r} is not a layout; choose one of "
                         f"{', '.join(LAYOUTS)}")
    return IntentChoice(None if layout == PAPER_LAYOUT else MultiAgentMerge(LAYOUTS[layout]))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.intent_choice",
        description="The sender (AV 2; a layout's senders) chooses its intent case from the "
                    "initial configuration for own return + omega x the merging car's, learned "
                    "jointly with a PQN receiver (AV 1; a layout's receivers: multi-agent PQN); "
                    "evaluated against the paper's random intent and every "
                    "fixed case with its own receiver, in the JAX env and highway-env. Writes "
                    "eval.json, intent_choice.md, PNGs, and per phase config.json, metrics.csv, "
                    "checkpoint.msgpack to --out.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--layout", default=PAPER_LAYOUT, metavar="NAME",
                        help=f"the scenario: {', '.join(LAYOUTS)} (paper: the paper's two cars)")
    parser.add_argument("--omega", type=parse_omegas, default=parse_omegas("0,0.5,1"),
                        help="the weights of the merging car's return in the sender's objective,"
                             " each in [0, 1]")
    parser.add_argument("--seeds", type=parse_seeds, default=parse_seeds("10"),
                        help="a count (10: seeds 0-9), a list (0,3,7) or a range (10-14)")
    parser.add_argument("--sharing", choices=sorted(SHARING_CHOICES), default="on",
                        help="the sender shares its intent (on), does not (off), or both")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default: runs/intent_choice-<time>)")
    parser.add_argument("--n-envs", type=_positive, default=64,
                        help="envs per run (the receivers' PQN preset at this size)")
    parser.add_argument("--receiver", choices=RECEIVER_PRESETS, default=None,
                        help="the receivers' preset: PQN, or PQN learning also from the "
                             "planner's demonstrations (of every case, in every run), on the "
                             f"paper's scenario (default {DEFAULT_RECEIVER}); the multi-agent "
                             "PQN on another layout (mapqn, its default and only choice)")
    parser.add_argument("--iterations", type=_positive, default=None,
                        help="iterations of the joint phase (default: the PQN preset's)")
    parser.add_argument("--cases", type=parse_cases, default=None,
                        help="the cases the learning sender may choose from, comma-separated "
                             "(default: all the layout's), e.g. IDLE,LANE_LEFT@220,FASTER@190,"
                             "SLOWER@160 (one trigger per intent: the intent vector then names "
                             "the case); a layout's cases name every sender's, joined by +")
    defaults = IntentChoiceConfig()
    parser.add_argument("--sender-epsilon-final", type=float,
                        default=defaults.sender_epsilon_final,
                        help="the sender's exploration rate after its decay (from 1)")
    parser.add_argument("--sender-exploration-fraction", type=float,
                        default=defaults.sender_exploration_fraction,
                        help="the share of the joint iterations over which it decays")
    parser.add_argument("--forgetting", type=float, default=defaults.forgetting,
                        help="the bandit's per-iteration weight of older episodes (1: none "
                             "forgotten)")
    parser.add_argument("--fixed-iterations", type=_non_negative, default=FIXED_ITERATIONS,
                        help="iterations of each fixed-case receiver (0: no fixed baselines)")
    parser.add_argument("--eval-starts", type=_positive, default=ev.ChoiceEvalConfig.num_starts,
                        help="jittered evaluation starts per run")
    parser.add_argument("--validation-starts", type=_non_negative,
                        default=ev.ChoiceEvalConfig.validation_starts,
                        help="other starts on which the best fixed case is chosen (0: on the "
                             "evaluation starts)")
    parser.add_argument("--reference-starts", type=_non_negative,
                        default=ev.ChoiceEvalConfig.reference_starts,
                        help="starts per learning and paper run replayed in highway-env")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip the highway-env cross-check")
    parser.add_argument("--progress-reports", type=_positive, default=10,
                        help="about how many progress lines per phase")
    add_compile_cache_arguments(parser)
    add_run_folder_arguments(parser)
    parser.add_argument("--report", type=Path, default=None, metavar="DIR",
                        help="train nothing: rebuild DIR's tables and figures from its eval.json "
                             "and checkpoints (e.g. after a change to the summaries)")
    return parser


def rebuild_report(out: Path, log=print) -> int:
    """`--report DIR`: the summaries, intent_choice.md and the PNGs again from DIR/eval.json
    and the phases' checkpoints."""
    from train.checkpoint import load_checkpoint

    evaluation = read_json(out / "eval.json")
    phases_in_order = list(dict.fromkeys(run["phase"] for run in evaluation["runs"]))
    checkpoints = [load_checkpoint(out / name / "checkpoint.msgpack",
                                   run_id=read_json(out / name / "config.json").get("run_id"))
                   for name in phases_in_order]
    params = jax.tree.map(lambda *xs: np.concatenate(xs), *[c.params for c in checkpoints])
    evaluation["summary"] = summary.summarise(evaluation)
    write_json(out / "eval.json", evaluation)
    log(report.write_report(out, evaluation, params))
    log(f"rebuilt {out}/intent_choice.md and its figures")
    return 0


def receiver_config(args: argparse.Namespace):
    """The receivers' preset for `--layout` and `--receiver` (a one-line `ValueError` for a
    preset that does not fit the layout)."""
    paper = args.layout == PAPER_LAYOUT
    name = args.receiver or (DEFAULT_RECEIVER if paper else "mapqn")
    if paper == (name == "mapqn"):
        raise ValueError(f"--receiver {name} does not fit --layout {args.layout}: the paper's "
                         f"scenario takes {', '.join(RECEIVER_PRESETS[:2])}, another layout "
                         "mapqn")
    config = agents.preset(name, args.n_envs)
    return config if paper else config.replace(layout=args.layout, preset=config.preset)


def phases(args: argparse.Namespace, env: IntentChoice) -> list[dict]:
    """The training phases: {"name", "config", "variants"}."""
    config = IntentChoiceConfig(receiver=receiver_config(args))
    bandit_numbers = {"sender_epsilon_final": args.sender_epsilon_final,
                      "sender_exploration_fraction": args.sender_exploration_fraction,
                      "forgetting": args.forgetting}
    if any(getattr(config, name) != value for name, value in bandit_numbers.items()):
        config = config.replace(**bandit_numbers)  # ValueError on a number out of range
    if args.iterations is not None:
        config = config.with_iterations(args.iterations)
    if args.cases:
        check_cases(args.cases, env)
    restricted = {"cases": cases_separator(env.labels).join(args.cases)} if args.cases else {}
    joint = [{"group": f"omega={w:g}", "mode": "learn", "omega": w, "case": None, **restricted}
             for w in args.omega] + [{"group": "paper", "mode": "paper", "omega": None,
                                      "case": None}]
    out = [{"name": "joint", "config": config, "variants": joint}]
    if args.fixed_iterations:
        fixed = [{"group": "fixed", "mode": "fixed", "omega": None, "case": k}
                 for k in range(env.num_arms)]
        out.append({"name": "fixed", "config": config.with_iterations(args.fixed_iterations),
                    "variants": fixed})
    return out


def run_iterations(phase: dict, args) -> int:
    """Run-iterations of a phase (runs x iterations): what its training costs."""
    runs = len(phase["variants"]) * len(args.seeds) * len(SHARING_CHOICES[args.sharing])
    return runs * phase["config"].num_iterations


@stops_cleanly
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.report is not None:
        try:
            return rebuild_report(args.report)
        except (OSError, ValueError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
    out = args.out or Path("runs") / f"intent_choice-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        if args.resume and args.out is None:
            raise ValueError("--resume continues the run in a folder: give it as --out DIR")
        check_writable(out)
        env = make_env(args.layout)
        plan = phases(args, env)
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    try:
        with claimed(out, existing_mode(args)) as folder:
            return run_phases(args, env, plan, out, folder.stamp())
    except (RunFolderError, CheckpointError) as error:  # the folder, or a file in it
        print(f"error: {error}", file=sys.stderr)
        return 2


def run_phases(args: argparse.Namespace, env: IntentChoice, plan: list[dict], out: Path,
               stamp: dict) -> int:
    """Train the phases in `out`'s subfolders (each resumed or refused as the arguments say),
    evaluate every trained run, write the report; returns the exit code."""

    def log(line: str) -> None:
        print(line, flush=True)

    setup_compile_cache(args, log=log)
    wall_start = time.perf_counter()
    sharing = SHARING_CHOICES[args.sharing]
    eval_config = ev.ChoiceEvalConfig(num_starts=args.eval_starts,
                                      validation_starts=args.validation_starts,
                                      reference_starts=0 if args.no_reference
                                      else args.reference_starts)
    work = [run_iterations(p, args) for p in plan]
    log(f"intent choice on {args.layout}: omegas {', '.join(f'{w:g}' for w in args.omega)}, "
        f"{len(args.seeds)} seeds, {'/'.join('sharing' if s else 'no sharing' for s in sharing)};"
        f" phases: " + "; ".join(
            f"{p['name']} ({w // p['config'].num_iterations} runs x "
            f"{p['config'].num_iterations} iterations)" for p, w in zip(plan, work, strict=True)))
    if args.layout == PAPER_LAYOUT:  # the measured cost is the paper's scenario's
        log(f"estimated training time ~{sum(work) * MS_PER_RUN_ITERATION / 1000 / 60:.1f} min "
            f"({sum(work):,} run-iterations at the {MS_PER_RUN_ITERATION:g} ms each measured "
            f"on a quiet 2-core CPU), plus compilation (~30 s per phase) and evaluation; the "
            f"progress lines measure it on this machine")
    write_json(out / "config.json", {
        **stamp, "algorithm": "intent_choice", "layout": args.layout,
        "omegas": list(args.omega),
        "seeds": list(args.seeds), "sharing": list(sharing),
        "phases": [{"name": p["name"], "config": p["config"].to_dict(),
                    "variants": p["variants"]} for p in plan],
        "evaluation": dataclasses.asdict(eval_config), "versions": {
            "python": platform.python_version(), "jax": jax.__version__},
        "env_source_sha256": env_source_hash(env.env), "command": sys.argv})

    results, status = [], "complete"
    for i, phase in enumerate(plan):
        log(f"\nphase {i + 1}/{len(plan)}: {phase['name']}")
        later = sum(work[i + 1:]) / work[i]
        experiment = ExperimentConfig(
            learner=phase["config"], seeds=args.seeds, sharing=sharing, out=out / phase["name"],
            evaluation=None, progress_reports=args.progress_reports,
            variants=tuple(phase["variants"]), later_s_per_s=later)
        result = run_experiment(experiment, env=env, log=log, existing=existing_mode(args))
        results.append((phase, result))
        if result.status != "complete":
            status = result.status
            log("the phases after this one are skipped")
            break

    # Every trained run, in one list: the phases' runs renumbered in order.
    runs, params = [], []
    for phase, result in results:
        if result.params is None:
            continue
        for run in result.runs:
            runs.append({**run, "phase": phase["name"], "run": len(runs)})
        params.append(result.params)
    timing = {f"{phase['name']}_{k}": v for phase, result in results
              for k, v in result.timing.items()}
    if runs:
        params = jax.tree.map(lambda *xs: np.concatenate(xs), *params)
        try:
            start = time.perf_counter()
            trainer = Trainer(plan[0]["config"], env)
            evaluation = ev.evaluate(env, trainer, params, runs, eval_config, progress=log)
            evaluation["status"] = status
            evaluation.update(stamp)
            joint = results[0][1]
            if joint.metrics is not None:
                evaluation["training_choices"] = summary.training_choices(joint.metrics, joint.runs)
            write_json(out / "eval.json", evaluation)
            report_text = report.write_report(out, evaluation, params)
            timing["eval_s"] = time.perf_counter() - start
            log(report_text)
        except KeyboardInterrupt:
            log("evaluation interrupted; the checkpoints and metrics are kept")
            status += ", evaluation interrupted"
    timing["wall_s"] = time.perf_counter() - wall_start
    write_json(out / "run.json", {**stamp, "status": status, "timing": timing})
    log(f"done ({status}) in {timing['wall_s']:.1f} s; files in {out}/")
    stopped = [r.signum for _, r in results if r.signum is not None]
    return 0 if status == "complete" else exit_code(stopped[0] if stopped else signal.SIGINT)


if __name__ == "__main__":
    sys.exit(main())
