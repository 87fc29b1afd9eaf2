"""Stable-Baselines3's DQN, the paper's own stack, against this project's trainer.

Three runs with the paper's hyperparameters (`train.agents.dqn.config.paper()`), one after
the other in this one process, so that their costs compare on a noisy machine:

(a) SB3 `DQN` on the highway-env reference `jaxmerge/IntentMerge-highway-v0` (the paper's
    stack);
(b) SB3 `DQN` on the JAX simulator through its gymnasium adapter `jaxmerge/IntentMerge-v0`
    (`jaxmerge.gym_adapter`), one env stepped from Python, as SB3 steps any gymnasium env;
(c) this project's trainer (`train.agents.dqn.train`, the program
    `python -m train.dqn --preset paper` runs), one run.

Each run is timed in two phases: the `learning_starts` steps of random actions before the
first update, and the steps that each add one gradient step; set-up (model and env creation,
JIT compilation) apart. The cost of the paper's full 40,000-step run is *extrapolated* from
the two measured per-step costs (a shortened run holds a larger share of update-free steps, so
its mean cost per step would understate a full run's). Every trained policy is then evaluated
greedily in the highway-env reference on the 10 intent cases' nominal starts
(`jaxmerge.scenario.CASES`, one deterministic episode each).

Needs the optional extra: `pip install -e ".[baselines]"` (stable-baselines3, torch).

    python -m benchmarks.sb3_baseline                     # 3,000 steps per run -> RESULTS.md
    python -m benchmarks.sb3_baseline --steps 40000       # the paper's budget, measured
    python -m benchmarks.sb3_baseline --steps 1500 --sharing off --no-write
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np

try:
    import stable_baselines3
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback
except ImportError as error:  # the optional `baselines` extra
    raise ImportError(f"benchmarks.sb3_baseline needs the optional extra: "
                      f"pip install -e '.[baselines]' ({error})") from error

import jaxmerge
from benchmarks.env_throughput import RESULTS, machine, write_section
from jaxmerge import scenario as sc
from jaxmerge.reference import IntentMergeEnv
from train.agents.dqn.config import DQNConfig, paper
from train.agents.dqn.train import Hyper, Trainer
from train.batched import stack_trees
from train.evaluation import CASE_LABELS
from train.networks import numpy_q_values
from train.sharding import make_mesh

RAW = Path(__file__).with_name("sb3_baseline.json")
SECTION = "## Stable-Baselines3 baseline"
DEFAULT_STEPS = 3_000  # a shortened run; the paper's 40,000-step run is extrapolated
REFERENCE_ENV_ID = "jaxmerge/IntentMerge-highway-v0"
JAX_ENV_ID = "jaxmerge/IntentMerge-v0"
RUN_LABELS = {
    "sb3_highway_env": "(a) SB3 DQN on highway-env (`IntentMerge-highway-v0`)",
    "sb3_jax_gym": "(b) SB3 DQN on the JAX env via the gymnasium adapter (`IntentMerge-v0`)",
    "jaxmerge_paper": "(c) jaxmerge `paper` preset (`train.agents.dqn.train`, jit + scan)",
}

Policy = Callable[[np.ndarray], int]


def load_average() -> list[float]:
    """The 1, 5 and 15-minute load averages (`uptime`'s)."""
    return [round(value, 2) for value in os.getloadavg()]


# DQNConfig fields that SB3's `DQN(...)` takes under the same name and meaning.
SB3_ARGUMENTS = ("learning_rate", "buffer_size", "learning_starts", "batch_size", "gamma",
                 "train_freq", "gradient_steps", "target_update_interval",
                 "exploration_fraction", "exploration_initial_eps", "exploration_final_eps",
                 "max_grad_norm")
# Fields passed in SB3's `policy_kwargs` (or, as total_steps, to `learn`).
SB3_POLICY_FIELDS = ("hidden_sizes", "adam_eps", "total_steps", "preset")


def sb3_kwargs(config: DQNConfig) -> dict[str, Any]:
    """SB3 `DQN(...)` keyword arguments that match `config` field for field.

    Raises a ValueError when a field SB3's DQN has no argument for (e.g. `n_envs`, SB3's
    fixed Huber threshold) differs from its default, which is SB3's behaviour.
    """
    fixed = {name: values for name, values in config.diff(DQNConfig()).items()
             if name not in SB3_ARGUMENTS + SB3_POLICY_FIELDS}
    if fixed:
        raise ValueError(f"SB3's DQN cannot mirror these fields (config, default): {fixed}")
    return {**{name: getattr(config, name) for name in SB3_ARGUMENTS},
            "policy_kwargs": {"net_arch": list(config.hidden_sizes),
                              "activation_fn": torch.nn.ReLU,
                              "optimizer_kwargs": {"eps": config.adam_eps}}}


def phase_costs(config: DQNConfig, collect_s: float, train_s: float) -> dict[str, Any]:
    """Per-step costs of the two phases and the full paper run extrapolated from them.

    Args:
        config: the run's config (its `learning_starts` steps are update-free).
        collect_s: seconds of the update-free steps.
        train_s: seconds of the other steps (each with `gradient_steps` updates).
    """
    collect_steps = min(config.learning_starts, config.total_steps)
    train_steps = config.total_steps - collect_steps
    collect_cost = collect_s / collect_steps if collect_steps else math.nan
    train_cost = train_s / train_steps if train_steps else math.nan
    full = paper()
    return {
        "collect_steps": collect_steps, "collect_s": collect_s,
        "collect_s_per_step": collect_cost,
        "train_steps": train_steps, "train_s": train_s, "train_s_per_step": train_cost,
        "learn_s": collect_s + train_s,
        "s_per_step": (collect_s + train_s) / config.total_steps,
        "full_run_steps": full.total_steps,
        "full_run_s_extrapolated": (full.learning_starts * collect_cost
                                    + (full.total_steps - full.learning_starts) * train_cost),
    }


class PhaseClock(BaseCallback):
    """Marks the time when SB3's `num_timesteps` reaches `learning_starts` (the last step
    before the first update: SB3 trains once `num_timesteps > learning_starts`)."""

    def __init__(self, learning_starts: int):
        super().__init__()
        self.learning_starts = learning_starts
        self.start = self.switch = self.end = math.nan

    def _on_training_start(self) -> None:
        self.start = time.perf_counter()
        if self.learning_starts == 0:
            self.switch = self.start

    def _on_step(self) -> bool:
        if self.num_timesteps == self.learning_starts:
            self.switch = time.perf_counter()
        return True

    def _on_training_end(self) -> None:
        self.end = time.perf_counter()


def run_sb3(env_id: str, config: DQNConfig, sharing: bool, seed: int) -> tuple[dict, Policy]:
    """Train SB3's DQN on a registered gymnasium env; (timings, greedy policy).

    For the JAX env, one reset and step of a throwaway instance compile the adapter's jitted
    functions first (shared by every instance), timed as `warmup_s`.
    """
    start = time.perf_counter()
    warmup_s = 0.0
    if env_id == JAX_ENV_ID:
        warm = gymnasium.make(env_id, sharing=sharing)
        warm.reset(seed=seed)
        warm.step(0)
        warm.close()
        warmup_s = time.perf_counter() - start
    env = gymnasium.make(env_id, sharing=sharing)
    model = DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **sb3_kwargs(config))
    clock = PhaseClock(config.learning_starts)
    setup_s = time.perf_counter() - start
    model.learn(total_timesteps=config.total_steps, callback=clock)
    wall_s = time.perf_counter() - start
    env.close()
    result = {"setup_s": setup_s, "warmup_s": warmup_s, "wall_s": wall_s,
              **phase_costs(config, clock.switch - clock.start, clock.end - clock.switch)}

    def policy(obs: np.ndarray) -> int:
        return int(model.predict(obs, deterministic=True)[0])

    return result, policy


