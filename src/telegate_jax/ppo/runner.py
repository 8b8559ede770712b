"""The host-side training loop: build, resume, update, log, checkpoint, stop cleanly.

Logs go to RUN/metrics.csv (one row per update), RUN/tb/ (TensorBoard) and the console
(a progress line with env steps/s and ETA). Checkpoints every `checkpoint_every`
updates and at the end; Ctrl-C finishes the update in flight, saves and exits; a
non-finite loss or parameter stops the run with `TrainingDiverged` without saving, so
the last good checkpoint stays intact.
"""

from __future__ import annotations

import atexit
import csv
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from telegate_jax import console, host
from telegate_jax.ppo import checkpoint as ckpt
from telegate_jax.ppo import train


class TrainingDiverged(RuntimeError):
    pass


# the in-training evaluation's columns (evaluate.in_training.METRICS, plus its cost); every
# row of a run with an evaluator has them, NaN between evaluations
EVAL_KEYS = ("eval/sr", "eval/mpjpe_mm", "eval/mpjpe_all_mm", "eval/mpjae", "eval/survived_s",
             "time/eval_s")


def init_state(env, agent, cfg, env_params, library, mesh, compiled=None,
               timings=None, abstract=False) -> train.TrainState:
    """The first TrainState: envs reset, parameters, optimiser, normaliser and curriculum
    initialised. `timings`, a dict, gets the seconds of the reset (`reset_s`) and of the
    inits (`init_s`), each compile included. abstract: the same state's shapes, dtypes
    and shardings only (`jax.ShapeDtypeStruct`s; traced, nothing compiled or run), what
    the update can be compiled for before the state exists."""
    timings = {} if timings is None else timings
    call = (lambda f, *a: jax.eval_shape(f, *a)) if abstract else (lambda f, *a: f(*a))
    t0 = time.monotonic()
    key = jax.random.PRNGKey(cfg.seed)
    k_env, k_pol, k_agent, k_train = jax.random.split(key, 4)
    n = cfg.num_envs
    if n % (mesh.size * 1) != 0:
        raise ValueError(f"num_envs={n} must divide evenly over {mesh.size} devices")
    if (n // mesh.size) * cfg.unroll_length % cfg.num_minibatches != 0:
        raise ValueError(f"per-device batch {(n // mesh.size) * cfg.unroll_length} must divide into "
                         f"{cfg.num_minibatches} minibatches")
    compiled = {} if compiled is None else compiled
    reset_key = ("reset", id(env), id(agent), n)
    if reset_key not in compiled:
        def reset(p, L, k):
            state = env.reset_batch(p, L, k, n)
            return state, jax.tree_util.tree_map(lambda x: x[:1], state.obs)

        def first_normalizer(obs):
            # seed the statistics with every env's first observation: a fresh normaliser
            # (std ~0) would blow the first update's inputs up to the clip value
            return agent.update_normalizer(agent.init_normalizer(obs), obs)

        # whole programs: eagerly, each op compiles on its own at every setup
        compiled[reset_key] = (jax.jit(reset), jax.jit(first_normalizer))
    reset, first_normalizer = compiled[reset_key]
    env_state, obs0 = jax.block_until_ready(call(reset, env_params, library, k_env))
    timings["reset_s"] = time.monotonic() - t0
    t0 = time.monotonic()
    # eagerly, flax's init compiles each of the networks' ops on its own (~250 small
    # compiles, ~20 s on a CPU, none kept by the persistent cache); under jit it is one
    # program that the cache keeps (the optimiser's init likewise). Agents with frozen
    # parts read them from files in init, which jit would bake in as constants: eager.
    init_params = agent.init if agent.frozen_keys else jax.jit(agent.init)
    # on a GPU, the jitted inits run on the host CPU (`host`): no kernel autotuning for
    # programs that run once; `shard_state` then moves their results to the devices
    device = None if abstract or agent.frozen_keys else host.setup_device()
    params = call(init_params, *host.to_host((k_agent, obs0), device))
    optimizer = train.make_optimizer(cfg)
    normalizer = call(first_normalizer, env_state.obs)
    ts = train.TrainState(
        params=params, opt_state=call(jax.jit(optimizer.init), train.trainable(agent, params)),
        normalizer=normalizer, curriculum=env.init_curriculum(library), env_state=env_state,
        policy_keys=jax.random.split(k_pol, n), key=k_train, update=jnp.zeros((), jnp.int32))
    if abstract:
        return train.abstract_state(ts, mesh)
    ts = jax.block_until_ready(train.shard_state(ts, mesh))
    timings["init_s"] = time.monotonic() - t0
    return ts


def _update_key(cfg, env, agent, mesh) -> tuple:
    """What the compiled update depends on: env, agent, devices and the config less its
    host-side settings (runs that differ only there share one compiled update)."""
    shape_cfg = cfg.copy_and_resolve_references()
    for field in ("num_updates", "checkpoint_every", "keep_checkpoints", "tensorboard", "name",
                  "eval_every", "eval_seeds", "eval_segments_per_category", "max_wall_minutes",
                  "motions", "motions_fps", "motions_category", "compile_ahead",
                  "ahead_trace_first", "eval_compile"):
        if field in shape_cfg:
            shape_cfg[field] = None  # host-side settings: no effect on the compiled update
    return (id(env), id(agent), tuple(d.id for d in mesh.devices.flat),
            shape_cfg.to_json_best_effort(sort_keys=True))


class AheadCompile:
    """The training update lowered and compiled in a background thread for the state's
    shapes (`init_state(..., abstract=True)`); calling it waits for that executable and
    runs it (an error in the thread is raised there)."""

    def __init__(self, update_fn, ts_shapes, env_params, library):
        self._executable = None
        self._error = None
        self.lowered = threading.Event()
        # where the first update's time goes (`parts`): tracing and lowering, XLA's compile
        # (autotuning included), and how long the first call waited for them
        self.lower_s = self.compile_s = self.waited_s = None

        def build():
            t0 = time.monotonic()
            try:
                lowered = update_fn.lower(ts_shapes, env_params, library)
                self.lower_s = time.monotonic() - t0
                self.lowered.set()
                self._executable = lowered.compile()
                self.compile_s = time.monotonic() - t0 - self.lower_s
            except Exception as exc:  # noqa: BLE001 - re-raised by the first call
                self._error = exc
                self.lowered.set()   # nothing more to wait for

        self._thread = threading.Thread(target=build, name="update-compile", daemon=True)
        self._thread.start()
        # whatever path the run leaves by (an error in the setup included), join first
        atexit.register(self.wait, False)

    def wait(self, raise_error=True):
        """Join the thread (also what a run must do before it ends: a thread left inside
        XLA's compiler when the interpreter exits aborts the process)."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if raise_error and self._error is not None:
            raise self._error

    def __call__(self, ts, env_params, library):
        t0 = time.monotonic()
        self.wait()
        if self.waited_s is None:
            self.waited_s = time.monotonic() - t0
        return self._executable(ts, env_params, library)

    def parts(self, first_update_s):
        """The first update's seconds split: `lower_s` and `compile_s` (in the thread,
        from the setup on), `waited_s` (of the first update, for them) and `run_s` (the
        rest: the first run, its transfers and the metrics' fetch)."""
        out = {"lower_s": self.lower_s, "compile_s": self.compile_s, "waited_s": self.waited_s}
        if self.waited_s is not None:
            out["run_s"] = first_update_s - self.waited_s
        # a split update's halves, compiled side by side (train.SplitCompiled)
        for half, seconds in getattr(self._executable, "compile_s", {}).items():
            out[f"{half}_compile_s"] = seconds
        return out


def first_update_line(first_update_s: float, parts: dict) -> str:
    """Where the first update's time went, for the console: a slow start shows whether
    XLA's compile (autotuning included) or the first run took it."""
    line = f"first update {first_update_s:.0f} s"
    if parts.get("waited_s") is None:
        return line + " (compile and first run)"
    halves = ""
    if parts.get("collect_compile_s") is not None:
        halves = (f" (collect {parts['collect_compile_s']:.0f} s, learn "
                  f"{parts['learn_compile_s']:.0f} s, side by side)")
    return (f"{line}: {parts['waited_s']:.0f} s waiting for its compile (tracing and lowering "
            f"{parts['lower_s']:.0f} s, XLA {parts['compile_s']:.0f} s{halves}, both from the setup on), "
            f"{parts['run_s']:.0f} s its run")


@jax.jit
def _all_finite(tree):
    # one program per tree structure: eagerly, every leaf's check compiled apart
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack(leaves))


