"""`python -m train.dqn`: train Q-learning receivers on the intent-merge scenario, evaluate, save.

    python -m train.dqn --n-envs 4096                 # PQN, both scenarios, seed 0
    python -m train.dqn --seeds 20 --n-envs 4096      # 20 seeds x 2 scenarios in one program
    python -m train.dqn --preset fast --n-envs 16     # the SB3-shaped DQN
    python -m train.dqn --preset paper --seeds 5      # the paper's SB3 DQN, exactly
    python -m train.dqn --layout two_by_two --seeds 2 # the multi-agent PQN on a layout
    python -m train.dqn --help

Every run (a seed in a scenario) is trained by the same jitted, vmapped scan (the learner's
`train.agents.<algorithm>.train`); with several devices, runs and envs are sharded over them
(`train.sharding`). See `train.experiment` for the files written to `--out`.

`--layout` other than `paper` (the default: the paper's single receiver) trains a layout's
receivers with the multi-agent PQN (`train.agents.mapqn`, its `mapqn` preset, `--mixer`) on
`jaxmerge.env.MultiAgentMerge`; its eval.json is `train.agents.mapqn.evaluate.
evaluate_runs`' (greedy episodes per senders' case, `--eval-starts` jittered starts each,
who crashed), with the same policies replayed in highway-env's multi-agent reference for
each scenario's first `--reference-seeds` seeds (default 2) from each case's nominal start
and its first `--reference-starts` jittered ones (`train.agents.mapqn.reference`).
docs/multi_agent_learning.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import time
from pathlib import Path

from jaxmerge.inputs import JAX_SEED_LIMIT
from jaxmerge.layout import LAYOUTS
from train import agents, compile_cache, interrupts
from train.agents.dqn import config as dqn_presets
from train.agents.mapqn import config as mapqn_presets
from train.agents.pqn import config as pqn_presets
from train.checkpoint import CheckpointError
from train.evaluation import EvalConfig
from train.experiment import (
    ExperimentConfig,
    ExperimentResult,
    default_run_params,
    run_experiment,
    write_json,
)
from train.run_folder import RunFolderError, check_same_run, read_json

__all__ = ["build_parser", "main", "parse_seeds", "check_writable", "run_layout",
           "add_multi_agent_argument", "reference_settings", "learner_value"]

SHARING_CHOICES = {"on": (True,), "off": (False,), "both": (True, False)}
SINGLE_AGENT_LAYOUT = "paper"
# highway-env steps a layout at ~15-50 env steps/s here: its cross-check replays few runs.
LAYOUT_REFERENCE_SEEDS = 2


@dataclasses.dataclass(frozen=True)
class LearnerDefault:
    """The default of an option that depends on the learner: `single` for the paper's
    receiver, `layout` with `--layout` (argparse keeps a default that is not a string as it
    is; `learner_value` picks)."""

    single: int | None
    layout: int | None

    def __str__(self) -> str:
        single = "all" if self.single is None else self.single
        return f"{single}; {self.layout} with --layout"


def learner_value(value, multi: bool):
    """An option's value: the given one, or its `LearnerDefault` for this learner."""
    if isinstance(value, LearnerDefault):
        return value.layout if multi else value.single
    return value


# Every seed is trained (in both scenarios) side by side in one program: more than this many in
# one command is a typo, not a job (and would build the list for minutes).
MAX_SEEDS = 10_000


def parse_seeds(text: str) -> tuple[int, ...]:
    """"5" -> seeds 0..4; "0,3,7" -> those seeds; "10-14" -> 10..14. Each seed is an int in
    0..2**32 - 1 (`jaxmerge.inputs.JAX_SEED_LIMIT`), at most `MAX_SEEDS` of them, distinct."""
    text = text.strip()
    try:
        if "," in text:
            seeds = [int(s) for s in text.split(",") if s.strip()]
        elif "-" in text[1:]:
            lo, hi = (int(part) for part in text.split("-", 1))
            seeds = range(lo, hi + 1)
        else:
            seeds = range(int(text))
            if not seeds:
                raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--seeds takes a count (5), a list (0,3,7) or a range (10-14), got {text!r}"
        ) from None
    # argparse starts the messages with "argument --seeds: ".
    count = seeds.stop - seeds.start if isinstance(seeds, range) else len(seeds)
    if count < 1:
        raise argparse.ArgumentTypeError(f"no seeds in {text!r} (a range is low-high, "
                                         "low <= high)")
    if count > MAX_SEEDS:
        raise argparse.ArgumentTypeError(f"{text!r} is {count} seeds; one command trains at "
                                         f"most {MAX_SEEDS}")
    bad = [seed for seed in seeds if not 0 <= seed < JAX_SEED_LIMIT]
    if bad:
        raise argparse.ArgumentTypeError(
            f"seed {bad[0]} is out of range: seeds are ints in 0..{JAX_SEED_LIMIT - 1} "
            "(jax.random.key keeps 32 bits of a seed)")
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"--seeds must be distinct non-negative ints: {text!r}")
    return tuple(seeds)


