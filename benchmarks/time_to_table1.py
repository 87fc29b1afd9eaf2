"""Time to Table 1: how long each learner takes to give the paper's Table 1, in one session.

A Table 1 is both scenarios (with / without intent sharing) x N seeds, trained, then evaluated
with one `train.evaluation.EvalConfig`: each case's nominal start and `--eval-starts`
jittered starts in the JAX env, and the nominal episodes again in highway-env. The learners,
one after the other in this one session (these machines' speed varies by 2x from day to day:
only the ratios within one run count):

- `default`: the project's default, `python -m train.reproduce --seeds N` (a subprocess),
  twice with one fresh temporary compilation cache (`--compile-cache DIR`): cold, then warm;
- `fast`: the SB3-shaped DQN, `python -m train.reproduce --preset fast --seeds M` (a
  subprocess, its own fresh cache: cold); M is small (default 5) because it is slow;
- `sb3`: the paper's stack, SB3's DQN on highway-env with the paper's hyperparameters:
  `benchmarks.sb3_baseline`'s short run (`--sb3-steps`) extrapolated to the paper's 40,000
  steps, plus the nominal evaluation in highway-env, per run (the paper's Table 1 protocol:
  there is no batched simulator for the jittered starts in this stack); needs the
  `baselines` extra, skipped with a message without it;
- `rejax-dqn`, `rejax-pqn`: rejax's DQN and PQN (`benchmarks.rejax_peer`, the `peers`
  extra) at the env-step budget and envs per run of the project's default preset
  (`train.agents.preset("pqn")`), N seeds x 2 scenarios in one compiled call each, evaluated
  by `train.evaluation.evaluate` as `train.experiment` evaluates the project's runs.

Per learner: runs, wall-clock, per-run time (wall-clock / runs), the ratio of the paper's
stack's per-run time to it, the training loop's compilation (cold / warm cache), and the
Table 1 quality figures (mean nominal reward with / without sharing, crashing (seed, case)
pairs, share of jittered episodes that crash). Writes `benchmarks/time_to_table1.json` and
the section "## Time to Table 1" of `benchmarks/RESULTS.md`.

    python -m benchmarks.time_to_table1                        # 20 seeds: tens of minutes
    python -m benchmarks.time_to_table1 --seeds 1 --fast-seeds 1 --sb3-steps 1200 \\
        --eval-starts 4 --no-write --json /tmp/t1.json         # a smoke run
    python -m benchmarks.time_to_table1 --skip fast --skip sb3
"""

from __future__ import annotations

import argparse
import ast
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.env_throughput import RESULTS, machine, write_section
from train import agents
from train.evaluation import EvalConfig
from train.experiment import read_learner_config

RAW = Path(__file__).with_name("time_to_table1.json")
SECTION = "## Time to Table 1"
ROOT = Path(__file__).resolve().parents[1]

# Skip names (`--skip`) -> the rows they produce, in the order they run.
LEARNERS = {
    "default": ("default_cold", "default_warm"),
    "fast": ("fast",),
    "sb3": ("sb3",),
    "rejax-dqn": ("rejax_dqn",),
    "rejax-pqn": ("rejax_pqn",),
}
LABELS = {
    "default_cold": "project default (`train.reproduce`), cold compile cache",
    "default_warm": "project default (`train.reproduce`), warm compile cache",
    "fast": "project `fast` preset (SB3-shaped DQN), cold cache",
    "sb3": "the paper's stack: SB3 DQN on highway-env (extrapolated)",
    "rejax_dqn": "rejax 0.1.3 DQN (in process)",
    "rejax_pqn": "rejax 0.1.3 PQN (in process)",
}
REFERENCE = "sb3"  # the ratios are this row's per-run time over each row's

Log = Callable[[str], None]


def load_average() -> list[float]:
    """The 1, 5 and 15-minute load averages."""
    return [round(value, 2) for value in os.getloadavg()]