def _finite(tree) -> bool:
    return bool(_all_finite(tree))


def truncate_metrics(path: Path, last_update: int) -> dict | None:
    """Drop the rows of metrics.csv past `last_update` (a run resumed from that update's
    checkpoint logs them again); returns the last row kept, or None."""
    if not path.is_file():
        return None
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return None
    header, body = rows[0], rows[1:]
    keep = [r for r in body if r and r[0].isdigit() and int(r[0]) <= last_update]
    if len(keep) != len(body):
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerows([header] + keep)
        tmp.replace(path)
    return dict(zip(header, keep[-1], strict=False)) if keep else None


def _summary_writer():
    """tensorboardX's SummaryWriter, imported without torch: its writer module imports
    torch, where installed, only to accept torch tensors, which costs a GPU machine's
    training start 4-8 s for scalars that never are. A `torch` already imported stays."""
    if "torch" in sys.modules:
        from tensorboardX import SummaryWriter
        return SummaryWriter
    sys.modules["torch"] = None   # makes `import torch` raise ImportError
    try:
        from tensorboardX import SummaryWriter
    finally:
        del sys.modules["torch"]   # torch stays importable for whatever comes later
    return SummaryWriter


class Logger:
    """metrics.csv (one row per update) and TensorBoard. `purge_step`: a resumed run's
    first env step; TensorBoard hides the events an interrupted run logged from there on."""

    def __init__(self, run_dir: Path, use_tensorboard=True, purge_step: int | None = None):
        self.path = run_dir / "metrics.csv"
        self.fields = None
        self.tb = None
        if use_tensorboard:
            try:
                self.tb = _summary_writer()(str(run_dir / "tb"), purge_step=purge_step)
            except ImportError:  # optional
                self.tb = None

    def write(self, row: dict):
        if self.fields is None:
            self.fields = list(row)
            header = []
            if self.path.exists():  # resumed or continued: keep the rows that are there
                with open(self.path, newline="") as f:
                    rows = list(csv.reader(f))
                header = rows[0] if rows and rows[0] and rows[0][0] else []
            if not header:
                with open(self.path, "w", newline="") as f:
                    csv.writer(f).writerow(self.fields)
            elif set(self.fields) - set(header):
                # new columns (e.g. a run continued under a config that logs more): widen
                # the header, earlier rows leave them empty
                self.fields = header + [k for k in self.fields if k not in header]
                width = len(self.fields)
                tmp = self.path.with_suffix(".csv.tmp")
                with open(tmp, "w", newline="") as f:
                    csv.writer(f).writerows([self.fields] + [r + [""] * (width - len(r)) for r in rows[1:]])
                tmp.replace(self.path)
            else:
                self.fields = header
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([row.get(k, "") for k in self.fields])
        if self.tb is not None:
            for k, v in row.items():
                # NaN means "none this update" (e.g. no episode ended): the CSV keeps it,
                # TensorBoard leaves a gap rather than warn about a NaN
                if k not in ("update", "env_steps") and math.isfinite(v):
                    self.tb.add_scalar(k, v, row["env_steps"])
            self.tb.flush()

    def close(self):
        if self.tb is not None:
            self.tb.close()


