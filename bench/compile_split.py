"""Where the expert update's compile time goes: the rollout alone, the whole update as one
program, and the update as two programs compiled side by side.

    python bench/compile_split.py                        # walk_run networks, 64 envs, this backend
    python bench/compile_split.py --num-envs 32768 --num-minibatches 32   # the GPU run's shapes
    python bench/compile_split.py --variants fused       # one variant (one per process on a GPU)

Lowers and compiles (persistent cache off, so each is a real compile) the variants in
turn: `rollout`, the rollout of `ppo.train.rollout` (env steps plus the networks'
forwards); `fused`, the whole training update as one program (`ppo.train.compile_update`
with `split_update` off: rollout, GAE, the epochs of PPO + VAE learning); `split`, the
same update as its two halves, collect and learn, compiled on two threads
(`split_update`, the default). fused minus rollout is what the learning step adds. One
easy clip stands in for the motions: the compiled program depends on the shapes only.
On a GPU, run one variant per process: a second compile there reuses the first one's
kernel autotuning.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import jax

ROOT = Path(__file__).resolve().parents[1]


def _config(path, num_envs, num_minibatches):
    spec = importlib.util.spec_from_file_location("bench_config", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    cfg = module.get_config()
    cfg.num_envs, cfg.num_minibatches = num_envs, num_minibatches
    return cfg


def _timed(thunk):
    t0 = time.monotonic()
    out = thunk()
    return out, time.monotonic() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "experiments" / "walk_run.py"))
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--num-minibatches", type=int, default=4)
    ap.add_argument("--variants", nargs="+", choices=("rollout", "fused", "split"),
                    default=["rollout", "fused", "split"])
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)

    sys.path.insert(0, str(ROOT / "tests"))
    import train_helpers  # the easy clip the training tests use

    from telegate_jax.envs.tracking import TrackingEnv
    from telegate_jax.ppo import runner, train
    from telegate_jax.stages import expert

    cfg = _config(args.config, args.num_envs, args.num_minibatches)
    lib = train_helpers.tiny_library()
    env, agent = TrackingEnv(cfg.env), expert.make_agent(cfg)
    mesh = train.make_mesh(jax.devices()[:1])
    env_params, dlib = env.default_params(lib), lib.to_device()
    ts = runner.init_state(env, agent, cfg, env_params, dlib, mesh)

    rollout = jax.jit(lambda ts, p, L: train.rollout(
        env, agent, ts.params, ts.normalizer, p, L, ts.env_state, ts.policy_keys, cfg.unroll_length,
        lambda: train.net_precision(cfg)))

    def update(split):
        c = cfg.copy_and_resolve_references()
        c.split_update = split
        return train.compile_update(env, agent, c, train.make_optimizer(c), mesh, ts)

    fns = {"rollout": lambda: rollout, "fused": lambda: update(False), "split": lambda: update(True)}
    out = {"backend": jax.default_backend(), "device": jax.devices()[0].device_kind,
           "config": Path(args.config).name, "num_envs": cfg.num_envs,
           "num_minibatches": cfg.num_minibatches, "update_epochs": cfg.update_epochs}
    for name in args.variants:
        fn = fns[name]()
        lowered, out[f"{name}_lower_s"] = _timed(lambda fn=fn: fn.lower(ts, env_params, dlib))
        _, out[f"{name}_compile_s"] = _timed(lowered.compile)
        print(f"{name}: lower {out[f'{name}_lower_s']:.1f} s, compile {out[f'{name}_compile_s']:.1f} s",
              flush=True)
    if {"rollout", "fused"} <= set(args.variants):
        out["learning_adds_s"] = out["fused_compile_s"] - out["rollout_compile_s"]
    if {"fused", "split"} <= set(args.variants):
        out["split_over_fused"] = out["split_compile_s"] / out["fused_compile_s"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