# ------------------------------------------------------------------------------ quality
def quality(evaluation: dict[str, Any]) -> dict[str, Any]:
    """Table 1's figures of one evaluation (`train.evaluation.evaluate`'s dict / eval.json).

    Per scenario ("sharing", "no_sharing"): the mean nominal reward over its (seed, case)
    pairs, the pairs whose nominal episode crashes and how many pairs there are, and the
    share of jittered episodes that crash (every run and case has the same number of starts,
    so the mean of the per-(run, case) crash rates is the share of all episodes).
    """
    from train.reproduce import per_seed_nominal

    sharing = np.array([bool(run["sharing"]) for run in evaluation["runs"]])
    jittered = evaluation.get("jittered")
    out: dict[str, Any] = {}
    for name, per_seed in per_seed_nominal(evaluation).items():
        if per_seed["return"].size == 0:
            continue
        out[f"{name}_nominal_reward"] = float(per_seed["return"].mean())
        out[f"{name}_crashing_pairs"] = int(per_seed["crashed"].sum())
        out[f"{name}_pairs"] = int(per_seed["crashed"].size)
        if jittered is not None:
            mask = sharing if name == "sharing" else ~sharing
            out[f"{name}_jittered_crash_share"] = float(
                np.asarray(jittered["crash_rate"], np.float64)[mask].mean())
    return out


# ------------------------------------------------------------------------------ learners
def reproduce_command(preset: str, seeds: int, out: Path, eval_starts: int,
                      cache: Path) -> list[str]:
    """`python -m train.reproduce` for one Table 1, in this interpreter."""
    return [sys.executable, "-m", "train.reproduce", "--preset", preset, "--seeds", str(seeds),
            "--out", str(out), "--eval-starts", str(eval_starts), "--compile-cache", str(cache)]


def run_logged(command: list[str], out: Path, log: Log, verbose: bool = False) -> dict:
    """Run one subprocess from the project's root, its output to `out`/log.txt (and here with
    `verbose`); its last 40 lines are raised when it fails. Returns its wall-clock (s) and the
    load averages before and after."""
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "log.txt"
    log(f"  $ {' '.join(command[1:])}")
    load_before = load_average()
    start = time.perf_counter()
    with log_path.open("w") as log_file:
        process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True,
                                   env={**os.environ, "PYTHONUNBUFFERED": "1"})
        for line in process.stdout:
            log_file.write(line)
            if verbose:
                log(f"    | {line.rstrip()}")
        rc = process.wait()
    wall = time.perf_counter() - start
    if rc != 0:
        tail = log_path.read_text().splitlines()[-40:]
        raise RuntimeError(f"{' '.join(command[1:])} exited {rc}:\n" + "\n".join(tail))
    return {"command": " ".join(["python", *command[1:]]), "wall_s": wall,
            "load_before": load_before, "load_after": load_average()}


def run_reproduce(preset: str, seeds: int, out: Path, eval_starts: int, cache: Path,
                  log: Log, verbose: bool = False) -> dict[str, Any]:
    """One `train.reproduce` subprocess (`run_logged`); its wall-clock, its
    `training/run.json` timings (compile_s, train_s, eval_s, wall_s: seconds) and its quality
    (`quality` of `training/eval.json`)."""
    command = reproduce_command(preset, seeds, out, eval_starts, cache)
    process = run_logged(command, out, log, verbose)
    run = json.loads((out / "training" / "run.json").read_text())
    evaluation = json.loads((out / "training" / "eval.json").read_text())
    config = read_learner_config(out / "training")
    timing = run["timing"]
    return {**process, "runs": 2 * seeds, "compile_s": timing.get("compile_s"),
            "timing": timing, "status": run["status"],
            "quality": quality(evaluation), "eval_summary": evaluation["summary"],
            "env_steps_per_run": config.total_steps, "config": config.to_dict()}


