"""Runs and envs sharded over 4 forced host devices give the one-device result.

XLA_FLAGS must be set before JAX is imported, so the check runs in a subprocess.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent

SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    from test_train_toy_env import ChainEnv
    from train.agents.dqn.config import DQNConfig
    from train.sharding import make_mesh
    from train.agents.dqn.train import Trainer
    from train.batched import stack_trees

    assert len(jax.devices()) == 4, jax.devices()
    env = ChainEnv()
    config = DQNConfig(hidden_sizes=(32, 32), buffer_size=400, learning_starts=40,
                       batch_size=16, target_update_interval=16, total_steps=8 * 40, n_envs=8)
    out = {}
    for num_runs in (2, 4):
        keys = jnp.stack([jax.random.key(s) for s in range(num_runs)])
        params = stack_trees([env.default_params] * num_runs)
        results = {}
        for name, mesh in (("one", None), ("sharded", make_mesh(num_runs, config.n_envs))):
            batched = Trainer(config, env, mesh=mesh).batched()
            state = batched.init(keys, params)
            state, metrics = batched.run(state, 0, config.num_iterations, params)
            results[name] = (jax.device_get(state), jax.device_get(metrics))
            if mesh is not None:
                out[f"mesh_{num_runs}"] = dict(mesh.shape)
                out[f"param_devices_{num_runs}"] = len(
                    jax.tree.leaves(state.params)[0].sharding.device_set)
                out[f"obs_spec_{num_runs}"] = list(state.obs.sharding.spec)
        (s1, m1), (s2, m2) = results["one"], results["sharded"]
        out[f"max_param_diff_{num_runs}"] = max(
            float(np.max(np.abs(a - b))) for a, b in
            zip(jax.tree.leaves(s1.params), jax.tree.leaves(s2.params)))
        out[f"metrics_equal_{num_runs}"] = all(
            np.array_equal(m1[k], m2[k]) for k in ("episodes", "length_sum", "crashes",
                                                  "updates"))
        out[f"returns_close_{num_runs}"] = bool(np.allclose(m1["return_sum"], m2["return_sum"],
                                                            atol=1e-5))
    print(json.dumps(out))
""")


def test_sharded_over_forced_host_devices_equals_one_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu",
               PYTHONPATH=os.pathsep.join([str(TESTS), str(ROOT),
                                           os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                          text=True, timeout=900, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    # 2 runs on 4 devices: runs over 2, each run's 8 envs over 2; 4 runs: runs over 4.
    assert out["mesh_2"] == {"run": 2, "env": 2}
    assert out["mesh_4"] == {"run": 4, "env": 1}
    assert out["param_devices_2"] == 4 and out["param_devices_4"] == 4
    assert out["obs_spec_2"] == ["run", "env"]
    for runs in (2, 4):
        assert out[f"metrics_equal_{runs}"] and out[f"returns_close_{runs}"], out
        assert out[f"max_param_diff_{runs}"] < 1e-5, out