def _int_at_least(text: str, low: int) -> int:
    """An option's int >= `low`, or an `ArgumentTypeError` (argparse names the option)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"needs an int >= {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"needs an int >= {low}, got {value}")
    return value


def _positive(text: str) -> int:
    return _int_at_least(text, 1)


def check_writable(out: Path) -> None:
    """Create `out` and check that a file can be written in it; a one-line `OSError` if not."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as error:
        raise OSError(f"cannot write to --out {out}: {error.strerror or error}") from None


def _count_or_all(text: str) -> int | None:
    if text.strip().lower() == "all":
        return None
    try:
        return _positive(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"needs 'all' or an int >= 1, got {text!r}") from None


def parse_setting(text: str) -> tuple[str, object]:
    """"FIELD=VALUE" with a JSON value ("epochs=1", "loss=\\"huber\\"", "hidden_sizes=[64,64]")
    or a bare string ("trace=watkins"); FIELD may name a nested config's field
    ("receiver.gamma"). The value's type and range are the config's to check
    (`LearnerConfig.with_settings`, in `config_from_args`)."""
    name, _, value = text.partition("=")
    name = name.strip()
    if not value or not name or not all(part.isidentifier() for part in name.split(".")):
        raise argparse.ArgumentTypeError(f"--set takes FIELD=VALUE (a JSON value or a bare "
                                         f"word), got {text!r}")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    return name, tuple(parsed) if isinstance(parsed, list) else parsed


def add_common_arguments(parser: argparse.ArgumentParser, seeds_default: str,
                         reference_seeds: int | None = None) -> None:
    """The arguments `train.dqn` and `train.reproduce` share."""
    parser.add_argument("--preset", choices=agents.PRESETS, default=agents.DEFAULT_PRESET,
                        help="the learner: 'pqn-planner' (PQN learning also from the planner's "
                             "demonstrations, which use the simulator as a model; the "
                             "default), 'pqn' (PQN alone: Q(lambda) over short rollouts of "
                             "many envs, no target network, a replay of the last few "
                             "rollouts), 'fast' (the SB3-shaped DQN with parallel envs, 3.3x "
                             "fewer updates than the paper) or 'paper' (the paper's SB3 DQN "
                             "exactly, one env); see docs/learners.md")
    parser.add_argument("--n-envs", type=_positive, default=None,
                        help="parallel envs per run (default: the preset's: pqn and "
                             "pqn-planner "
                             f"{pqn_presets.PQN_N_ENVS}, fast {dqn_presets.FAST_N_ENVS}, "
                             "paper 1)")
    parser.add_argument("--seeds", type=parse_seeds, default=parse_seeds(seeds_default),
                        help="a count (5: seeds 0-4), a list (0,3,7) or a range (10-14)")
    parser.add_argument("--total-steps", type=_positive, default=None,
                        help="env steps per run; default: the preset's")
    parser.add_argument("--set", dest="settings", type=parse_setting, action="append",
                        default=[], metavar="FIELD=VALUE",
                        help="a field of the learner's config changed from the preset "
                             "(repeatable; a JSON value: --set learning_rate=3e-4, --set "
                             "'hidden_sizes=[256, 256]'); config.json records it")
    parser.add_argument("--eval-starts", type=_non_negative, default=EvalConfig.num_starts,
                        help="jittered starts per case and run in the evaluation (0: none)")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip the evaluation in the highway-env reference simulator")
    parser.add_argument("--reference-seeds", type=_count_or_all,
                        default=LearnerDefault(reference_seeds, LAYOUT_REFERENCE_SEEDS),
                        help="cross-check in highway-env the runs of each scenario's first N "
                             "seeds ('all': every run; ~2 s per run on this CPU for the "
                             "paper's receiver, 5-30 s per run and start with --layout)")
    parser.add_argument("--reference-starts", type=_non_negative, default=0,
                        help="with --layout: also replay in highway-env the first N jittered "
                             "starts of each case (at most --eval-starts)")
    add_compile_cache_arguments(parser)
    add_run_folder_arguments(parser)


