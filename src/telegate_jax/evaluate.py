"""Evaluate trained runs: success rate, tracking errors, SR versus threshold, switching
smoothness and VAE prediction error (DESIGN.md "Evaluation"; the paper's Sec. V).

    python -m telegate_jax.evaluate --run runs/walk_run [--run runs/gate ...] \\
        [--motions PATH ...] [--seeds 4] [--out report/NAME] [--noise-scale 1] [--pushes]
        [--randomize-scale 1] [--batch N] [--limit N (segments per category: a quick look)]

Writes OUT/metrics.json, OUT/table.md (the paper's layout), OUT/sr_vs_threshold.png,
OUT/vae_prediction.png (runs whose agent has a VAE prior) and OUT/switching.png (gated
runs: agents with a `choice`); with several such runs the last two get a `_<run>` suffix.

Protocol. Every segment starts at its first frame from the reference state (plus the
randomised initial joint offset); the policy is deterministic (the actor's mean with
z = mu; a gate takes its argmax); observation noise is on, pushes are off and the domain
randomisation is on by default (`--noise-scale`, `--pushes`, `--randomize-scale`). Each
seed draws new randomisation and noise for every segment (the env key is
fold_in(PRNGKey(seed), segment), so a result does not depend on how envs are batched).
All segments x seeds run as parallel envs in chunks of `--batch`, the last one padded so
every chunk has one compiled shape; several devices split each chunk. Without
`--motions` the runs' own library is used (the synthetic one, restricted to the union
of their expert groups).

Per-frame metrics compare the robot after each control step with the reference frame it
was tracking (pure functions of the two states, `frame_errors`):
- E_mpjpe (mm): mean over the tracked bodies (`robot.TRACKED_BODIES`, the ones a mocap
  suit sees, less the pelvis, whose error in its own frame is zero) of |p - p_ref|, each
  relative to its pelvis in its pelvis frame (as the termination rule measures them);
- E_mpjae (rad): mean |q - q_ref| over the 29 joints;
- E_plve (mm/frame): |v - v_ref| of the pelvis linear velocity, each in its own pelvis
  frame, times the control dt (0.02 s).
A segment fails when the env terminates it (a tracked body > 0.5 m off, a shoulder
height > 0.3 m off, or a non-finite state); SR is the share of segments that never fail.
Errors count the frames up to a failure (the failing frame, possibly non-finite, is left
out) and pool them frame-weighted: "success" over the frames of successful segments (the
paper's tables; failed segments would otherwise add their easy early frames), "all"
over every counted frame. Per category and overall: mean +- std (population) over seeds.
- SR versus threshold d: a segment succeeds when it never fails and its largest
  tracked-body error stays <= d (at d = 0.5 m this is SR).
- Switching (agents with `choice`): |dq_target| (deg/frame) = mean over the 29 joints of
  the change of the applied target between consecutive control steps, at steps where
  the chosen expert changed and at the others; expert use = share of steps per expert.
- VAE prediction (agents with `predict_future` and a prior): mean absolute error of the
  predicted M_t^+ (z = mu) against the clean true one: pelvis height (mm) and joint
  positions (rad), per future offset (+5, +10, +20 frames).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from telegate_jax import robot
from telegate_jax.envs.observations import REF_LAYOUT
from telegate_jax.motion.library import FUTURE_OFFSETS

CONTROL_DT = 0.02
THRESHOLDS = tuple(round(0.1 + 0.05 * i, 2) for i in range(9))   # 0.10 .. 0.50 m
MPJPE_BODIES = np.array([b for b in robot.TRACKED_BODIES if b != 0], np.int32)
PELVIS_HEIGHT = REF_LAYOUT["pelvis_height"][0]
JOINT_SLICE = slice(*REF_LAYOUT["joint_pos"])
NUM_TRACE = 8                      # envs whose per-step trajectories a rollout returns
DEFAULT_BATCH_GPU, DEFAULT_BATCH_CPU = 4096, 64
TABLE_METRICS = (("sr", "SR", "{:.1f}", 100.0), ("plve", "E_plve (mm/frame)", "{:.2f}", 1.0),
                 ("mpjpe", "E_mpjpe (mm)", "{:.2f}", 1.0), ("mpjae", "E_mpjae (rad)", "{:.3f}", 1.0))
CATEGORY_LABELS = {"walk": "Walk", "run": "Run", "dance": "Dance", "martial_arts": "Martial arts",
                   "fall_recovery": "Fall recovery", "jump": "Jump"}


class EvaluationError(ValueError):
    """Bad input to the evaluation (a run, a motion file, a flag): the message says which."""


# ---------------------------------------------------------------- per-frame metrics (pure)

def frame_errors(robot_s, ref_s, dt=CONTROL_DT) -> dict:
    """Errors of one frame between two `BodyState`s (SI units; vmap for batches):
    mpjpe (m), mpjae (rad), plve (m/frame) and body_max (m, the largest tracked-body
    error, for SR versus threshold)."""
    import jax.numpy as jnp

    from telegate_jax.envs import quat
    from telegate_jax.envs.observations import body_pos_local

    body = jnp.linalg.norm(body_pos_local(robot_s.body_pos, robot_s.body_quat)
                           - body_pos_local(ref_s.body_pos, ref_s.body_quat), axis=-1)
    v = quat.rotate_inv(robot_s.body_quat[0], robot_s.body_lin_vel[0])
    v_ref = quat.rotate_inv(ref_s.body_quat[0], ref_s.body_lin_vel[0])
    return {"mpjpe": body[MPJPE_BODIES].mean(),
            "mpjae": jnp.abs(robot_s.joint_pos - ref_s.joint_pos).mean(),
            "plve": jnp.linalg.norm(v - v_ref) * dt,
            "body_max": body[np.asarray(robot.TRACKED_BODIES)].max()}


def segment_stats(err: dict, terminated, truncated, *, dq_deg=None, choice=None, num_experts=1,
                  vae_err=None) -> dict:
    """Reduce one segment's per-step values (leading axis T, step t gives frame t+1) to
    sums and counts; pure, so a rollout and a kinematic playback share it.

    err: `frame_errors` per step; terminated/truncated: the env's flags per step (after
    the episode ends later steps are ignored); dq_deg: mean |q_target(t) - q_target(t-1)|
    in deg; choice: the expert used at step t; vae_err: {"pelvis_height", "joint_pos"}
    absolute errors per step and future offset, (T, 3)."""
    import jax.numpy as jnp

    terminated = jnp.asarray(terminated, bool)
    done = terminated | jnp.asarray(truncated, bool)
    steps = jnp.arange(done.shape[0])
    alive = (jnp.cumsum(done) - done) == 0          # the episode was running before step t
    counted = alive & ~terminated                    # frames whose errors count
    total = lambda x, m=counted: jnp.where(m, x, 0.0).sum()  # noqa: E731
    out = {"failed": jnp.any(alive & terminated), "steps": alive.sum(), "frames": counted.sum(),
           "body_max": jnp.where(counted, err["body_max"], 0.0).max(initial=0.0)}
    for k in ("mpjpe", "mpjae", "plve"):
        out["sum_" + k] = total(err[k])
    if dq_deg is not None:
        ch = jnp.zeros(done.shape[0], jnp.int32) if choice is None else jnp.asarray(choice, jnp.int32)
        prev = jnp.concatenate([ch[:1], ch[:-1]])
        valid = alive & (steps >= 1)                 # step 0's previous target is the reference
        switched = ch != prev
        out["switch_sum"] = total(dq_deg, valid & switched)
        out["switch_n"] = (valid & switched).sum()
        out["other_sum"] = total(dq_deg, valid & ~switched)
        out["other_n"] = (valid & ~switched).sum()
        out["expert_steps"] = jnp.where(alive[:, None], jnp.eye(num_experts)[ch], 0.0).sum(0)
    if vae_err is not None:
        for k in ("pelvis_height", "joint_pos"):
            out["vae_" + k] = jnp.where(alive[:, None], vae_err[k], 0.0).sum(0)
        out["vae_n"] = alive.sum()
    return out


# ---------------------------------------------------------------- aggregation (numpy, pure)

def _ratio(num, den):
    den = float(np.sum(den))
    return float(np.sum(num)) / den if den > 0 else float("nan")


def seed_metrics(stats: dict, mask, gated=True) -> dict:
    """Metrics of one seed over the segments in `mask` (numpy stats from `segment_stats`).
    Not gated: the switching statistics reduce to the mean |dq_target| of every step."""
    mask = np.asarray(mask, bool)
    s = {k: np.asarray(v)[mask] for k, v in stats.items()}
    ok = ~s["failed"]
    out = {"sr": float(ok.mean()) if mask.any() else float("nan")}
    for which, sel in (("success", ok), ("all", np.ones_like(ok))):
        out[which] = {"mpjpe": 1000.0 * _ratio(s["sum_mpjpe"][sel], s["frames"][sel]),
                      "mpjae": _ratio(s["sum_mpjae"][sel], s["frames"][sel]),
                      "plve": 1000.0 * _ratio(s["sum_plve"][sel], s["frames"][sel])}
    out["sr_vs_threshold"] = sr_vs_threshold(s["failed"], s["body_max"])
    if "switch_sum" in s and not gated:
        out["dq_target_deg"] = _ratio(s["other_sum"], s["other_n"])
    elif "switch_sum" in s:
        out["switching"] = {"at_switch": _ratio(s["switch_sum"], s["switch_n"]),
                            "elsewhere": _ratio(s["other_sum"], s["other_n"]),
                            "switches": float(np.sum(s["switch_n"])),
                            "steps": float(np.sum(s["switch_n"]) + np.sum(s["other_n"]))}
        use = np.sum(s["expert_steps"], axis=0)
        out["expert_use"] = (use / use.sum()).tolist() if use.sum() > 0 else [float("nan")] * len(use)
    if "vae_n" in s:
        n = float(np.sum(s["vae_n"]))
        out["vae"] = {"pelvis_height_mm": (1000.0 * np.sum(s["vae_pelvis_height"], 0) / n).tolist()
                      if n else [float("nan")] * 3,
                      "joint_pos_rad": (np.sum(s["vae_joint_pos"], 0) / n).tolist()
                      if n else [float("nan")] * 3}
    return out


def sr_vs_threshold(failed, body_max, thresholds=THRESHOLDS) -> list:
    """SR at each body-error threshold: never failed and max tracked-body error <= d."""
    failed, body_max = np.asarray(failed, bool), np.asarray(body_max)
    if failed.size == 0:
        return [float("nan")] * len(thresholds)
    return [float(np.mean(~failed & (body_max <= d))) for d in thresholds]


def mean_std(per_seed: list):
    """Mean and population std over seeds of nested dicts/lists of floats (NaN ignored)."""
    first = per_seed[0]
    if isinstance(first, dict):
        return {k: mean_std([p[k] for p in per_seed]) for k in first}
    a = np.asarray(per_seed, float)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, std = np.nanmean(a, axis=0), np.nanstd(a, axis=0)
    if a.ndim == 1:
        return {"mean": float(mean), "std": float(std)}
    return {"mean": mean.tolist(), "std": std.tolist()}


def summarize(stats: dict, seeds, categories, gated=True) -> dict:
    """Overall and per-category metrics, mean +- std over seeds. stats: numpy arrays with
    one row per env; seeds, categories: per env (category names)."""
    seeds, categories = np.asarray(seeds), np.asarray(categories)
    seed_ids = sorted(set(seeds.tolist()))
    out = {"overall": mean_std([seed_metrics(stats, seeds == s, gated) for s in seed_ids]),
           "categories": {}}
    for cat in [c for c in robot.CATEGORIES if c in set(categories.tolist())]:
        out["categories"][cat] = mean_std([seed_metrics(stats, (seeds == s) & (categories == cat), gated)
                                           for s in seed_ids])
    return out


def segment_table(stats: dict, seg_ids, library) -> list:
    """Per segment (mean over seeds): clip, category, start, length, SR and all-frame errors."""
    seg_ids = np.asarray(seg_ids)
    rows = []
    for i in range(library.num_segments):
        m = seg_ids == i
        if not m.any():
            continue
        s = {k: np.asarray(v)[m] for k, v in stats.items()}
        clip = int(library.seg_clip[i])
        rows.append({"segment": i, "clip": library.clip_names[clip],
                     "category": robot.CATEGORIES[int(library.seg_category[i])],
                     "start_s": float((library.seg_start[i] - library.clip_start[clip]) / library.fps),
                     "frames": int(library.seg_length[i]), "sr": float(np.mean(~s["failed"])),
                     "mpjpe": 1000.0 * _ratio(s["sum_mpjpe"], s["frames"]),
                     "mpjae": _ratio(s["sum_mpjae"], s["frames"]),
                     "plve": 1000.0 * _ratio(s["sum_plve"], s["frames"]),
                     "survived_s": float(np.mean(s["frames"]) / library.fps)})
    return rows


# ---------------------------------------------------------------- rollout (jax)

def is_gated(agent) -> bool:
    return hasattr(agent, "choice")


def has_prior(agent) -> bool:
    return hasattr(agent, "predict_future") and bool(getattr(agent, "use_vae", True))


def make_rollout(env, agent, num_steps: int, stop_early: bool = True):
    """rollout(params, norm, env_params, lib, segments (B,), keys (B, 2), trace_idx (K,))
    -> (per-env `segment_stats`, traces of the envs in trace_idx: (K, T, ...)).

    A `while_loop` over at most `num_steps` control steps; with `stop_early` it ends once
    every env's episode has ended (weak policies on hard segments fail fast), and steps
    never run count as ended. `stop_early=False` (rendering) always runs all steps, so a
    fallen robot's trajectory continues. Not jitted here (see `compile_rollout`)."""
    import jax
    import jax.numpy as jnp

    from telegate_jax.envs import rewards

    gated, prior = is_gated(agent), has_prior(agent)
    num_experts = int(getattr(agent, "num_experts", 1)) if gated else 1

    def rollout(params, norm, env_params, lib, segments, keys, trace_idx):
        state0 = jax.vmap(env.reset, in_axes=(None, None, 0, 0))(env_params, lib, keys, segments)

        def one_step(state):
            obs = state.obs
            action = agent.deterministic(params, norm, obs)
            choice = (agent.choice(params, norm, obs).astype(jnp.int32) if gated
                      else jnp.zeros(segments.shape, jnp.int32))
            nxt = jax.vmap(env.step, in_axes=(None, None, 0, 0))(env_params, lib, state, action)
            robot_s = jax.vmap(env.robot_state)(nxt.data)
            ref_s = jax.vmap(rewards.reference_state, in_axes=(None, 0))(lib, nxt.frame)
            out = {"err": jax.vmap(frame_errors)(robot_s, ref_s),
                   "terminated": nxt.terminated, "truncated": nxt.truncated, "choice": choice,
                   "dq_deg": jnp.degrees(jnp.abs(nxt.prev_target - state.prev_target).mean(-1))}
            trace = {"qpos": nxt.data.qpos, "q_target": nxt.prev_target, "choice": choice,
                     "frame": nxt.frame, "future": obs.future}
            if prior:
                pred = agent.predict_future(params, norm, obs)
                out["vae"] = {"pelvis_height": jnp.abs(pred[..., PELVIS_HEIGHT]
                                                       - obs.future[..., PELVIS_HEIGHT]),
                              "joint_pos": jnp.abs(pred[..., JOINT_SLICE]
                                                   - obs.future[..., JOINT_SLICE]).mean(-1)}
                trace["pred"] = pred
            trace = jax.tree_util.tree_map(lambda x: x[trace_idx], trace)
            return nxt, out, trace

        _, out_shape, trace_shape = jax.eval_shape(one_step, state0)
        buffers = jax.tree_util.tree_map(lambda x: jnp.zeros((num_steps,) + x.shape, x.dtype),
                                         (out_shape, trace_shape))
        buffers[0]["truncated"] = jnp.ones_like(buffers[0]["truncated"])  # steps never run

        def cond(carry):
            t, _, ended, _ = carry
            return (t < num_steps) & ~(stop_early & jnp.all(ended))

        def body(carry):
            t, state, ended, bufs = carry
            nxt, out, trace = one_step(state)
            bufs = jax.tree_util.tree_map(lambda b, x: b.at[t].set(x), bufs, (out, trace))
            return t + 1, nxt, ended | nxt.terminated | nxt.truncated, bufs

        ended0 = jnp.zeros(segments.shape, bool)
        _, _, _, (out, trace) = jax.lax.while_loop(cond, body, (jnp.int32(0), state0, ended0, buffers))
        stats = jax.vmap(lambda o: segment_stats(
            o["err"], o["terminated"], o["truncated"], dq_deg=o["dq_deg"], choice=o["choice"],
            num_experts=num_experts, vae_err=o.get("vae")), in_axes=1)(out)
        trace = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), trace)
        done = out["terminated"] | out["truncated"]
        trace["qpos0"] = state0.data.qpos[trace_idx]
        trace["alive"] = jnp.swapaxes((jnp.cumsum(done, 0) - done) == 0, 0, 1)[trace_idx]
        trace["failed_at"] = jnp.swapaxes(out["terminated"], 0, 1)[trace_idx]
        return stats, trace

    return rollout


