"""Agent steps per second: the JAX env against highway-env and EnvPool's C++ `merge-v0`.

One agent step = one policy step = 15 integration sub-steps of every vehicle. All simulators
run in this one process, alternating, so their ratio holds on a noisy machine:

- jaxmerge.IntentMerge, vmapped, with auto-reset and uniformly random actions drawn inside
  the jitted loop, at each `--n-envs` (compile time reported apart, throughput timed with
  `block_until_ready`, the median of `--repeats` timed runs);
- the highway-env reference `IntentMergeEnv` (one env, random actions, resets included);
- EnvPool's C++ port of `merge-v0` (`pip install envpool`, optional), at its best batch size.

    python -m benchmarks.env_throughput                 # the full table -> benchmarks/RESULTS.md
    python -m benchmarks.env_throughput --n-envs 64 --no-write   # a quick look
    python -m benchmarks.env_throughput --layouts-only  # the layouts -> layout_throughput.json

`--layouts` (with `--layouts-only`, nothing else) adds the multi-agent layouts
(`jaxmerge.layout.LAYOUTS`, `jaxmerge.env.MultiAgentMerge`): per layout at
`--layout-n-envs`, compile time, env steps/s, agent steps/s (env steps x receivers) and
vehicle sub-steps/s (env steps x 15 x vehicles), against `IntentMerge` in the same process
(alternating), and the highway-env multi-agent reference's env steps/s.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxmerge
from jaxmerge import dynamics
from jaxmerge.reference import IntentMergeEnv

RESULTS = Path(__file__).with_name("RESULTS.md")
RAW = Path(__file__).with_name("env_throughput.json")
LAYOUT_RAW = Path(__file__).with_name("layout_throughput.json")
PLOT = Path(__file__).with_name("env_throughput.png")
SECTION = "## Environment throughput"


def machine() -> str:
    """The CPU model and core count, as `lscpu` reports them."""
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = next(line.split(":", 1)[1].strip() for line in lscpu.splitlines()
                     if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        model = platform.processor() or "unknown CPU"
    return f"{model}, {jax.local_device_count()} JAX device(s), {len(jax.devices('cpu'))} CPU " \
           f"device(s), os.cpu_count()={os.cpu_count()}"


def random_action_rollout(env, action_shape: tuple[int, ...], n_envs: int, steps: int,
                          record: bool = False):
    """A jitted function of a key running `steps` auto-resetting policy steps of `n_envs`
    copies of a functional env (`IntentMerge`, `MultiAgentMerge`), every action uniformly
    random, of shape (n_envs,) + action_shape.

    It returns the sum of the rewards or, with `record`, every step's (state, observation,
    reward), stacked over the steps."""
    params = env.default_params

    def run(key):
        reset_key, loop_key = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(reset_key, n_envs), params)

        def body(carry, step_key):
            state, total = carry
            action_key, env_key = jax.random.split(step_key)
            actions = jax.random.randint(action_key, (n_envs,) + action_shape, 0,
                                         env.num_actions)
            observation, state, reward, _, _, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(env_key, n_envs), state, actions, params)
            return (state, total + jnp.sum(reward)), (
                (state, observation, reward) if record else None)

        (_, total), trajectory = jax.lax.scan(body, (state, 0.0),
                                              jax.random.split(loop_key, steps))
        return trajectory if record else total

    return jax.jit(run)


def make_jax_rollout(n_envs: int, steps: int):
    """`random_action_rollout` of `IntentMerge`, the sum of the rewards."""
    return random_action_rollout(jaxmerge.IntentMerge(), (), n_envs, steps)


def time_jax(n_envs: int, steps: int, repeats: int) -> dict:
    """Compile time and median agent steps/s of the JAX env at one batch size."""
    run = make_jax_rollout(n_envs, steps)
    key = jax.random.key(0)
    start = time.perf_counter()
    compiled = run.lower(key).compile()
    compile_s = time.perf_counter() - start
    compiled(key).block_until_ready()  # warm-up
    times = []
    for repeat in range(repeats):
        start = time.perf_counter()
        compiled(jax.random.key(repeat + 1)).block_until_ready()
        times.append(time.perf_counter() - start)
    return {"n_envs": n_envs, "steps_per_env": steps, "compile_s": compile_s,
            "seconds": times, "steps_per_s": n_envs * steps / statistics.median(times)}


def substep_arithmetic(n_envs: int, repeats: int) -> dict:
    """What one vmapped sub-step costs in operations, and what that arithmetic alone allows.

    XLA's cost analysis of the compiled sub-step at `n_envs` counts its operations (every
    elementwise op, compares and selects included, as XLA executes them) and its
    transcendental calls; the elementwise rate of this CPU is measured on long fused chains
    of multiply-adds (and of `sin`) over as many values as the sub-step has vehicles, in the
    same process, twice: one dependent chain per value (each operation waits for the last:
    the latency-bound rate) and eight independent chains per value (the throughput the cores
    reach when operations can overlap). The floor is the operation count over a rate
    (transcendentals at the cost of `sin`); measured / floor says how far the sub-step is
    from its own arithmetic. Top-level fields: the dependent-chain rate; `throughput`: the
    independent chains'.
    """
    env = jaxmerge.IntentMerge()
    _, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.key(0), n_envs), env.default_params)
    substep = jax.jit(jax.vmap(dynamics.substep)).lower(state.vehicles).compile()
    cost = substep.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    vehicles = n_envs * jaxmerge.scenario.NUM_VEHICLES

    def median_seconds(fn, arg):
        jax.block_until_ready(fn(arg))  # warm-up (and compilation of the jitted chains)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            jax.block_until_ready(fn(arg))
            times.append(time.perf_counter() - start)
        return statistics.median(times)

    chain_length = 256

    def fma_chains(x, streams):
        xs = [x + 0.01 * k for k in range(streams)]
        for _ in range(chain_length // streams):
            xs = [y * 0.999 + 0.001 for y in xs]
        return sum(xs)

    def sin_chains(x, streams):
        xs = [x + 0.01 * k for k in range(streams)]
        for _ in range(chain_length // 8 // streams):
            xs = [jnp.sin(y) for y in xs]
        return sum(xs)

    values = jnp.linspace(0.0, 1.0, vehicles, dtype=jnp.float32)
    measured = median_seconds(substep, state.vehicles)
    rates = {}
    # One dependent chain per value is bound by the latency of each operation; eight
    # independent chains per value let the core overlap them, its throughput (measured: more
    # streams than eight are no faster).
    for label, streams in (("chain", 1), ("throughput", 8)):
        fma = jax.jit(lambda x, n=streams: fma_chains(x, n))
        sin = jax.jit(lambda x, n=streams: sin_chains(x, n))
        fma_rate = 2 * chain_length * vehicles / median_seconds(fma, values)
        sin_rate = (chain_length // 8) * vehicles / median_seconds(sin, values)
        if rates:  # XLA's sin has parallelism of its own: the faster of the two counts
            sin_rate = max(sin_rate, rates["chain"]["sin_per_s"])
        floor = cost["flops"] / fma_rate + cost.get("transcendentals", 0.0) / sin_rate
        rates[label] = {"elementwise_ops_per_s": fma_rate, "sin_per_s": sin_rate,
                        "floor_s": floor,
                        "floor_agent_steps_per_s": n_envs / (jaxmerge.scenario.SUBSTEPS * floor)}
    return {"n_envs": n_envs,
            "ops_per_vehicle": cost["flops"] / vehicles,
            "transcendentals_per_vehicle": cost.get("transcendentals", 0.0) / vehicles,
            **rates["chain"], "throughput": rates["throughput"],
            "substep_s": measured,
            "substep_agent_steps_per_s": n_envs / (jaxmerge.scenario.SUBSTEPS * measured)}


def time_reference(steps: int) -> dict:
    """Agent steps/s of the highway-env reference, resets included."""
    env = IntentMergeEnv()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        if terminated or truncated:
            env.reset()
    seconds = time.perf_counter() - start
    return {"steps": steps, "seconds": seconds, "steps_per_s": steps / seconds}


def time_envpool(n_envs: int, steps: int, threads: int) -> dict | None:
    """Agent steps/s of EnvPool's `merge-v0` (None when envpool is not installed)."""
    try:
        import envpool
    except ImportError:
        return None
    env = envpool.make_gymnasium("merge-v0", num_envs=n_envs, num_threads=threads)
    env.reset()
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 5, size=(steps, n_envs))
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    seconds = time.perf_counter() - start
    return {"n_envs": n_envs, "threads": threads, "steps": steps * n_envs, "seconds": seconds,
            "steps_per_s": steps * n_envs / seconds}


