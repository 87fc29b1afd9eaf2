"""Run a function in a child Python process with JAX's float64 on: `call_in_float64`.

Why a process: in jax 0.10.2, switching `jax_enable_x64` within one process (the
`jax.enable_x64` context manager, or `jax.config.update`) breaks code that closes over
module-level numpy constants, as `jaxmerge` does (`road.LANE_X0`, ...). Observed, with
``C = np.arange(9.0); f = lambda x: x[..., :1] - C``: after ``jax.jit(f)`` has run under
float64, an eager ``f`` under float32 fails with ``Executable(jit_subtract) expected parameter
1 of size 36 (f32[9]) but got buffer with incompatible size 72 (f64[9])``; the other way round,
jitting under float64 after float32 fails to lower (``broadcast_in_dim ... (tensor<9xf32>) ->
tensor<1x9xf64>``). A copy of ``C`` works, so the first mode's conversion of that array is
reused. So the pytest session (and every float32 test in it) stays in float32, and each
float64 computation runs in a child started with ``JAX_ENABLE_X64=1``; arguments and results
travel pickled.

    result = call_in_float64("parity_tests.harness:float64_parity", episodes)

Child side: ``python -m parity_tests.float64 IN.pkl OUT.pkl``.
"""

from __future__ import annotations

import importlib
import os
import pickle
import subprocess
import sys
import tempfile
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def call_in_float64(target: str, *args, timeout: float = 3600.0, **kwargs):
    """`module:function(*args, **kwargs)` evaluated in a float64 child process.

    Raises RuntimeError with the child's traceback if the call fails there.
    """
    with tempfile.TemporaryDirectory(prefix="parity64-") as tmp:
        request, response = Path(tmp) / "in.pkl", Path(tmp) / "out.pkl"
        request.write_bytes(pickle.dumps((target, args, kwargs)))
        env = dict(os.environ, JAX_ENABLE_X64="1")
        env["PYTHONPATH"] = os.pathsep.join(
            [str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        proc = subprocess.run([sys.executable, "-m", "parity_tests.float64", str(request),
                               str(response)], cwd=ROOT, env=env, capture_output=True,
                              text=True, timeout=timeout)
        if not response.exists():
            raise RuntimeError(f"the float64 child for {target} died (exit {proc.returncode}):"
                               f"\n{proc.stdout}\n{proc.stderr}")
        ok, value = pickle.loads(response.read_bytes())
    if not ok:
        raise RuntimeError(f"{target} failed in the float64 child:\n{value}")
    return value


def _child(request: Path, response: Path) -> int:
    import jax

    if not jax.config.jax_enable_x64:
        raise RuntimeError("the float64 child needs JAX_ENABLE_X64=1")
    target, args, kwargs = pickle.loads(request.read_bytes())
    module, name = target.split(":")
    try:
        value = (True, getattr(importlib.import_module(module), name)(*args, **kwargs))
    except Exception:  # reported to the parent, which raises
        value = (False, traceback.format_exc())
    response.write_bytes(pickle.dumps(value))
    return 0


if __name__ == "__main__":
    sys.exit(_child(Path(sys.argv[1]), Path(sys.argv[2])))