def run_jaxmerge(config: DQNConfig, sharing: bool, seed: int) -> tuple[dict, Policy]:
    """Train one run of this project's DQN (`train.agents.dqn.train`, as `train.experiment` runs it:
    vmapped over runs, a compiled chunk of the scan at a time); (timings, greedy policy).

    The chunk length divides both phases, so one compiled chunk covers the run and the
    update-free iterations are timed apart from the others.
    """
    if config.n_envs != 1:
        raise ValueError(f"the comparison is at the paper's one env, got n_envs={config.n_envs}")
    start = time.perf_counter()
    env = jaxmerge.IntentMerge()
    trainer = Trainer(config, env, mesh=make_mesh(1, config.n_envs))
    batched = trainer.batched()
    keys = jnp.stack([jax.random.key(seed)])
    env_params = stack_trees([env.default_params.replace(sharing=jnp.asarray(sharing))])
    collect_iterations = min(config.learning_starts, config.num_iterations)
    length = math.gcd(collect_iterations, config.num_iterations - collect_iterations)
    state = jax.block_until_ready(batched.init(keys, env_params))
    chunk = batched.compile_run(state, length, env_params)
    setup_s = time.perf_counter() - start
    hyper = Hyper.of(config)

    def advance(state, t0: int, t1: int):
        for t in range(t0, t1, length):
            state, _ = chunk(state, t, env_params, hyper)
        return jax.block_until_ready(state)

    learn_start = time.perf_counter()
    state = advance(state, 0, collect_iterations)
    switch = time.perf_counter()
    state = advance(state, collect_iterations, config.num_iterations)
    end = time.perf_counter()
    params = jax.tree.map(lambda x: np.asarray(x[0]), jax.device_get(state.params))
    result = {"setup_s": setup_s, "warmup_s": 0.0, "wall_s": end - start,
              "chunk_iterations": length,
              **phase_costs(config, switch - learn_start, end - switch)}

    def policy(obs: np.ndarray) -> int:
        return int(np.argmax(numpy_q_values(params, obs)))

    return result, policy