def add_run_folder_arguments(parser: argparse.ArgumentParser) -> None:
    """--resume and --overwrite: what to do with an output folder that holds a run
    (`train.run_folder`; read by `existing_mode`)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--resume", action="store_true",
                       help="continue the interrupted run in --out from its last snapshot "
                            "(same command, same code): the numbers of an uninterrupted run; "
                            "a run already complete there is read back")
    group.add_argument("--overwrite", action="store_true",
                       help="replace the run files in --out (without it a folder holding "
                            "another run is refused)")


def existing_mode(args: argparse.Namespace) -> str:
    """`run_experiment`'s `existing` from --resume / --overwrite ("refuse" without either)."""
    return "resume" if args.resume else "overwrite" if args.overwrite else "refuse"


def add_multi_agent_argument(parser: argparse.ArgumentParser) -> None:
    """--multi-agent: the multi-agent PQN on the paper's layout too (one receiver)."""
    parser.add_argument("--multi-agent", action="store_true",
                        help="train the layout's receivers with the multi-agent PQN ('mapqn' "
                             "preset) even on --layout paper, where it has one receiver: the "
                             "layouts' like-for-like two-car case")


def add_compile_cache_arguments(parser: argparse.ArgumentParser) -> None:
    """--compile-cache DIR and --no-compile-cache (read by `setup_compile_cache`)."""
    parser.add_argument("--compile-cache", type=Path, default=compile_cache.default_directory(),
                        help="the folder of JAX's persistent compilation cache (a repeated "
                             "command compiles in seconds); $" + compile_cache.ENV_VAR
                             + " sets the default (off: 'off')")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="compile everything afresh, leaving the cache alone")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m train.dqn",
        description="Train Q-learning receivers (AV 1) on the intent-aware merge scenario in "
                    "JAX, evaluate them on the 10 intent cases (JAX env and highway-env), and "
                    "write config.json, metrics.csv, eval.json, checkpoint.msgpack, "
                    "learning_curves.png and run.json to --out.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_common_arguments(parser, seeds_default="1")
    parser.add_argument("--sharing", choices=sorted(SHARING_CHOICES), default="both",
                        help="train with intent sharing on, off, or both scenarios")
    parser.add_argument("--layout", default=SINGLE_AGENT_LAYOUT,
                        help="the scenario: 'paper' (the paper's receiver, the learner of "
                             "--preset) or another layout of jaxmerge.layout.LAYOUTS ("
                             + ", ".join(name for name in LAYOUTS if name != SINGLE_AGENT_LAYOUT)
                             + "), whose receivers the multi-agent PQN trains (its "
                             f"'mapqn' preset, {mapqn_presets.MAPQN_N_ENVS} envs per run)")
    parser.add_argument("--mixer", choices=mapqn_presets.MIXERS, default="independent",
                        help="with --layout: the multi-agent PQN's targets, per receiver "
                             "('independent') or VDN's team target ('vdn')")
    add_multi_agent_argument(parser)
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default: runs/<preset>-<time>)")
    parser.add_argument("--no-eval", action="store_true", help="skip the evaluation")
    parser.add_argument("--progress-reports", type=_positive, default=20,
                        help="about how many progress lines (chunks of the scan) to print")
    return parser


def _non_negative(text: str) -> int:
    return _int_at_least(text, 0)


