"""Does a smaller solver cap hurt tracking? The shipped walk_run expert replays synthetic
walks and runs it never saw in the numpy teleop loop (CPU MuJoCo, the export's physics
step and PD law) with `opt.iterations` (Newton) capped at each of `--caps`, then with
`opt.ls_iterations` (the line search inside each Newton iteration) capped at each of
`--ls-caps` under the scene's Newton cap. `--policy models/dance_fight --motions DIR`
replays a folder of clip files instead (any format `telegate_jax.motion` reads; `--fps`
for CSVs), e.g. the G1 Moves clips that expert trained on.

    python bench/solver_quality.py [--caps 4 3 2 1] [--ls-caps 8 4 2] [--minutes 1.0]
        [--seed 7] [--version 1] [--policy DIR] [--motions DIR [--fps F]] [--json FILE]

Why: under `vmap`, MJX's solver loop runs until the slowest env of the batch converged,
so per-env randomised models pay the cap (4) where identical robots stop after ~2
(`bench/solver_iterations.py`); a smaller cap is that cost's cheapest cure if tracking
holds. The line search is a fixed-length scan whose every step runs under `vmap` (its
`cond` becomes a select), so a batch always pays `ls_iterations` of them per Newton
iteration. This measures the tracking side only (mean tracked-body error, failures by the
env's rule) and, per clip group, the tracking lag (the teleop report's: the reference
shift that matches the robot best, positive when the robot trails it) with the error left
at that shift; the speed side is a GPU measurement. It asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from telegate_jax import deploy
from telegate_jax.motion import formats
from telegate_jax.motion.synth import generate_library
from telegate_jax.motion.synth.library import VERSION, VERSIONS
from telegate_jax.teleop import loop, source

MODEL = Path(__file__).resolve().parents[1] / "models" / "walk_run"


def replay(policy, clip, cap: int, ls_cap: int | None = None) -> dict:
    """One clip with the Newton cap `cap` and the line-search cap `ls_cap` (None: the scene's)."""
    src = source.FileSource(clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps, clip.name)
    teleop = loop.TeleopLoop(policy, src, loop.LoopConfig(live_every=0.0))
    teleop.sim.model.opt.iterations = cap
    if ls_cap is not None:
        teleop.sim.model.opt.ls_iterations = ls_cap
    ls_cap = int(teleop.sim.model.opt.ls_iterations)
    t0 = time.perf_counter()
    report = teleop.run()
    tracking = report["tracking"]
    return {"clip": clip.name, "cap": cap, "ls_cap": ls_cap, "seconds": tracking["ticks"] / 50.0,
            "body_mm": tracking["body_pos_mm"]["mean"], "failed_at_s": tracking["failed_at_s"],
            "lag_ms": tracking["lag_s"] * 1e3, "at_lag_mm": tracking["lag_window_mm"]["at_lag"],
            "unshifted_mm": tracking["lag_window_mm"]["unshifted"],
            "wall_s": time.perf_counter() - t0}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/solver_quality.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--caps", type=int, nargs="+", default=[4, 3, 2, 1], help="Newton caps")
    p.add_argument("--ls-caps", type=int, nargs="*", default=[],
                   help="line-search caps, each under the scene's Newton cap")
    p.add_argument("--minutes", type=float, default=1.0, help="synthetic walk + run to replay")
    p.add_argument("--seed", type=int, default=7, help="library seed (training used 0)")
    p.add_argument("--policy", default=str(MODEL))
    p.add_argument("--version", type=int, default=VERSION,
                   help=f"the synthetic generator's version, one of {VERSIONS}")
    p.add_argument("--motions", help="a folder of clips to replay instead of synthetic walks and runs")
    p.add_argument("--fps", type=float, default=None, help="the CSV clips' frame rate (with --motions)")
    p.add_argument("--json")
    args = p.parse_args(argv)
    policy = deploy.load_policy(args.policy)
    if args.motions:
        clips = [formats.load_clip(f, fps=args.fps) for f in formats.list_motion_files([args.motions])]
    else:
        with tempfile.TemporaryDirectory() as tmp:
            generate_library(tmp, minutes=args.minutes, seed=args.seed, categories=["walk", "run"],
                             workers=1, version=args.version)
            clips = [formats.load_clip(f) for f in sorted(Path(tmp).glob("*.npz"))]
    scene_cap = loop.Simulator(policy.meta).model.opt.iterations
    variants = [(cap, None) for cap in args.caps] + [(scene_cap, ls) for ls in args.ls_caps]
    rows = [replay(policy, clip, cap, ls) for cap, ls in variants for clip in clips]
    print(f"{len(clips)} clips ({sum(c.joint_pos.shape[0] / c.fps for c in clips):.0f} s), "
          f"policy {Path(args.policy).name}")
    print("| Newton cap | line-search cap | clips | mean tracked-body error (mm) | clips failed | "
          "lag (ms) | error unshifted -> at the lag (mm, lag window) | replay wall (s) |")
    print("|---:|---:|---|---:|---:|---:|---:|---:|")
    for i in range(len(variants)):
        mine = rows[i * len(clips):(i + 1) * len(clips)]
        groups = sorted({r["clip"].split("_")[0] for r in mine})
        for group in groups + ["all"]:
            part = [r for r in mine if group == "all" or r["clip"].split("_")[0] == group]
            mean = lambda k, part=part: np.average([r[k] for r in part],  # noqa: E731
                                                   weights=[r["seconds"] for r in part])
            failed = sum(r["failed_at_s"] is not None for r in part)
            print(f"| {mine[0]['cap']} | {mine[0]['ls_cap']} | {group} | {mean('body_mm'):.1f} | "
                  f"{failed} / {len(part)} | {mean('lag_ms'):.0f} | {mean('unshifted_mm'):.1f} -> "
                  f"{mean('at_lag_mm'):.1f} | "
                  f"{sum(r['wall_s'] for r in part):.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
