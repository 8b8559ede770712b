"""Training CLI.

    python -m telegate_jax.train --config experiments/walk_run.py [--config.FIELD=VALUE ...]
        [--motions PATH ...] [--fps 60] [--run_dir runs/NAME] [--resume | --init_from DIR]

`--config` (required) is an experiment file of `experiments/`; any field can be
overridden, e.g. `--config.max_wall_minutes=20` (a time box) or `--config.recipe=paper`
(the paper's exact settings instead of the default `fast` recipe: `stages/recipes.py`).
`--motions` takes motion files, folders or a saved library npz; without it the run uses
the synthetic library (generated on first use and cached), restricted to the config's
expert groups. The run folder gets config.json, metrics.csv, tb/ (TensorBoard),
checkpoints/, portable/ (the slim continuation checkpoint) and summary.json. Ctrl-C
saves a checkpoint and exits; `--resume` continues the folder's latest checkpoint
exactly; `--init_from RUN/portable` continues another run (e.g. from another machine)
with fresh envs.
"""

from __future__ import annotations

import time

STARTED_AT = time.time()  # the process's start, for metrics.csv's time/wall_min

import importlib.util  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from telegate_jax.gl import configure_offscreen  # noqa: E402

configure_offscreen()

from absl import app, flags  # noqa: E402
from ml_collections import config_flags  # noqa: E402

_CONFIG = config_flags.DEFINE_config_file("config", None, "experiment config file (required), "
                                          "e.g. experiments/walk_run.py", lock_config=True)
_MOTIONS = flags.DEFINE_multi_string("motions", None, "motion files/folders or a library npz")
_FPS = flags.DEFINE_float("fps", None, "frame rate of CSV motions without a sidecar")
_CATEGORY = flags.DEFINE_enum("category", None, ["walk", "run", "dance", "martial_arts", "fall_recovery",
                                                  "jump"], "the category of every --motions file "
                               "(instead of manifests, npz fields and file names)")
_RUN_DIR = flags.DEFINE_string("run_dir", None, "run folder (default runs/<config name>)")
_RESUME = flags.DEFINE_bool("resume", False, "continue from the run folder's latest checkpoint")
_INIT_FROM = flags.DEFINE_string("init_from", None, "a portable checkpoint folder (RUN/portable) "
                                 "to continue from, with fresh envs, in a new run folder")


