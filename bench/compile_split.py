"""Where the expert update's compile time goes: the rollout alone against the whole update.

    python bench/compile_split.py                        # walk_run networks, 64 envs, this backend
    python bench/compile_split.py --num-envs 32768 --num-minibatches 32   # the GPU run's shapes

Lowers and compiles (persistent cache off, so both are real compiles) the rollout of
`ppo.train.rollout` (env steps plus the networks' forwards) and then the whole training
update (`ppo.train.compile_update`: rollout, GAE, 4 epochs of PPO + VAE learning). The
difference is what the learning step adds. One easy clip stands in for the motions: the
compiled program does not depend on the data, only on its shapes.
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
    update = train.compile_update(env, agent, cfg, train.make_optimizer(cfg), mesh, ts)
    out = {"backend": jax.default_backend(), "device": jax.devices()[0].device_kind,
           "num_envs": cfg.num_envs, "num_minibatches": cfg.num_minibatches}
    for name, fn in (("rollout", rollout), ("update", update)):
        lowered, out[f"{name}_lower_s"] = _timed(lambda fn=fn: fn.lower(ts, env_params, dlib))
        _, out[f"{name}_compile_s"] = _timed(lowered.compile)
        print(f"{name}: lower {out[f'{name}_lower_s']:.1f} s, compile {out[f'{name}_compile_s']:.1f} s",
              flush=True)
    out["learning_adds_s"] = out["update_compile_s"] - out["rollout_compile_s"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