def run_sb3(steps: int | None, eval_starts: int, log: Log) -> dict[str, Any]:
    """The paper's stack, per run: SB3's DQN on highway-env (paper hyperparameters, one env,
    sharing on, seed 0) for a short run of `steps` steps, extrapolated to the paper's 40,000
    by `benchmarks.sb3_baseline.phase_costs`, plus its nominal evaluation in highway-env (the
    10 cases, one episode each). What `eval_starts` jittered starts per case would add in
    highway-env is extrapolated apart (`eval_starts` x the nominal evaluation), not counted in
    `per_run_s`. Raises ImportError without the `baselines` extra."""
    from benchmarks import sb3_baseline  # ImportError without SB3 / torch
    from train.agents.dqn.config import paper

    steps = sb3_baseline.DEFAULT_STEPS if steps is None else steps
    config = paper()
    if steps <= config.learning_starts:
        raise ValueError(f"--sb3-steps must exceed learning_starts ({config.learning_starts})")
    config = config.replace(total_steps=steps, preset="paper")
    # One intra-op thread, as sb3_baseline's default: on a shared machine more contend.
    sb3_baseline.torch.set_num_threads(1)
    load_before = load_average()
    log(f"  SB3 DQN on highway-env, {steps:,} steps (extrapolated to {paper().total_steps:,})")
    measured, policy = sb3_baseline.run_sb3(sb3_baseline.REFERENCE_ENV_ID, config, True, 0)
    start = time.perf_counter()
    evaluation = sb3_baseline.evaluate_reference(policy, True, 0)
    eval_s = time.perf_counter() - start
    per_run = measured["setup_s"] + measured["full_run_s_extrapolated"] + eval_s
    return {"runs": 1, "measured_steps": steps, "per_run_s": per_run,
            "extrapolated": True, "compile_s": None,
            "timing": {**measured, "eval_s": eval_s,
                       # The paper's Table 1 has nominal starts only, so these are not in
                       # per_run_s; one nominal episode per case was measured.
                       "jittered_eval_s_extrapolated": eval_starts * eval_s},
            "short_run_evaluation": {k: evaluation[k] for k in ("mean_return", "crashes")},
            "env_steps_per_run": paper().total_steps, "quality": None,
            "load_before": load_before, "load_after": load_average()}


def run_rejax(algorithm: str, seeds: int, eval_config: EvalConfig,
              overrides: dict[str, Any], log: Log) -> dict[str, Any]:
    """rejax's `algorithm` ("dqn" / "pqn") at the project default preset's env steps and envs
    per run, `seeds` seeds x 2 scenarios, trained in one call and evaluated by
    `train.evaluation.evaluate`. Raises ImportError without the `peers` extra."""
    from benchmarks import rejax_peer  # ImportError without rejax

    budget = agents.preset("pqn")
    load_before = load_average()
    log(f"  rejax {algorithm.upper()}: {2 * seeds} runs, {budget.total_steps:,} env steps and "
        f"{budget.n_envs} envs per run (the pqn preset's)"
        f"{'; overrides ' + str(overrides) if overrides else ''}")
    start = time.perf_counter()
    peer = rejax_peer.train_rejax(algorithm, range(seeds), (True, False), budget.total_steps,
                                  budget.n_envs, **overrides)
    log(f"  compiled in {peer.timing['compile_s']:.1f} s, trained in "
        f"{peer.timing['train_s']:.1f} s; evaluating ...")
    evaluation = rejax_peer.evaluate_peer(peer, eval_config)
    wall = time.perf_counter() - start
    timing = {**peer.timing, "eval_s": evaluation["timing"]["eval_s"],
              "jax_eval_s": evaluation["timing"].get("jax_eval_s"),
              "reference_s": evaluation["timing"].get("reference_s"), "wall_s": wall}
    return {"runs": len(peer.runs), "wall_s": wall, "compile_s": peer.timing["compile_s"],
            "timing": timing, "quality": quality(evaluation),
            "eval_summary": evaluation["summary"],
            "env_steps_per_run": peer.env_steps_per_run, "config": peer.config,
            "overrides": overrides, "load_before": load_before, "load_after": load_average()}


# ------------------------------------------------------------------------------ bookkeeping
def table_rows(learners: dict[str, dict[str, Any]], table_runs: int,
               reference: str = REFERENCE) -> list[dict[str, Any]]:
    """Per learner (in `learners`' order): runs, wall-clock, per-run time and the ratio of
    `reference`'s per-run time to it (None where either is missing).

    Args:
        learners: name -> a learner's record: "runs" and "wall_s" (seconds), or, for an
            extrapolated learner, "per_run_s"; optional "compile_s", "quality".
        table_runs: runs in one Table 1 (2 scenarios x N seeds): an extrapolated learner's
            wall-clock is its per-run time x this.
    """
    rows = []
    for name, record in learners.items():
        per_run = record.get("per_run_s")
        if per_run is None:
            per_run = record["wall_s"] / record["runs"]
        extrapolated = bool(record.get("extrapolated"))
        rows.append({"name": name, "label": LABELS.get(name, name),
                     "runs": table_runs if extrapolated else record["runs"],
                     "wall_s": per_run * table_runs if extrapolated else record["wall_s"],
                     "per_run_s": per_run, "extrapolated": extrapolated,
                     "compile_s": record.get("compile_s"), "quality": record.get("quality"),
                     "env_steps_per_run": record.get("env_steps_per_run")})
    reference_per_run = next((row["per_run_s"] for row in rows if row["name"] == reference),
                             None)
    for row in rows:
        row["paper_stack_ratio"] = (reference_per_run / row["per_run_s"]
                                    if reference_per_run and row["per_run_s"] else None)
    return rows