def evaluate_reference(policy: Policy, sharing: bool, seed: int = 0) -> dict[str, Any]:
    """The greedy `policy` in highway-env from each case's nominal start, one episode each.

    Returns per case {"case", "return", "length", "crashed", "merged", "actions"} and the
    totals: mean return over the cases, cases that crash, cases that merge.
    """
    cases = []
    for label, (intent, trigger) in zip(CASE_LABELS, sc.CASES, strict=True):
        env = IntentMergeEnv(scenario=sc.Scenario.nominal(intent, trigger, sharing))
        obs, _ = env.reset(seed=seed)
        row = {"case": label, "return": 0.0, "length": 0, "crashed": False, "merged": False,
               "actions": []}
        for _ in range(sc.MAX_EPISODE_STEPS):
            action = policy(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            row["return"] += float(reward)
            row["length"] += 1
            row["actions"].append(action)
            row["crashed"] |= bool(info["crashed"])
            if terminated or truncated:
                row["merged"] = bool(info["merged"])
                break
        env.close()
        cases.append(row)
    return {"cases": cases,
            "mean_return": float(np.mean([row["return"] for row in cases])),
            "crashes": sum(row["crashed"] for row in cases),
            "merges": sum(row["merged"] for row in cases)}


def run_all(config: DQNConfig, sharing: bool, seed: int = 0,
            log: Callable[[str], None] = print) -> dict[str, dict]:
    """(a), (b), (c) in that order, each trained then evaluated (`evaluate_reference`); the
    load average is read before and after each run's training."""
    trainers = {
        "sb3_highway_env": lambda: run_sb3(REFERENCE_ENV_ID, config, sharing, seed),
        "sb3_jax_gym": lambda: run_sb3(JAX_ENV_ID, config, sharing, seed),
        "jaxmerge_paper": lambda: run_jaxmerge(config, sharing, seed),
    }
    runs = {}
    for name, train in trainers.items():
        log(f"{RUN_LABELS[name]}: training {config.total_steps:,} steps ...")
        load_before = load_average()
        result, policy = train()
        result.update({"load_before": load_before, "load_after": load_average()})
        start = time.perf_counter()
        result["evaluation"] = evaluate_reference(policy, sharing, seed)
        result["evaluation_s"] = time.perf_counter() - start
        runs[name] = result
        log(f"  wall {result['wall_s']:.1f} s (set-up {result['setup_s']:.1f} s), "
            f"{1e3 * result['collect_s_per_step']:.2f} ms/step before learning_starts, "
            f"{1e3 * result['train_s_per_step']:.2f} ms/step with an update; full run "
            f"extrapolated {result['full_run_s_extrapolated']:.0f} s; highway-env nominal: "
            f"mean return {result['evaluation']['mean_return']:.3f}, "
            f"{result['evaluation']['crashes']} / {len(sc.CASES)} cases crash; "
            f"load {result['load_before'][0]} -> {result['load_after'][0]}")
    return runs


def _short(name: str) -> str:
    """A run's letter, "(a)" .. "(c)"."""
    return RUN_LABELS[name].split(" ", 1)[0]


def _fmt_ms(seconds: float) -> str:
    return "-" if math.isnan(seconds) else f"{1e3 * seconds:.2f}"


def write_results(result: dict, path: Path = RESULTS) -> None:
    """Replace this benchmark's section of `path` (RESULTS.md), keeping the others."""
    config, runs = result["config"], result["runs"]
    full = paper()
    lines = [SECTION, "",
             f"Measured {result['date']} on {result['machine']}; SB3 "
             f"{result['versions']['stable_baselines3']}, torch {result['versions']['torch']} "
             f"(`torch.set_num_threads({result['torch_threads']})`, `--torch-threads`: more "
             "OpenMP threads contend with the other jobs on a loaded machine), JAX "
             f"{result['versions']['jax']}. Command: "
             f"`{result['command']}`. Load average (1 min) at the start {result['load_start'][0]}"
             f" (1 / 5 / 15 min: {' / '.join(map(str, result['load_start']))}), at the end "
             f"{result['load_end'][0]}; the machine is shared with other jobs, and the load "
             "includes this benchmark's own process.", "",
             f"The paper's hyperparameters (`train.agents.dqn.config.paper()`: MLP "
             f"{'x'.join(map(str, config['hidden_sizes']))} ReLU, lr {config['learning_rate']}, "
             f"buffer {config['buffer_size']:,}, learning_starts {config['learning_starts']:,}, "
             f"batch {config['batch_size']}, gamma {config['gamma']}, target every "
             f"{config['target_update_interval']} steps, epsilon 1 -> "
             f"{config['exploration_final_eps']} over the first "
             f"{config['exploration_fraction']:.0%}), scenario "
             f"{'with' if result['sharing'] else 'without'} intent sharing, seed "
             f"{result['seed']}, one env, **{config['total_steps']:,} steps per run, a "
             f"shortened budget** (the paper: {full.total_steps:,}). The three runs ran one "
             "after the other in one process. Per-step costs: wall-clock of the learning loop "
             "divided by its steps, before `learning_starts` (random actions, no update) and "
             f"after (gradient_steps {config['gradient_steps']} of batch "
             f"{config['batch_size']} per step); set-up (env and model creation, JIT "
             "compilation) apart; wall-clock = set-up + learning (the evaluation apart).", "",
             f"| run | wall-clock (s) | set-up (s) | ms/step, no update | ms/step, with update "
             f"| ms/step, mean | full {full.total_steps:,}-step run, **extrapolated** (min) "
             "| load before -> after |",
             "|---|---|---|---|---|---|---|---|"]
    for name, run in runs.items():
        lines.append(
            f"| {RUN_LABELS[name]} | {run['wall_s']:.1f} | {run['setup_s']:.1f} | "
            f"{_fmt_ms(run['collect_s_per_step'])} | {_fmt_ms(run['train_s_per_step'])} | "
            f"{_fmt_ms(run['s_per_step'])} | {run['full_run_s_extrapolated'] / 60:.1f} | "
            f"{run['load_before'][0]} -> {run['load_after'][0]} |")
    full_s = {_short(name): run["full_run_s_extrapolated"] for name, run in runs.items()}
    ratios = ", ".join(f"{a} / {b} {full_s[a] / full_s[b]:.1f}x"
                       for a, b in itertools.combinations(full_s, 2))
    lines += ["", f"Extrapolated, not measured: full = {full.learning_starts:,} x (ms/step, no "
              f"update) + {full.total_steps - full.learning_starts:,} x (ms/step, with update), "
              "set-up not included. "
              f"Ratios of the extrapolated full runs: {ratios}.", "",
              f"The policies after {config['total_steps']:,} steps (a shortened budget: not the "
              "paper's policies), greedy, in highway-env from each case's nominal start, one "
              "episode per case (return; C = crashed, M = merged):", "",
              "| case | " + " | ".join(map(_short, runs)) + " |", "|---|" + "---|" * len(runs)]
    for c, label in enumerate(CASE_LABELS):
        cells = []
        for run in runs.values():
            row = run["evaluation"]["cases"][c]
            flags = ("C" if row["crashed"] else "") + ("M" if row["merged"] else "")
            cells.append(f"{row['return']:.3f}{' ' + flags if flags else ''}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("| mean return; crashes; merges | " + " | ".join(
        f"{run['evaluation']['mean_return']:.3f}; {run['evaluation']['crashes']}; "
        f"{run['evaluation']['merges']}" for run in runs.values()) + " |")
    lines += ["", f"Raw figures: `benchmarks/{RAW.name}`.", ""]
    write_section(SECTION, "\n".join(lines), path)


