"""Training CLI.

    python -m telegate_jax.train --config experiments/walk_run.py [--config.num_envs=64]
        [--motions PATH ...] [--fps 60] [--run-dir runs/NAME] [--resume]

`--motions` takes motion files, folders or a saved library npz; without it the run uses
the synthetic library (generated on first use and cached), restricted to the config's
expert groups. The run folder gets config.json, metrics.csv, tb/ (TensorBoard),
checkpoints/ and summary.json. Ctrl-C saves a checkpoint and exits; `--resume`
continues from the latest checkpoint exactly.
"""

from __future__ import annotations

import sys

from telegate_jax.gl import configure_offscreen

configure_offscreen()

from absl import app, flags  # noqa: E402
from ml_collections import config_flags  # noqa: E402

_CONFIG = config_flags.DEFINE_config_file("config", None, "experiment config file", lock_config=True)
_MOTIONS = flags.DEFINE_multi_string("motions", None, "motion files/folders or a library npz")
_FPS = flags.DEFINE_float("fps", None, "frame rate of CSV motions without a sidecar")
_RUN_DIR = flags.DEFINE_string("run_dir", None, "run folder (default runs/<config name>)")
_RESUME = flags.DEFINE_bool("resume", False, "continue from the run folder's latest checkpoint")


def load_library(cfg, motions=None, fps=None):
    """The run's motions: --motions or the config's, else the synthetic library; limited
    to the config's expert groups, then to its random partition if it has one."""
    lib = _load_groups(cfg, motions, fps)
    if cfg.get("partition_parts", 0):
        lib = lib.random_partition(cfg.partition_parts, cfg.partition_index, cfg.partition_seed)
    return lib


def _load_groups(cfg, motions, fps):
    from telegate_jax import robot
    from telegate_jax.motion import library

    groups = [g for g in cfg.groups.split(",") if g]
    paths = motions or ([cfg.motions] if cfg.motions else None)
    if paths:
        lib = library.load_motions(paths, fps=fps)
        present = {robot.EXPERT_GROUPS[g] for g in set(lib.clip_group.tolist())}
        wanted = [g for g in groups if g in present]
        if groups and not wanted:
            print(f"note: the motions hold groups {sorted(present)}, none of {groups}; "
                  "training on all of them", file=sys.stderr)
            return lib
        return lib.select_groups(wanted) if groups else lib
    return library.default_library(minutes=cfg.synth_minutes, seed=cfg.synth_seed, groups=groups)


def main(argv):
    del argv
    from pathlib import Path

    from absl import logging

    from telegate_jax import jax_cache

    logging.set_verbosity(logging.WARNING)  # orbax logs every file it writes at INFO
    jax_cache.enable()
    from telegate_jax.envs.tracking import TrackingEnv
    from telegate_jax.ppo import runner
    from telegate_jax.stages import gate, runs

    cfg = _CONFIG.value
    if cfg is None:
        print("error: --config is required (e.g. --config experiments/smoke.py)", file=sys.stderr)
        return 2
    run_dir = Path(_RUN_DIR.value or f"runs/{cfg.name}")
    try:
        lib = load_library(cfg, _MOTIONS.value, _FPS.value)
        print(f"motions: {lib.num_clips} clips, {lib.num_segments} segments, "
              f"{lib.num_frames / lib.fps / 60:.1f} min", file=sys.stderr)
        if cfg.get("experts", ""):  # gate, top-2, oracle, DAgger: frozen expert runs
            gate.resolve_config(cfg)
        env = TrackingEnv(cfg.env)
        agent = runs.make_agent(cfg)
        summary, _ = runner.run(cfg, env, agent, lib, run_dir, resume=_RESUME.value)
    except (ValueError, FileExistsError, FileNotFoundError, runner.TrainingDiverged) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    f = summary["final"]
    print(f"{'interrupted' if summary['interrupted'] else 'done'}: {summary['updates']} updates, "
          f"{summary['env_steps']} env steps in {summary['wall_s']:.0f} s; "
          f"reward {f.get('rollout/reward', float('nan')):+.3f}, "
          f"episode length {f.get('rollout/episode_length', float('nan')):.1f}")
    print(f"checkpoint: {summary['checkpoint']}")
    print(f"logs: {run_dir / 'metrics.csv'}, TensorBoard: {run_dir / 'tb'}")
    return 0


if __name__ == "__main__":
    app.run(main)
