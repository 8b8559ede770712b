"""`python -m telegate_jax.envs.bench`: raw MJX physics rate vs the tracking env's step rate.

    python -m telegate_jax.envs.bench --num-envs 4096 16384 --steps 100 [--profile fast]
        [--motions PATH] [--contacts whole|feet|both]

For each batch size it reports, in env steps/s (one env step = one 0.02 s control step,
i.e. 10 physics substeps of 2 ms, or 4 of 5 ms with `fast`):
- physics: the bare MJX model stepped under the JAX PD law (no env logic), with the
  whole-body contact pairs and, with `--contacts both`, with the four sole pairs only;
- env: `TrackingEnv.step_batch` (reference lookup, randomised model, PD, rewards,
  terminations, observations, auto-reset) with zero residual actions;
plus ncon, compile times and the ratios env/physics and whole-body/feet-only.
It measures; it asserts nothing. On a GPU name the card next to the numbers.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from telegate_jax import jax_cache, robot
from telegate_jax.envs.tracking import PROFILES, TrackingEnv, default_config

SOLE_PAIRS = ("floor_left_foot_in", "floor_left_foot_out", "floor_right_foot_in",
              "floor_right_foot_out")


def scene_model(profile: str, feet_only: bool = False) -> mujoco.MjModel:
    spec = mujoco.MjSpec.from_file(str(robot.scene_xml()))
    if feet_only:
        for pair in list(spec.pairs):
            if pair.name not in SOLE_PAIRS:
                spec.delete(pair)
    model = spec.compile()
    model.opt.timestep = PROFILES[profile][0]
    return model


def physics_rollout(model: mujoco.MjModel, substeps: int, steps: int):
    mx = mjx.put_model(model)
    kp, kd = jnp.asarray(robot.KP, jnp.float32), jnp.asarray(robot.KD, jnp.float32)
    tau_max = jnp.asarray(robot.TORQUE_LIMITS, jnp.float32)
    target = jnp.asarray(robot.DEFAULT_JOINT_POS, jnp.float32)

    def substep(d, _):
        tau = jnp.clip(kp * (target - d.qpos[7:]) - kd * d.qvel[6:], -tau_max, tau_max)
        return mjx.step(mx, d.replace(ctrl=tau)), None

    def env_step(d, _):
        return jax.lax.scan(substep, d, None, length=substeps)[0], None

    def rollout(batch):
        return jax.lax.scan(jax.vmap(env_step), batch, None, length=steps)[0]

    return jax.jit(rollout)


def _time(fn, *args):
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))  # warm-up
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, compile_s, time.perf_counter() - t0


def bench_physics(model, num_envs, substeps, steps):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    d0 = mjx.put_data(model, data)
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (num_envs,) + x.shape), d0)
    out, compile_s, run_s = _time(physics_rollout(model, substeps, steps), batch)
    ncon = int(jnp.asarray(out._impl.ncon).reshape(-1)[0])
    return num_envs * steps / run_s, compile_s, ncon


def bench_env(env: TrackingEnv, library, num_envs, steps, seed=0):
    params = env.default_params(library)
    lib = library.to_device()
    state = jax.jit(lambda p, L, k: env.reset_batch(p, L, k, num_envs))(
        params, lib, jax.random.PRNGKey(seed))
    actions = jnp.zeros((num_envs, robot.NUM_JOINTS), jnp.float32)

    def rollout(params, lib, state):
        def body(s, _):
            s = env.step_batch(params, lib, s, actions)
            return s, s.done.mean()
        return jax.lax.scan(body, state, None, length=steps)

    (_, done_rate), compile_s, run_s = _time(jax.jit(rollout), params, lib, state)
    return num_envs * steps / run_s, compile_s, float(done_rate.mean())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[8])
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--profile", choices=sorted(PROFILES), nargs="+", default=["default"])
    p.add_argument("--motions", help="motion files/folder/library (default: the synthetic library)")
    p.add_argument("--fps", type=float, help="frame rate of CSV motions without a sidecar")
    p.add_argument("--contacts", choices=["whole", "feet", "both"], default="both")
    p.add_argument("--no-env", action="store_true", help="physics only")
    args = p.parse_args(argv)
    jax_cache.enable()
    from telegate_jax.motion import library as motion_library

    lib = None
    if not args.no_env:
        lib = (motion_library.load_motions(args.motions, fps=args.fps) if args.motions
               else motion_library.default_library())
    print(f"device: {jax.devices()[0].device_kind} x{jax.device_count()}; {args.steps} env steps "
          f"per timed run" + (f"; library {lib.num_clips} clips, {lib.num_frames} frames" if lib else ""))
    head = (f"{'profile':<8} {'envs':>6} {'physics/s':>10} {'feet-only/s':>11} {'env/s':>9} "
            f"{'env/phys':>8} {'cost whole/feet':>15} {'ncon':>4} {'ncon feet':>9} "
            f"{'compile phys s':>14} {'compile env s':>13} {'done/step':>9}")
    print(head)
    for profile in args.profile:
        substeps = PROFILES[profile][1]
        env = None if args.no_env else TrackingEnv(_config(profile))
        for n in args.num_envs:
            row = {"whole": (float("nan"), float("nan"), -1), "feet": (float("nan"), float("nan"), -1)}
            for kind in (("whole", "feet") if args.contacts == "both" else (args.contacts,)):
                row[kind] = bench_physics(scene_model(profile, kind == "feet"), n, substeps, args.steps)
            env_rate, env_compile, done = (float("nan"),) * 3
            if env is not None:
                env_rate, env_compile, done = bench_env(env, lib, n, args.steps)
            (phys, c_phys, ncon), (feet, _, ncon_feet) = row["whole"], row["feet"]
            print(f"{profile:<8} {n:>6} {phys:>10.0f} {feet:>11.0f} {env_rate:>9.0f} "
                  f"{env_rate / phys:>8.2f} {feet / phys:>15.2f} {ncon:>4} {ncon_feet:>9} "
                  f"{c_phys:>14.1f} {env_compile:>13.1f} {done:>9.3f}", flush=True)


def _config(profile):
    c = default_config()
    c.profile = profile
    return c


if __name__ == "__main__":
    main()