def _fingerprint(x, depth=0):
    """What an agent's compiled code depends on: its type and settings, recursively (flax
    modules by their field repr, arrays by value); callables and ids left out."""
    if depth > 4:
        return "..."
    if isinstance(x, (bool, int, float, str, type(None))):
        return repr(x)
    if isinstance(x, (tuple, list)):
        return "(" + ",".join(_fingerprint(v, depth + 1) for v in x) + ")"
    if isinstance(x, dict):
        return "{" + ",".join(f"{k}:{_fingerprint(v, depth + 1)}" for k, v in sorted(x.items())) + "}"
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        return f"array{np.asarray(x).tolist()}"
    try:
        import flax.linen as nn

        if isinstance(x, nn.Module):
            return repr(x)
    except ImportError:  # pragma: no cover
        pass
    if hasattr(x, "__dict__"):
        import inspect

        items = {k: v for k, v in vars(x).items() if not (inspect.isfunction(v) or inspect.ismethod(v))}
        return type(x).__qualname__ + _fingerprint(items, depth + 1)
    return type(x).__qualname__


def compile_rollout(env, agent, num_steps: int, compiled: dict | None = None, stop_early=True):
    """The jitted rollout, shared through `compiled` (a dict the caller keeps) by every
    run with the same env, the same agent settings (`_fingerprint`) and length."""
    import jax

    key = ("evaluate.rollout", id(env), _fingerprint(agent), num_steps, stop_early)
    if compiled is not None and key in compiled:
        return compiled[key]
    fn = jax.jit(make_rollout(env, agent, num_steps, stop_early))
    if compiled is not None:
        compiled[key] = fn
    return fn


