"""Gate-training throughput: PPO over K frozen (randomly initialised) paper-sized experts.

    python bench/gate_rate.py --num-envs 32768 --updates 4 --motions .gpu_data/dance

Random expert weights cost exactly what trained ones do, so no expert runs are needed.
Prints env steps/s of the gate's training updates (after the first, which compiles),
the first update's time and peak device memory. Compare with
`python -m telegate_jax.envs.bench --no-env` (raw physics) in the same call.
"""

from __future__ import annotations

import argparse
import csv
import tempfile
import time

import jax


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, default=32768)
    p.add_argument("--updates", type=int, default=4)
    p.add_argument("--experts", type=int, default=4)
    p.add_argument("--mode", default="top1")
    p.add_argument("--motions", help="motion files/folder (default: the synthetic library)")
    p.add_argument("--fps", type=float)
    args = p.parse_args(argv)
    from telegate_jax import jax_cache

    jax_cache.enable()
    from telegate_jax.envs.tracking import TrackingEnv
    from telegate_jax.motion import library as motion_library
    from telegate_jax.ppo import runner
    from telegate_jax.stages import expert, gate

    lib = (motion_library.load_motions(args.motions, fps=args.fps) if args.motions
           else motion_library.default_library())
    cfg = gate.gate_config(mode=args.mode)
    cfg.num_envs, cfg.num_updates = args.num_envs, args.updates
    cfg.checkpoint_every, cfg.tensorboard = 0, False
    cfg.experts = ",".join(f"random{k}" for k in range(args.experts))
    env = TrackingEnv(cfg.env)
    expert_agent = expert.make_agent(expert.expert_config())
    obs = jax.tree_util.tree_map(lambda x: x[:1], jax.jit(lambda p, L, k: env.reset_batch(p, L, k, 1))(
        env.default_params(lib), lib.to_device(), jax.random.PRNGKey(0)).obs)

    def random_experts():
        trees = []
        for k in range(args.experts):
            prm = expert_agent.init(jax.random.PRNGKey(k), obs)
            norm = expert_agent.init_normalizer(obs)
            trees.append({"actor": prm["actor"], "vae": prm["vae"],
                          "norm": {"proprio": norm["proprio"], "ref": norm["ref"]}})
        return gate.stack_trees(trees)

    agent = gate.GateAgent(args.experts, expert_agent, mode=args.mode, load_frozen=random_experts)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as run_dir:
        summary, _ = runner.run(cfg, env, agent, lib, run_dir, quiet=True)
        with open(f"{run_dir}/metrics.csv") as f:
            rows = list(csv.DictReader(f))
    wall = time.monotonic() - t0
    steady = [float(r["time/update_s"]) for r in rows[1:]] or [float(rows[0]["time/update_s"])]
    update_s = sum(steady) / len(steady)
    steps = cfg.num_envs * cfg.unroll_length
    print(f"device: {jax.devices()[0].device_kind}; gate ({args.mode}) over {args.experts} experts, "
          f"{cfg.num_envs} envs x {cfg.unroll_length} steps per update")
    print(f"first update (compile + run): {summary['first_update_s']:.1f} s; total {wall:.0f} s")
    print(f"updates 2..{len(rows)}: {update_s:.2f} s each = {steps / update_s:,.0f} env steps/s "
          f"({steps} steps per update); switches/s {float(rows[-1]['gate/switches_per_s']):.2f}")
    peak = summary["peak_device_bytes"]
    print(f"peak device memory: {peak / 1e9:.1f} GB" if peak else "peak device memory: n/a")


if __name__ == "__main__":
    main()
