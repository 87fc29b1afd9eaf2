"""`python -m train.agents.dqn.bench`: the DQN's throughput against this machine's compute floor.

    python -m train.agents.dqn.bench    # matmul rate, floor, and a short paper-preset run
    python -m train.agents.dqn.bench --iterations 2000    # a longer timed run
    python -m train.agents.dqn.bench --run-json runs/paper/run.json   # a finished run instead
    python -m train.agents.dqn.bench --update    # one gradient step of the 10 runs, alone

The floor of the paper preset's 10 runs (5 seeds x 2 scenarios) is the matmul FLOPs of
10 x 40,000 gradient steps (`train.networks.flops_per_update`, about 72 MFLOP each: online
forward, target forward, backward of the 512-512 MLP on a batch of 32) divided by the measured
rate of a large fp32 matrix product on this machine. The timed run trains the same 10 runs with
the paper preset for `--iterations` iterations after its warm-up (every iteration then updates)
and extrapolates to 40,000. Compilation is timed apart. `--update` times the gradient step
alone (the training call of the 10 runs on a full buffer of random transitions, scanned 20
times per timing, min over `--repeats`), against its own floor. Other processes on the machine
change every figure here: run it on a quiet machine and say so when it was not.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from train.agents.dqn import config as presets
from train.agents.dqn.buffer import ReplayBuffer, Transition
from train.agents.dqn.train import Hyper, Trainer, make_optimizer
from train.batched import stack_trees
from train.networks import flops_per_update, init_params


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


def timed_update(repeats: int = 7, steps: int = 20, runs: int = 10, obs_dim: int = 29,
                 num_actions: int = 5) -> dict[str, float]:
    """Seconds per gradient step of `runs` vmapped paper-preset runs (the trainer's training
    call, on a full buffer of random transitions): `steps` calls scanned in one compiled
    program, min over `repeats` timings."""
    config = presets.paper()
    # The training call needs only the env's sizes (no env step is taken).
    sizes = types.SimpleNamespace(obs_dim=obs_dim, num_actions=num_actions, default_params=None)
    trainer = Trainer(config, sizes)
    hyper = Hyper.of(config)
    keys = jax.random.split(jax.random.key(0), 6)
    params = jax.vmap(lambda k: init_params(trainer.network, k, obs_dim))(
        jax.random.split(keys[0], runs))
    opt_state = jax.vmap(make_optimizer(hyper).init)(params)
    shape = (runs, config.buffer_rows, config.n_envs)
    buffer = ReplayBuffer(
        data=Transition(obs=jax.random.normal(keys[1], (*shape, obs_dim)),
                        action=jax.random.randint(keys[2], shape, 0, num_actions),
                        reward=jax.random.normal(keys[3], shape),
                        next_obs=jax.random.normal(keys[4], (*shape, obs_dim)),
                        terminated=jax.random.uniform(keys[5], shape) < 0.05),
        pos=jnp.zeros((runs,), jnp.int32), full=jnp.ones((runs,), jnp.bool_))
    sample_keys = jax.random.split(jax.random.key(1), runs)
    call = jax.vmap(trainer._train_call, in_axes=(0, 0, 0, 0, 0, None, None))

    def scanned(params, opt_state, target_params):
        def one(carry, t):
            params, opt_state = carry
            params, opt_state, _, loss, _ = call(params, opt_state, target_params, buffer,
                                                 sample_keys, t, hyper)
            return (params, opt_state), loss
        return jax.lax.scan(one, (params, opt_state), jnp.arange(steps, dtype=jnp.int32))

    compiled = jax.jit(scanned, donate_argnums=(0, 1)).lower(params, opt_state,
                                                             params).compile()
    times = []
    for _ in range(repeats):
        carry = jax.block_until_ready(jax.tree.map(jnp.copy, (params, opt_state)))
        start = time.perf_counter()
        jax.block_until_ready(compiled(*carry, params))
        times.append((time.perf_counter() - start) / steps)
    return {"s_per_update": min(times), "s_per_update_median": float(np.median(times))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m train.agents.dqn.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=500)
    parser.add_argument("--run-json", type=Path, default=None,
                        help="run.json of a finished paper-preset run (10 runs) to compare")
    parser.add_argument("--update", action="store_true",
                        help="time one gradient step of the 10 runs instead of the whole loop")
    parser.add_argument("--repeats", type=int, default=7, help="timings of --update (min)")
    parser.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    args = parser.parse_args(argv)

    config = presets.paper()
    rate = matmul_gflops()
    per_update = flops_per_update(29, 5, config.hidden_sizes, config.batch_size)
    floor_s = 10 * config.total_steps * per_update / (rate * 1e9)
    out = {"matmul_gflops": rate, "flops_per_update": per_update, "floor_s_10_runs": floor_s}
    out["load_average"] = os.getloadavg()
    print(f"load average {out['load_average'][0]:.2f}; fp32 matmul: {rate:.0f} GFLOP/s; one "
          f"update: {per_update / 1e6:.1f} MFLOP; floor of 10 x {config.total_steps:,} updates: "
          f"{floor_s:.0f} s")
    if args.update:
        timed = timed_update(args.repeats)
        update_floor = 10 * per_update / (rate * 1e9)
        out.update(timed, update_floor_s=update_floor,
                   update_ratio_to_floor=timed["s_per_update"] / update_floor)
        print(f"one gradient step of the 10 runs: {timed['s_per_update'] * 1e3:.2f} ms (min; "
              f"median {timed['s_per_update_median'] * 1e3:.2f}) = "
              f"{timed['s_per_update'] / update_floor:.2f} x its floor of "
              f"{update_floor * 1e3:.2f} ms")
    elif args.run_json is not None:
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