def env_keys(seeds, segments):
    """One PRNG key per (seed, segment) pair, independent of the batching."""
    import jax

    return np.asarray(jax.vmap(lambda s, i: jax.random.fold_in(jax.random.PRNGKey(s), i))(
        np.asarray(seeds, np.uint32), np.asarray(segments, np.uint32)))


def num_steps_for(library, max_episode_steps: int) -> int:
    """Control steps that cover every segment: its length - 1, capped by the time limit."""
    return int(max(1, min(int(np.max(library.seg_length)) - 1, max_episode_steps)))


@dataclass
class Settings:
    """The evaluation protocol's knobs (the CLI's flags)."""

    seeds: int = 4
    noise_scale: float = 1.0
    randomize_scale: float = 1.0
    pushes: bool = False
    batch: int | None = None

    def validate(self):
        if self.seeds < 1:
            raise EvaluationError(f"--seeds {self.seeds}: need at least 1")
        for name in ("noise_scale", "randomize_scale"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise EvaluationError(f"--{name.replace('_', '-')} {v}: must be a finite number >= 0")
        if self.batch is not None and self.batch < 1:
            raise EvaluationError(f"--batch {self.batch}: need at least 1")
        return self


def eval_env(run_cfg, cache: dict | None = None):
    """A TrackingEnv with the run's env config (profile and all) but no auto-reset."""
    from telegate_jax.envs.tracking import TrackingEnv

    cfg = run_cfg.env.copy_and_resolve_references()
    cfg.auto_reset = False
    key = ("evaluate.env", json.dumps(cfg.to_dict(), sort_keys=True, default=str))
    if cache is not None and key in cache:
        return cache[key]
    env = TrackingEnv(cfg)
    if cache is not None:
        cache[key] = env
    return env


def eval_params(env, library, settings: Settings, **overrides):
    import jax.numpy as jnp

    """The env's parameters under the evaluation protocol (float32 scalars: no recompiles)."""
    p = env.default_params(library).replace(
        noise_scale=jnp.float32(settings.noise_scale), randomize_scale=jnp.float32(settings.randomize_scale),
        push_scale=jnp.float32(1.0 if settings.pushes else 0.0))
    return p.replace(**{k: jnp.float32(v) for k, v in overrides.items()})


def _batch_size(settings: Settings, total: int) -> int:
    import jax

    n_dev = jax.device_count()
    want = settings.batch or (DEFAULT_BATCH_GPU if jax.default_backend() != "cpu" else DEFAULT_BATCH_CPU)
    b = min(want, total)
    return int(math.ceil(b / n_dev) * n_dev)


def _placement(split: bool):
    """Where a chunk's arrays go: split over the local devices along the leading axis
    (`split`) or replicated on all of them; None on one device (JAX's default)."""
    import jax

    if jax.device_count() == 1:
        return None
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("d",))
    spec = jax.sharding.PartitionSpec("d") if split else jax.sharding.PartitionSpec()
    return jax.sharding.NamedSharding(mesh, spec)


