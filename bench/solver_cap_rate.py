"""Env step rate with MJX's Newton solver at the scene's cap (4) and at a cap of 3, side by
side in one process, twice (the second pass hits the compile cache).

    python bench/solver_cap_rate.py [--num-envs 64] [--steps 40] [--profile fast] [--motions PATH]

Measures; asserts nothing. `bench/solver_quality.py` has the tracking side.
"""

from __future__ import annotations

import argparse

from telegate_jax import jax_cache


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/solver_cap_rate.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--profile", default="fast")
    p.add_argument("--caps", type=int, nargs="+", default=[0, 3], help="0: the scene's")
    p.add_argument("--motions", default=None, help="motion files/folder/library (default: synthetic)")
    args = p.parse_args(argv)
    jax_cache.enable()
    import jax

    from telegate_jax.envs import bench
    from telegate_jax.envs.tracking import TrackingEnv, default_config
    from telegate_jax.motion import library

    lib = (library.load_motions([args.motions]) if args.motions else library.default_library()).to_device()
    print(f"device {jax.devices()[0].device_kind}; {args.num_envs} envs, profile {args.profile}")
    for _ in range(2):
        for cap in args.caps:
            cfg = default_config()
            cfg.profile, cfg.solver_iterations = args.profile, cap
            rate, compile_s, _ = bench.bench_env(TrackingEnv(cfg), lib, args.num_envs, args.steps)
            print(f"cap {cap or 'scene (4)'}: env {rate:,.0f} env steps/s (compile {compile_s:.1f} s)",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
