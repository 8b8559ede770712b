"""The evaluation rollout: every (segment, seed) env from the segment's first frame, the
deterministic policy, in chunks of parallel envs (the protocol: `telegate_jax.evaluate`).

`make_rollout` builds the pure function (a `while_loop` over control steps that stops once
every env has ended), `compile_rollout` jits it once per env, agent settings and length
(shared through a `compiled` dict), `run_envs` feeds it chunks, and `evaluate_run` does a
loaded run from start to summary. The in-training evaluation (`evaluate.in_training`)
calls the same pieces with the parameters being trained.
"""

from __future__ import annotations

import inspect
import json
import math
import sys
import time
from dataclasses import dataclass

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from telegate_jax import robot
from telegate_jax.envs import frames
from telegate_jax.envs.tracking import TrackingEnv
from telegate_jax.evaluate.metrics import frame_errors, segment_stats, segment_table, summarize

PELVIS_HEIGHT = robot.REF_LAYOUT["pelvis_height"][0]
JOINT_SLICE = slice(*robot.REF_LAYOUT["joint_pos"])
NUM_TRACE = 8                      # envs whose per-step trajectories a rollout returns
DEFAULT_BATCH_GPU, DEFAULT_BATCH_CPU = 4096, 64


class EvaluationError(ValueError):
    """Bad input to the evaluation (a run, a motion file, a flag): the message says which."""


def is_gated(agent) -> bool:
    return bool(agent.gated)


def has_prior(agent) -> bool:
    return bool(agent.use_vae)


def make_rollout(env, agent, num_steps: int, stop_early: bool = True):
    """rollout(params, norm, env_params, lib, segments (B,), keys (B, 2), trace_idx (K,))
    -> (per-env `segment_stats`, traces of the envs in trace_idx: (K, T, ...)).

    A `while_loop` over at most `num_steps` control steps; with `stop_early` it ends once
    every env's episode has ended (weak policies on hard segments fail fast), and steps
    never run count as ended. `stop_early=False` (rendering) always runs all steps, so a
    fallen robot's trajectory continues. Not jitted here (see `compile_rollout`)."""
    gated, prior = is_gated(agent), has_prior(agent)
    num_experts = int(agent.num_experts) if gated else 1

    def rollout(params, norm, env_params, lib, segments, keys, trace_idx):
        state0 = jax.vmap(env.reset, in_axes=(None, None, 0, 0))(env_params, lib, keys, segments)

        def one_step(state):
            obs = state.obs
            action = agent.deterministic(params, norm, obs)
            choice = (agent.choice(params, norm, obs).astype(jnp.int32) if gated
                      else jnp.zeros(segments.shape, jnp.int32))
            nxt = jax.vmap(env.step, in_axes=(None, None, 0, 0))(env_params, lib, state, action)
            robot_s = jax.vmap(env.robot_state)(nxt.data)
            ref_s = jax.vmap(frames.reference_state, in_axes=(None, 0))(lib, nxt.frame)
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
    if isinstance(x, nn.Module):
        return repr(x)
    if hasattr(x, "__dict__"):
        items = {k: v for k, v in vars(x).items() if not (inspect.isfunction(v) or inspect.ismethod(v))}
        return type(x).__qualname__ + _fingerprint(items, depth + 1)
    return type(x).__qualname__


def compile_rollout(env, agent, num_steps: int, compiled: dict | None = None, stop_early=True):
    """The jitted rollout, shared through `compiled` (a dict the caller keeps) by every
    run with the same env, the same agent settings (`_fingerprint`) and length."""
    key = ("evaluate.rollout", id(env), _fingerprint(agent), num_steps, stop_early)
    if compiled is not None and key in compiled:
        return compiled[key]
    fn = jax.jit(make_rollout(env, agent, num_steps, stop_early))
    if compiled is not None:
        compiled[key] = fn
    return fn


