"""python -m telegate_jax.teleop --policy DIR --source file:CLIP|udp://HOST:PORT [options]

Runs the exported policy in the closed loop in CPU MuJoCo and prints a live line per
second and a final report (latency, packets, tracking error, experts). See
telegate_jax.teleop.loop for what each number means.
"""

from __future__ import annotations

import argparse
import sys

from telegate_jax.gl import configure_offscreen


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m telegate_jax.teleop", description=__doc__.split("\n")[0])
    ap.add_argument("--policy", required=True, help="export folder (policy.json + policy.npz)")
    ap.add_argument("--source", required=True, help="file:CLIP (csv/pkl/npz) or udp://HOST:PORT")
    ap.add_argument("--fps", type=float, default=None, help="frame rate of a CSV clip without a sidecar")
    ap.add_argument("--realtime", action="store_true", help="pace a file replay on the wall clock "
                    "(UDP always runs in real time)")
    ap.add_argument("--duration", type=float, default=None, help="seconds (default: the clip's length; "
                    "UDP: until Ctrl-C)")
    ap.add_argument("--render", default=None, metavar="OUT.mp4", help="write a video of the run")
    ap.add_argument("--report", default=None, metavar="OUT.json", help="write the final report as JSON")
    ap.add_argument("--lowpass-hz", type=float, default=None, help="target filter cutoff (default: the "
                    "export's, 37.5; 0 turns it off)")
    ap.add_argument("--stale-ms", type=float, default=100.0, help="stream age that counts as stale")
    ap.add_argument("--hold-s", type=float, default=0.4, help="hold the last frame this long when stale")
    ap.add_argument("--blend-s", type=float, default=1.0, help="then blend to standing over this long")
    ap.add_argument("--allow-remote", action="store_true", help="allow a non-loopback UDP bind address")
    ap.add_argument("--quiet", action="store_true", help="no live lines")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.render:
        configure_offscreen()  # before mujoco is imported
    from telegate_jax import deploy
    from telegate_jax.teleop import loop, source

    deploy.limit_blas_threads(1)
    try:
        policy = deploy.load_policy(args.policy)
        src = source.parse_source(args.source, fps=args.fps, allow_remote=args.allow_remote)
    except (deploy.PolicyFormatError, ValueError, OSError) as exc:
        print(f"teleop: error: {exc}", file=sys.stderr)
        return 2
    cfg = loop.LoopConfig(realtime=args.realtime, duration=args.duration, stale_s=args.stale_ms / 1e3,
                          hold_s=args.hold_s, blend_s=args.blend_s, lowpass_hz=args.lowpass_hz,
                          live_every=0.0 if args.quiet else 1.0, render=args.render)
    where = getattr(src, "address", None)
    print(f"teleop: {policy.meta['kind']} policy, experts {list(policy.groups)}; source {args.source}"
          + (f" (listening on {where[0]}:{where[1]})" if where else ""), file=sys.stderr)
    try:
        report = loop.TeleopLoop(policy, src, cfg).run()
    except RuntimeError as exc:
        print(f"teleop: error: {exc}", file=sys.stderr)
        return 2
    print(loop.format_report(report))
    if args.report:
        loop.write_report(report, args.report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