def _config_file_base(flag):
    """The config file's own config, before command-line overrides (for recipe switches)."""
    name = config_flags.get_config_filename(flag)
    path, _, arg = name.partition(":")
    spec = importlib.util.spec_from_file_location("_telegate_config", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.get_config(arg) if arg else module.get_config()


def resolve_recipe(cfg, flag):
    """Apply a `--config.recipe=NAME` override to the fields the recipe sets."""
    from telegate_jax.stages import recipes

    overrides = config_flags.get_override_values(flag)
    if "recipe" not in overrides or "recipe" not in cfg:
        return cfg
    cfg.unlock()
    try:
        recipes.switch(cfg, _config_file_base(flag), set(overrides))
    finally:
        cfg.lock()
    return cfg


def main(argv):
    del argv
    from absl import logging

    from telegate_jax import jax_cache

    # orbax logs every file it writes at INFO, and at WARNING the time our own
    # wait_until_finished took ("Waiting for previous save"), which breaks the progress line
    logging.set_verbosity(logging.ERROR)
    jax_cache.enable()
    from telegate_jax.envs.tracking import TrackingEnv
    from telegate_jax.evaluate.in_training import TrainingEvaluator
    from telegate_jax.motion.formats import MotionFormatError
    from telegate_jax.motion.library import config_library, config_motion_paths, record_motions
    from telegate_jax.ppo import checkpoint, runner
    from telegate_jax.stages import expert, gate, runs

    cfg = _CONFIG.value
    if cfg is None:
        print("error: --config is required (e.g. --config experiments/smoke.py)", file=sys.stderr)
        return 2
    run_dir = Path(_RUN_DIR.value or f"runs/{cfg.name}")
    try:
        cfg = resolve_recipe(cfg, flags.FLAGS["config"])
        lib = config_library(cfg, _MOTIONS.value, _FPS.value, category=_CATEGORY.value,
                             warn=lambda line: print(line, file=sys.stderr))
        expert.check_contacts(cfg, lib)
        if _MOTIONS.value or cfg.motions:   # config.json names them: evaluate finds them
            record_motions(cfg, _MOTIONS.value or config_motion_paths(cfg),
                           _FPS.value or cfg.motions_fps, _CATEGORY.value or cfg.motions_category)
        print(f"motions: {lib.num_clips} clips, {lib.num_segments} segments, "
              f"{lib.num_frames / lib.fps / 60:.1f} min; recipe {cfg.get('recipe', '-')}, "
              f"{cfg.num_envs} envs x {cfg.unroll_length} steps, profile {cfg.env.profile} "
              f"({time.time() - STARTED_AT:.0f} s after start)", file=sys.stderr)
        import jax

        from telegate_jax.stages.recipes import cpu_note

        note = cpu_note(jax.default_backend(), cfg.num_envs, cfg.unroll_length)
        if note:
            print(note, file=sys.stderr)
        if cfg.get("experts", ""):  # gate, top-2, oracle, DAgger: frozen expert runs
            gate.resolve_config(cfg, note=lambda line: print(line, file=sys.stderr))
        t0 = time.monotonic()
        env = TrackingEnv(cfg.env)
        agent = runs.make_agent(cfg)
        compiled = {}
        evaluator = (TrainingEvaluator(cfg, agent, lib, compiled=compiled)
                     if cfg.get("eval_every", 0) else None)
        summary, _ = runner.run(cfg, env, agent, lib, run_dir, resume=_RESUME.value,
                                init_from=_INIT_FROM.value, compiled=compiled, evaluator=evaluator,
                                started_at=STARTED_AT, setup_s={"build_s": time.monotonic() - t0})
    except (ValueError, FileExistsError, FileNotFoundError, MotionFormatError, runner.TrainingDiverged,
            checkpoint.PortableCheckpointError, checkpoint.CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    f = summary["final"]
    nan = float("nan")
    sr = summary["eval"].get("eval/sr")
    if not f:   # no update ran in this process (a continuation already at num_updates)
        print(f"nothing to train: the run is at update {summary['updates']} of {cfg.num_updates}")
    else:
        print(f"{'interrupted' if summary['interrupted'] else 'done'}: {summary['updates']} updates, "
              f"{summary['env_steps']} env steps in {summary['wall_s']:.0f} s; "
              f"tracking reward {f.get('rollout/tracking_reward', nan):.3f}, "
              f"episode length {f.get('rollout/episode_length', nan):.1f}"
              + (f"; SR {100 * sr:.1f} % ({summary['eval_s']:.0f} s of evaluation)"
                 if sr is not None else ""))
    print(f"checkpoint: {_shown(summary['checkpoint'])} (portable: {_shown(summary['portable'])})")
    print(f"logs: {run_dir / 'metrics.csv'}, TensorBoard: {run_dir / 'tb'}")
    return 0


def _shown(path) -> str:
    """`path` relative to the working directory when it lies below it (orbax keeps
    absolute paths), else as it is."""
    path = Path(path)
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def print_help():
    """The module docstring and this CLI's flags (absl's own --help exits 1 and lists the
    required --config as defaulting to None)."""
    print(__doc__)
    print("flags:")
    for flag in flags.FLAGS.get_flags_for_module(sys.modules[__name__]):
        shown = flag.name != "config" and flag.default not in (None, False)
        default = f" (default: {flag.default})" if shown else ""
        print(f"  --{flag.name}: {flag.help}{default}")


if __name__ == "__main__":
    if any(a in ("-h", "--help", "--helpshort", "--helpfull") for a in sys.argv[1:]):
        print_help()
        sys.exit(0)
    app.run(main)
