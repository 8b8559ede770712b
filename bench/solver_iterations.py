"""Newton-solver iterations per physics substep: bare physics vs randomised models vs the env.

    JAX_PLATFORMS=cpu python bench/solver_iterations.py [--num-envs 32] [--steps 10]
        [--motions .gpu_data/dance]

MJX's constraint solver (Newton, `opt.iterations` 4, line search up to `ls_iterations` 8,
tolerance 1e-8) is a `lax.while_loop` that stops early once an env has converged; under
`vmap` the loop runs until the slowest env of the batch is done, so a batch costs its
maximum iteration count. This prints, per variant, the iterations of each substep (mean and
max over the batch, averaged over the substeps, and the share of env-substeps with any) for:
  physics        identical robots standing at the keyframe (the bench's bare physics);
  physics+rand   the same with a per-env randomised model (as the env applies);
  env            `TrackingEnv.step_batch` from `reset_batch` (last substep of each env step).
MJX does not write the solver's iteration count back into `Data` (`solver_niter` keeps
its initial value), so this script wraps `mjx._src.solver.solve` while tracing and stores
the count of the outer Newton loop in `data._impl.solver_niter` (line-search iterations
are not counted). The counts depend on the numbers, not on the device (float32 rounding
aside), so a CPU can answer the question; the batch maximum grows with the batch size.
(Batches of 64+ envs used to hang on the CPU: XLA:CPU's concurrency-optimised scheduler
deadlocked on batched Cholesky factorisations; importing telegate_jax turns it off.)
The env config's `solver_iterations` caps the loop; `bench/solver_quality.py` checks what
a cap does to tracking.
"""

from __future__ import annotations

import argparse
import contextlib

import jax
import jax.numpy as jnp
from mujoco.mjx._src import solver

from telegate_jax import robot
from telegate_jax.envs import randomization
from telegate_jax.envs.bench import _broadcast, _stand_data, scene_model
from telegate_jax.envs.mjx_import import mjx
from telegate_jax.envs.tracking import PROFILES, TrackingEnv, default_config

VARIANTS = ("physics", "physics+rand", "env")


@contextlib.contextmanager
def counting_solver():
    """While tracing: `solver.solve` also writes its Newton iteration count into the Data."""
    original = solver.solve

    def solve(m, d):
        captured = []
        while_loop = jax.lax.while_loop

        def counting_loop(cond, body, init):
            out = while_loop(cond, body, init)
            if isinstance(out, solver.Context):
                captured.append(out.solver_niter)
            return out

        jax.lax.while_loop = counting_loop
        try:
            d = original(m, d)
        finally:
            jax.lax.while_loop = while_loop
        if not captured:  # opt.iterations == 1: no loop
            return d
        niter = jnp.asarray(captured[-1]).astype(d._impl.solver_niter.dtype)
        return d.tree_replace({"_impl.solver_niter": jnp.broadcast_to(niter, d._impl.solver_niter.shape)})

    solver.solve = solve
    try:
        yield
    finally:
        solver.solve = original


def physics_iterations(n, steps, randomized, profile="default", seed=0):
    model = scene_model(profile)
    mx = mjx.put_model(model)
    substeps = PROFILES[profile][1]
    kp, kd = jnp.asarray(robot.KP, jnp.float32), jnp.asarray(robot.KD, jnp.float32)
    tau_max = jnp.asarray(robot.TORQUE_LIMITS, jnp.float32)
    target = jnp.asarray(robot.DEFAULT_JOINT_POS, jnp.float32)
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    domains = jax.vmap(lambda k: randomization.sample(k, randomization.RandomizationRanges(), 1.0))(keys)

    def one_env(d, domain):
        m = randomization.apply(mx, domain) if randomized else mx

        def substep(d, _):
            tau = jnp.clip(kp * (target - d.qpos[7:]) - kd * d.qvel[6:], -tau_max, tau_max)
            d = mjx.step(m, d.replace(ctrl=tau))
            return d, d._impl.solver_niter

        return jax.lax.scan(substep, d, None, length=substeps)

    @jax.jit
    def rollout(batch, domains):
        def body(b, _):
            b, niter = jax.vmap(one_env)(b, domains)  # niter (n, substeps)
            return b, niter
        return jax.lax.scan(body, batch, None, length=steps)[1]  # (steps, n, substeps)

    batch = _broadcast(_stand_data(model), n)
    with counting_solver():
        compiled = rollout.lower(batch, domains).compile()
    niter = compiled(batch, domains)
    return jnp.moveaxis(niter, 1, -1).reshape(-1, n)  # (steps * substeps, n)


def env_iterations(n, steps, motions, profile="default", seed=0):
    from solver_accuracy import env_states

    from telegate_jax.motion import library as motion_library

    lib = (motion_library.load_motions(motions) if motions else motion_library.default_library())
    c = default_config()
    c.profile = profile
    env = TrackingEnv(c)
    params = env.default_params(lib)
    with counting_solver():  # env_states traces its rollout here
        datas = env_states(env, params, lib.to_device(), n, steps, seed)
    return datas._impl.solver_niter.reshape(steps, n)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--motions")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    args = p.parse_args(argv)
    run = {"physics": lambda: physics_iterations(args.num_envs, args.steps, False),
           "physics+rand": lambda: physics_iterations(args.num_envs, args.steps, True),
           "env": lambda: env_iterations(args.num_envs, args.steps, args.motions)}
    rows = [(name, run[name]()) for name in args.variants]
    print(f"{args.num_envs} envs, {args.steps} env steps; Newton iterations per substep "
          f"(opt.iterations = 4)")
    print(f"{'variant':<13} {'mean over envs':>14} {'max over envs (= the batch)':>28} "
          f"{'envs with > 0':>13} {'substeps':>8}")
    for name, it in rows:
        it = jnp.asarray(it, jnp.float32)
        print(f"{name:<13} {float(it.mean()):>14.2f} {float(it.max(axis=1).mean()):>28.2f} "
              f"{float((it > 0).mean()):>13.4f} {it.shape[0]:>8}", flush=True)


if __name__ == "__main__":
    main()
