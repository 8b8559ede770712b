"""How far MJX's constraint solve under solver caps lands from the converged solution, on
the states the env visits.

    python bench/solver_accuracy.py [--num-envs 32] [--steps 20] [--profile fast]
        [--variants 4:8 4:4 4:2 3:8 3:2 2:8] [--motions PATH] [--json FILE]

States: a rollout of `TrackingEnv.step_batch` with zero residuals (PD on the reference)
from curriculum-sampled starts, every env step of every env. For each state it solves
the next physics step's accelerations (`mjx.forward`, warm-started as the env's next
substep would be) with the Newton iterations capped at N and the line search inside each
at L, and compares them with the converged solve (N = 100, L = 50): the relative error
|qacc - qacc*| / |qacc*| (median, p90, p99 over states) and the velocity error one
physics step of it makes. Why: `bench/solver_cap_rate.py` times the caps; this says what
each costs the physics, which the learning sees. It measures; it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from solver_cap_rate import _caps

from telegate_jax import jax_cache

CONVERGED = (100, 50)


def env_states(env, params, lib, num_envs, steps, seed=0):
    """Every env's `mjx.Data` after each of `steps` zero-residual env steps, flattened."""
    import jax
    import jax.numpy as jnp

    from telegate_jax import robot

    @jax.jit
    def rollout(params, lib, key):
        state = env.reset_batch(params, lib, key, num_envs)
        actions = jnp.zeros((num_envs, robot.NUM_JOINTS), jnp.float32)

        def body(s, _):
            s = env.step_batch(params, lib, s, actions)
            return s, s.data
        return jax.lax.scan(body, state, None, length=steps)[1]

    datas = rollout(params, lib, jax.random.PRNGKey(seed))
    return jax.tree.map(lambda x: x.reshape((steps * num_envs,) + x.shape[2:]), datas)


def solved_qacc(env, datas, newton, ls):
    """The accelerations of `datas` with the solver capped at (newton, ls) iterations."""
    import jax
    import numpy as np

    from telegate_jax.envs.mjx_import import mjx

    model = env.mj_model.__copy__()
    model.opt.iterations, model.opt.ls_iterations = newton, ls
    mx = mjx.put_model(model)
    return np.asarray(jax.jit(jax.vmap(lambda d: mjx.forward(mx, d).qacc))(datas))


def compare(qacc, converged, physics_dt) -> dict:
    import numpy as np

    err = np.linalg.norm(qacc - converged, axis=-1)
    rel = err / np.maximum(np.linalg.norm(converged, axis=-1), 1e-6)
    pct = lambda x, q: float(np.percentile(x, q))  # noqa: E731
    return {"rel_median": pct(rel, 50), "rel_p90": pct(rel, 90), "rel_p99": pct(rel, 99),
            "dv_p50": pct(err * physics_dt, 50), "dv_p99": pct(err * physics_dt, 99)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/solver_accuracy.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--profile", default="fast")
    p.add_argument("--variants", nargs="+", type=_caps,
                   default=["4:8", "4:4", "4:2", "3:8", "3:2", "2:8"], help="NEWTON:LINESEARCH caps")
    p.add_argument("--motions", default=None, help="motion files/folder/library (default: synthetic)")
    p.add_argument("--json")
    args = p.parse_args(argv)
    jax_cache.enable()
    from telegate_jax.envs.tracking import TrackingEnv, default_config
    from telegate_jax.motion import library

    lib = library.load_motions([args.motions]) if args.motions else library.default_library()
    cfg = default_config()
    cfg.profile = args.profile
    env = TrackingEnv(cfg)
    params = env.default_params(lib)
    datas = env_states(env, params, lib.to_device(), args.num_envs, args.steps)
    converged = solved_qacc(env, datas, *CONVERGED)
    print(f"{args.num_envs} envs x {args.steps} env steps, profile {args.profile}; against the "
          f"converged solve (Newton {CONVERGED[0]}, line search {CONVERGED[1]})")
    print("| Newton cap | line-search cap | rel. qacc error median | p90 | p99 | |dv| per physics step p99 |")
    print("|---:|---:|---:|---:|---:|---:|")
    rows = []
    for newton, ls in args.variants:
        row = {"newton": newton, "ls": ls,
               **compare(solved_qacc(env, datas, newton, ls), converged, env.physics_dt)}
        rows.append(row)
        print(f"| {newton} | {ls} | {row['rel_median']:.2e} | {row['rel_p90']:.2e} | {row['rel_p99']:.2e} | "
              f"{row['dv_p99']:.2e} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
