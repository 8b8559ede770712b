"""Which segments a trained expert fails, set against what their references ask of the
G1, and whether its actions reach their bound.

    python bench/failure_demand.py --run RUN [--motions PATH] [--batch 64] [--seed 0] [--json FILE]

1. Per segment, the training curriculum's failure rate (the checkpoint's EMA, %) against
   the reference's demand by floating-base inverse dynamics (`reference_effort.py`): the
   share of frames where a joint needs more than its motor's torque, the share where the
   PD residual a robot sitting on the reference would need, (tau + kd qd) / kp, exceeds
   alpha (the actor's tanh bound), and the 95th percentile of the base wrench the soles
   cannot supply (body weights). Spearman rank correlations over the segments.
2. The deterministic policy under the evaluation protocol (noise and randomisation on,
   pushes off, every segment from its first frame, one seed): per joint, the share of
   steps whose residual (PD target - reference) reaches 0.9 alpha, over all steps alive
   and over the last 0.5 s before each failure. A policy held back by alpha
   would sit at the bound there.
It asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).parent))
import reference_effort  # noqa: E402
from tracking_breakdown import residual_stats  # noqa: E402

from telegate_jax import robot  # noqa: E402
from telegate_jax.motion.kinematics import make_clip  # noqa: E402

PRE_FAILURE_STEPS = 25   # 0.5 s of 50 Hz control steps


def segment_demand(lib, alpha: float) -> dict:
    """Per segment of the library (arrays of length num_segments): over_torque, over_alpha
    (shares of its frames) and base_force_p95 (body weights)."""
    model = reference_effort.scene_model()
    weight = float(np.sum(model.body_mass)) * 9.81
    frames = {}
    for c, name in enumerate(lib.clip_names):
        sl = slice(int(lib.clip_start[c]), int(lib.clip_start[c] + lib.clip_length[c]))
        clip = make_clip(name, lib.root_pos[sl], lib.root_quat[sl], lib.joint_pos[sl], float(lib.fps))
        e = reference_effort.clip_effort(model, clip, 1.0, 0.02)
        residual = (e["tau"] + robot.KD * e["joint_vel"]) / robot.KP
        per = {"over_torque": (np.abs(e["tau"]) > robot.TORQUE_LIMITS).any(1),
               "over_alpha": (np.abs(residual) > alpha).any(1),
               "base_force": np.linalg.norm(e["base_force"], axis=1) / weight}
        # clip_effort covers the interior frames: repeat the end ones
        frames[c] = {k: np.concatenate([v[:1], v, v[-1:]]) for k, v in per.items()}
    out = {"over_torque": [], "over_alpha": [], "base_force_p95": []}
    for s in range(len(lib.seg_start)):
        c = int(lib.seg_clip[s])
        o, n = int(lib.seg_start[s] - lib.clip_start[c]), int(lib.seg_length[s])
        f = {k: v[o:o + n] for k, v in frames[c].items()}
        out["over_torque"].append(f["over_torque"].mean())
        out["over_alpha"].append(f["over_alpha"].mean())
        out["base_force_p95"].append(np.percentile(f["base_force"], 95))
    return {k: np.asarray(v) for k, v in out.items()}


def rank_correlations(failure_rate, demand: dict) -> dict:
    return {k: float(spearmanr(failure_rate, v).correlation) for k, v in demand.items()}


def bound_shares(residuals: list, failed_at: list, alpha: float) -> dict:
    """residuals: per episode (T_alive, 29) of PD target - reference; failed_at: the step
    of its failure or None. `tracking_breakdown.residual_stats` (the share of steps at 0.9
    alpha or more, the 95th percentile) over every step and over the last
    PRE_FAILURE_STEPS + 1 steps of each failed episode."""
    every = np.concatenate(residuals)
    pre = [r[max(0, t - PRE_FAILURE_STEPS):t + 1] for r, t in zip(residuals, failed_at) if t is not None]
    pre = np.concatenate(pre) if pre else np.full((1, every.shape[1]), np.nan)
    return {"all": residual_stats(every, alpha), "pre_failure": residual_stats(pre, alpha),
            "steps": len(every), "failures": sum(t is not None for t in failed_at)}


def policy_residuals(run, lib, batch: int, seed: int):
    """(residuals per episode while alive, failure step or None) of the run's
    deterministic policy on every segment, the evaluation protocol, one seed."""
    import jax

    from telegate_jax import evaluate

    compiled = {}
    env = evaluate.eval_env(run.cfg, compiled, library=lib)
    steps = evaluate.num_steps_for(lib, env.max_episode_steps)
    fn = evaluate.compile_rollout(env, run.agent, steps, compiled)
    params, lib_d = evaluate.eval_params(env, lib, evaluate.Settings()), lib.to_device()
    segments = np.arange(len(lib.seg_start), dtype=np.int32)
    residuals, failed_at = [], []
    for s0 in range(0, len(segments), batch):
        chunk = segments[s0:s0 + batch]
        padded = np.concatenate([chunk, np.repeat(chunk[-1:], batch - len(chunk))])
        keys = evaluate.env_keys([seed] * batch, padded)
        _, tr = fn(run.params, run.normalizer, params, lib_d, padded, keys, np.arange(batch, dtype=np.int32))
        tr = jax.device_get(tr)
        for i in range(len(chunk)):
            alive = np.asarray(tr["alive"][i])
            # a step's target was set on the reference frame before the step advanced it
            ref = lib.joint_pos[np.clip(np.asarray(tr["frame"][i]) - 1, 0, len(lib.joint_pos) - 1)]
            residuals.append((np.asarray(tr["q_target"][i]) - ref)[alive])
            f = np.flatnonzero(tr["failed_at"][i])
            failed_at.append(int(f[0]) if len(f) else None)
        print(f"  {s0 + len(chunk)}/{len(segments)} segments rolled out", file=sys.stderr, flush=True)
    return residuals, failed_at


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True)
    p.add_argument("--motions", nargs="+", help="the run's motions (default: those its config names)")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json")
    args = p.parse_args(argv)

    from telegate_jax.motion import library
    from telegate_jax.ppo import checkpoint
    from telegate_jax.stages import runs

    run = runs.load_run(args.run)
    lib = library.config_library(run.cfg, motions=args.motions)  # the run's groups, as training
    _, tree = checkpoint.load_tree(args.run)
    failure = np.asarray(tree["curriculum"]["failure_rate"])
    if len(failure) != len(lib.seg_start):
        p.error(f"{args.run} has {len(failure)} segments' failure rates; {args.motions} make "
                f"{len(lib.seg_start)} segments (not the motions it trained on?)")
    demand = segment_demand(lib, float(run.cfg.env.alpha))
    corr = rank_correlations(failure, demand)
    print(f"{len(failure)} segments; training failure rate (%) median {np.median(failure):.1f}, "
          f"{(failure >= 80).sum()} segments at 80 % or more")
    print("| reference demand | median | 90th pct | Spearman with the failure rate |\n|---|---:|---:|---:|")
    for k, v in demand.items():
        print(f"| {k} | {np.median(v):.3f} | {np.percentile(v, 90):.3f} | {corr[k]:.2f} |")

    residuals, failed_at = policy_residuals(run, lib, args.batch, args.seed)
    shares = bound_shares(residuals, failed_at, float(run.cfg.env.alpha))
    print(f"\npolicy, evaluation protocol, seed {args.seed}: {len(failed_at) - shares['failures']}/"
          f"{len(failed_at)} segments survived; share of steps with |residual| >= 0.9 alpha")
    print("| joint | all steps | last 0.5 s before a failure | p95 of |residual| (rad), all / last 0.5 s |\n"
          "|---|---:|---:|---:|")
    every, pre = shares["all"], shares["pre_failure"]
    for j in np.argsort(-np.nan_to_num(pre["at_bound"]))[:8]:
        print(f"| {robot.JOINT_NAMES[j]} | {every['at_bound'][j]:.3f} | {pre['at_bound'][j]:.3f} | "
              f"{every['residual_p95'][j]:.2f} / {pre['residual_p95'][j]:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"failure_rate": failure, "demand": demand, "spearman": corr, "bound_shares": shares,
             "joints": list(robot.JOINT_NAMES)}, default=lambda a: np.asarray(a).tolist()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
