"""`python -m telegate_jax.motion`: inspect, convert, check and generate G1 motions.

    info PATH...                 per-clip table (format, fps, frames, seconds, category,
                                 lowest geom above the floor, stance-foot slide, max joint
                                 speed, limit violations, problems) and a summary row
    convert IN OUT               to a 50 Hz npz (or .csv); --keep-fps keeps the rate
    check-fk CLIP REF.npz        our FK of CLIP against REF's body_pos_w, compared at REF's
                                 frame rate without resampling; last line: the max error (m)
    plot CLIP --out x.png        joint angles and root height over time
    synth --out DIR              the synthetic library (all six categories)
    contact-sheet DIR --out x.png  a few rendered frames per category

Errors in input files print one line naming the file and field and exit with status 2.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

from telegate_jax.gl import configure_offscreen

configure_offscreen()  # before mujoco is imported: contact-sheet renders offscreen

import numpy as np  # noqa: E402

from telegate_jax import console, robot  # noqa: E402
from telegate_jax.motion import checks, formats, library  # noqa: E402
from telegate_jax.motion.formats import MotionFormatError  # noqa: E402


def progress_printer(label: str):
    """A stderr progress bar with rate and ETA (in a log: a line every 5 s at most)."""
    start = time.monotonic()
    line = console.ProgressLine(sys.stderr, min_interval_s=5.0)

    def show(done, total, name=""):
        elapsed = time.monotonic() - start
        eta = elapsed / done * (total - done) if done else 0.0
        bar = "#" * int(30 * done / max(total, 1))
        line.show(f"{label} [{bar:<30}] {done}/{total} {elapsed:5.1f}s "
                  f"eta {eta:5.1f}s {name[:24]:<24}", final=done >= total)

    return show


def _fmt(x, scale=1.0, digits=1):
    return "-" if not np.isfinite(x) else f"{x * scale:.{digits}f}"


def cmd_info(args) -> int:
    files = formats.list_motion_files(args.paths)
    files = [f for f in files if not library.is_library_file(f)]
    if not files:
        raise MotionFormatError(", ".join(args.paths), "files", "no motion files found")
    header = (f"{'clip':<28} {'format':<24} {'fps':>5} {'frames':>6} {'sec':>6} {'category':<13} "
              f"{'min z cm':>8} {'slide cm/s':>10} {'qd leg':>6} {'qd arm':>6} {'lim':>5}  problems")
    print(header)
    print("-" * len(header))
    manifests, reports, failed = {}, [], 0
    start = time.monotonic()
    for f in files:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", formats.JointLimitWarning)  # counted in the table
            clip = formats.load_clip(f, fps=args.fps)
        try:
            category = library.resolve_category(f, clip, manifests)
        except MotionFormatError:
            category = "?"
        rep = checks.analyse(clip)
        reports.append((rep, category))
        problems = rep.problems()
        failed += bool(problems)
        fps_text = f"{clip.source_fps:g}"
        print(f"{clip.name[:28]:<28} {clip.source_format[:24]:<24} {fps_text:>5} {rep.frames:>6} "
              f"{rep.seconds:>6.1f} {category:<13} {_fmt(rep.min_height, 100):>8} "
              f"{_fmt(rep.slide_median, 100)}/{_fmt(rep.slide_p95, 100):<5} "
              f"{rep.max_leg_speed:>6.1f} {rep.max_arm_speed:>6.1f} {rep.limit_violations:>5}  "
              f"{'; '.join(problems) or 'ok'}")
    seconds = sum(r.seconds for r, _ in reports)
    slides = np.array([r.slide_median for r, _ in reports])
    print("-" * len(header))
    cats = sorted({c for _, c in reports})
    print(f"{len(reports)} clips, {seconds:.1f} s ({seconds / 60:.1f} min) at 50 Hz; categories "
          f"{', '.join(cats)}; lowest {min(r.min_height for r, _ in reports) * 100:.1f} cm; "
          f"median slide {np.nanmedian(slides) * 100 if np.isfinite(slides).any() else 0:.1f} cm/s; "
          f"max leg/arm speed {max(r.max_leg_speed for r, _ in reports):.1f}/"
          f"{max(r.max_arm_speed for r, _ in reports):.1f} rad/s; "
          f"{sum(r.limit_violations for r, _ in reports)} limit violations; "
          f"{failed} clips outside the synthetic-library bounds; {time.monotonic() - start:.1f} s")
    return 0


def cmd_convert(args) -> int:
    clip = formats.load_clip(args.input, fps=args.fps, fps_out=None if args.keep_fps else 50.0)
    out = Path(args.output)
    if out.suffix == ".csv":
        formats.write_csv(clip, out, overwrite=args.force)
    elif out.suffix == ".npz":
        formats.write_npz(clip, out, overwrite=args.force)
    else:
        raise MotionFormatError(out, "format", "output must end in .npz or .csv")
    print(f"wrote {out}: {clip.num_frames} frames at {clip.fps:g} fps ({clip.seconds:.2f} s)")
    return 0


def cmd_check_fk(args) -> int:
    ref = formats._open_npz(args.reference)
    for key in ("fps", "body_pos_w"):
        if key not in ref:
            raise MotionFormatError(args.reference, key, "missing")
    if "joint_pos" in ref and np.asarray(ref["joint_pos"]).reshape(len(ref["joint_pos"]), -1).shape[1] \
            != robot.NUM_JOINTS:
        raise MotionFormatError(args.reference, "joint_pos", f"DoF count: expected {robot.NUM_JOINTS}, "
                                                            f"got {np.shape(ref['joint_pos'])}")
    ref_fps = float(ref["fps"].reshape(-1)[0])
    clip = formats.load_clip(args.clip, fps=args.fps or ref_fps, fps_out=None)
    if abs(clip.fps - ref_fps) > 1e-6:
        raise MotionFormatError(args.clip, "fps", f"{clip.fps:g} differs from the reference's "
                                                  f"{ref_fps:g}")
    body_ref = np.asarray(ref["body_pos_w"], np.float64)
    if body_ref.ndim != 3 or body_ref.shape[1:] != (robot.NUM_BODIES, 3):
        raise MotionFormatError(args.reference, "body_pos_w", f"expected (T, 30, 3), got "
                                                              f"{body_ref.shape}")
    if "body_names" in ref:
        names = [str(n) for n in ref["body_names"]]
        missing = [n for n in robot.BODY_NAMES if n not in names]
        if missing:
            raise MotionFormatError(args.reference, "body_names", f"lacks {missing[:3]}")
        body_ref = body_ref[:, [names.index(n) for n in robot.BODY_NAMES]]
    T = min(len(body_ref), clip.num_frames)
    err = np.linalg.norm(clip.body_pos_w[:T] - body_ref[:T], axis=-1)  # (T, 30)
    print(f"compared {T} frames at {ref_fps:g} fps (clip {clip.num_frames}, reference "
          f"{len(body_ref)} frames)")
    for b in np.argsort(-err.max(0))[:5]:
        print(f"  {robot.BODY_NAMES[b]:<28} max {err[:, b].max():.3e} m  mean {err[:, b].mean():.3e} m")
    print(f"max body position error: {err.max():.3e} m")
    return 0


def cmd_plot(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clip = formats.load_clip(args.clip, fps=args.fps)
    t = np.arange(clip.num_frames) / clip.fps
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    groups = [("legs", robot.LEG_JOINTS), ("waist", robot.WAIST_JOINTS),
              ("arms", robot.ARM_JOINTS)]
    for ax, (title, idx) in zip(axes[:3], groups, strict=True):
        for j in idx:
            ax.plot(t, clip.joint_pos[:, j], lw=0.9,
                    label=robot.JOINT_NAMES[j].replace("_joint", ""))
        ax.set_ylabel(f"{title} (rad)")
        ax.legend(fontsize=6, ncol=4, loc="upper right")
        ax.grid(alpha=0.3)
    axes[3].plot(t, clip.root_pos[:, 2], color="k", label="pelvis height")
    feet = clip.body_pos_w[:, robot.FEET, 2] + robot.SOLE_OFFSET[2]
    axes[3].plot(t, feet[:, 0], lw=0.8, label="left sole (approx.)")
    axes[3].plot(t, feet[:, 1], lw=0.8, label="right sole (approx.)")
    axes[3].set_ylabel("height (m)")
    axes[3].set_xlabel("time (s)")
    axes[3].legend(fontsize=7)
    axes[3].grid(alpha=0.3)
    fig.suptitle(f"{clip.name} ({clip.category or 'no category'}, {clip.seconds:.1f} s at 50 Hz)")
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    return 0


def cmd_synth(args) -> int:
    from telegate_jax.motion import synth

    cats = args.categories.split(",") if args.categories else None
    for c in cats or []:
        robot.category_index(c)
    start = time.monotonic()
    manifest = synth.generate_library(args.out, minutes=args.minutes, seed=args.seed,
                                      categories=cats, overwrite=args.force,
                                      progress=progress_printer("synth"), version=args.version)
    clips = manifest["clips"]
    total = sum(c["seconds"] for c in clips.values())
    print(f"wrote {len(clips)} clips ({total:.0f} s) to {args.out} in "
          f"{time.monotonic() - start:.1f} s")
    return 0


def cmd_contact_sheet(args) -> int:
    from telegate_jax.motion.synth.contact_sheet import contact_sheet

    out = contact_sheet(args.path, args.out, frames_per_clip=args.frames)
    print(f"wrote {out or args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m telegate_jax.motion", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    fps_help = "frame rate of CSV input without a sidecar (default: 30, with a warning)"

    s = sub.add_parser("info", help="per-clip statistics and plausibility checks")
    s.add_argument("paths", nargs="+")
    s.add_argument("--fps", type=float, help=fps_help)
    s.set_defaults(func=cmd_info)

    s = sub.add_parser("convert", help="convert to a 50 Hz npz or csv")
    s.add_argument("input")
    s.add_argument("output")
    s.add_argument("--fps", type=float, help=fps_help)
    s.add_argument("--keep-fps", action="store_true", help="do not resample to 50 Hz")
    s.add_argument("--force", action="store_true", help="overwrite an existing output")
    s.set_defaults(func=cmd_convert)

    s = sub.add_parser("check-fk", help="compare our forward kinematics with a reference npz")
    s.add_argument("clip")
    s.add_argument("reference")
    s.add_argument("--fps", type=float, help="clip frame rate (default: the reference's fps)")
    s.set_defaults(func=cmd_check_fk)

    s = sub.add_parser("plot", help="joint angles and root height over time")
    s.add_argument("clip")
    s.add_argument("--out", required=True)
    s.add_argument("--fps", type=float, help=fps_help)
    s.set_defaults(func=cmd_plot)

    s = sub.add_parser("synth", help="generate the synthetic motion library")
    s.add_argument("--out", required=True)
    s.add_argument("--minutes", type=float, default=6.0)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--categories", help=f"comma-separated subset of {','.join(robot.CATEGORIES)}")
    s.add_argument("--force", action="store_true", help="overwrite existing clips")
    s.add_argument("--version", type=int, default=1,
                   help="the generator's version: 1 (default) or 2 (runs at 2.0-2.8 m/s, shorter stances)")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("contact-sheet", help="render a few frames per category to one PNG")
    s.add_argument("path")
    s.add_argument("--out", required=True)
    s.add_argument("--frames", type=int, default=4)
    s.set_defaults(func=cmd_contact_sheet)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (MotionFormatError, FileExistsError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
