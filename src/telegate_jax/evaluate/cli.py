"""The evaluation CLI, `python -m telegate_jax.evaluate` (its protocol and outputs: the
package docstring, `telegate_jax.evaluate`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from telegate_jax import jax_cache, robot
from telegate_jax.evaluate import __doc__ as evaluate_doc
from telegate_jax.evaluate.metrics import THRESHOLDS
from telegate_jax.evaluate.report import _fmt, write_report
from telegate_jax.evaluate.rollout import (
    DEFAULT_BATCH_CPU,
    DEFAULT_BATCH_GPU,
    EvaluationError,
    Settings,
    evaluate_run,
    limit_segments,
)
from telegate_jax.motion import library as lib_mod
from telegate_jax.motion.formats import MotionFormatError
from telegate_jax.motion.library import config_library, config_motion_paths
from telegate_jax.motion.synth import library as synth_library
from telegate_jax.stages.runs import load_run


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def _parser():
    p = _Parser(prog="python -m telegate_jax.evaluate", description=evaluate_doc.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", action="append", required=True, help="run folder (repeat for several)")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
    p.add_argument("--motions", nargs="+", default=None, help="motion files/folders or a library npz")
    p.add_argument("--fps", type=float, default=None, help="frame rate of CSV motions without a sidecar")
    p.add_argument("--category", choices=robot.CATEGORIES, default=None,
                   help="the category of every --motions file (instead of manifests, npz fields "
                        "and file names)")
    p.add_argument("--synth-version", type=int, default=None, choices=synth_library.VERSIONS,
                   help="evaluate on this version of the synthetic library (the runs' minutes, "
                        "seed and groups) instead of the runs' own motions: a run trained on "
                        "one generator version, scored on another's benchmark")
    p.add_argument("--seeds", type=int, default=4, help="seeds per segment: new randomisation and noise each")
    p.add_argument("--noise-scale", type=float, default=1.0, help="observation noise (0: off)")
    p.add_argument("--randomize-scale", type=float, default=1.0, help="domain randomisation (0: nominal)")
    p.add_argument("--pushes", action=argparse.BooleanOptionalAction, default=False,
                   help="random pushes during evaluation (default off)")
    p.add_argument("--batch", type=int, default=None,
                   help=f"parallel envs per chunk (default {DEFAULT_BATCH_GPU} on GPU, "
                        f"{DEFAULT_BATCH_CPU} on CPU)")
    p.add_argument("--limit", type=int, default=None,
                   help="at most this many segments per category, evenly spaced (a quick look)")
    p.add_argument("--out", default=None, help="report folder (default report/<run names>)")
    return p


def load_runs(paths, step):
    runs = []
    for p in paths:
        path = Path(p)
        if not path.is_dir():
            raise EvaluationError(f"{path}: no such run folder")
        try:
            runs.append(load_run(path, step))
        except (FileNotFoundError, ValueError, KeyError) as exc:
            raise EvaluationError(f"{path}: cannot load the run ({exc})") from None
    return runs


def _library(runs, motions, fps, category=None, synth_version=None):
    if motions and synth_version is not None:
        raise EvaluationError("--motions and --synth-version: name one (--synth-version picks "
                              "the synthetic library)")
    if motions:
        for m in motions:
            if not Path(m).exists():
                raise EvaluationError(f"{m}: no such motion file or folder")
        try:
            lib = lib_mod.load_motions(motions, fps=fps, category=category)
            return lib, " ".join(str(m) for m in motions)
        except (MotionFormatError, ValueError, OSError) as exc:
            raise EvaluationError(str(exc)) from None
    groups = set()
    for r in runs:
        g = [x for x in str(r.cfg.get("groups", "")).split(",") if x]
        if not g:
            groups = set()
            break
        groups |= set(g)
    cfg = runs[0].cfg.copy_and_resolve_references()
    cfg.groups = ",".join(sorted(groups, key=robot.EXPERT_GROUPS.index))
    # the motions the runs trained on, when they all name the same ones and these are here
    recorded = {str(r.cfg.get("motions", "")) for r in runs}
    paths = config_motion_paths(cfg)
    if synth_version is not None:
        with cfg.unlocked():             # a config from before the field has none
            cfg.motions, cfg.synth_version = "", synth_version
    elif len(recorded) == 1 and paths and all(Path(p).exists() for p in paths):
        try:
            lib = config_library(cfg)
        except (MotionFormatError, ValueError, OSError) as exc:
            raise EvaluationError(str(exc)) from None
        return lib, f"the runs' training motions ({' '.join(paths)}; groups {cfg.groups or 'all'})"
    if any(recorded) and synth_version is None:
        print("note: " + ("the runs trained on different motions" if len(recorded) > 1 else
                          f"the run's training motions are not here ({' '.join(paths)})")
              + "; evaluating on the synthetic library (--motions names others)", file=sys.stderr)
    cfg.motions = ""
    lib = config_library(cfg)
    return lib, (f"synthetic ({cfg.synth_minutes:g} min, seed {cfg.synth_seed}, generator "
                 f"v{cfg.get('synth_version', 1)}, groups {cfg.groups or 'all'})")


def _run_names(runs) -> list:
    names = [r.run_dir.name or str(r.run_dir) for r in runs]
    if len(set(names)) < len(names):
        names = [str(r.run_dir) for r in runs]
    return names


def main(argv=None, compiled: dict | None = None) -> int:
    args = _parser().parse_args(argv)
    jax_cache.enable()
    try:
        settings = Settings(seeds=args.seeds, noise_scale=args.noise_scale,
                            randomize_scale=args.randomize_scale, pushes=args.pushes,
                            batch=args.batch).validate()
        if args.limit is not None and args.limit < 1:
            raise EvaluationError(f"--limit {args.limit}: need at least 1")
        if args.fps is not None and not args.fps > 0:
            raise EvaluationError(f"--fps {args.fps}: must be > 0")
        runs = load_runs(args.run, args.step)
        library, motions_label = _library(runs, args.motions, args.fps, args.category,
                                          args.synth_version)
        segs = limit_segments(library, args.limit)
        names = _run_names(runs)
        out = Path(args.out or Path("report") / "+".join(Path(n).name for n in names))
        print(f"motions: {motions_label}: {library.num_clips} clips, {library.num_segments} segments "
              f"({len(segs)} evaluated), {library.num_frames / library.fps / 60:.1f} min", file=sys.stderr)
        results = {}
        for name, run in zip(names, runs):
            results[name] = evaluate_run(run, library, settings, compiled=compiled, segments=segs)
        protocol = {"motions": motions_label, "segments": int(len(segs)), "seeds": settings.seeds,
                    "noise_scale": settings.noise_scale, "randomize_scale": settings.randomize_scale,
                    "pushes": settings.pushes, "deterministic": True, "thresholds_m": list(THRESHOLDS),
                    "command": "python -m telegate_jax.evaluate " + " ".join(argv or sys.argv[1:])}
        written = write_report(results, protocol, out, library)
    except EvaluationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for name, r in results.items():
        o = r["summary"]["overall"]
        print(f"{name}: SR {100 * o['sr']['mean']:.1f}±{100 * o['sr']['std']:.1f}%  "
              f"E_mpjpe {_fmt(o['success']['mpjpe'], '{:.2f}', 1)} mm  "
              f"E_mpjae {_fmt(o['success']['mpjae'], '{:.3f}', 1)} rad  "
              f"E_plve {_fmt(o['success']['plve'], '{:.2f}', 1)} mm/frame  ({r['meta']['wall_s']:.0f} s)")
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
