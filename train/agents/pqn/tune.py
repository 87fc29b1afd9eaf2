"""`python -m train.agents.pqn.tune`: one PQN setting over a few tuning seeds, both scenarios.

The probe that chose the `pqn` preset (docs/presets.md, "How the PQN preset was chosen"):
train the runs (seeds x with / without sharing) of one setting in one vmapped program, then
evaluate their policies in the JAX env on the 10 cases' nominal starts and `--eval-starts`
jittered starts per case (the evaluation's own starts, `train.evaluation.EvalConfig`), and
append one JSON line to `--out`: the setting, timings, and per scenario the mean nominal
reward, the (seed, case) pairs that crash, the seeds crash-free in every case, the share of
jittered episodes that crash (overall and in the worst seed-case), per-case means and each
seed's nominal actions. Tuning seeds are 1000 and up, apart from the seeds results are
reported on (0-19, `train.reproduce`).

    python -m train.agents.pqn.tune --tag preset                        # the preset, 8 seeds
    python -m train.agents.pqn.tune --set epochs=1 --tag one-epoch      # a field changed
    python -m train.agents.pqn.tune --n-envs 4096 --seeds 4 --set 'hidden_sizes=[64, 64]'
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxmerge
from train.agents.pqn.config import pqn
from train.agents.pqn.train import Trainer
from train.batched import stack_trees
from train.dqn import parse_setting
from train.evaluation import EvalConfig, Evaluator

DEFAULT_OUT = Path("train/results/pqn/probes.jsonl")  # every probe so far (docs/presets.md)
FIRST_TUNING_SEED = 1000


def scenario_figures(nominal: dict, jittered: dict, mask: np.ndarray) -> dict:
    """One scenario's figures (see the module docstring)."""
    returns, crashed = nominal["return"][mask], nominal["crashed"][mask]
    jittered_crash = jittered["crashed"][mask].mean(-1)  # (seeds, cases)
    return {"nominal_mean": float(returns.mean()), "crash_pairs": int(crashed.sum()),
            "seeds_crash_free": int((~crashed.any(1)).sum()),
            "per_seed": [round(float(x), 3) for x in returns.mean(1)],
            "per_case": [round(float(x), 3) for x in returns.mean(0)],
            "jit_mean": float(jittered["return"][mask].mean()),
            "jit_crash": float(jittered_crash.mean()),
            "jit_worst_case_crash": float(jittered_crash.max()),
            "actions": nominal["actions"][mask].tolist()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.agents.pqn.tune",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--n-envs", type=int, default=64, help="envs per run (the preset's)")
    parser.add_argument("--seeds", type=int, default=8, help="tuning seeds per scenario")
    parser.add_argument("--first-seed", type=int, default=FIRST_TUNING_SEED)
    parser.add_argument("--set", dest="settings", type=parse_setting, action="append",
                        default=[], help="a PQNConfig field changed from the preset")
    parser.add_argument("--eval-starts", type=int, default=32)
    parser.add_argument("--tag", required=True, help="the setting's name in --out")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    try:
        config = pqn(args.n_envs).with_settings(args.settings)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    env = jaxmerge.IntentMerge()
    runs = [(sharing, seed) for sharing in (True, False)
            for seed in range(args.first_seed, args.first_seed + args.seeds)]
    keys = jnp.stack([jax.random.key(seed) for _, seed in runs])
    env_params = stack_trees([env.default_params.replace(sharing=jnp.asarray(sharing))
                              for sharing, _ in runs])
    trainer = Trainer(config, env)
    batched = trainer.batched()
    # Four chunks of the scan, as the CLIs run it (the one-call program rounds differently).
    length = max(1, config.num_iterations // 4)
    while config.num_iterations % length:
        length -= 1
    start = time.perf_counter()
    state = batched.init(keys, env_params)
    chunk = batched.compile_run(state, length, env_params)
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    for t0 in range(0, config.num_iterations, length):
        state, _ = chunk(state, t0, env_params, trainer.hyper)
    jax.block_until_ready(state)
    train_s = time.perf_counter() - start
    evaluator = Evaluator(env, trainer.apply, EvalConfig(num_starts=args.eval_starts,
                                                         reference=False))
    nominal, jittered = evaluator(jax.device_get(state.result_params), env_params)
    sharing = np.array([s for s, _ in runs])
    result = {"tag": args.tag, "changes": {k: list(v) if isinstance(v, tuple) else v
                                           for k, v in args.settings},
              "n_envs": args.n_envs, "seeds": [s for _, s in runs[:args.seeds]],
              "compile_s": compile_s, "train_s": train_s,
              "env_steps_per_run": config.total_steps, "updates": config.num_updates,
              "date": time.strftime("%Y-%m-%d %H:%M"),
              "on": scenario_figures(nominal, jittered, sharing),
              "off": scenario_figures(nominal, jittered, ~sharing)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("a") as f:
        f.write(json.dumps(result) + "\n")
    for name in ("on", "off"):
        r = result[name]
        print(f"{args.tag} sharing {name}: nominal {r['nominal_mean']:.3f}, crashing pairs "
              f"{r['crash_pairs']}, jittered crash {100 * r['jit_crash']:.2f} % (worst "
              f"{100 * r['jit_worst_case_crash']:.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
