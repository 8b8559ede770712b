"""Deploy inference time per 50 Hz step of a gated 4-expert policy (paper-sized networks,
random weights), and the teleop loop's latency, on this machine's CPU.

    python bench/teleop_latency.py [--steps 2000] [--paced 500] [--out bench/deploy_latest.md]

A child process builds the export with flax (random init of 4 experts: actor MLP
(512, 512, 256, 256, 128), Transformer VAE encoder 3 x (256, 8 heads, ff 512), and the
gate MLP); the timing runs in this process, which imports numpy and mujoco only, like a
robot computer. Rows:

- gate + chosen expert, back to back: `Policy.act`, what one 50 Hz step costs;
- the same, paced at 50 Hz (sleeping between steps: colder caches, like the real loop);
- the same with OpenBLAS on all cores (the default) instead of one thread;
- all 4 experts, for comparison (what evaluating every expert, as training does, costs);
- the teleop loop replaying a clip in real time (--realtime): frame -> target latency
  (reference FK, finite differences, history, observation, policy) and the whole tick
  with 10 PD substeps.
Target: p99 <= 2 ms for the first row.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def make_export(out: str, num_experts: int = 4, seed: int = 0) -> None:
    """Random paper-sized gated export (runs in a child process: it imports jax)."""
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import jax
    import jax.numpy as jnp

    from telegate_jax import export
    from telegate_jax.nets import vae as vae_lib
    from telegate_jax.nets.gate import Gate
    from telegate_jax.nets.policy import Actor

    o, m, h = jnp.zeros((1, 96)), jnp.zeros((1, 70)), jnp.zeros((1, 5, 70))
    keys = jax.random.split(jax.random.PRNGKey(seed), 2 * num_experts + 1)
    rng = np.random.default_rng(seed)

    def stats(dim):
        return {"count": np.float32(1e6), "mean": rng.normal(0, 0.1, dim).astype(np.float32),
                "m2": (rng.uniform(0.5, 2.0, dim) * 1e6).astype(np.float32)}

    experts = []
    for k in range(num_experts):
        actor = Actor().init(keys[2 * k], o, m, jnp.zeros((1, vae_lib.LATENT_DIM)))
        vae = vae_lib.VAE().init(keys[2 * k + 1], h, jnp.zeros((1, vae_lib.LATENT_DIM)))
        experts.append({"actor": actor, "vae": vae, "norm": {"proprio": stats(96), "ref": stats(70)},
                        "group": ("walk_run", "dance_fight", "fall_getup", "jump")[k % 4]})
    gate = {"params": Gate(num_experts).init(keys[-1], o, m), "mode": "top1",
            "norm": {"proprio": stats(96), "ref": stats(70)}}
    arrays, meta = export.build_export(experts, gate=gate, source={"run": "random-bench"})
    export.write_export(out, arrays, meta, force=True)


def pct(x) -> tuple[float, float, float]:
    x = np.asarray(x) * 1e3
    return float(np.percentile(x, 50)), float(np.percentile(x, 99)), float(x.max())


def time_calls(fn, inputs, paced_dt: float = 0.0) -> list[float]:
    out = []
    for args in inputs:
        t0 = time.perf_counter()
        fn(*args)
        out.append(time.perf_counter() - t0)
        if paced_dt:
            time.sleep(max(0.0, paced_dt - (time.perf_counter() - t0)))
    return out


def loop_latency(policy, seconds: float):
    from telegate_jax import robot
    from telegate_jax.teleop import loop, source

    t = np.arange(int(seconds * 50) + 1) / 50.0
    joints = np.tile(robot.DEFAULT_JOINT_POS, (len(t), 1))
    joints[:, robot.ARM_JOINTS] += 0.3 * np.sin(1.5 * t)[:, None]
    pos = np.stack([0.3 * t, 0 * t, robot.DEFAULT_ROOT_HEIGHT + 0 * t], -1)
    quat = np.tile([1.0, 0, 0, 0], (len(t), 1))
    tl = loop.TeleopLoop(policy, source.FileSource(pos, quat, joints),
                         loop.LoopConfig(live_every=0, realtime=True))
    tl.run()
    return tl.log["latency"], tl.log["tick"]


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="back-to-back steps per row")
    ap.add_argument("--paced", type=int, default=500, help="steps paced at 50 Hz")
    ap.add_argument("--loop-seconds", type=float, default=10.0, help="teleop loop length (real time)")
    ap.add_argument("--out", default=None, help="also write the markdown table here")
    ap.add_argument("--make-export", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.make_export:
        make_export(args.make_export)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, __file__, "--make-export", tmp], check=True)
        from telegate_jax import deploy

        policy = deploy.load_policy(tmp)
    rng = np.random.default_rng(1)
    inputs = [(rng.normal(size=96).astype(np.float32), rng.normal(size=70).astype(np.float32),
               rng.normal(size=(5, 70)).astype(np.float32)) for _ in range(args.steps)]
    warm = inputs[:50]
    rows = []
    deploy.limit_blas_threads(os.cpu_count() or 1)
    time_calls(policy.act, warm)
    rows.append(("gate + chosen expert, OpenBLAS on all cores", pct(time_calls(policy.act, inputs))))
    deploy.limit_blas_threads(1)
    time_calls(policy.act, warm)
    rows.insert(0, ("gate + chosen expert (`Policy.act`), back to back", pct(time_calls(policy.act, inputs))))
    rows.insert(1, ("gate + chosen expert, paced at 50 Hz",
                    pct(time_calls(policy.act, inputs[:args.paced], paced_dt=0.02))))
    every = lambda o, m, h: [e(o, m, h) for e in policy.experts]  # noqa: E731
    rows.append((f"all {policy.num_experts} experts (comparison)", pct(time_calls(every, inputs[:500]))))
    lat, tick = loop_latency(policy, args.loop_seconds)
    rows.append(("teleop loop at 50 Hz: frame -> PD target (FK, history, obs, policy)", pct(lat)))
    rows.append(("teleop loop at 50 Hz: whole tick incl. 10 PD substeps at 500 Hz", pct(tick)))
    chosen = pct(time_calls(policy.act, inputs))[1]  # the target row, measured once more at the end
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    lines = [f"Machine: {cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
             f"numpy {np.__version__}; load average during the run {load[0]:.1f} / {load[1]:.1f} "
             f"(1 / 5 min)",
             f"Policy: gated, {policy.num_experts} experts, random weights, paper-sized networks",
             "", "| step (one 50 Hz tick) | p50 ms | p99 ms | max ms |", "|---|---:|---:|---:|"]
    lines += [f"| {name} | {p50:.3f} | {p99:.3f} | {mx:.3f} |" for name, (p50, p99, mx) in rows]
    target = rows[0][1][1]
    lines += ["", f"Target p99 <= 2 ms for `Policy.act`: {'met' if target <= 2.0 else 'NOT met'} "
                  f"(p99 {target:.3f} ms; again at the end: {chosen:.3f} ms)"]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
