"""telegate-jax: TeleGate whole-body motion tracking for the Unitree G1 in JAX/MJX.

Import order runs one way (docs/design.md): robot -> motion -> envs -> nets -> ppo ->
stages -> (evaluate, export, render). `deploy` and `teleop` use numpy and mujoco
only, so this top-level module imports nothing heavy.

One process-wide setting is made here, before jax can start its backend: on a machine
whose jax has no GPU plugin, `--xla_cpu_enable_concurrency_optimized_scheduler=false` is
added to `XLA_FLAGS` (unless `XLA_FLAGS` already names that flag). XLA:CPU's default
scheduler runs independent batched Cholesky factorisations concurrently, and with jaxlib
0.10 two of them over 64 or more matrices wait for each other's worker threads forever:
MJX's Newton solver does exactly that in a vmapped env step, so CPU training with 64 envs
hung. `tests/test_xla_cpu.py` reproduces it in a subprocess.
"""

import importlib.util as _util
import os as _os

__version__ = "0.1.0"

CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler"


def _cpu_only() -> bool:
    platforms = _os.environ.get("JAX_PLATFORMS", "").split(",")
    if "cpu" in platforms and not any(p.startswith(("cuda", "gpu", "rocm")) for p in platforms):
        return True
    return not any(_util.find_spec(m) for m in ("jax_cuda12_plugin", "jax_cuda13_plugin",
                                                "jax_rocm60_plugin", "jax_plugins"))


if _cpu_only() and CPU_SCHEDULER_FLAG not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + f" {CPU_SCHEDULER_FLAG}=false").strip()
