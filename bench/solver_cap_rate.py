"""Env step rate under solver caps, side by side in one process, twice (the second pass
hits the compile cache). A variant N:L caps MJX's Newton iterations at N and the line
search inside each at L (0: the scene's 4 and 8), and N:L:CONTACTS also picks the env's
contact set (`env.contacts`: whole, lower_legs); the default compares the scene with
Newton 3, line search 4 and 2, and both cut together.

    python bench/solver_cap_rate.py [--num-envs 64] [--steps 40] [--profile fast]
        [--variants 0:0 3:0 0:4 0:2 3:2] [--motions PATH]

Measures; asserts nothing. `bench/solver_quality.py` has the tracking side.
"""

from __future__ import annotations

import argparse

from telegate_jax import jax_cache


def _caps(text):
    """'N:L' -> (N, L): Newton and line-search caps."""
    try:
        newton, ls = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NEWTON:LINESEARCH, e.g. 3:2") from None
    return newton, ls


def _variant(text):
    """'N:L' or 'N:L:CONTACTS' -> (N, L, contacts)."""
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected NEWTON:LINESEARCH[:CONTACTS], e.g. 3:2 or 0:6:lower_legs")
    return (*_caps(":".join(parts[:2])), parts[2] if len(parts) == 3 else "whole")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/solver_cap_rate.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--profile", default="fast")
    p.add_argument("--variants", nargs="+", default=["0:0", "3:0", "0:4", "0:2", "3:2"],
                   type=_variant, help="NEWTON:LINESEARCH caps, 0: the scene's")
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
        for newton, ls, contacts in args.variants:
            cfg = default_config()
            cfg.profile, cfg.solver_iterations, cfg.solver_ls_iterations = args.profile, newton, ls
            cfg.contacts = contacts
            env = TrackingEnv(cfg)
            rate, compile_s, _ = bench.bench_env(env, lib, args.num_envs, args.steps)
            print(f"newton {env.mj_model.opt.iterations} line search {env.mj_model.opt.ls_iterations} "
                  f"contacts {contacts} ({env.mj_model.npair} pairs): "
                  f"env {rate:,.0f} env steps/s (compile {compile_s:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