def _version(module) -> str:
    return getattr(module, "__version__", "unknown")


def benchmark(config: DQNConfig, sharing: bool, seed: int, command: str,
              log: Callable[[str], None] = print) -> dict[str, Any]:
    """`run_all` with the machine, date, versions and load around it: the JSON-ready result
    that `write_results` and `benchmarks/sb3_baseline.json` take."""
    load_start = load_average()
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    log(f"{config.total_steps:,} steps per run, sharing {'on' if sharing else 'off'}; {uptime}")
    runs = run_all(config, sharing, seed, log)
    return {
        "date": datetime.date.today().isoformat(), "machine": machine(), "command": command,
        "versions": {"python": platform.python_version(), "jax": jax.__version__,
                     "stable_baselines3": _version(stable_baselines3),
                     "torch": _version(torch), "gymnasium": _version(gymnasium)},
        "torch_threads": torch.get_num_threads(), "load_start": load_start,
        "load_end": load_average(), "uptime": uptime,
        "sharing": sharing, "seed": seed, "config": config.to_dict(),
        "budget_note": f"{config.total_steps:,} steps per run (the paper: "
                       f"{paper().total_steps:,}); full_run_s_extrapolated is extrapolated "
                       "from the measured per-step costs, not measured",
        "runs": runs,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS,
                        help=f"env steps per run (the paper: {paper().total_steps:,}); the full "
                             "run's cost is extrapolated from the measured per-step costs")
    parser.add_argument("--sharing", choices=("on", "off"), default="on",
                        help="train and evaluate with intent sharing on or off")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", type=int, default=1,
                        help="torch's intra-op threads for SB3; on a shared, loaded machine two "
                             "OpenMP threads contend with the other jobs and slow each update "
                             "many times over, which would measure the contention, not SB3")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    config = paper()
    if args.steps <= config.learning_starts:
        parser.error(f"--steps must exceed learning_starts ({config.learning_starts})")
    if args.torch_threads < 1:
        parser.error("--torch-threads must be >= 1")
    config = config.replace(total_steps=args.steps, preset="paper")
    torch.set_num_threads(args.torch_threads)
    command = " ".join(["python -m benchmarks.sb3_baseline",
                        *(sys.argv[1:] if argv is None else argv)])
    result = benchmark(config, args.sharing == "on", args.seed, command,
                       log=lambda line: print(line, flush=True))
    if not args.no_write:
        RAW.write_text(json.dumps(result, indent=2) + "\n")
        write_results(result)
        print(f"wrote {RAW} and the section {SECTION!r} of {RESULTS}")


if __name__ == "__main__":
    main()
