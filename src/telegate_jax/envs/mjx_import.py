"""`mujoco.mjx` without its import-time notice.

mujoco-mjx 3.17 prints "Failed to import warp: ..." (twice) to stdout when its optional
Warp back end is not installed, which we never use; on stdout it would open the output of
every command and of the files a user redirects that output to. Import mjx from here.

Importing it also sets jax's default matmul precision to `highest` when nothing else has
(no `JAX_DEFAULT_MATMUL_PRECISION`, no `jax.config.update`): on a GPU jax's default lets
XLA compute float32 matmuls in TF32, and MJX's constraint solver needs float32 (the
networks choose their own precision inside `ppo.train.net_precision`). The CPU computes
float32 either way.
"""

import contextlib
import io
import sys

import jax

PHYSICS_MATMUL_PRECISION = "highest"
if jax.config.jax_default_matmul_precision is None:
    jax.config.update("jax_default_matmul_precision", PHYSICS_MATMUL_PRECISION)

_NOTICE = ("Failed to import warp:", "Failed to import mujoco_warp:")

with contextlib.redirect_stdout(io.StringIO()) as _captured:
    from mujoco import mjx  # noqa: F401  (re-exported)

# anything else printed there was not the notice: pass it on
sys.stdout.write("".join(line for line in _captured.getvalue().splitlines(keepends=True)
                         if not line.startswith(_NOTICE)))

__all__ = ["mjx"]
