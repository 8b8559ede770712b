"""The package's XLA:CPU setting: two independent batched Cholesky factorisations of 64
matrices (what MJX's Newton solver does in a vmapped step) finish instead of waiting for
each other forever (telegate_jax/__init__.py says why)."""

import os
import subprocess
import sys

SCRIPT = """
import telegate_jax, jax, jax.numpy as jnp
@jax.jit
def f(a, b):
    def body(c, _):
        x, y = c
        lx, ly = jnp.linalg.cholesky(x), jnp.linalg.cholesky(y)
        return (x + 1e-3 * lx @ jnp.swapaxes(lx, -1, -2), y + 1e-3 * ly @ jnp.swapaxes(ly, -1, -2)), None
    return jax.lax.scan(body, (a, b), None, length=20)[0]
m = 2.0 * jnp.eye(35)[None].repeat(64, 0)
jax.block_until_ready(f(m, m))
print("done")
"""


def test_batched_choleskys_side_by_side_finish_on_the_cpu():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                          timeout=240)
    assert proc.returncode == 0 and proc.stdout.strip() == "done", proc.stderr[-2000:]


def test_the_setting_is_added_once_and_a_users_own_value_is_kept():
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": "--xla_cpu_enable_concurrency_optimized_scheduler=true"}
    code = "import os, telegate_jax; print(os.environ['XLA_FLAGS'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env).stdout
    assert out.strip() == "--xla_cpu_enable_concurrency_optimized_scheduler=true"
    env.pop("XLA_FLAGS")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env).stdout
    assert out.strip() == "--xla_cpu_enable_concurrency_optimized_scheduler=false"


PRECISION_CODE = """
import jax, jax.numpy as jnp
{before}
import telegate_jax.envs.tracking
x = jnp.ones((4, 4))
print(jax.config.jax_default_matmul_precision)
print("HIGHEST" in jax.jit(lambda a: a @ a).lower(x).as_text())
"""


def _precision_after_import(before="", **env_vars):
    env = {k: v for k, v in os.environ.items() if k != "JAX_DEFAULT_MATMUL_PRECISION"}
    env.update(JAX_PLATFORMS="cpu", **env_vars)
    proc = subprocess.run([sys.executable, "-c", PRECISION_CODE.format(before=before)],
                          capture_output=True, text=True, env=env, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.split()[-2:]


def test_the_physics_gets_float32_matmuls_unless_the_user_chose_a_precision():
    """On a GPU jax's default precision lets XLA use TF32 for float32 matmuls, which MJX's
    solver cannot take: importing the envs sets `highest` (it shows in the lowered dot),
    but a value set by environment or by jax.config.update stays."""
    assert _precision_after_import() == ["highest", "True"]
    assert _precision_after_import(JAX_DEFAULT_MATMUL_PRECISION="bfloat16") == ["bfloat16", "False"]
    set_first = "jax.config.update('jax_default_matmul_precision', 'tensorfloat32')"
    assert _precision_after_import(set_first) == ["tensorfloat32", "False"]
