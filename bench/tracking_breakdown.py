"""Where an exported expert's tracking error sits: per tracked body and per joint, for
each clip group. The policy replays synthetic clips of a seed it never saw in the numpy
teleop loop (CPU MuJoCo, the export's physics step and PD law), as `telegate_jax.teleop`
runs it.

    python bench/tracking_breakdown.py [--policy models/walk_run] [--minutes 3]
        [--seed 7] [--categories walk run] [--json FILE]

Per tracked body: the mean pelvis-frame position error (the teleop report's
`per_body_mm`). Per joint, over the clips the robot never failed (a fall is no swing):
the reference's and the robot's swing (standard deviation within a clip), the mean signed
offset (robot - reference), the mean absolute error, and the swing's shape with each
clip's offset removed: its error unshifted, the reference shift (within +-0.2 s, positive
when the robot trails) that matches it best, the error there and the swing's gain at that
shift (least squares: 1 tracks the amplitude, 0.5 swings half as far), these three only
where the reference swings at least 2 degrees; and the policy's residual (PD target -
reference, at most alpha by the actor's tanh): its 95th percentile and the share of ticks
at 90 % of alpha or more. An offset is a posture bias, a lag is timing, a gain below 1 a
swing the robot cuts short, and a residual at its bound a correction the policy cannot
make larger. It asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from telegate_jax import deploy, robot
from telegate_jax.motion import formats
from telegate_jax.motion.synth import generate_library
from telegate_jax.teleop import loop, source

MODEL = Path(__file__).resolve().parents[1] / "models" / "walk_run"
MIN_SWING_DEG = 2.0  # below this reference swing, a lag and a gain mean nothing


class RecordingLoop(loop.TeleopLoop):
    """The teleop loop, keeping the robot's and the reference's joint positions of every
    tick the way the loop compares them (the robot after the previous tick's physics),
    and each tick's residual (its PD target - its reference)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.joint_pairs = []
        self.residuals = []

    def tick(self, now: float):
        robot_q, placed = self.sim.data.qpos[7:].copy(), self.placed
        super().tick(now)
        if placed:
            self.joint_pairs.append((robot_q, self.ref_qpos[7:].copy()))
        if self.placed:
            self.residuals.append(self.prev_target - self.ref_qpos[7:])


def swing_stats(robot_q: list, ref_q: list, max_shift: int) -> dict:
    """Per-joint statistics over clips, each a (T, J) pair of robot and reference joint
    positions; clips of at most 2 max_shift frames only enter the unshifted figures."""
    both = [(np.asarray(a, np.float64), np.asarray(b, np.float64)) for a, b in zip(robot_q, ref_q)]
    diff = np.concatenate([a - b for a, b in both])
    out = {"ref_std": np.mean([b.std(0) for _, b in both], 0),
           "robot_std": np.mean([a.std(0) for a, _ in both], 0),
           "offset": diff.mean(0), "abs_error": np.abs(diff).mean(0)}
    long = [(a, b) for a, b in both if len(a) > 2 * max_shift]
    shifts = np.arange(-max_shift, max_shift + 1)
    err, gain = [], []
    for k in shifts:  # robot[i] against ref[i - k], each clip's own mean removed
        pairs = [(a[max_shift:len(a) - max_shift], b[max_shift - k:len(b) - max_shift - k]) for a, b in long]
        pairs = [(a - a.mean(0), b - b.mean(0)) for a, b in pairs]
        err.append(np.concatenate([np.abs(a - b) for a, b in pairs]).mean(0))
        num, den = sum((a * b).sum(0) for a, b in pairs), sum((b * b).sum(0) for _, b in pairs)
        gain.append(num / np.maximum(den, 1e-12))
    err, gain = np.array(err), np.array(gain)
    best = err.argmin(0)
    cols = np.arange(err.shape[1])
    out.update(shape_error=err[max_shift], lag=shifts[best], error_at_lag=err[best, cols],
               gain_at_lag=gain[best, cols])
    return out


def residual_stats(residuals, alpha: float) -> dict:
    """Per joint over (T, J) residuals: the 95th percentile of |residual| and the share of
    ticks at 90 % of the bound alpha or more (the actor's tanh never reaches alpha)."""
    r = np.abs(np.asarray(residuals, np.float64))
    return {"residual_p95": np.percentile(r, 95, axis=0), "at_bound": (r >= 0.9 * alpha).mean(0)}


def replay(policy, clip) -> dict:
    src = source.FileSource(clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps, clip.name)
    teleop = RecordingLoop(policy, src, loop.LoopConfig(live_every=0.0))
    tracking = teleop.run()["tracking"]
    robot_q, ref_q = (np.array(x) for x in zip(*teleop.joint_pairs))
    return {"clip": clip.name, "group": clip.name.split("_")[0], "seconds": tracking["ticks"] * teleop.dt,
            "failed_at_s": tracking["failed_at_s"], "per_body_mm": tracking["per_body_mm"],
            "robot_q": robot_q, "ref_q": ref_q, "residual": np.array(teleop.residuals),
            "alpha": policy.alpha, "dt": teleop.dt}


def group_tables(rows: list, max_lag_s: float = loop.MAX_LAG_S) -> dict:
    """{group: {"clips", "failed", "per_body_mm", "joints"}} for each clip group and "all"."""
    tables = {}
    for group in sorted({r["group"] for r in rows}) + ["all"]:
        part = [r for r in rows if group == "all" or r["group"] == group]
        ok = [r for r in part if r["failed_at_s"] is None]
        weights = [r["seconds"] for r in part]
        per_body = {b: float(np.average([r["per_body_mm"][b] for r in part], weights=weights))
                    for b in part[0]["per_body_mm"]}
        joints = None
        if ok:
            dt = ok[0]["dt"]
            stats = swing_stats([r["robot_q"] for r in ok], [r["ref_q"] for r in ok],
                                int(round(max_lag_s / dt)))
            stats.update(residual_stats(np.concatenate([r["residual"] for r in ok]), ok[0]["alpha"]))
            joints = {name: {k: float(v[j]) for k, v in stats.items()}
                      for j, name in enumerate(robot.JOINT_NAMES)}
            for v in joints.values():
                v["lag_ms"] = v.pop("lag") * dt * 1e3
        tables[group] = {"clips": len(part), "failed": len(part) - len(ok), "per_body_mm": per_body,
                         "joints": joints}
    return tables


def print_tables(tables: dict) -> None:
    groups = list(tables)
    print("mean tracked-body error (mm, pelvis frame), clips failed by the env rule")
    print("| body | " + " | ".join(groups) + " |\n|---|" + "---:|" * len(groups))
    for body in tables[groups[0]]["per_body_mm"]:
        print(f"| {body} | " + " | ".join(f"{tables[g]['per_body_mm'][body]:.1f}" for g in groups) + " |")
    failed = (f"{tables[g]['failed']} / {tables[g]['clips']}" for g in groups)
    print("| clips failed | " + " | ".join(failed) + " |")
    deg = np.degrees
    for group in groups:
        joints = tables[group]["joints"]
        if joints is None:
            continue
        print(f"\n{group}: per joint (deg), the clips the robot never failed; the swing's shape with "
              "each clip's offset removed")
        print("| joint | reference swing | robot swing | offset | abs error | shape error unshifted | "
              "lag (ms) | shape error at the lag | gain at the lag | residual p95 | ticks at the bound |")
        print("|---|" + "---:|" * 10)
        for name, v in joints.items():
            swings = deg(v["ref_std"]) >= MIN_SWING_DEG
            lagged = (f"{v['lag_ms']:+.0f} | {deg(v['error_at_lag']):.2f} | {v['gain_at_lag']:.2f}"
                      if swings else "- | - | -")
            print(f"| {name.removesuffix('_joint')} | {deg(v['ref_std']):.1f} | {deg(v['robot_std']):.1f} | "
                  f"{deg(v['offset']):+.2f} | {deg(v['abs_error']):.2f} | {deg(v['shape_error']):.2f} | "
                  f"{lagged} | {deg(v['residual_p95']):.1f} | {100 * v['at_bound']:.1f} % |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/tracking_breakdown.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default=str(MODEL), help="an export folder (policy.json + policy.npz)")
    p.add_argument("--minutes", type=float, default=3.0, help="synthetic motion to replay")
    p.add_argument("--seed", type=int, default=7, help="library seed (the shipped expert trained on 0)")
    p.add_argument("--categories", nargs="+", default=["walk", "run"])
    p.add_argument("--json")
    args = p.parse_args(argv)
    policy = deploy.load_policy(args.policy)
    with tempfile.TemporaryDirectory() as tmp:
        generate_library(tmp, minutes=args.minutes, seed=args.seed, categories=args.categories, workers=1)
        clips = [formats.load_clip(f) for f in sorted(Path(tmp).glob("*.npz"))]
    if not clips:
        p.error(f"--minutes {args.minutes} made no clip")
    rows = [replay(policy, clip) for clip in clips]
    print(f"{len(clips)} clips ({sum(r['seconds'] for r in rows):.0f} s), policy {Path(args.policy).name}\n")
    tables = group_tables(rows)
    print_tables(tables)
    if args.json:
        Path(args.json).write_text(json.dumps(tables, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
