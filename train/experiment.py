"""One experiment: train R runs (seeds x scenarios) together, evaluate, write the files.

Used by `python -m train.dqn`, `train.reproduce` and `train.intent_choice`. The loop is the
trainer's single scan, run in chunks so that the host can report progress (compilation first,
then steps per second and recent returns) and stop cleanly on Ctrl-C: the chunk in flight is
finished, and everything finished so far is written (config, metrics, checkpoint, curves; the
evaluation of those parameters too unless Ctrl-C is pressed again).

Files written to `out`:
    config.json        the learner's config (key "learner"), the runs, the evaluation settings,
                       devices, versions
    metrics.csv        learning curves: per run and bin of iterations (see `CSV_COLUMNS`)
    checkpoint.msgpack the online parameters of every run (`train.checkpoint`)
    learning_curves.png
    eval.json          `train.evaluation.evaluate`'s output
    run.json           status (complete / interrupted), timings, throughput
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import platform
import signal
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge.state import intents_mask
from train import interrupts
from train.agents import AgentConfig, config_from_dict, hyper_of, make_trainer
from train.batched import BatchedTrainer, stack_trees
from train.checkpoint import load_checkpoint, save_checkpoint
from train.evaluation import CASE_LABELS, EvalConfig, Evaluator, evaluate
from train.plots import learning_curves
from train.run_folder import (
    RunFolder,
    RunFolderError,
    as_json,
    atomic_write,
    check_same_run,
    claimed,
    read_json,
    write_json,
)
from train.sharding import describe, make_mesh
from train.snapshot import SNAPSHOT_NAME, load_snapshot, save_snapshot

# config.json's key for the learner's config. Files written before there were several learners
# name it "dqn"; `learner_config` reads both.
LEARNER_KEY = "learner"
OLD_LEARNER_KEYS = ("dqn",)

CSV_COLUMNS = ("run", "seed", "sharing", "iteration", "env_steps", "episodes", "mean_return",
               "crash_rate", "merge_rate", "mean_length", "loss", "q_mean", "epsilon",
               "updates", "select_score")


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """Attributes:
        learner: the learner's hyperparameters, shared by every run (a `PQNConfig`, a
            `DQNConfig` or an `IntentChoiceConfig`).
        seeds: training seeds; each run's key is `jax.random.key(seed)`, the same for both
            scenarios (as SB3's `seed=`), split inside the run into independent streams.
        sharing: the scenarios, True = with intent sharing.
        out: the output folder.
        evaluation: the evaluation's settings; None skips the evaluation.
        progress_reports: about how many chunks the run is cut into.
        curve_points: about how many points per run `metrics.csv` holds.
        parallel_compile: compile the evaluation in a thread beside the training loop.
        variants: more runs per (scenario, seed): each run is a (sharing, variant, seed), its
            dict the variant's keys added (e.g. {"group": "omega=0.5", "mode": "learn",
            "omega": 0.5}); an env with `run_params(run)` makes each run's env params from it
            (default: `env.default_params` with the run's sharing). A variant's "group" names
            it in the progress lines and the learning curves; a variant's "intents" (a list
            of intent names) restricts its runs' training draw to those intents
            (`default_run_params`). The default, one empty variant, gives the runs (sharing,
            seed).
        later_s_per_s: the time a caller will spend after this experiment, per second of this
            one's training (e.g. its later phases' share of the work); the progress lines add
            it to their estimate of the time left.
        snapshot_every_s: the resumable state (`train.snapshot`) is written after a chunk
            when this many seconds passed since the last one (and always on an interrupt
            and at the end of training): what a SIGKILL can lose at most.
    """

    learner: AgentConfig
    seeds: tuple[int, ...] = (0,)
    sharing: tuple[bool, ...] = (True, False)
    out: Path = Path("runs/experiment")
    evaluation: EvalConfig | None = EvalConfig()
    progress_reports: int = 20
    curve_points: int = 100
    parallel_compile: bool = True
    variants: tuple[dict[str, Any], ...] = ({},)
    later_s_per_s: float = 0.0
    snapshot_every_s: float = 60.0

    def __post_init__(self):
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        object.__setattr__(self, "sharing", tuple(bool(s) for s in self.sharing))
        object.__setattr__(self, "out", Path(self.out))
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct and non-empty, got {self.seeds}")
        if not self.sharing or len(set(self.sharing)) != len(self.sharing):
            raise ValueError(f"sharing must be distinct and non-empty, got {self.sharing}")
        object.__setattr__(self, "variants", tuple(dict(v) for v in self.variants))
        if not self.variants or any({"run", "seed", "sharing"} & set(v) for v in self.variants):
            raise ValueError("variants must be non-empty and may not set run, seed or sharing")

    @property
    def runs(self) -> list[dict[str, Any]]:
        """One dict per run, scenario-major, then variant, then seed: [{"run", "seed",
        "sharing", **variant}]."""
        return [{"run": i, "seed": seed, "sharing": sharing, **variant}
                for i, (sharing, variant, seed) in enumerate(
                    (sh, v, s) for sh in self.sharing for v in self.variants for s in self.seeds)]


def default_run_params(env, run: dict[str, Any]):
    """A run's env params where the env has no `run_params`: its default params with the
    run's sharing, and the run's "intents" (a variant's list of intent names: a receiver
    trained on those intents' cases alone) where it names some."""
    params = env.default_params.replace(sharing=jnp.asarray(run["sharing"]))
    if "intents" in run:
        params = params.replace(intents=jnp.asarray(intents_mask(run["intents"])))
    return params


def learner_config(config_json: dict[str, Any]) -> AgentConfig:
    """The learner's config from a run's config.json (as a dict), old files' key included."""
    for key in (LEARNER_KEY, *OLD_LEARNER_KEYS):
        if key in config_json:
            return config_from_dict(config_json[key])
    raise ValueError(f"no learner's config in config.json: none of the keys "
                     f"{(LEARNER_KEY, *OLD_LEARNER_KEYS)}")


def read_learner_config(run_dir: Path) -> AgentConfig:
    """The learner's config of the run written to `run_dir` (its config.json)."""
    return learner_config(json.loads((Path(run_dir) / "config.json").read_text()))


@dataclasses.dataclass
class ExperimentResult:
    status: str  # "complete", "interrupted" or "interrupted before training"
    out: Path
    runs: list[dict[str, Any]]
    iterations_done: int
    timing: dict[str, float]
    evaluation: dict[str, Any] | None
    params: Any  # leaves (R, ...), None if nothing was trained
    metrics: dict[str, np.ndarray] | None = None  # per iteration {name: (R, T, ...)}
    signum: int | None = None  # the signal that interrupted it (SIGINT: Ctrl-C), if any


def chunk_length(num_iterations: int, reports: int) -> int:
    """Iterations per chunk: a divisor of `num_iterations` near num_iterations / reports, so
    that one compiled chunk covers the run (else the remainder is a second compilation)."""
    target = max(1, math.ceil(num_iterations / max(reports, 1)))
    for length in range(target, max(target // 2, 1) - 1, -1):
        if num_iterations % length == 0:
            return length
    return target


def bin_metrics(metrics: dict[str, np.ndarray], env_steps_per_iteration: int,
                points: int, episode_metrics: dict[str, str] | None = None) -> list[dict]:
    """Per run, bins of iterations -> learning-curve rows (`CSV_COLUMNS` less run/seed/sharing).

    Args:
        metrics: {name: (R, T)} per-iteration sums over envs (the learner's `METRIC_NAMES`;
            "select_score", the PQN's selection score where one was taken, is optional).
        env_steps_per_iteration: transitions of one run per iteration (n_envs x steps).
        episode_metrics: more columns, each a per-episode mean: {column: the metric summed
            over the finished episodes} (a learner's `episode_metrics`).
    """
    num_runs, total = metrics["episodes"].shape
    width = max(1, math.ceil(total / max(points, 1)))
    updates = metrics["updates"]
    updated = np.diff(np.concatenate([np.zeros((num_runs, 1)), updates], axis=1), axis=1) > 0
    rows: list[list[dict]] = [[] for _ in range(num_runs)]
    for start in range(0, total, width):
        end = min(start + width, total)
        sl = slice(start, end)
        for r in range(num_runs):
            episodes = metrics["episodes"][r, sl].sum()
            mask = updated[r, sl]

            def per_episode(name, r=r, sl=sl, episodes=episodes):
                return float(metrics[name][r, sl].sum() / episodes) if episodes else math.nan

            rows[r].append({
                "iteration": end,
                "env_steps": end * env_steps_per_iteration,
                "episodes": int(episodes),
                "mean_return": per_episode("return_sum"),
                "crash_rate": per_episode("crashes"),
                "merge_rate": per_episode("merges"),
                "mean_length": per_episode("length_sum"),
                "loss": float(metrics["loss"][r, sl][mask].mean()) if mask.any() else math.nan,
                "q_mean": float(metrics["q_mean"][r, sl][mask].mean()) if mask.any()
                else math.nan,
                "epsilon": float(metrics["epsilon"][r, sl].mean()),
                "updates": int(updates[r, end - 1]),
                "select_score": _last_score(metrics.get("select_score"), r, sl),
                **{column: per_episode(name) for column, name in (episode_metrics or {}).items()},
            })
    return rows


def _last_score(scores: np.ndarray | None, run: int, sl: slice) -> float:
    """The last selection score taken in these iterations (NaN where none was)."""
    if scores is None:
        return math.nan
    taken = scores[run, sl][~np.isnan(scores[run, sl])]
    return float(taken[-1]) if taken.size else math.nan


def write_metrics_csv(path: Path, runs: Sequence[dict], rows: list[list[dict]],
                      run_id: str | None = None) -> Path:
    """`CSV_COLUMNS`, with the runs' variant keys after run/seed/sharing, a learner's
    `episode_metrics` columns, and (given) the run folder's `run_id` at the end; atomic."""
    # The union over the runs (a variant may carry a key the others lack: left blank there).
    variant_keys = list(dict.fromkeys(k for run in runs for k in run if k not in CSV_COLUMNS))
    extra = [k for k in rows[0][0] if k not in CSV_COLUMNS] if rows and rows[0] else []
    stamp = {} if run_id is None else {"run_id": run_id}
    fieldnames = (*CSV_COLUMNS[:3], *variant_keys, *CSV_COLUMNS[3:], *extra, *stamp)
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=fieldnames)
    writer.writeheader()
    for run, run_rows in zip(runs, rows, strict=True):
        for row in run_rows:
            writer.writerow({"run": run["run"], "seed": run["seed"],
                             "sharing": int(run["sharing"]),
                             **{k: run.get(k, "") for k in variant_keys}, **row, **stamp})
    return atomic_write(path, text.getvalue())


def _recent(metrics: dict[str, np.ndarray], mask: np.ndarray) -> tuple[float, float]:
    """Mean return and crash rate of the episodes that ended in these iterations."""
    episodes = metrics["episodes"][mask].sum()
    if not episodes:
        return math.nan, math.nan
    return (float(metrics["return_sum"][mask].sum() / episodes),
            float(metrics["crashes"][mask].sum() / episodes))


@dataclasses.dataclass
class _Programs:
    trainer: Any  # the learner's Trainer
    batched: BatchedTrainer
    chunks: dict[int, Callable]  # chunk length -> compiled chunk


# Compiled programs, kept for the process: experiments whose configs share `static_key()`
# (e.g. a sweep over learning rates, or tests) compile once.
_PROGRAMS: dict[tuple, _Programs] = {}
_EVALUATORS: dict[tuple, tuple[Evaluator, Future]] = {}


def _env_id(env) -> str:
    return f"{type(env).__module__}.{type(env).__qualname__}"


def _programs(config: AgentConfig, env, mesh, num_runs: int) -> _Programs:
    key = (config.static_key(), _env_id(env), num_runs,
           None if mesh is None else (mesh.shape_tuple, tuple(d.id for d in mesh.devices.flat)))
    if key not in _PROGRAMS:
        trainer = make_trainer(config, env, mesh=mesh)
        _PROGRAMS[key] = _Programs(trainer, trainer.batched(), {})
    return _PROGRAMS[key]


def _evaluator(env, trainer, config: EvalConfig, keys, env_params,
               parallel: bool) -> tuple[Evaluator, Future]:
    """An `Evaluator` for these runs, compiling (in a thread if `parallel`) or compiled."""
    key = (_env_id(env), trainer.config.hidden_sizes, trainer.config.layer_norm, config,
           keys.shape[0])
    if key not in _EVALUATORS:
        evaluator = Evaluator(env, trainer.apply, config)
        params_shape = jax.eval_shape(
            lambda k, p: jax.vmap(trainer.init)(k, p).result_params, keys, env_params)
        env_params_shape = jax.eval_shape(lambda p: p, env_params)
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="compile-eval")
        future = pool.submit(evaluator.compile, params_shape, env_params_shape)
        pool.shutdown(wait=not parallel)
        _EVALUATORS[key] = (evaluator, future)
    return _EVALUATORS[key]


def env_source_hash(env) -> str | None:
    """sha256 of the sources of the env package's modules imported so far (e.g. jaxmerge.env,
    .scenario, .reference ...): ties results to a version of the scenario."""
    package = type(env).__module__.split(".")[0]
    paths = sorted({Path(m.__file__) for name, m in list(sys.modules.items())
                    if (name == package or name.startswith(package + "."))
                    and getattr(m, "__file__", None)})
    if not paths:
        return None
    digest = hashlib.sha256()
    for path in paths:
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def run_experiment(exp: ExperimentConfig, env=None, log: Callable[[str], None] = print,
                   existing: str = "refuse") -> ExperimentResult:
    """Train, evaluate and write every file of one experiment (see the module docstring).

    Args:
        existing: what to do with a folder that already holds a run (`train.run_folder`):
            "refuse" (a one-line `RunFolderError`), "overwrite" (delete its files first) or
            "resume" (go on from its last snapshot, `--resume`; an experiment already
            complete there is read back, not run again).

    Raises:
        RunFolderError: the folder is another run's, is locked, or (resume) was written by
            another config, set of runs or code.
    """
    with claimed(exp.out, existing) as folder, interrupts.terminate_as_interrupt():
        return _run(exp, env, log, folder, resume=existing == "resume")


def experiment_settings(exp: ExperimentConfig) -> dict[str, Any]:
    """The settings besides the learner's config that a resumed run must share with the
    interrupted one (they fix the runs and the chunks of the scan)."""
    return {"seeds": list(exp.seeds), "sharing": list(exp.sharing),
            "variants": [dict(v) for v in exp.variants],
            "progress_reports": exp.progress_reports, "curve_points": exp.curve_points}


def check_resumable(out: Path, written: dict[str, Any], wanted: dict[str, Any]) -> None:
    """A one-line `RunFolderError` where `--resume` would continue a run with other settings
    or code than it was started with (`written`: its config.json; `wanted`: this one's)."""
    for key, label in (("code_sha256", "code (jaxmerge/ and train/ sources)"),
                       (LEARNER_KEY, "learner config"), ("runs", "set of runs"),
                       ("evaluation", "evaluation settings"),
                       ("experiment", "experiment settings")):
        mine = as_json(wanted.get(key))
        if written.get(key) != mine:
            if key == LEARNER_KEY and isinstance(written.get(key), dict):
                diff = sorted(k for k in set(written[key]) | set(mine)
                              if written[key].get(k) != mine.get(k))
                label += f" ({', '.join(diff)})"
            raise RunFolderError(f"--resume: {out} was started with another {label}; rerun "
                                 "the command that started it, or start afresh with "
                                 "--overwrite")


def _completed(exp: ExperimentConfig, folder: RunFolder, runs, trainer, env, log,
               snapshot_template) -> ExperimentResult | None:
    """A resumed experiment that already finished (run.json "complete"): its result read back
    from its files (params from the checkpoint, metrics from the snapshot); else None."""
    out = folder.path
    if not (out / "run.json").exists():
        return None
    names = ("config.json", "run.json") + (("eval.json",) if exp.evaluation else ())
    if any(not (out / name).exists() for name in names):
        return None
    files = check_same_run(out, names)
    run = files["run.json"]
    if run.get("status") != "complete":
        return None
    checkpoint = load_checkpoint(out / "checkpoint.msgpack", exp.learner, trainer.input_dim,
                                 env.num_actions, run_id=folder.run_id)
    _, metrics, _, _ = load_snapshot(out / SNAPSHOT_NAME, snapshot_template, folder.run_id)
    log(f"{out} is complete already: read back, not run again")
    return ExperimentResult(status="complete", out=out, runs=runs,
                            iterations_done=run["iterations_done"], timing=dict(run["timing"]),
                            evaluation=files.get("eval.json"), params=checkpoint.params,
                            metrics=metrics)


def _run(exp: ExperimentConfig, env, log: Callable[[str], None], folder: RunFolder,
         resume: bool) -> ExperimentResult:
    wall_start = time.perf_counter()
    c = exp.learner
    out = exp.out
    runs = exp.runs
    num_runs = len(runs)
    if env is None:
        import jaxmerge

        env = jaxmerge.IntentMerge()
    mesh = make_mesh(num_runs, c.n_envs)
    programs = _programs(c, env, mesh, num_runs)
    trainer, batched = programs.trainer, programs.batched
    hyper = hyper_of(c)
    metric_names = trainer.metric_names
    steps_per_iteration = c.n_envs * c.env_steps_per_iteration  # transitions of one run
    stamp = folder.stamp()

    config_json = {
        **stamp,
        LEARNER_KEY: c.to_dict(),
        "algorithm": c.algorithm,
        "runs": runs,
        "evaluation": None if exp.evaluation is None else dataclasses.asdict(exp.evaluation),
        "experiment": experiment_settings(exp),
        "derived": c.derived(),
        "devices": describe(mesh),
        "versions": {"python": platform.python_version(), "jax": jax.__version__},
        "env_source_sha256": env_source_hash(env),
        "command": sys.argv,
    }
    if resume:
        check_resumable(out, read_json(out / "config.json"), config_json)
    else:
        write_json(out / "config.json", config_json)
    log(f"{num_runs} runs ({len(exp.seeds)} seeds x "
        f"{'/'.join('sharing' if s else 'no sharing' for s in exp.sharing)}), "
        f"{c.algorithm.upper()} ({c.preset} preset): {c.n_envs} envs per run, "
        f"{c.total_steps:,} env steps and {c.num_updates:,} updates of batch {c.batch_size} "
        f"per run, on {describe(mesh)}")

    keys = jnp.stack([jax.random.key(run["seed"]) for run in runs])
    run_params = getattr(env, "run_params", None)
    env_params = stack_trees([
        run_params(run) if run_params is not None else default_run_params(env, run)
        for run in runs])
    groups = progress_groups(runs, exp.sharing)
    episode_metrics = getattr(trainer, "episode_metrics", {})
    timing: dict[str, float] = {}
    total = c.num_iterations
    length = chunk_length(total, exp.progress_reports)
    chunks = [(t0, min(length, total - t0)) for t0 in range(0, total, length)]
    collected: dict[str, list[np.ndarray]] = {name: [] for name in metric_names}
    done_iterations = 0
    status = "complete"
    signum = None  # the signal that stopped the training, if one did
    state = None

    train_start = None
    pending = None  # (t0, size, metrics not yet fetched) of the chunk in flight
    snapshot_iteration, snapshot_time = None, -math.inf  # of the last snapshot written
    resumed_from = 0

    def snapshot(state) -> None:
        nonlocal snapshot_iteration, snapshot_time
        save_snapshot(out / SNAPSHOT_NAME, state,
                      {k: np.concatenate(v, axis=1) for k, v in collected.items()},
                      done_iterations, stamp,
                      {"train_s": timing.get("train_s_before", 0.0)
                       + time.perf_counter() - train_start})
        snapshot_iteration, snapshot_time = done_iterations, time.perf_counter()

    def record(t0: int, size: int, metrics) -> None:
        nonlocal done_iterations, pending
        metrics = jax.device_get(metrics)  # blocks until the chunk is done; Ctrl-C lands here
        for name in metric_names:
            collected[name].append(np.asarray(metrics[name]))
        done_iterations = t0 + size
        pending = None
        elapsed = time.perf_counter() - chunk_start
        line = (f"[{done_iterations:>{len(str(total))}}/{total} it, "
                f"{done_iterations * steps_per_iteration:,} env steps/run] "
                f"{num_runs * steps_per_iteration * size / elapsed:,.0f} env steps/s")
        for label, mask in groups:
            ret, crash = _recent({k: v[mask] for k, v in metrics.items()},
                                 np.ones((mask.sum(), size), bool))
            line += f" | {label}: return {ret:6.3f}, crash {100 * crash:4.1f} %"
            episodes = metrics["episodes"][mask].sum()
            for column, name in episode_metrics.items():
                value = metrics[name][mask].sum() / max(episodes, 1)
                line += f", {column.removeprefix('mean_')} {value:.3f}"
        line += f" | eps {float(metrics['epsilon'][0, -1]):.3f}"
        if done_iterations < total or exp.later_s_per_s:
            spent = time.perf_counter() - train_start
            per_iteration = spent / (done_iterations - resumed_from)
            left = per_iteration * (total - done_iterations)
            later = exp.later_s_per_s * per_iteration * total
            line += f" | training left ~{left:.0f} s" + (
                f" (+ ~{later:.0f} s after this)" if later else "")
        log(line)

    # The evaluation compiles in a thread while the training loop compiles here (XLA compiles
    # one program on one core; this machine has two).
    evaluator, eval_compile = None, None
    if exp.evaluation is not None:
        evaluator, eval_compile = _evaluator(env, trainer, exp.evaluation, keys, env_params,
                                             exp.parallel_compile)
    compiled = programs.chunks
    try:
        state = jax.block_until_ready(batched.init(keys, env_params))
        if resume:
            done = _completed(exp, folder, runs, trainer, env, log, state)
            if done is not None:
                return done
            if (out / SNAPSHOT_NAME).exists():
                state, saved, done_iterations, extra = load_snapshot(
                    out / SNAPSHOT_NAME, state, folder.run_id)
                collected = {name: [saved[name]] for name in metric_names} if (
                    done_iterations) else collected
                resumed_from = done_iterations
                timing["train_s_before"] = float(extra.get("train_s", 0.0))
                snapshot_iteration = done_iterations
                log(f"resuming {out} (run {folder.run_id}) at iteration "
                    f"{done_iterations}/{total}")
            else:
                log(f"resuming {out}: no {SNAPSHOT_NAME} (nothing finished), from iteration 0")
        log(f"compiling the training loop (init and one chunk of {length} iterations)"
            f"{' and the evaluation' if evaluator is not None else ''} ...")
        start = time.perf_counter()
        if length not in compiled:
            compiled[length] = batched.compile_run(state, length, env_params)
        timing["compile_s"] = time.perf_counter() - start
        log(f"compiled in {timing['compile_s']:.1f} s")
        log(memory_line(state, compiled[length].peak_bytes))
        train_start = time.perf_counter()
        for t0, size in chunks:
            if t0 < done_iterations:
                continue  # done before the resume
            if size not in compiled:
                start = time.perf_counter()
                compiled[size] = batched.compile_run(state, size, env_params)
                timing["compile_s"] += time.perf_counter() - start
            chunk_start = time.perf_counter()
            state, metrics = compiled[size](state, t0, env_params, hyper)
            pending = (t0, size, metrics)
            record(*pending)
            if time.perf_counter() - snapshot_time >= exp.snapshot_every_s:
                with interrupts.held() as late:
                    snapshot(state)
                if late.signum is not None:
                    raise interrupts.Interrupted(late.signum)
    except KeyboardInterrupt as error:
        signum = interrupts.signum_of(error)
        status = "interrupted" if (done_iterations or pending) else "interrupted before training"
        log(f"\n{signal_name(signum)}: interrupted after {done_iterations}/{total} iterations")
        if pending is not None:
            log("finishing the chunk in flight (Ctrl-C again to drop it) ...")
            try:
                record(*pending)
            except KeyboardInterrupt:
                state = None  # its parameters belong to the unfinished chunk
        log(f"keeping the {done_iterations} iterations done")
    if train_start is not None:
        timing["train_s"] = time.perf_counter() - train_start

    finished = done_iterations > 0 and state is not None and not any(
        getattr(x, "is_deleted", lambda: False)() for x in jax.tree.leaves(state.result_params))
    if done_iterations > resumed_from:
        timing["env_steps_per_s"] = (num_runs * steps_per_iteration
                                     * (done_iterations - resumed_from) / timing["train_s"])
    metrics_all = ({name: np.concatenate(v, axis=1) for name, v in collected.items()}
                   if done_iterations else None)
    if done_iterations > resumed_from:
        updates = metrics_all["updates"][0]
        timing["updates_per_s"] = num_runs * float(
            updates[done_iterations - 1] - (updates[resumed_from - 1] if resumed_from else 0)
        ) / timing["train_s"]
    params = None
    evaluation = None
    rows = None
    run_json = {**stamp, "iterations_done": done_iterations, "iterations_total": total,
                "devices": describe(mesh), "resumed_from": resumed_from if resume else None}
    # What makes the run resumable is written with signals held: a second Ctrl-C (or the
    # cluster's SIGTERM) during these writes cannot cut them short.
    with interrupts.held() as late:
        if metrics_all is not None:
            rows = bin_metrics(metrics_all, steps_per_iteration, exp.curve_points,
                               episode_metrics)
            write_metrics_csv(out / "metrics.csv", runs, rows, run_id=folder.run_id)
        if finished:
            params = jax.device_get(state.result_params)
            save_checkpoint(out / "checkpoint.msgpack", c, params, runs, trainer.input_dim,
                            env.num_actions, extra={"iterations_done": done_iterations,
                                                    "status": status}, stamp=stamp)
            if snapshot_iteration != done_iterations:
                snapshot(state)
        pending_eval = exp.evaluation is not None and finished and signum != signal.SIGTERM
        write_json(out / "run.json", {
            "status": ("evaluating" if pending_eval and status == "complete" else status),
            **run_json, "timing": {**timing, "wall_s": time.perf_counter() - wall_start}})
        if finished:
            log(f"wrote {out / 'checkpoint.msgpack'}, metrics.csv, {SNAPSHOT_NAME}, run.json")
    if late.signum is not None:
        signum = signum or late.signum
        status = status if status != "complete" else "complete, evaluation interrupted"
        log(f"{signal_name(late.signum)} while saving: saved; skipping the curves and the "
            "evaluation")
    else:
        try:
            if rows is not None:
                curves_title = f"{c.algorithm.upper()} ({c.preset} preset), {num_runs} runs"
                learning_curves(out / "learning_curves.png", [
                    {"label": f"seed {run['seed']}", "sharing": run["sharing"],
                     **({"group": run["group"]} if "group" in run else {}),
                     **{k: np.array([row[k] for row in run_rows]) for k in
                        ("env_steps", "mean_return", "crash_rate", "loss")}}
                    for run, run_rows in zip(runs, rows, strict=True)],
                    title=curves_title, metadata={"run_id": folder.run_id})
            if pending_eval:
                start = time.perf_counter()
                eval_compile.result()
                timing["eval_compile_wait_s"] = time.perf_counter() - start
                evaluation = evaluate(env, trainer.apply, params, env_params, runs,
                                      exp.evaluation, progress=log, evaluator=evaluator)
                timing["eval_s"] = time.perf_counter() - start
                evaluation["status"] = status
                evaluation.update(stamp)
                write_json(out / "eval.json", evaluation)
                log(format_summary(evaluation))
        except KeyboardInterrupt as error:
            signum = signum or interrupts.signum_of(error)
            log("evaluation interrupted; the checkpoint and metrics are kept")
            status = status + ", evaluation interrupted"
    timing["wall_s"] = time.perf_counter() - wall_start
    timing.pop("train_s_before", None)
    with interrupts.held():
        write_json(out / "run.json", {"status": status, **run_json, "timing": timing})
    log(f"done ({status}) in {timing['wall_s']:.1f} s; files in {out}/")
    return ExperimentResult(status=status, out=out, runs=runs, iterations_done=done_iterations,
                            timing=timing, evaluation=evaluation, params=params,
                            metrics=metrics_all, signum=signum)


def signal_name(signum: int) -> str:
    """"SIGTERM", "Ctrl-C" (SIGINT)."""
    return "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name


def progress_groups(runs: Sequence[dict],
                    sharing: Sequence[bool]) -> list[tuple[str, np.ndarray]]:
    """(label, run mask) of each group a progress line reports: the scenarios ("sharing",
    "no sharing"), or, where the runs carry a "group", each group (in each scenario)."""
    scenario = {True: "sharing", False: "no sharing"}
    if not any("group" in run for run in runs):
        return [(scenario[sh], np.array([r["sharing"] == sh for r in runs])) for sh in sharing]
    labels = list(dict.fromkeys((run.get("group"), run["sharing"]) for run in runs))
    return [(str(group) + (f", {scenario[sh]}" if len(sharing) > 1 else ""),
             np.array([(r.get("group"), r["sharing"]) == (group, sh) for r in runs]))
            for group, sh in labels]


def memory_line(state, peak_bytes: int | None) -> str:
    """What the runs hold in memory: the carried state (networks, optimiser, replay, envs of
    every run), and XLA's estimate of a chunk's peak."""
    state_mb = sum(x.nbytes for x in jax.tree.leaves(state)) / 2**20
    line = f"memory: {state_mb:,.0f} MB of training state (all runs)"
    if peak_bytes:
        line += f", {peak_bytes / 2**20:,.0f} MB at a chunk's peak (XLA's estimate)"
    return line


def format_summary(evaluation: dict[str, Any]) -> str:
    """A text table of the nominal (and jittered / reference) figures per case."""
    lines = []
    for scenario, rows in evaluation["summary"].items():
        lines.append(f"\n{'with' if scenario == 'sharing' else 'without'} intent sharing "
                     f"({rows[0]['seeds']} seeds):")
        head = f"  {'case':<14} {'nominal reward':>18} {'crash':>6}"
        if "jittered_return_mean" in rows[0]:
            head += f" {'jittered reward':>18} {'ep. crash':>9}"
        if "reference_return_mean" in rows[0]:
            head += f" {'highway-env':>12} {'jax - ref':>10}"
        lines.append(head)
        for row in rows:
            line = (f"  {row['case']:<14} {row['nominal_return_mean']:8.3f} +- "
                    f"{row['nominal_return_se']:6.3f} {100 * row['nominal_crash_rate']:5.0f}%")
            if "jittered_return_mean" in row:
                line += (f" {row['jittered_return_mean']:8.3f} +- {row['jittered_return_se']:6.3f}"
                         f" {100 * row['jittered_episode_crash_rate']:8.1f}%")
            if "reference_return_mean" in row:
                line += (f" {row['reference_return_mean']:12.3f}"
                         f" {row['jax_minus_reference_mean']:10.3f}")
            lines.append(line)
    return "\n".join(lines)


__all__ = ["CASE_LABELS", "ExperimentConfig", "ExperimentResult", "run_experiment",
           "format_summary", "bin_metrics", "chunk_length", "write_json"]