def _put(tree, split: bool):
    import jax

    where = _placement(split)
    return tree if where is None else jax.device_put(tree, where)


def run_envs(fn, run, env_params, dlib, seg_ids, seeds, batch: int, trace_envs=(), label="",
             progress=True):
    """Run every (segment, seed) env in chunks of `batch`: (stats as numpy arrays, one row
    per env; traces of the env indices in `trace_envs`, by index)."""
    import jax

    total = len(seg_ids)
    keys = env_keys(seeds, seg_ids)
    chunks = int(math.ceil(total / batch))
    parts, traces = [], {}
    params, normalizer, env_params, dlib = _put((run.params, run.normalizer, env_params, dlib), False)
    t0 = time.time()
    for c in range(chunks):
        idx = np.arange(c * batch, min((c + 1) * batch, total))
        pad = np.concatenate([idx, np.full(batch - len(idx), idx[0])])
        wanted = [e for e in trace_envs if e in set(idx.tolist())][:NUM_TRACE]
        local = [int(np.where(pad == e)[0][0]) for e in wanted]
        trace_idx = np.array((local + [0] * NUM_TRACE)[:NUM_TRACE], np.int32)
        segs = _put(np.asarray(seg_ids, np.int32)[pad], True)
        stats, trace = fn(params, normalizer, env_params, dlib, segs, _put(keys[pad], True),
                          _put(trace_idx, False))
        stats = jax.device_get(stats)
        parts.append({k: np.asarray(v)[:len(idx)] for k, v in stats.items()})
        if wanted:
            trace = jax.device_get(trace)
            for j, e in enumerate(wanted):
                traces[e] = {k: np.asarray(v)[j] for k, v in trace.items()}
        if progress:
            done, el = int(idx[-1]) + 1, time.time() - t0
            eta = el / done * (total - done)
            print(f"  {label}: {done}/{total} envs (chunk {c + 1}/{chunks}) {el:.0f} s elapsed, "
                  f"eta {eta:.0f} s", file=sys.stderr, flush=True)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}, traces