def format_duration(seconds: float | None) -> str:
    """"-" / "12.3 s" / "4 min 05 s" / "1 h 02 min"."""
    if seconds is None or not math.isfinite(seconds):
        return "-"
    if seconds < 60:
        return f"{seconds:.1f} s"
    if seconds < 3600:
        minutes, rest = divmod(round(seconds), 60)
        return f"{minutes} min {rest:02d} s"
    hours, rest = divmod(round(seconds / 60), 60)
    return f"{hours} h {rest:02d} min"


def _pair(q: dict[str, Any] | None, key: str, fmt: Callable[[Any], str]) -> str:
    """"with / without" of a quality figure, "-" where absent."""
    if not q or f"sharing_{key}" not in q:
        return "-"
    return " / ".join(fmt(q[f"{s}_{key}"]) if f"{s}_{key}" in q else "-"
                      for s in ("sharing", "no_sharing"))


def markdown(result: dict[str, Any]) -> str:
    """The RESULTS.md section of one result (`benchmark`'s dict)."""
    settings, rows = result["settings"], result["rows"]
    lines = [SECTION, "",
             f"Measured {result['date']} on {result['machine']}; JAX "
             f"{result['versions'].get('jax', '?')}. Command: `{result['command']}`. Load "
             f"average (1 / 5 / 15 min) {' / '.join(map(str, result['load_start']))} before, "
             f"{' / '.join(map(str, result['load_end']))} after (the machine is shared; the "
             "load includes this benchmark's own processes). All learners ran one after the "
             "other in this one session: only ratios within it compare (the machine's speed "
             "varies by 2x from day to day).", "",
             f"One Table 1 = 2 scenarios x {settings['seeds']} seed(s), trained, then "
             f"evaluated with one `EvalConfig`: nominal starts, {settings['eval_starts']} "
             "jittered starts per case in the JAX env, and the nominal episodes in highway-env."
             + (f" The project's `fast` preset ran {settings['fast_seeds']} seed(s) per "
                "scenario (it is slow)." if "fast" in result["learners"] else "")
             + " Per run = wall-clock / runs; ratio = the paper's stack's per-run time / the "
             "row's.", "",
             "| learner | runs | wall-clock | per run | paper's stack / this "
             "| compile (training loop) | env steps per run "
             "| nominal reward, with / without sharing "
             "| crashing (seed, case) pairs, with / without "
             "| jittered episodes that crash, with / without | load before -> after |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    learners = result["learners"]
    for row in rows:
        record, q = learners[row["name"]], row["quality"]
        pairs = "-" if not q else (
            f"{q.get('sharing_crashing_pairs', '-')} / {q.get('no_sharing_crashing_pairs', '-')}"
            f" of {q.get('sharing_pairs', '-')}")
        ratio = row["paper_stack_ratio"]
        steps = row["env_steps_per_run"]
        lines.append(
            f"| {row['label']} | {row['runs']} | {format_duration(row['wall_s'])}"
            f"{' (extrapolated)' if row['extrapolated'] else ''} | "
            f"{format_duration(row['per_run_s'])} | {'-' if ratio is None else f'{ratio:,.1f}x'}"
            f" | {format_duration(row['compile_s'])} | "
            f"{'-' if steps is None else f'{steps:,}'} | "
            f"{_pair(q, 'nominal_reward', lambda v: f'{v:.2f}')} | {pairs} | "
            f"{_pair(q, 'jittered_crash_share', lambda v: f'{100 * v:.0f} %')} | "
            f"{record['load_before'][0]} -> {record['load_after'][0]} |")
    lines += ["", "What each wall-clock holds:"]
    if "default_cold" in learners or "fast" in learners:
        lines.append("- `train.reproduce` rows: the subprocess from start to exit (Python and "
                     "JAX imports, compilation, training, evaluation, the statistics and "
                     "tables); compile = `run.json`'s `compile_s` (the training loop; the "
                     "evaluation compiles beside it in a thread).")
    for name in ("default_cold", "default_warm", "fast"):
        if name in learners:
            t = learners[name]["timing"]
            lines.append(f"  - {name}: compile {t.get('compile_s', math.nan):.1f} s, training "
                         f"{t.get('train_s', math.nan):.1f} s, evaluation "
                         f"{t.get('eval_s', math.nan):.1f} s, run_experiment "
                         f"{t.get('wall_s', math.nan):.1f} s of the "
                         f"{learners[name]['wall_s']:.1f} s subprocess")
    if "sb3" in learners:
        t = learners["sb3"]["timing"]
        lines.append(
            f"- the paper's stack: one run (sharing on, seed 0) of "
            f"{learners['sb3']['measured_steps']:,} steps, set-up {t['setup_s']:.1f} s, then "
            f"{1e3 * t['collect_s_per_step']:.2f} ms per step before `learning_starts` and "
            f"{1e3 * t['train_s_per_step']:.2f} ms per step with an update, extrapolated to "
            f"{t['full_run_steps']:,} steps ({t['full_run_s_extrapolated']:.0f} s), plus the "
            f"nominal evaluation in highway-env ({t['eval_s']:.1f} s); per run = set-up + "
            "extrapolated training + evaluation, wall-clock = per run x runs (extrapolated, "
            "not measured). Not counted: the jittered starts, which this stack would run in "
            f"highway-env (~{t['jittered_eval_s_extrapolated']:.0f} s per run at the nominal "
            "episodes' cost; the paper's Table 1 has nominal starts only). Its policy is a "
            "short run's: no quality figures.")
    for name in ("rejax_dqn", "rejax_pqn"):
        if name in learners:
            t = learners[name]["timing"]
            lines.append(
                f"- {name}: in this process (imports excluded), compile {t['compile_s']:.1f} s "
                f"(rejax's train, vmapped over runs), training {t['train_s']:.1f} s, "
                f"evaluation {t['eval_s']:.1f} s (the Evaluator's compilation included; "
                f"highway-env {t.get('reference_s') or math.nan:.1f} s); rejax's defaults but "
                "num_envs, total_timesteps (rounded up to whole iterations), gamma 0.95; the "
                "20-step limit is terminal to rejax (`benchmarks/rejax_peer.py`).")
    for name, reason in result.get("skipped", {}).items():
        lines.append(f"- skipped {name}: {reason}")
    lines += ["", f"Raw figures: `benchmarks/{RAW.name}`.", ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------ the session
def benchmark(args: argparse.Namespace, command: str, log: Log = print) -> dict[str, Any]:
    """Every learner not in `args.skip`, in `LEARNERS`' order; the JSON-ready result."""
    import jax

    eval_config = EvalConfig(num_starts=args.eval_starts)
    skip = set(args.skip or ())
    learners: dict[str, dict[str, Any]] = {}
    skipped: dict[str, str] = {}
    load_start = load_average()
    log(f"Time to Table 1: {args.seeds} seed(s) x 2 scenarios, {args.eval_starts} jittered "
        f"starts per case; load {load_start}")
    with tempfile.TemporaryDirectory(prefix="time_to_table1-") as tmp:
        tmp = Path(tmp)

        def reproduce(name: str, preset: str, seeds: int, out: Path, cache: Path) -> bool:
            """One `train.reproduce` row; a failed subprocess is reported and skipped, so
            that the session's other rows are kept."""
            try:
                learners[name] = run_reproduce(preset, seeds, out, args.eval_starts, cache,
                                               log, args.verbose)
            except RuntimeError as error:
                skipped[name] = f"failed: {str(error).splitlines()[-1]}"
                log(f"  FAILED: {error}")
                return False
            log(f"  {format_duration(learners[name]['wall_s'])}")
            return True

        if "default" not in skip:
            cache = tmp / "cache-default"  # fresh: the first run compiles, the second reads
            log(f"{LABELS['default_cold']} ...")
            default = agents.DEFAULT_PRESET
            if reproduce("default_cold", default, args.seeds, tmp / "default-cold", cache):
                log(f"{LABELS['default_warm']} ...")
                reproduce("default_warm", default, args.seeds, tmp / "default-warm", cache)
        if "fast" not in skip:
            log(f"{LABELS['fast']} ({args.fast_seeds} seed(s)) ...")
            reproduce("fast", "fast", args.fast_seeds, tmp / "fast", tmp / "cache-fast")
        if "sb3" not in skip:
            log(f"{LABELS['sb3']} ...")
            try:
                learners["sb3"] = run_sb3(args.sb3_steps, args.eval_starts, log)
                log(f"  per run {format_duration(learners['sb3']['per_run_s'])}")
            except ImportError as error:  # its message names the extra to install
                skipped["sb3"] = str(error)
                log(f"  skipped: {skipped['sb3']}")
        for name, algorithm in (("rejax-dqn", "dqn"), ("rejax-pqn", "pqn")):
            if name in skip:
                continue
            key = name.replace("-", "_")
            log(f"{LABELS[key]} ...")
            try:
                learners[key] = run_rejax(algorithm, args.seeds, eval_config,
                                          args.rejax_overrides.get(algorithm, {}), log)
                log(f"  {format_duration(learners[key]['wall_s'])}")
            except ImportError as error:
                skipped[name] = str(error)
                log(f"  skipped: {skipped[name]}")
    versions = {"python": platform.python_version(), "jax": jax.__version__}
    for package in ("rejax", "gymnax", "stable-baselines3", "torch"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            pass
    return {"date": datetime.datetime.now().isoformat(timespec="minutes"),
            "machine": machine(), "command": command, "versions": versions,
            "load_start": load_start, "load_end": load_average(),
            "settings": {"seeds": args.seeds, "fast_seeds": args.fast_seeds,
                         "eval_starts": args.eval_starts, "sb3_steps": args.sb3_steps,
                         "skip": sorted(skip), "rejax_overrides": args.rejax_overrides},
            "learners": learners, "skipped": skipped,
            "rows": table_rows(learners, 2 * args.seeds)}


def parse_override(text: str) -> tuple[str, str, Any]:
    """"pqn.num_steps=4" -> ("pqn", "num_steps", 4) (the value a Python literal, else text)."""
    try:
        target, value = text.split("=", 1)
        algorithm, field = target.split(".", 1)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--rejax-set takes ALGO.FIELD=VALUE (e.g. pqn.num_steps=4), got {text!r}") from None
    if algorithm not in ("dqn", "pqn"):
        raise argparse.ArgumentTypeError(f"--rejax-set: unknown algorithm {algorithm!r}")
    try:
        parsed = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        parsed = value
    return algorithm, field, parsed


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.time_to_table1", description=__doc__.split("\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--seeds", type=positive_int, default=20,
                        help="seeds per scenario of the default and rejax rows")
    parser.add_argument("--fast-seeds", type=positive_int, default=5,
                        help="seeds per scenario of the fast preset (slow)")
    parser.add_argument("--eval-starts", type=int, default=EvalConfig.num_starts,
                        help="jittered starts per case and run in the evaluation")
    parser.add_argument("--sb3-steps", type=positive_int, default=None,
                        help="the paper's stack's short run (default: benchmarks.sb3_baseline's"
                             " 3,000), extrapolated to 40,000 steps")
    parser.add_argument("--skip", action="append", choices=sorted(LEARNERS), default=[],
                        help="leave a learner out (repeatable)")
    parser.add_argument("--rejax-set", action="append", type=parse_override, default=[],
                        metavar="ALGO.FIELD=VALUE",
                        help="a rejax keyword for one algorithm beyond its defaults, e.g. "
                             "pqn.num_steps=4 (repeatable; the RESULTS.md row says rejax's "
                             "defaults, so say so when using this)")
    parser.add_argument("--json", type=Path, default=None,
                        help=f"write the raw result here (default: benchmarks/{RAW.name}, "
                             "not written with --no-write)")
    parser.add_argument("--no-write", action="store_true",
                        help="leave benchmarks/RESULTS.md and the raw JSON alone; print only")
    parser.add_argument("--verbose", action="store_true",
                        help="relay the train.reproduce subprocesses' output")
    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.eval_starts < 0:
        raise SystemExit("--eval-starts must be >= 0")
    args.rejax_overrides = {}
    for algorithm, field, value in args.rejax_set:
        args.rejax_overrides.setdefault(algorithm, {})[field] = value
    command = " ".join(["python -m benchmarks.time_to_table1",
                        *(sys.argv[1:] if argv is None else argv)])
    result = benchmark(args, command, log=lambda line: print(line, flush=True))
    text = markdown(result)
    print("\n" + text)
    json_path = args.json if args.json is not None else (None if args.no_write else RAW)
    if json_path is not None:
        json_path.write_text(json.dumps(result, indent=2, default=str) + "\n")
        print(f"wrote {json_path}")
    if not args.no_write:
        write_section(SECTION, text, RESULTS)
        print(f"wrote the section {SECTION!r} of {RESULTS}")


if __name__ == "__main__":
    main()