def eta_s(update, total, update_s, wall_left_s=None):
    """Seconds left: the remaining updates at `update_s` each, or, in a time-boxed run, the
    wall time left rounded up to whole updates (the run stops after the update in flight)."""
    eta = update_s * (total - update)
    if wall_left_s is not None:
        eta = min(eta, math.ceil(max(wall_left_s, 0.0) / update_s) * update_s)
    return eta


def _fmt_value(v, fmt, scale=1.0, missing="-"):
    return missing if v is None or not math.isfinite(v) else format(v * scale, fmt)


def _progress(update, total, env_steps, rate, eta, metrics):
    bar = "#" * int(20 * update / max(total, 1))
    sr = metrics.get("eval/sr")
    eta_txt = "   -  " if eta is None else f"{eta / 60:6.1f}"  # None: the first update compiled
    return (f"[{bar:<20}] update {update}/{total}  {env_steps:>12,} steps  "
            f"{rate:9.0f} steps/s  eta {eta_txt} min  "
            f"tracking reward {_fmt_value(metrics.get('rollout/tracking_reward'), '.2f'):>5}  "
            f"ep len {_fmt_value(metrics.get('rollout/episode_length'), '.1f'):>5}  "
            f"body err {_fmt_value(metrics.get('error/body_pos'), '.1f', 100.0):>4} cm"
            + (f"  SR {_fmt_value(sr, '.0f', 100.0)} %" if sr is not None and math.isfinite(sr) else ""))