def env_keys(seeds, segments):
    """One PRNG key per (seed, segment) pair, independent of the batching."""
    return np.asarray(jax.vmap(lambda s, i: jax.random.fold_in(jax.random.PRNGKey(s), i))(
        np.asarray(seeds, np.uint32), np.asarray(segments, np.uint32)))


def num_steps_for(library, max_episode_steps: int) -> int:
    """Control steps that cover every segment: its length - 1, capped by the time limit
    (`eval_env` with the library sets one that covers them)."""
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


def eval_env(run_cfg, cache: dict | None = None, library=None):
    """A TrackingEnv with the run's env config (profile and all) but no auto-reset, in the
    whole scene's contacts whatever the run trained with (env.contacts), so a success is
    judged in the full physics, as teleop runs it. With `library`, its time limit covers
    the longest segment: a success means surviving the whole segment, not the training
    episodes' time limit."""
    cfg = run_cfg.env.copy_and_resolve_references()
    cfg.auto_reset = False
    if library is not None:
        cfg.max_episode_steps = max(int(cfg.max_episode_steps), int(np.max(library.seg_length)) - 1)
    if "contacts" in cfg:  # configs older than the setting have the whole scene already
        cfg.contacts = "whole"
    key = ("evaluate.env", json.dumps(cfg.to_dict(), sort_keys=True, default=str))
    if cache is not None and key in cache:
        return cache[key]
    env = TrackingEnv(cfg)
    if cache is not None:
        cache[key] = env
    return env


def eval_params(env, library, settings: Settings, **overrides):
    """The env's parameters under the evaluation protocol (float32 scalars: no recompiles)."""
    p = env.default_params(library).replace(
        noise_scale=jnp.float32(settings.noise_scale), randomize_scale=jnp.float32(settings.randomize_scale),
        push_scale=jnp.float32(1.0 if settings.pushes else 0.0))
    return p.replace(**{k: jnp.float32(v) for k, v in overrides.items()})


def batch_size(settings: Settings, total: int) -> int:
    n_dev = jax.device_count()
    want = settings.batch or (DEFAULT_BATCH_GPU if jax.default_backend() != "cpu" else DEFAULT_BATCH_CPU)
    b = min(want, total)
    return int(math.ceil(b / n_dev) * n_dev)


def _placement(split: bool):
    """Where a chunk's arrays go: split over the local devices along the leading axis
    (`split`) or replicated on all of them; None on one device (JAX's default)."""
    if jax.device_count() == 1:
        return None
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("d",))
    spec = jax.sharding.PartitionSpec("d") if split else jax.sharding.PartitionSpec()
    return jax.sharding.NamedSharding(mesh, spec)


def _put(tree, split: bool):
    """The arrays of `tree` placed as `_placement` says; `jax.ShapeDtypeStruct` leaves (a
    compile ahead of the arrays, `TrainingEvaluator.start`) get that placement as their
    sharding, whatever sharding they had in training."""
    where = _placement(split)

    def put(x):
        if isinstance(x, jax.ShapeDtypeStruct):
            return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=where)
        return x if where is None else jax.device_put(x, where)

    return jax.tree.map(put, tree)


def chunk_inputs(params, normalizer, env_params, dlib, seg_ids, seeds, batch: int, trace_envs=()):
    """Per chunk of `batch` envs: (env indices, traced env indices, the rollout's arguments).
    The last chunk is padded with its first env, so every chunk has one compiled shape."""
    total = len(seg_ids)
    keys = env_keys(seeds, seg_ids)
    params, normalizer, env_params, dlib = _put((params, normalizer, env_params, dlib), False)
    for c in range(int(math.ceil(total / batch))):
        idx = np.arange(c * batch, min((c + 1) * batch, total))
        pad = np.concatenate([idx, np.full(batch - len(idx), idx[0])])
        wanted = [e for e in trace_envs if e in set(idx.tolist())][:NUM_TRACE]
        local = [int(np.where(pad == e)[0][0]) for e in wanted]
        trace_idx = np.array((local + [0] * NUM_TRACE)[:NUM_TRACE], np.int32)
        segs = _put(np.asarray(seg_ids, np.int32)[pad], True)
        yield idx, wanted, (params, normalizer, env_params, dlib, segs, _put(keys[pad], True),
                            _put(trace_idx, False))


