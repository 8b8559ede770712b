"""Physics, env and training rates from one process: what the learning costs on top of the env.

    python bench/train_rate.py --config experiments/walk_run.py [--num-envs N] [--updates 5]
        [--motions PATH] [--set FIELD=VALUE ...] [--json FILE]

At the config's env count, physics profile and contact set it times, one after the other on the same
device: the bare MJX physics of the env's model (identical standing robots), the env step with zero actions
(`TrackingEnv.step_batch`), the same with every env on the shared nominal model (what the
per-env randomised models cost), and `--updates` training updates after one untimed update
(the compile). It prints env steps/s for each, training / env and training / physics,
and splits a training update into the env's share (its steps at the env rate) and the
rest (the networks' forwards during the rollout and the PPO + VAE learning). It measures;
it asserts nothing. On a GPU, name the card next to the numbers. `--training-only` times
the updates alone (the first one's compile and run, then the rate).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import time
from pathlib import Path

from telegate_jax import jax_cache


def _config(path, sets):
    import importlib.util

    spec = importlib.util.spec_from_file_location("_config", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    cfg = module.get_config()
    for item in sets:
        field, _, value = item.partition("=")
        *parents, name = field.split(".")
        target = cfg
        for part in parents:
            target = target[part]
        old = target[name]
        target[name] = value.lower() in ("1", "true") if isinstance(old, bool) else type(old)(value)
    return cfg


def measure(cfg, library, updates: int, log=print, training_only=False) -> dict:
    import jax

    from telegate_jax.envs import bench
    from telegate_jax.envs.tracking import PROFILES, TrackingEnv
    from telegate_jax.ppo import runner
    from telegate_jax.stages import runs

    n, profile = int(cfg.num_envs), cfg.env.profile
    substeps = PROFILES[profile][1]
    steps = int(cfg.unroll_length)
    out = {"device": f"{jax.devices()[0].device_kind} x{jax.device_count()}", "num_envs": n,
           "profile": profile, "unroll_length": steps, "recipe": cfg.get("recipe", ""),
           "net_precision": cfg.get("net_precision", ""), "contacts": cfg.env.get("contacts", "whole")}
    log(f"device {out['device']}; {n} envs, profile {profile}, recipe {out['recipe']}")
    env = TrackingEnv(cfg.env)
    if not training_only:
        # the env's own model (its contact set, timestep and solver caps): the physics the
        # env step and the training run, so the three rates compare like for like
        rate, compile_s, ncon = bench.bench_physics(env.mj_model, n, substeps, 4 * steps)
        out.update(physics=rate, physics_compile_s=compile_s, ncon=ncon)
        log(f"  physics {rate:,.0f} env steps/s (compile {compile_s:.1f} s)")
        rate, compile_s, _ = bench.bench_env(env, library, n, 4 * steps)
        out.update(env=rate, env_compile_s=compile_s)
        log(f"  env     {rate:,.0f} env steps/s (compile {compile_s:.1f} s)")
        rate, compile_s, _ = bench.bench_env(env, library, n, 4 * steps, nominal=True)
        out.update(env_nominal=rate, env_nominal_compile_s=compile_s,
                   randomization_cost=rate / out["env"] - 1.0)
        log(f"  env, shared nominal model {rate:,.0f} env steps/s (compile {compile_s:.1f} s): "
            f"the per-env models cost {100 * out['randomization_cost']:.1f} %")
    train_cfg = cfg.copy_and_resolve_references()
    train_cfg.num_updates, train_cfg.checkpoint_every = updates + 1, 0
    train_cfg.eval_every, train_cfg.tensorboard, train_cfg.max_wall_minutes = 0, False, 0.0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary, _ = runner.run(train_cfg, env, runs.make_agent(train_cfg), library, Path(tmp) / "run",
                                quiet=True)
        rows = list(csv.DictReader(open(Path(tmp) / "run" / "metrics.csv")))
    update_s = [float(r["time/update_s"]) for r in rows[1:]]
    per_update = sum(update_s) / len(update_s)
    samples = n * steps
    out.update(training=samples / per_update, update_s=per_update, first_update_s=summary["first_update_s"],
               first_update_parts=summary.get("first_update_parts", {}),
               # the run's setup and its first update: what a cold start costs in all
               setup_s=summary.get("setup_s", {}),
               to_first_update_s=sum(summary.get("setup_s", {}).values()) + summary["first_update_s"],
               wall_s=time.perf_counter() - t0, peak_device_bytes=summary["peak_device_bytes"])
    if not training_only:
        out["training_over_env"] = out["training"] / out["env"]
        out["training_over_physics"] = out["training"] / out["physics"]
        out["env_share_of_update_s"] = samples / out["env"]
        out["networks_share_of_update_s"] = per_update - out["env_share_of_update_s"]
    parts = ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in out["first_update_parts"].items() if v is not None)
    log(f"  training {out['training']:,.0f} env steps/s ({per_update:.2f} s per update of {samples:,} "
        f"steps; first update {out['first_update_s']:.1f} s: {parts}; setup and first update "
        f"{out['to_first_update_s']:.1f} s)")
    return out


def table(r: dict) -> str:
    head = (f"{r['device']}, {r['num_envs']} envs, profile {r['profile']}, contacts "
            f"{r.get('contacts', 'whole')}, recipe {r['recipe']}")
    if "env" not in r:  # --training-only
        return "\n".join([f"| {head} | |", "|---|---:|", f"| training (env steps/s) | {r['training']:,.0f} |",
                          f"| s per update | {r['update_s']:.2f} |",
                          f"| first update: compile + run (s) | {r['first_update_s']:.1f} |"])
    return "\n".join([
        f"| {head} | env steps/s |",
        "|---|---:|",
        f"| physics (identical envs) | {r['physics']:,.0f} |",
        f"| env step (zero actions) | {r['env']:,.0f} |",
        *([f"| env step, every env the nominal model | {r['env_nominal']:,.0f} |",
           f"| per-env models' cost (nominal / randomised - 1) | {100 * r['randomization_cost']:.1f} % |"]
          if "env_nominal" in r else []),
        f"| training | {r['training']:,.0f} |",
        f"| training / env | {r['training_over_env']:.2f} |",
        f"| training / physics | {r['training_over_physics']:.2f} |",
        f"| update: env share / networks' share (s) | {r['env_share_of_update_s']:.2f} / "
        f"{r['networks_share_of_update_s']:.2f} |"])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/train_rate.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="experiments/walk_run.py")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--updates", type=int, default=5, help="timed updates after the first")
    p.add_argument("--motions", default=None, help="motion files/folder/library (default: synthetic)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="config override, e.g. --set net_precision=float32 --set env.profile=default")
    p.add_argument("--training-only", action="store_true",
                   help="time the training alone (its first update is the compile + one run)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    jax_cache.enable()
    from telegate_jax.motion.library import config_library

    cfg = _config(args.config, args.set)
    if args.num_envs:
        cfg.num_envs = args.num_envs
    library = config_library(cfg, [args.motions] if args.motions else None,
                             warn=lambda line: print(line, file=sys.stderr))
    result = measure(cfg, library, max(args.updates, 1), training_only=args.training_only)
    print(table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