def _check_fresh(run_dir: Path, checkpointer):
    if checkpointer.latest() is not None:
        raise FileExistsError(f"{run_dir}: holds checkpoints; pass --resume or another --run_dir")


def run(cfg, env, agent, library, run_dir, *, resume=False, init_from=None, mesh=None, quiet=False,
        compiled: dict | None = None, evaluator=None, started_at: float | None = None,
        setup_s: dict | None = None):
    """Train for `cfg.num_updates` updates (counting any resumed ones).

    resume: continue the run folder's latest checkpoint exactly (metrics.csv rows past it
    are dropped). init_from: a portable checkpoint folder (`checkpoint.save_portable`) to
    continue from with fresh envs, in a new run folder. evaluator: a callable
    `(params, normalizer) -> metrics` (`evaluate.in_training.TrainingEvaluator`) run every
    `cfg.eval_every` updates and after the last one. started_at: `time.time()` of the
    process start, for the `time/wall_min` column (minutes since the process started,
    added to a resumed or continued run's earlier minutes). setup_s: seconds of the
    caller's own setup phases (name_s: seconds), put before this function's in the ready
    line and the summary's `setup_s`.

    Returns (summary dict, final TrainState). `compiled`, a dict the caller keeps, lets
    several runs with the same env, agent, config and mesh share one compiled update."""
    started_at = time.time() if started_at is None else started_at
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if resume and init_from:
        raise ValueError("pass --resume or --init_from, not both")
    mesh = mesh or train.make_mesh()
    # where a fresh machine's minutes before the first update go (the ready line says)
    setup = dict(setup_s or {})
    t0 = time.monotonic()
    env_params = env.default_params(library)
    dlib = jax.block_until_ready(library.to_device())
    setup["env_s"] = time.monotonic() - t0
    key = _update_key(cfg, env, agent, mesh)
    update_fn = compiled.get(key) if compiled is not None else None
    ahead = None
    eval_compile = None   # when the evaluation compiled, for the summary
    if update_fn is None and cfg.get("compile_ahead", False) and not agent.frozen_keys:
        # the update compiles in a thread for the state's shapes while the setup below
        # compiles and runs the reset and the inits (XLA's compiler releases the GIL).
        # Not for agents with frozen parts: their init reads files, which a trace cannot
        t0 = time.monotonic()
        ts_shapes = init_state(env, agent, cfg, env_params, dlib, mesh, compiled, abstract=True)
        update_fn = train.compile_update(env, agent, cfg, train.make_optimizer(cfg), mesh, ts_shapes)
        ahead = AheadCompile(update_fn, ts_shapes, env_params, dlib)
        if cfg.get("ahead_trace_first", False):
            # the update's trace is Python, as the reset's and the inits' are: run beside
            # them it shares the GIL with them; alone it ends sooner, and XLA's compile,
            # which releases the GIL, then overlaps the setup
            ahead.lowered.wait()
        if evaluator is not None and cfg.get("eval_every", 0) and getattr(evaluator, "beside_update", False):
            # the evaluation's XLA compile beside the update's, not after the first update
            # where it slows the next ones and the first evaluation waits for it
            evaluator.start(ts_shapes.params, ts_shapes.normalizer, after=ahead.lowered)
            eval_compile = "beside_update"
        setup["ahead_s"] = time.monotonic() - t0
    ts = init_state(env, agent, cfg, env_params, dlib, mesh, compiled, timings=setup)
    t0 = time.monotonic()
    checkpointer = ckpt.Checkpointer(run_dir, cfg.get("keep_checkpoints", 3))
    steps_per_update = cfg.num_envs * cfg.unroll_length
    wall_offset_min = 0.0
    if resume:
        ts = train.shard_state(checkpointer.restore(ts), mesh)
        last = truncate_metrics(run_dir / "metrics.csv", int(ts.update))
        if last and last.get("time/wall_min") not in (None, ""):
            wall_offset_min = float(last["time/wall_min"])
    else:
        _check_fresh(run_dir, checkpointer)
        if init_from:
            ts, meta = ckpt.load_portable(init_from, ts)
            wall_offset_min = float(meta.get("wall_min", 0.0))
            # the continued run's curve starts where the first began
            if ckpt.copy_portable_history(init_from, run_dir / "metrics.csv"):
                truncate_metrics(run_dir / "metrics.csv", int(ts.update))
    (run_dir / "config.json").write_text(cfg.to_json_best_effort(indent=2))
    setup["checkpoint_s"] = time.monotonic() - t0   # the checkpointer, and a resume's restore
    if ahead is not None:
        update_fn = ahead   # waits for the thread's executable at the first update
    elif update_fn is None and int(ts.update) < cfg.num_updates:
        update_fn = train.compile_update(env, agent, cfg, train.make_optimizer(cfg), mesh, ts)
    if compiled is not None and update_fn is not None:
        compiled[key] = update_fn
    eval_every = int(cfg.get("eval_every", 0)) if evaluator is not None else 0
    if int(ts.update) >= cfg.num_updates:
        eval_every = 0          # nothing to train, so nothing to evaluate
    start_update = int(ts.update)
    t0 = time.monotonic()
    logger = Logger(run_dir, cfg.get("tensorboard", True),
                    purge_step=start_update * steps_per_update + 1 if start_update else None)
    setup["logger_s"] = time.monotonic() - t0
    stop = {"flag": False}
    previous = signal.signal(signal.SIGINT, lambda *_: stop.__setitem__("flag", True))
    if not quiet:
        # the first update compiles the whole training step, a minute or more of silence
        parts = ", ".join(f"{name[:-2].replace('_', ' ')} {sec:.0f} s" for name, sec in setup.items())
        sys.stderr.write(f"envs reset and parameters ready ({time.time() - started_at:.0f} s after "
                         f"start; {parts}); compiling the training update (its first run)...\n")
        sys.stderr.flush()
    progress = console.ProgressLine(sys.stderr)
    t_start = time.monotonic()
    # a continued run saves a full checkpoint even when it trains no further, so that
    # evaluate and export read a portable checkpoint brought from another machine
    last_saved = None if init_from else start_update
    compile_s = None
    first_parts = {}
    steady_s = 0.0
    eval_s = 0.0
    metrics = {}
    last_eval = {}

    def wall_min():
        return wall_offset_min + (time.time() - started_at) / 60.0

    def save(u):
        checkpointer.save(u, ts)
        ckpt.save_portable(run_dir / "portable", ts, {
            "update": u, "env_steps": u * steps_per_update, "wall_min": wall_min(),
            "config": cfg.get("name", ""), "recipe": cfg.get("recipe", "")},
            history=run_dir / "metrics.csv")

    try:
        wall_limit = 60.0 * cfg.get("max_wall_minutes", 0.0)
        while int(ts.update) < cfg.num_updates and not stop["flag"]:
            if wall_limit and compile_s is not None and time.monotonic() - t_start > wall_limit:
                break  # a time-boxed run: stop after the update in flight, checkpoint below
            t0 = time.monotonic()
            new_ts, m = update_fn(ts, env_params, dlib)
            m = jax.device_get(m)
            if not np.isfinite(m["loss/total"]) or not _finite(new_ts.params):
                raise TrainingDiverged(
                    f"non-finite loss or parameters at update {int(ts.update) + 1}; last good "
                    f"checkpoint: {checkpointer.latest()} in {checkpointer.directory}")
            ts = new_ts
            dt = time.monotonic() - t0
            if compile_s is None:
                compile_s = dt
                if ahead is not None:
                    first_parts = ahead.parts(dt)
                if not quiet:
                    sys.stderr.write(first_update_line(dt, first_parts) + "\n")
                if eval_every and not getattr(evaluator, "started", False):
                    # the evaluation compiles in a thread from here on, while the GPU runs
                    # the next updates; started before, its tracing (which holds the GIL)
                    # and its compile would compete with the first update's own
                    evaluator.start(ts.params, ts.normalizer)
                    eval_compile = "after_first_update"
            u = int(ts.update)
            metrics = {"update": u, "env_steps": u * steps_per_update,
                       "time/update_s": dt, "time/steps_per_s": steps_per_update / dt,
                       **{k: float(v) for k, v in m.items()}}
            if eval_every:
                last = (u >= cfg.num_updates or stop["flag"]
                        or (wall_limit and time.monotonic() - t_start > wall_limit))
                row_eval = {k: float("nan") for k in EVAL_KEYS + tuple(getattr(evaluator, "keys", ()))}
                if u % eval_every == 0 or last:
                    t_eval = time.monotonic()
                    last_eval = evaluator(ts.params, ts.normalizer)
                    row_eval.update(last_eval)
                    row_eval["time/eval_s"] = time.monotonic() - t_eval
                    eval_s += row_eval["time/eval_s"]
                metrics.update(row_eval)
            metrics["time/wall_min"] = wall_min()
            logger.write(metrics)
            if not quiet:
                if u - start_update > 1:  # the first update's time is mostly its compile
                    steady_s += dt
                wall_left = wall_limit - (time.monotonic() - t_start) if wall_limit else None
                eta = (eta_s(u, cfg.num_updates, steady_s / (u - start_update - 1), wall_left)
                       if u - start_update > 1 else None)
                progress.show(_progress(u, cfg.num_updates, u * steps_per_update,
                                        steps_per_update / dt, eta, {**metrics, **last_eval}))
            if cfg.checkpoint_every and u % cfg.checkpoint_every == 0:
                save(u)
                last_saved = u
        if int(ts.update) != last_saved:
            save(int(ts.update))
    finally:
        signal.signal(signal.SIGINT, previous)
        if ahead is not None:
            ahead.wait(raise_error=False)
        if eval_every or getattr(evaluator, "started", False):
            evaluator.close()
        logger.close()
        checkpointer.close()
        progress.end()
    try:
        peak = jax.local_devices()[0].memory_stats().get("peak_bytes_in_use")
    except (AttributeError, TypeError):  # CPU backends keep no statistics
        peak = None
    summary = {"updates": int(ts.update), "peak_device_bytes": peak,
               "env_steps": int(ts.update) * steps_per_update,
               "interrupted": stop["flag"], "first_update_s": compile_s,
               "first_update_parts": first_parts, "setup_s": setup,
               "wall_s": time.monotonic() - t_start, "wall_min": wall_min(), "eval_s": eval_s,
               "eval_compile": eval_compile, "eval_compile_s": getattr(evaluator, "compile_s", None),
               "run_dir": str(run_dir),
               "checkpoint": str(checkpointer.directory / str(int(ts.update))),
               "portable": str(run_dir / "portable"),
               "final": {k: v for k, v in metrics.items()}, "eval": last_eval}
    (run_dir / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2))
    return summary, ts


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
