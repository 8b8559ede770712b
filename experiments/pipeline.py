"""The whole TeleGate pipeline in one command: 4 experts -> gate -> evaluation -> export -> teleop.

    python experiments/pipeline.py --out runs/pipeline                # CPU-sized, synthetic library
    python experiments/pipeline.py --out runs/paper --paper --motions DATA   # paper sizes (GPU)

Each stage is one fresh process of the package's own CLI (printed before it runs, so any
stage can be re-run by hand); a stage whose run folder already holds a finished run is
skipped, so an interrupted pipeline continues where it stopped (`--force` starts over); an
evaluation, export or teleop replay is skipped too when it last ran with the same command
and its inputs have not changed since (a stamp file beside its output says so).

  1. experts   `telegate_jax.train` for walk_run, dance_fight, fall_getup and jump
               (`experiments/<group>.py` with --paper, else `experiments/smoke.py` for that
               group) -> OUT/experts/<group>
  2. gate      `telegate_jax.train --config experiments/gate.py` over the frozen experts
               -> OUT/gate
  3. evaluate  `telegate_jax.evaluate` of the gate and every expert -> OUT/report
  4. export    `telegate_jax.export` of the gate -> OUT/export (numpy weights)
  5. teleop    `telegate_jax.teleop` replays one clip through the exported policy with
               numpy only -> OUT/teleop.json
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

GROUPS = ("walk_run", "dance_fight", "fall_getup", "jump")
HERE = Path(__file__).resolve().parent
# CPU-sized PPO for the gate (the experts use experiments/smoke.py's sizes)
SMALL_GATE = ("--config.num_envs=16", "--config.unroll_length=10", "--config.num_minibatches=4",
              "--config.update_epochs=2", "--config.checkpoint_every=0",
              "--config.synth_minutes=2.0")  # the smoke experts' synthetic library


def finished(run_dir: Path) -> bool:
    summary = run_dir / "summary.json"
    if not summary.is_file():
        return False
    try:
        return not json.loads(summary.read_text()).get("interrupted", True)
    except json.JSONDecodeError:
        return False


def continue_flags(run_dir: Path, dry_run: bool) -> list[str]:
    """--resume for an interrupted run with a checkpoint; a run that died before its first
    checkpoint is removed and starts again (its metrics would otherwise mix two runs)."""
    if dry_run or not run_dir.exists():
        return []
    ckpts = run_dir / "checkpoints"
    if ckpts.is_dir() and any(c.name.isdigit() for c in ckpts.iterdir()):
        return ["--resume"]
    shutil.rmtree(run_dir)
    return []


STAMP = ".pipeline_stamp"


def up_to_date(stamp: Path, cmd: list[str], inputs: list[Path]) -> bool:
    """The stage last succeeded with this very command, after every input last changed."""
    if not stamp.is_file() or stamp.read_text() != shlex.join(cmd):
        return False
    newest = max((i.stat().st_mtime for i in inputs if i.exists()), default=0.0)
    return all(i.exists() for i in inputs) and stamp.stat().st_mtime >= newest


def run_stage(name: str, cmd: list[str], dry_run: bool, stamp: Path | None = None,
              inputs: list[Path] = ()) -> None:
    """Run one CLI stage; with `stamp`, skip it while up to date and stamp it on success."""
    if stamp is not None and up_to_date(stamp, cmd, list(inputs)):
        print(f"== {name}: up to date ({stamp.parent}), skipped", flush=True)
        return
    print(f"\n== {name}: {shlex.join(cmd)}", flush=True)
    if dry_run:
        return
    if stamp is not None:
        stamp.unlink(missing_ok=True)  # a stage that fails half-way is not up to date
    t0 = time.monotonic()
    rc = subprocess.call(cmd)
    if rc != 0:
        raise SystemExit(f"pipeline: stage {name!r} failed (exit {rc}); fix it and run the "
                         f"pipeline again: finished stages are skipped")
    print(f"== {name}: done in {time.monotonic() - t0:.0f} s", flush=True)
    if stamp is not None:
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.write_text(shlex.join(cmd))


def teleop_clip(motions: list[str] | None, synth_minutes: float) -> Path | None:
    """A clip file to replay: the first clip of --motions, else a synthetic walking clip."""
    if motions:
        for m in motions:
            p = Path(m)
            files = sorted(p.glob("*.npz")) + sorted(p.glob("*.csv")) if p.is_dir() else [p]
            files = [f for f in files if f.name != "library.npz"]
            if files:
                return files[0]
        return None
    from telegate_jax.motion import library

    clips = library.synthetic_cache_dir(synth_minutes, 0) / "clips"
    walks = sorted(clips.glob("walk_*.npz"))
    return walks[0] if walks else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/pipeline", help="folder for every stage's output")
    p.add_argument("--paper", action="store_true", help="the paper's sizes (32768 envs: a GPU run)")
    p.add_argument("--motions", nargs="+", help="motion files/folders or a library npz "
                   "(default: the synthetic library)")
    p.add_argument("--fps", type=float, help="frame rate of CSV motions without a sidecar")
    p.add_argument("--expert-updates", type=int, help="updates per expert (default: the config's; "
                   "CPU: 10)")
    p.add_argument("--gate-updates", type=int, help="gate updates (default: the config's; CPU: 10)")
    p.add_argument("--seeds", type=int, help="evaluation seeds (default 4; CPU: 1)")
    p.add_argument("--force", action="store_true", help="delete OUT and start over")
    p.add_argument("--dry-run", action="store_true", help="print the stages' commands only")
    args = p.parse_args(argv)

    out = Path(args.out)
    if args.force and out.exists() and not args.dry_run:
        shutil.rmtree(out)
    py = [sys.executable, "-m"]
    data = (["--motions", *args.motions] if args.motions else []) + \
        (["--fps", str(args.fps)] if args.fps else [])
    expert_updates = args.expert_updates or (None if args.paper else 10)
    gate_updates = args.gate_updates or (None if args.paper else 10)
    experts = []
    for group in GROUPS:
        run_dir = out / "experts" / group
        experts.append(run_dir)
        if finished(run_dir):
            print(f"== expert {group}: finished run in {run_dir}, skipped")
            continue
        config = HERE / (f"{group}.py" if args.paper else "smoke.py")
        cmd = [*py, "telegate_jax.train", "--config", str(config), "--run_dir", str(run_dir),
               f"--config.name={group}", *data]
        if not args.paper:
            cmd += [f"--config.groups={group}", "--config.checkpoint_every=0"]
        if expert_updates:
            cmd.append(f"--config.num_updates={expert_updates}")
        cmd += continue_flags(run_dir, args.dry_run)  # an interrupted run continues exactly
        run_stage(f"expert {group}", cmd, args.dry_run)

    gate_dir = out / "gate"
    if finished(gate_dir):
        print(f"== gate: finished run in {gate_dir}, skipped")
    else:
        cmd = [*py, "telegate_jax.train", "--config", str(HERE / "gate.py"), "--run_dir", str(gate_dir),
               "--config.experts=" + ",".join(str(e) for e in experts), *data]
        if not args.paper:
            cmd += list(SMALL_GATE)
        if gate_updates:
            cmd.append(f"--config.num_updates={gate_updates}")
        cmd += continue_flags(gate_dir, args.dry_run)
        run_stage("gate", cmd, args.dry_run)

    seeds = args.seeds or (4 if args.paper else 1)
    cmd = [*py, "telegate_jax.evaluate", "--run", str(gate_dir)]
    for e in experts:
        cmd += ["--run", str(e)]
    cmd += [*data, "--seeds", str(seeds), "--out", str(out / "report")]
    if not args.paper:
        cmd += ["--limit", "2"]  # two segments per category: a quick look
    runs_done = [d / "summary.json" for d in (gate_dir, *experts)]
    run_stage("evaluate", cmd, args.dry_run, out / "report" / STAMP, runs_done)

    run_stage("export", [*py, "telegate_jax.export", "--run", str(gate_dir), "--out",
                         str(out / "export"), "--force"], args.dry_run,
              out / "export" / STAMP, [gate_dir / "summary.json"])

    clip = teleop_clip(args.motions, 2.0 if not args.paper else 6.0)
    if clip is None:
        print("== teleop: no clip file to replay (a library npz was given), skipped")
    else:
        run_stage("teleop", [*py, "telegate_jax.teleop", "--policy", str(out / "export"),
                             "--source", f"file:{clip}", "--duration", "5", "--quiet",
                             "--report", str(out / "teleop.json"),
                             *(["--fps", str(args.fps)] if args.fps else [])], args.dry_run,
                  out / "teleop.stamp", [out / "export" / "policy.npz", Path(clip)])
    print(f"\npipeline: experts in {out / 'experts'}, gate {gate_dir}, report {out / 'report'}, "
          f"export {out / 'export'}, teleop report {out / 'teleop.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