def first_segment_per_category(library, segments=None) -> dict:
    """{category: its first segment among `segments` (default all)}, in CATEGORIES order."""
    out = {}
    for i in range(library.num_segments) if segments is None else segments:
        out.setdefault(robot.CATEGORIES[int(library.seg_category[i])], int(i))
    return {c: out[c] for c in robot.CATEGORIES if c in out}


def evaluate_run(run, library, settings: Settings, *, compiled: dict | None = None,
                 progress=True, env_overrides: dict | None = None, segments=None) -> dict:
    """Evaluate one loaded run on `library`: {"summary", "segments", "stats", "traces",
    "meta"}. `segments`: the segment indices to run (default all)."""
    settings.validate()
    compiled = {} if compiled is None else compiled
    env = eval_env(run.cfg, compiled)
    agent = run.agent
    num_steps = num_steps_for(library, env.max_episode_steps)
    fn = compile_rollout(env, agent, num_steps, compiled)
    dlib = library.to_device()
    env_params = eval_params(env, library, settings, **(env_overrides or {}))
    segs = np.arange(library.num_segments) if segments is None else np.asarray(segments, int)
    seg_ids = np.tile(segs, settings.seeds)
    seeds = np.repeat(np.arange(settings.seeds), len(segs))
    batch = _batch_size(settings, len(seg_ids))
    label = run.run_dir.name
    # trace seed 0 of each category's first segment (VAE plot) and, for a gate, more seed-0
    # envs: the switching plot's segment is then usually traced without a second pass
    per_cat = first_segment_per_category(library, segs)
    pos = {int(s): int(np.where(seg_ids == s)[0][0]) for s in per_cat.values()}
    trace_envs = list(pos.values())
    if is_gated(agent):
        extra = [e for e in range(len(segs)) if e not in trace_envs]
        trace_envs += extra[:max(0, NUM_TRACE - len(trace_envs))]
    if progress:
        print(f"{label}: {len(segs)} segments x {settings.seeds} seeds = {len(seg_ids)} envs, "
              f"{num_steps} steps, batch {batch} (the first chunk compiles)", file=sys.stderr, flush=True)
    t0 = time.time()
    stats, traces = run_envs(fn, run, env_params, dlib, seg_ids, seeds, batch,
                             trace_envs=trace_envs, label=label, progress=progress)
    vae_traces = {c: traces[pos[s]] for c, s in per_cat.items()}
    switch_trace = None
    if is_gated(agent):
        # the seed-0 segment with the most switches, re-run with its trajectory traced
        first = seeds == 0
        best = int(np.argmax(np.where(first, stats["switch_n"], -1)))
        if best not in traces:
            _, tr = run_envs(fn, run, env_params, dlib, seg_ids[best:best + 1].repeat(batch),
                             seeds[best:best + 1].repeat(batch), batch, trace_envs=[0],
                             label=label + " (switching trace)", progress=False)
            traces[best] = tr[0]
        switch_trace = {"segment": int(seg_ids[best]), **traces[best]}
    categories = np.array([robot.CATEGORIES[int(library.seg_category[s])] for s in seg_ids])
    summary = summarize(stats, seeds, categories, gated=is_gated(agent))
    return {"summary": summary, "segments": segment_table(stats, seg_ids, library),
            "stats": stats, "seeds": seeds, "seg_ids": seg_ids,
            "traces": {"vae": vae_traces, "switching": switch_trace},
            "meta": {"run": str(run.run_dir), "step": run.step, "stage": run.cfg.get("stage", "expert"),
                     "gated": is_gated(agent), "prior": has_prior(agent),
                     "num_experts": int(getattr(agent, "num_experts", 1)), "envs": len(seg_ids),
                     "steps": num_steps, "wall_s": time.time() - t0}}


