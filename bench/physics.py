"""Raw MJX physics rate of the G1 scene: env steps/s (one env step = 10 substeps of 2 ms,
or 4 of 5 ms with --profile fast) under a JAX PD law, at several batch sizes.

    python bench/physics.py --num-envs 1024 4096 --steps 100 [--profile fast]

Prints a table (device, envs, compile s, env steps/s, physics steps/s, ncon). It measures;
it asserts nothing.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from telegate_jax import jax_cache, robot

PROFILES = {"default": (0.002, 10), "fast": (0.005, 4)}


def make_rollout(model, substeps, steps):
    mx = mjx.put_model(model)
    kp, kd = jnp.asarray(robot.KP), jnp.asarray(robot.KD)
    tau_max, target = jnp.asarray(robot.TORQUE_LIMITS), jnp.asarray(robot.DEFAULT_JOINT_POS)

    def substep(d, _):
        tau = jnp.clip(kp * (target - d.qpos[7:]) - kd * d.qvel[6:], -tau_max, tau_max)
        return mjx.step(mx, d.replace(ctrl=tau)), None

    def env_step(d, _):
        d, _ = jax.lax.scan(substep, d, None, length=substeps)
        return d, None

    @jax.jit
    def rollout(batch):
        batch, _ = jax.lax.scan(jax.vmap(env_step), batch, None, length=steps)
        return batch

    return rollout


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--num-envs", type=int, nargs="+", default=[8, 32])
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--profile", choices=sorted(PROFILES), default="default")
    args = p.parse_args()
    jax_cache.enable()
    dt, substeps = PROFILES[args.profile]
    model = mujoco.MjModel.from_xml_path(str(robot.scene_xml()))
    model.opt.timestep = dt
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    d0 = mjx.put_data(model, data)
    rollout = make_rollout(model, substeps, args.steps)
    device = jax.devices()[0].device_kind
    print(f"device: {device}; profile {args.profile} ({substeps} x {dt * 1000:g} ms); "
          f"{args.steps} env steps per run")
    print(f"{'envs':>7} {'compile s':>9} {'env steps/s':>12} {'physics steps/s':>15} {'ncon':>5}")
    for n in args.num_envs:
        batch = jax.tree_util.tree_map(lambda x, n=n: jnp.broadcast_to(x, (n,) + x.shape), d0)
        t0 = time.perf_counter()
        compiled = rollout.lower(batch).compile()
        t_compile = time.perf_counter() - t0
        jax.block_until_ready(compiled(batch))  # warm-up
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(batch))
        rate = n * args.steps / (time.perf_counter() - t0)
        ncon = int(jnp.asarray(out._impl.ncon).reshape(-1)[0])
        print(f"{n:>7} {t_compile:>9.1f} {rate:>12.0f} {rate * substeps:>15.0f} {ncon:>5}")


if __name__ == "__main__":
    main()