def make_layout_rollout(layout_name: str, n_envs: int, steps: int):
    """`random_action_rollout` of a layout's `MultiAgentMerge` (one action per receiver), the
    sum of the rewards."""
    from jaxmerge.env import MultiAgentMerge
    from jaxmerge.layout import LAYOUTS

    env = MultiAgentMerge(LAYOUTS[layout_name])
    return random_action_rollout(env, (env.num_agents,), n_envs, steps)


def _compile(run) -> tuple[object, float]:
    """(the compiled rollout, its compile time in s), warmed up once."""
    key = jax.random.key(0)
    start = time.perf_counter()
    compiled = run.lower(key).compile()
    compile_s = time.perf_counter() - start
    compiled(key).block_until_ready()  # warm-up
    return compiled, compile_s


def _time_once(compiled, repeat: int) -> float:
    start = time.perf_counter()
    compiled(jax.random.key(repeat + 1)).block_until_ready()
    return time.perf_counter() - start


def _time_compiled(run, repeats: int) -> tuple[float, list[float]]:
    """(compile time, the times of `repeats` runs) of one rollout, in s."""
    compiled, compile_s = _compile(run)
    return compile_s, [_time_once(compiled, repeat) for repeat in range(repeats)]


def time_layouts(names, n_envs: int, steps: int, repeats: int, reference_steps: int,
                 envpool_threads: int) -> dict:
    """Per layout: compile time and throughput of `MultiAgentMerge` at `n_envs`, and of the
    highway-env multi-agent reference (one env); `IntentMerge` and EnvPool's `merge-v0` (the
    paper's road only; when installed) at the same batch beside them.

    Every rollout is compiled first; the timed runs then go round the rollouts `repeats`
    times (IntentMerge, each layout, ...), so that a change of the machine's speed during the
    benchmark falls on all of them and the ratios between layouts hold."""
    from jaxmerge.layout import LAYOUTS
    from jaxmerge.reference import MultiAgentMergeEnv

    load_before = os.getloadavg()[0]
    rollouts = {None: make_jax_rollout(n_envs, steps)}
    rollouts.update({name: make_layout_rollout(name, n_envs, steps) for name in names})
    compiled = {name: _compile(run) for name, run in rollouts.items()}
    times = {name: [] for name in rollouts}
    for repeat in range(repeats):
        for name in rollouts:
            times[name].append(_time_once(compiled[name][0], repeat))
    single = n_envs * steps / statistics.median(times[None])
    print(f"IntentMerge at {n_envs}: {single:,.0f} steps/s (compile {compiled[None][1]:.1f} s)")
    rows = []
    for name in names:
        layout = LAYOUTS[name]
        env_steps = n_envs * steps / statistics.median(times[name])
        reference = MultiAgentMergeEnv(layout)
        reference.reset(seed=0)
        rng = np.random.default_rng(0)
        start = time.perf_counter()
        for _ in range(reference_steps):
            action = tuple(int(a) for a in rng.integers(0, 5, layout.num_receivers))
            _, _, terminated, truncated, _ = reference.step(action)
            if terminated or truncated:
                reference.reset()
        reference_s = time.perf_counter() - start
        rows.append({
            "layout": name, "vehicles": layout.num_vehicles,
            "receivers": layout.num_receivers, "senders": layout.num_senders,
            "n_envs": n_envs, "steps_per_env": steps, "compile_s": compiled[name][1],
            "seconds": times[name], "env_steps_per_s": env_steps,
            "agent_steps_per_s": env_steps * layout.num_receivers,
            "vehicle_substeps_per_s": env_steps * dynamics.sc.SUBSTEPS * layout.num_vehicles,
            "reference_env_steps_per_s": reference_steps / reference_s})
        print(f"{name} ({layout.num_vehicles} vehicles): {env_steps:,.0f} env steps/s, "
              f"{rows[-1]['vehicle_substeps_per_s']:,.0f} vehicle sub-steps/s, compile "
              f"{compiled[name][1]:.1f} s; highway-env "
              f"{rows[-1]['reference_env_steps_per_s']:.1f} env steps/s", flush=True)
    envpool = time_envpool(n_envs, max(4, 20_000 // n_envs), envpool_threads)
    if envpool:
        print(f"EnvPool merge-v0 at {n_envs}: {envpool['steps_per_s']:,.0f} steps/s")
    return {"date": datetime.date.today().isoformat(), "machine": machine(),
            "dtype": str(jnp.asarray(0.0).dtype), "load_before": load_before,
            "load_after": os.getloadavg()[0],
            "intent_merge": {"n_envs": n_envs, "steps_per_s": single,
                             "compile_s": compiled[None][1], "seconds": times[None]},
            "envpool": envpool, "layouts": rows}


def write_results(result: dict) -> None:
    """Replace this benchmark's section of RESULTS.md, keeping the others."""
    lines = [SECTION, "",
             f"Measured {result['date']} on {result['machine']}; JAX {jax.__version__}, "
             f"{result['dtype']}. Command: `python -m benchmarks.env_throughput`. One agent "
             "step = one policy step = 15 sub-steps of all six vehicles; random actions; "
             "auto-reset included. Median of the timed runs; compile time apart. All "
             "simulators ran in the same process, one after the other. One-minute load "
             f"average {result['load_before']:.2f} before the run (above ~0.5 on 2 cores, other "
             f"work shared the machine), {result['load_after']:.2f} after (the run's own).", "",
             "| simulator | n_envs | agent steps/s | compile (s) |", "|---|---|---|---|"]
    for row in result["jax"]:
        lines.append(f"| jaxmerge (JAX, vmap) | {row['n_envs']} | {row['steps_per_s']:,.0f} | "
                     f"{row['compile_s']:.1f} |")
    ref = result["reference"]
    lines.append(f"| highway-env reference (`IntentMergeEnv`) | 1 | "
                 f"{ref['steps_per_s']:,.1f} | - |")
    for row in result["envpool"]:
        lines.append(f"| EnvPool C++ `merge-v0` ({row['threads']} threads) | {row['n_envs']} | "
                     f"{row['steps_per_s']:,.0f} | - |")
    if not result["envpool"]:
        lines.append("| EnvPool C++ `merge-v0` | - | not installed | - |")
    lines += ["", f"![Agent steps per second against n_envs]({PLOT.name})", "",
              "Ratios at n_envs = 4096 (same run):", ""]
    for name, value in result["ratios"].items():
        lines.append(f"- {name}: {value:,.1f}x")
    lines.append("")
    arithmetic = result.get("arithmetic")
    if arithmetic:
        fast = arithmetic["throughput"]
        lines += [
            f"The sub-step's arithmetic, at n_envs = {arithmetic['n_envs']} "
            "(`substep_arithmetic`): XLA's cost analysis of the compiled sub-step counts "
            f"{arithmetic['ops_per_vehicle']:,.0f} operations and "
            f"{arithmetic['transcendentals_per_vehicle']:.0f} transcendental calls per vehicle "
            "(every elementwise op as XLA runs it, compares and selects included). The sub-step "
            f"measured {arithmetic['substep_s'] * 1e3:.2f} ms "
            f"({arithmetic['substep_agent_steps_per_s']:,.0f} agent steps/s from sub-steps "
            "alone). What the arithmetic allows, at two rates of this CPU measured in the same "
            "process:", "",
            "| elementwise rate | multiply-adds | `sin` | floor of one sub-step | "
            "agent steps/s | measured / floor |", "|---|---|---|---|---|---|"]
        for label, rate in (("one dependent chain per value (latency-bound)", arithmetic),
                            ("eight independent chains per value (throughput)", fast)):
            lines.append(
                f"| {label} | {rate['elementwise_ops_per_s'] / 1e9:.1f} Gop/s | "
                f"{rate['sin_per_s'] / 1e9:.2f} G/s | {rate['floor_s'] * 1e3:.2f} ms | "
                f"{rate['floor_agent_steps_per_s']:,.0f} | "
                f"{arithmetic['substep_s'] / rate['floor_s']:.1f}x |")
        lines.append("")
    write_section(SECTION, "\n".join(lines))


def plot_results(result: dict, path: Path = PLOT) -> Path:
    """Agent steps/s against n_envs, log-log: jaxmerge's curve, EnvPool's points, highway-env's
    line, all from the same run."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5), constrained_layout=True)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    jax_rows = result["jax"]
    ax.plot([row["n_envs"] for row in jax_rows], [row["steps_per_s"] for row in jax_rows],
            "o-", color="tab:green", label="jaxmerge (JAX, vmap, CPU)")
    if result["envpool"]:
        ax.plot([row["n_envs"] for row in result["envpool"]],
                [row["steps_per_s"] for row in result["envpool"]], "s", color="tab:blue",
                label="EnvPool C++ merge-v0")
    ax.axhline(result["reference"]["steps_per_s"], color="tab:red", ls="--",
               label="highway-env reference (1 env)")
    ax.set(xscale="log", yscale="log", xlabel="parallel environments",
           ylabel="agent steps / s (15 sub-steps each)",
           title=f"Throughput, {result['date']}, {result['machine'].split(',')[0]}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=120)
    return path


def write_section(section: str, body: str, path: Path = RESULTS) -> None:
    """Replace the section headed `section` (a "## " line) of `path` with `body` (which starts
    with that heading), keeping the other sections; append it when absent."""
    text = path.read_text() if path.exists() else "# Benchmark results\n\n"
    if section in text:
        head, rest = text.split(section, 1)
        tail = rest.split("\n## ", 1)
        text = head + body + ("\n## " + tail[1] if len(tail) > 1 else "")
    else:
        text = text.rstrip() + "\n\n" + body
    path.write_text(text)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 64, 1024, 4096, 16384])
    parser.add_argument("--agent-steps", type=int, default=40_000,
                        help="agent steps per timed JAX run (divided among the envs, >= 4 each)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--reference-steps", type=int, default=300)
    parser.add_argument("--envpool-n-envs", type=int, nargs="+", default=[256, 4096])
    parser.add_argument("--envpool-threads", type=int, default=2)
    parser.add_argument("--arithmetic-n-envs", type=int, default=4096,
                        help="batch of the sub-step's operation count and arithmetic floor")
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument("--layouts", nargs="*", default=None,
                        help="multi-agent layouts to add (no names: all of LAYOUTS)")
    parser.add_argument("--layouts-only", action="store_true",
                        help="time the layouts (all unless --layouts names some), nothing else")
    parser.add_argument("--layout-n-envs", type=int, default=4096)
    parser.add_argument("--layout-steps", type=int, default=16, help="policy steps per env")
    args = parser.parse_args(argv)
    if min(args.n_envs) < 1 or args.arithmetic_n_envs < 1:
        parser.error("--n-envs must be >= 1")
    if args.layouts is not None or args.layouts_only:
        from jaxmerge.layout import LAYOUTS

        names = args.layouts or list(LAYOUTS)
        layouts = time_layouts(names, args.layout_n_envs, args.layout_steps, args.repeats,
                               min(args.reference_steps, 100), args.envpool_threads)
        if not args.no_write:
            LAYOUT_RAW.write_text(json.dumps(layouts, indent=2))
            print(f"wrote {LAYOUT_RAW}")
        if args.layouts_only:
            return

    dtype = str(jnp.asarray(0.0).dtype)
    result = {"date": datetime.date.today().isoformat(), "machine": machine(), "dtype": dtype,
              "load_before": os.getloadavg()[0], "jax": [], "envpool": []}
    result["reference"] = time_reference(args.reference_steps)
    print(f"highway-env reference: {result['reference']['steps_per_s']:.1f} steps/s", flush=True)
    for n_envs in args.envpool_n_envs:
        row = time_envpool(n_envs, max(4, 20_000 // n_envs), args.envpool_threads)
        if row:
            result["envpool"].append(row)
            print(f"EnvPool n_envs={n_envs}: {row['steps_per_s']:,.0f} steps/s", flush=True)
    for n_envs in args.n_envs:
        steps = max(4, args.agent_steps // n_envs)
        row = time_jax(n_envs, steps, args.repeats)
        result["jax"].append(row)
        print(f"jaxmerge n_envs={n_envs}: {row['steps_per_s']:,.0f} steps/s "
              f"(compile {row['compile_s']:.1f} s)", flush=True)

    result["arithmetic"] = substep_arithmetic(args.arithmetic_n_envs, max(args.repeats, 5))
    arithmetic = result["arithmetic"]
    print(f"sub-step: {arithmetic['ops_per_vehicle']:,.0f} ops and "
          f"{arithmetic['transcendentals_per_vehicle']:.0f} transcendentals per vehicle; "
          f"floor {arithmetic['floor_agent_steps_per_s']:,.0f} (latency-bound) / "
          f"{arithmetic['throughput']['floor_agent_steps_per_s']:,.0f} (throughput) agent "
          "steps/s, measured "
          f"{arithmetic['substep_agent_steps_per_s']:,.0f} (sub-steps alone)", flush=True)

    result["load_after"] = os.getloadavg()[0]
    at_4096 = next((row for row in result["jax"] if row["n_envs"] == 4096), None)
    result["ratios"] = {}
    if at_4096:
        result["ratios"]["jaxmerge / highway-env"] = (at_4096["steps_per_s"]
                                                      / result["reference"]["steps_per_s"])
        if result["envpool"]:
            best = max(row["steps_per_s"] for row in result["envpool"])
            result["ratios"]["jaxmerge / best EnvPool"] = at_4096["steps_per_s"] / best
    for name, value in result["ratios"].items():
        print(f"{name}: {value:,.1f}x")
    if not args.no_write:
        RAW.write_text(json.dumps(result, indent=2))
        write_results(result)
        plot_results(result)
        print(f"wrote {RESULTS}, {RAW} and {PLOT}")


if __name__ == "__main__":
    main()
