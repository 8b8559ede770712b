"""Where the walk_run expert's run error comes from: the synthetic runs by commanded speed.

    python bench/run_speed.py [--minutes 4] [--seed 7] [--version 1] [--bins 2.5 2.9 3.3]
        [--policy models/walk_run] [--json FILE]

Generates the run clips of one synthetic library (seed 7 by default: clips the shipped
expert never saw) and, per bin of the commanded speed: the shipped expert's replay in the
numpy teleop loop (`solver_quality.replay`, the scene's solver: mean tracked-body error,
clips failed by the env's rule), what the references ask of the robot
(`reference_effort`: the share of frames over the motor limit at the knee and ankle pitch,
the hip pitch's PD residual over alpha = 1) and the references' own kinks (99th percentile
of the second differences; "glitch frames": pelvis second difference over 20 mm, where a
ballistic flight gives 3.9). It asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import mujoco
import numpy as np

from telegate_jax import deploy, robot
from telegate_jax.motion import formats
from telegate_jax.motion.synth import generate_library
from telegate_jax.motion.synth.library import VERSION, VERSIONS

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reference_effort as effort  # noqa: E402  (inverse dynamics, kinks)
import solver_quality  # noqa: E402  (the numpy teleop replay)

GLITCH_MM = 20.0
JOINTS = {n.removesuffix("_joint"): j for j, n in enumerate(robot.JOINT_NAMES)}


def run_clips(minutes: float, seed: int, version: int):
    """(clips, commanded speed per clip name) of the library's run category."""
    with tempfile.TemporaryDirectory() as tmp:
        manifest = generate_library(tmp, minutes=minutes, seed=seed, categories=["run"],
                                    workers=1, version=version)
        clips = [formats.load_clip(f) for f in sorted(Path(tmp).glob("*.npz"))]
    return clips, {Path(k).stem: v["params"]["speed"] for k, v in manifest["clips"].items()}


def glitch_frames(clip) -> int:
    return int((np.linalg.norm(np.diff(clip.root_pos, 2, axis=0), axis=1) > GLITCH_MM / 1e3).sum())


def bin_row(clips, replays, efforts, weight) -> dict:
    stats = effort.effort_stats(efforts, 1.0, weight)
    both = lambda key, name: float(np.mean([stats[key][JOINTS[f"{s}_{name}"]]  # noqa: E731
                                            for s in ("left", "right")]))
    return {"clips": len(clips), "body_mm": float(np.mean([r["body_mm"] for r in replays])),
            "failed": sum(r["failed_at_s"] is not None for r in replays),
            "knee_over_limit": both("over_limit", "knee"),
            "ankle_pitch_over_limit": both("over_limit", "ankle_pitch"),
            "hip_pitch_over_alpha": both("over_alpha", "hip_pitch"),
            "glitch_clips": sum(glitch_frames(c) > 0 for c in clips),
            "kinks": effort.kink_stats(clips)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/run_speed.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=4.0, help="synthetic runs to generate")
    p.add_argument("--seed", type=int, default=7, help="library seed (training used 0)")
    p.add_argument("--version", type=int, default=VERSION,
                   help=f"the synthetic generator's version, one of {VERSIONS}")
    p.add_argument("--bins", type=float, nargs="*", default=[2.5, 2.9, 3.3],
                   help="commanded-speed bin edges (m/s)")
    p.add_argument("--policy", default=str(solver_quality.MODEL))
    p.add_argument("--json")
    args = p.parse_args(argv)
    policy = deploy.load_policy(args.policy)
    clips, speeds = run_clips(args.minutes, args.seed, args.version)
    model = effort.scene_model()
    weight = float(mujoco.mj_getTotalmass(model)) * -model.opt.gravity[2]
    cap = int(model.opt.iterations)
    replays = {c.name: solver_quality.replay(policy, c, cap) for c in clips}
    efforts = {c.name: effort.clip_effort(model, c, 1.0, 0.02) for c in clips}
    edges = [-np.inf, *sorted(args.bins), np.inf]
    rows = {}
    for lo, hi in zip(edges[:-1], edges[1:]):
        part = [c for c in clips if lo <= speeds[c.name] < hi]
        if part:
            label = f"{max(lo, 0):g}-{hi:g}" if np.isfinite(hi) else f">= {lo:g}"
            rows[label] = bin_row(part, [replays[c.name] for c in part],
                                  [efforts[c.name] for c in part], weight)
    rows["all"] = bin_row(clips, list(replays.values()), list(efforts.values()), weight)
    print(f"{len(clips)} runs ({sum(c.seconds for c in clips):.0f} s), seed {args.seed}, "
          f"generator v{args.version}, policy {Path(args.policy).name}\n")
    print("| speed (m/s) | clips | body error (mm) | failed | knee / ankle pitch over the motor "
          "limit | hip pitch residual over α = 1 | clips with glitches | kink p99 hip / knee "
          "(deg), pelvis (mm) |\n|---|---:|---:|---:|---:|---:|---:|---:|")
    for label, r in rows.items():
        k = r["kinks"]
        print(f"| {label} | {r['clips']} | {r['body_mm']:.1f} | {r['failed']} | "
              f"{100 * r['knee_over_limit']:.1f} / {100 * r['ankle_pitch_over_limit']:.1f} % | "
              f"{100 * r['hip_pitch_over_alpha']:.1f} % | {r['glitch_clips']} | "
              f"{k['hip_pitch_deg']:.1f} / {k['knee_deg']:.1f}, {k['pelvis_mm']:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "clips": [
            replays[c.name] | {"speed": speeds[c.name], "glitch_frames": glitch_frames(c)}
            for c in clips]}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