def multi_agent(args: argparse.Namespace) -> bool:
    """Whether the arguments select the multi-agent learner (a layout other than 'paper', or
    `--multi-agent`); a one-line `ValueError` for an unknown layout, or a single-agent preset
    with a layout. Commands without `--layout` are the paper's."""
    layout = getattr(args, "layout", SINGLE_AGENT_LAYOUT)
    if layout not in LAYOUTS:
        raise ValueError(f"--layout {layout!r} is not a layout; choose one of "
                         f"{', '.join(LAYOUTS)}")
    if layout == SINGLE_AGENT_LAYOUT and not getattr(args, "multi_agent", False):
        if getattr(args, "reference_starts", 0):
            raise ValueError("--reference-starts replays a layout's jittered starts; the "
                             "paper's receiver is cross-checked on its nominal starts only")
        return False
    if args.preset != agents.DEFAULT_PRESET:
        raise ValueError(f"--preset {args.preset} trains the paper's single receiver; "
                         f"--layout {args.layout} uses the multi-agent PQN (drop --preset)")
    if not args.no_reference and args.reference_starts > args.eval_starts:
        raise ValueError(f"--reference-starts {args.reference_starts} replays jittered starts "
                         f"of the JAX evaluation, which has --eval-starts {args.eval_starts}")
    return True


def reference_settings(args: argparse.Namespace) -> dict:
    """`run_layout`'s highway-env replay settings from the arguments: "reference" (on unless
    --no-reference), "reference_seeds", "reference_starts"."""
    return {"reference": not args.no_reference,
            "reference_seeds": learner_value(args.reference_seeds, True),
            "reference_starts": args.reference_starts}


def config_from_args(args: argparse.Namespace) -> agents.AgentConfig:
    if multi_agent(args):
        n_envs = mapqn_presets.MAPQN_N_ENVS if args.n_envs is None else args.n_envs
        config = mapqn_presets.mapqn(n_envs, args.layout, args.mixer)
    else:
        config = agents.preset(args.preset, args.n_envs)
    for name, value in args.settings:
        if name == "layout" and hasattr(config, "layout"):  # the env is --layout's
            raise ValueError(f"--set layout={value}: give the layout as --layout {value}")
    if args.settings:
        config = config.with_settings(args.settings)
    if args.total_steps is not None:
        config = agents.with_total_steps(config, args.total_steps)
    return config


def setup_compile_cache(args: argparse.Namespace, log=print) -> None:
    """Turn JAX's persistent compilation cache on (or leave it off) as the arguments say."""
    directory = None if args.no_compile_cache else args.compile_cache
    try:
        used = compile_cache.enable(directory)
    except OSError as error:
        used = compile_cache.enable(None)
        log(f"compilation cache: off ({directory} cannot be used: {error.strerror or error})")
        return
    log(f"compilation cache: {used}" if used else "compilation cache: off")


def experiment_from_args(args: argparse.Namespace) -> ExperimentConfig:
    config = config_from_args(args)
    out = args.out or Path("runs") / f"{config.preset}-{time.strftime('%Y%m%d-%H%M%S')}"
    # The multi-agent learner's evaluation is its own (`evaluate_multi_agent`), after training.
    evaluation = None if args.no_eval or multi_agent(args) else EvalConfig(
        num_starts=args.eval_starts, reference=not args.no_reference,
        reference_seeds=learner_value(args.reference_seeds, False))
    return ExperimentConfig(learner=config, seeds=args.seeds, sharing=SHARING_CHOICES[args.sharing],
                            out=out, evaluation=evaluation,
                            progress_reports=args.progress_reports)


@interrupts.stops_cleanly
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.resume and args.out is None:
            raise ValueError("--resume continues the run in a folder: give it as --out DIR")
        experiment = experiment_from_args(args)
        check_writable(experiment.out)
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    log = lambda line: print(line, flush=True)  # noqa: E731
    setup_compile_cache(args, log=log)
    try:
        if not multi_agent(args):
            result = run_experiment(experiment, log=log, existing=existing_mode(args))
        else:
            result, _ = run_layout(experiment, args.layout,
                                   None if args.no_eval else args.eval_starts, log,
                                   existing=existing_mode(args), **reference_settings(args))
    except (RunFolderError, CheckpointError) as error:  # the folder, or a file in it
        print(f"error: {error}", file=sys.stderr)
        return 2
    return exit_status(result)