# ---------------------------------------------------------------- report

def _fmt(ms: dict, fmt: str, scale: float, pct=False) -> str:
    m, s = ms["mean"] * scale, ms["std"] * scale
    if not math.isfinite(m):
        return "–"
    return f"{fmt.format(m)}±{fmt.format(s)}" + ("%" if pct else "")


def _row(label: str, metrics: dict, which: str) -> str:
    cells = []
    for key, _, fmt, scale in TABLE_METRICS:
        ms = metrics["sr"] if key == "sr" else metrics[which][key]
        cells.append(_fmt(ms, fmt, scale, pct=key == "sr"))
    return f"| {label} | " + " | ".join(cells) + " |"


def _header(first: str) -> list:
    names = [f"{name} {'↑' if key == 'sr' else '↓'}" for key, name, _, _ in TABLE_METRICS]
    return [f"| {first} | " + " | ".join(names) + " |", "|---|" + "---|" * len(TABLE_METRICS)]


def table_markdown(results: dict, protocol: dict) -> str:
    """table.md: methods (overall), then each run by category, on successful segments and on
    all frames; then switching and VAE tables where they apply."""
    lines = ["# Tracking evaluation", "",
             f"Motions: {protocol['motions']} ({protocol['segments']} segments); "
             f"{protocol['seeds']} seeds, mean±std over seeds; observation noise "
             f"x{protocol['noise_scale']:g}, randomisation x{protocol['randomize_scale']:g}, "
             f"pushes {'on' if protocol['pushes'] else 'off'}. "
             "Errors on the frames of successful segments; the second table on all frames.", ""]
    for which, title in (("success", "successful segments"), ("all", "all frames")):
        lines += [f"## Methods ({title})", ""] + _header("Method")
        lines += [_row(name, r["summary"]["overall"], which) for name, r in results.items()] + [""]
    for name, r in results.items():
        lines += [f"## {name} by category (successful segments)", ""] + _header("Category")
        for cat, m in r["summary"]["categories"].items():
            lines.append(_row(CATEGORY_LABELS.get(cat, cat), m, "success"))
        lines += [_row("**Overall**", r["summary"]["overall"], "success"), ""]
    gated = {n: r for n, r in results.items() if "switching" in r["summary"]["overall"]
             and r["meta"]["gated"]}
    if gated:
        lines += ["## Switching smoothness (mean |Δ q_target|, deg/frame)", "",
                  "| Method | at switches | elsewhere | switches / steps | expert use |",
                  "|---|---|---|---|---|"]
        for name, r in gated.items():
            sw = r["summary"]["overall"]["switching"]
            use = ", ".join(f"{u:.2f}" for u in r["summary"]["overall"]["expert_use"]["mean"])
            at, other = _fmt(sw["at_switch"], "{:.2f}", 1), _fmt(sw["elsewhere"], "{:.2f}", 1)
            lines.append(f"| {name} | {at} | {other} | {sw['switches']['mean']:.0f} / "
                         f"{sw['steps']['mean']:.0f} | {use} |")
        lines.append("")
    prior = {n: r for n, r in results.items() if "vae" in r["summary"]["overall"]}
    if prior:
        offs = ", ".join(f"+{o}" for o in FUTURE_OFFSETS)
        lines += [f"## VAE prediction error of M_t^+ (frames {offs})", "",
                  "| Method | pelvis height (mm) | joint positions (rad) |", "|---|---|---|"]
        for name, r in prior.items():
            v = r["summary"]["overall"]["vae"]
            h = " / ".join(f"{x:.1f}" for x in v["pelvis_height_mm"]["mean"])
            q = " / ".join(f"{x:.3f}" for x in v["joint_pos_rad"]["mean"])
            lines.append(f"| {name} | {h} | {q} |")
        lines.append("")
    return "\n".join(lines)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_report(results: dict, protocol: dict, out_dir, library) -> list:
    """metrics.json, table.md and the plots; returns the paths written."""
    from telegate_jax import plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    doc = {"protocol": protocol,
           "units": {"sr": "fraction", "mpjpe": "mm", "mpjae": "rad", "plve": "mm/frame",
                     "switching": "deg/frame", "thresholds": "m", "vae.pelvis_height_mm": "mm",
                     "vae.joint_pos_rad": "rad"},
           "thresholds_m": list(THRESHOLDS),
           "runs": {n: {"meta": r["meta"], **r["summary"], "segments": r["segments"]}
                    for n, r in results.items()}}
    (out / "metrics.json").write_text(json.dumps(_jsonable(doc), indent=1, allow_nan=False))
    (out / "table.md").write_text(table_markdown(results, protocol))
    written += [out / "metrics.json", out / "table.md"]
    curves = {n: r["summary"]["overall"]["sr_vs_threshold"] for n, r in results.items()}
    written.append(plots.sr_vs_threshold(THRESHOLDS, curves, out / "sr_vs_threshold.png"))
    gated = [n for n, r in results.items() if r["traces"]["switching"] is not None]
    for n in gated:
        r = results[n]
        tr = r["traces"]["switching"]
        sw = r["summary"]["overall"]["switching"]
        name = "switching.png" if len(gated) == 1 else f"switching_{n}.png"
        seg = tr["segment"]
        title = (f"{n}: {library.clip_names[int(library.seg_clip[seg])]} (segment {seg}); "
                 f"|Δq_target| {sw['at_switch']['mean']:.2f}°/frame at switches, "
                 f"{sw['elsewhere']['mean']:.2f} elsewhere")
        steps = int(tr["alive"].sum())
        written.append(plots.expert_switching(
            np.arange(steps) * CONTROL_DT, tr["q_target"][:steps], tr["choice"][:steps],
            r["meta"]["num_experts"], out / name, title=title))
    prior = [n for n, r in results.items() if r["meta"]["prior"] and r["traces"]["vae"]]
    for n in prior:
        r = results[n]
        name = "vae_prediction.png" if len(prior) == 1 else f"vae_prediction_{n}.png"
        v = r["summary"]["overall"]["vae"]
        written.append(plots.vae_prediction(
            r["traces"]["vae"], out / name, dt=CONTROL_DT, offsets=FUTURE_OFFSETS,
            title=(f"{n}: VAE prediction of M_t^+ (z = mu); MAE at +{FUTURE_OFFSETS[-1]}: pelvis "
                   f"height {v['pelvis_height_mm']['mean'][-1]:.1f} mm, "
                   f"joints {v['joint_pos_rad']['mean'][-1]:.3f} rad")))
    return written