def run_envs(fn, params, normalizer, env_params, dlib, seg_ids, seeds, batch: int, trace_envs=(),
             label="", progress=True):
    """Run every (segment, seed) env in chunks of `batch`: (stats as numpy arrays, one row
    per env; traces of the env indices in `trace_envs`, by index)."""
    total = len(seg_ids)
    chunks = int(math.ceil(total / batch))
    parts, traces = [], {}
    t0 = time.time()
    for c, (idx, wanted, args) in enumerate(chunk_inputs(params, normalizer, env_params, dlib, seg_ids,
                                                         seeds, batch, trace_envs)):
        stats, trace = fn(*args)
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


def protocol_envs(segments, seeds: int):
    """(segment id, seed) per env: every segment once per seed, seed-major."""
    segs = np.asarray(segments, int)
    return np.tile(segs, seeds), np.repeat(np.arange(seeds), len(segs))


def summarize_envs(stats, seg_ids, seeds, library, gated: bool) -> dict:
    categories = np.array([robot.CATEGORIES[int(library.seg_category[s])] for s in seg_ids])
    return summarize(stats, seeds, categories, gated=gated)


def evaluate_run(run, library, settings: Settings, *, compiled: dict | None = None,
                 progress=True, env_overrides: dict | None = None, segments=None) -> dict:
    """Evaluate one loaded run on `library`: {"summary", "segments", "stats", "traces",
    "meta"}. `segments`: the segment indices to run (default all)."""
    settings.validate()
    compiled = {} if compiled is None else compiled
    env = eval_env(run.cfg, compiled, library)
    agent = run.agent
    num_steps = num_steps_for(library, env.max_episode_steps)
    fn = compile_rollout(env, agent, num_steps, compiled)
    dlib = library.to_device()
    env_params = eval_params(env, library, settings, **(env_overrides or {}))
    segs = np.arange(library.num_segments) if segments is None else np.asarray(segments, int)
    seg_ids, seeds = protocol_envs(segs, settings.seeds)
    batch = batch_size(settings, len(seg_ids))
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
    stats, traces = run_envs(fn, run.params, run.normalizer, env_params, dlib, seg_ids, seeds, batch,
                             trace_envs=trace_envs, label=label, progress=progress)
    vae_traces = {c: traces[pos[s]] for c, s in per_cat.items()}
    switch_trace = None
    if is_gated(agent):
        # the seed-0 segment with the most switches, re-run with its trajectory traced
        first = seeds == 0
        best = int(np.argmax(np.where(first, stats["switch_n"], -1)))
        if best not in traces:
            _, tr = run_envs(fn, run.params, run.normalizer, env_params, dlib,
                             seg_ids[best:best + 1].repeat(batch), seeds[best:best + 1].repeat(batch),
                             batch, trace_envs=[0], label=label + " (switching trace)", progress=False)
            traces[best] = tr[0]
        switch_trace = {"segment": int(seg_ids[best]), **traces[best]}
    summary = summarize_envs(stats, seg_ids, seeds, library, is_gated(agent))
    return {"summary": summary, "segments": segment_table(stats, seg_ids, library),
            "stats": stats, "seeds": seeds, "seg_ids": seg_ids,
            "traces": {"vae": vae_traces, "switching": switch_trace},
            "meta": {"run": str(run.run_dir), "step": run.step, "stage": run.cfg.get("stage", "expert"),
                     "gated": is_gated(agent), "prior": has_prior(agent),
                     "num_experts": int(agent.num_experts) if is_gated(agent) else 1, "envs": len(seg_ids),
                     "steps": num_steps, "wall_s": time.time() - t0}}