def exit_status(result: ExperimentResult) -> int:
    """0 for a complete run; 128 + the signal's number for an interrupted one (130: Ctrl-C,
    143: SIGTERM), as a shell reports a process a signal ended."""
    if result.status == "complete":
        return 0
    return interrupts.exit_code(result.signum or signal.SIGINT)


def run_layout(experiment: ExperimentConfig, layout: str, num_starts: int | None, log=print,
               existing: str = "refuse", **reference):
    """Train a layout's runs (`run_experiment` on `MultiAgentMerge`, `existing` its folder
    rule) and, unless `num_starts` is None, evaluate them (`evaluate_trained`; `reference`:
    its highway-env replay's settings, `reference_settings`). Returns (the
    `ExperimentResult`, the evaluation dict or None: nothing trained, or the evaluation
    interrupted by Ctrl-C)."""
    from jaxmerge.env import MultiAgentMerge

    result = run_experiment(experiment, env=MultiAgentMerge(LAYOUTS[layout]), log=log,
                            existing=existing)
    if result.params is None or num_starts is None:
        return result, None
    if existing == "resume" and result.status == "complete" and (
            experiment.out / "eval.json").exists():
        evaluation = check_same_run(experiment.out, ("config.json", "eval.json"))["eval.json"]
        log(f"{experiment.out / 'eval.json'} is there already: not evaluated again")
        return result, evaluation
    return evaluate_trained(experiment, layout, result, num_starts, log, **reference)


def trained_runs(training: Path):
    """(the checkpoint, an `ExperimentResult` of its runs) of a finished multi-agent training
    folder (its checkpoint.msgpack and run.json), for `evaluate_trained`."""
    from train.checkpoint import load_checkpoint

    files = check_same_run(training, ("config.json", "run.json"))
    checkpoint = load_checkpoint(training / "checkpoint.msgpack",
                                 run_id=files["config.json"].get("run_id"))
    if checkpoint.config.algorithm != "mapqn":
        raise ValueError(f"{training} holds {checkpoint.config.algorithm.upper()} policies, "
                         "not a layout's multi-agent ones")
    run = files["run.json"]
    return checkpoint, ExperimentResult(
        status=run["status"], out=training, runs=[dict(r) for r in checkpoint.runs],
        iterations_done=run["iterations_done"], timing=dict(run["timing"]), evaluation=None,
        params=checkpoint.params)


def evaluate_trained(experiment: ExperimentConfig, layout: str, result, num_starts: int,
                     log=print, **reference):
    """Evaluate a layout's trained runs (`run_layout`'s, or `trained_runs`' of a folder
    trained before) with `evaluate_multi_agent`; Ctrl-C keeps the checkpoint and metrics.
    Returns (`result`, its eval_s timed; the evaluation dict, or None if interrupted)."""
    from jaxmerge.env import MultiAgentMerge

    start = time.perf_counter()
    evaluation = None
    try:
        evaluation = evaluate_multi_agent(experiment, MultiAgentMerge(LAYOUTS[layout]), result,
                                          num_starts, log, **reference)
    except KeyboardInterrupt:
        log("evaluation interrupted; the checkpoint and metrics are kept")
        result.status += ", evaluation interrupted"
    result.timing["eval_s"] = time.perf_counter() - start
    return result, evaluation


def evaluate_multi_agent(experiment: ExperimentConfig, env, result, num_starts: int,
                         log, **reference) -> dict:
    """The multi-agent runs' greedy evaluation (and, with `reference`'s settings, its
    highway-env replay: `evaluate_runs`' keywords), written to eval.json, summarised and
    returned."""
    from train.agents.mapqn.evaluate import evaluate_runs, format_summary
    from train.agents.mapqn.train import Trainer
    from train.batched import stack_trees

    trainer = Trainer(experiment.learner, env)
    env_params = stack_trees([default_run_params(env, run) for run in result.runs])
    log(f"evaluating the greedy policies ({num_starts} jittered starts per case) ...")
    evaluation = evaluate_runs(trainer, result.params, env_params, result.runs, num_starts,
                               progress=log, **reference)
    evaluation["status"] = result.status
    evaluation["run_id"] = read_json(experiment.out / "config.json").get("run_id")
    write_json(experiment.out / "eval.json", evaluation)
    log(format_summary(evaluation))
    return evaluation


if __name__ == "__main__":
    sys.exit(main())
