"""`python -m train.bench`: the DQN's throughput against this machine's compute floor.

    python -m train.bench                       # matmul rate, floor, and a short paper-preset run
    python -m train.bench --iterations 2000     # a longer timed run
    python -m train.bench --run-json runs/paper/run.json   # compare a finished run instead

The floor of the paper preset's 10 runs (5 seeds x 2 scenarios) is the matmul FLOPs of
10 x 40,000 gradient steps (`train.networks.flops_per_update`, about 72 MFLOP each: online
forward, target forward, backward of the 512-512 MLP on a batch of 32) divided by the measured
rate of a large fp32 matrix product on this machine. The timed run trains the same 10 runs with
the paper preset for `--iterations` iterations after its warm-up (every iteration then updates)
and extrapolates to 40,000. Compilation is timed apart. Other processes on the machine change
every figure here: run it on a quiet machine and say so when it was not.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from train import config as presets
from train.networks import flops_per_update
from train.trainer import Hyper, Trainer, stack_trees


def matmul_gflops(size: int = 2048, repeats: int = 20) -> float:
    """Median fp32 GFLOP/s of a (size, size) @ (size, size) product (jit, blocked)."""
    a = jax.random.normal(jax.random.key(0), (size, size), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (size, size), jnp.float32)
    f = jax.jit(lambda x, y: x @ y)
    f(a, b).block_until_ready()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        f(a, b).block_until_ready()
        times.append(time.perf_counter() - start)
    return 2 * size**3 / float(np.median(times)) / 1e9


def timed_paper_run(iterations: int, env=None) -> dict[str, float]:
    """The paper preset's 10 runs for `iterations` updating iterations; seconds per iteration."""
    import jaxmerge

    env = env or jaxmerge.IntentMerge()
    config = presets.paper()
    trainer = Trainer(config, env)
    batched = trainer.batched()
    runs = [(seed, sharing) for sharing in (True, False) for seed in range(5)]
    keys = jnp.stack([jax.random.key(seed) for seed, _ in runs])
    env_params = stack_trees([env.default_params.replace(sharing=jnp.asarray(sharing))
                              for _, sharing in runs])
    start = time.perf_counter()
    state = jax.block_until_ready(batched.init(keys, env_params))
    chunk = batched.compile_run(state, iterations, env_params)
    compile_s = time.perf_counter() - start
    hyper = Hyper.of(config)
    # Past the warm-up, so that every timed iteration does its gradient step.
    first = config.learning_starts // config.n_envs
    warm = batched.compile_run(state, first, env_params)
    state, _ = warm(state, 0, env_params, hyper)
    jax.block_until_ready(state)
    start = time.perf_counter()
    state, metrics = chunk(state, first, env_params, hyper)
    jax.block_until_ready(metrics)
    seconds = time.perf_counter() - start
    return {"compile_s": compile_s, "iterations": iterations,
            "s_per_iteration": seconds / iterations}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--run-json", type=Path, default=None,
                        help="run.json of a finished paper-preset run (10 runs) to compare")
    parser.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    args = parser.parse_args(argv)

    config = presets.paper()
    rate = matmul_gflops()
    per_update = flops_per_update(29, 5, config.hidden_sizes, config.batch_size)
    floor_s = 10 * config.total_steps * per_update / (rate * 1e9)
    out = {"matmul_gflops": rate, "flops_per_update": per_update, "floor_s_10_runs": floor_s}
    print(f"fp32 matmul: {rate:.0f} GFLOP/s; one update: {per_update / 1e6:.1f} MFLOP; floor of "
          f"10 x {config.total_steps:,} updates: {floor_s:.0f} s")
    if args.run_json is not None:
        run = json.loads(args.run_json.read_text())
        train_s = run["timing"]["train_s"]
        out.update(run_train_s=train_s, run_compile_s=run["timing"].get("compile_s"),
                   ratio_to_floor=train_s / floor_s)
        print(f"{args.run_json}: training {train_s:.0f} s = {train_s / floor_s:.2f} x the floor "
              f"(compilation {run['timing'].get('compile_s', float('nan')):.0f} s apart)")
    else:
        timed = timed_paper_run(args.iterations)
        projected = timed["s_per_iteration"] * config.num_iterations
        out.update(timed, projected_train_s=projected, ratio_to_floor=projected / floor_s)
        print(f"paper preset, 10 runs: {timed['s_per_iteration'] * 1e3:.2f} ms per iteration "
              f"-> {projected:.0f} s for {config.num_iterations:,} iterations = "
              f"{projected / floor_s:.2f} x the floor (compilation {timed['compile_s']:.0f} s)")
    if args.out is not None:
        args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