# ---------------------------------------------------------------- CLI

class _Parser(argparse.ArgumentParser):
    def error(self, message):
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def _parser():
    p = _Parser(prog="python -m telegate_jax.evaluate", description=__doc__.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", action="append", required=True, help="run folder (repeat for several)")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
    p.add_argument("--motions", nargs="+", default=None, help="motion files/folders or a library npz")
    p.add_argument("--fps", type=float, default=None, help="frame rate of CSV motions without a sidecar")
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


def _load_runs(paths, step):
    from telegate_jax.stages.runs import load_run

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


def _library(runs, motions, fps):
    from telegate_jax.motion import library as lib_mod
    from telegate_jax.motion.formats import MotionFormatError

    if motions:
        for m in motions:
            if not Path(m).exists():
                raise EvaluationError(f"{m}: no such motion file or folder")
        try:
            return lib_mod.load_motions(motions, fps=fps), " ".join(str(m) for m in motions)
        except (MotionFormatError, ValueError, OSError) as exc:
            raise EvaluationError(str(exc)) from None
    from telegate_jax.train import load_library

    groups = set()
    for r in runs:
        g = [x for x in str(r.cfg.get("groups", "")).split(",") if x]
        if not g:
            groups = set()
            break
        groups |= set(g)
    cfg = runs[0].cfg.copy_and_resolve_references()
    cfg.groups = ",".join(sorted(groups, key=robot.EXPERT_GROUPS.index))
    cfg.motions = ""
    lib = load_library(cfg)
    return lib, f"synthetic ({cfg.synth_minutes:g} min, seed {cfg.synth_seed}, groups {cfg.groups or 'all'})"


def limit_segments(library, per_category: int | None) -> np.ndarray:
    """All segments, or at most `per_category` of each category, evenly spaced."""
    segs = np.arange(library.num_segments)
    if per_category is None:
        return segs
    keep = []
    for c in sorted(set(np.asarray(library.seg_category).tolist())):
        idx = segs[np.asarray(library.seg_category) == c]
        pick = np.unique(np.linspace(0, len(idx) - 1, min(per_category, len(idx))).round().astype(int))
        keep += idx[pick].tolist()
    return np.array(sorted(keep))


def _run_names(runs) -> list:
    names = [r.run_dir.name or str(r.run_dir) for r in runs]
    if len(set(names)) < len(names):
        names = [str(r.run_dir) for r in runs]
    return names


def main(argv=None, compiled: dict | None = None) -> int:
    args = _parser().parse_args(argv)
    from telegate_jax import jax_cache

    jax_cache.enable()
    try:
        settings = Settings(seeds=args.seeds, noise_scale=args.noise_scale,
                            randomize_scale=args.randomize_scale, pushes=args.pushes,
                            batch=args.batch).validate()
        if args.limit is not None and args.limit < 1:
            raise EvaluationError(f"--limit {args.limit}: need at least 1")
        if args.fps is not None and not args.fps > 0:
            raise EvaluationError(f"--fps {args.fps}: must be > 0")
        runs = _load_runs(args.run, args.step)
        library, motions_label = _library(runs, args.motions, args.fps)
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
