"""Evaluation metrics: per-frame errors (jax, pure), per-segment sums, and their numpy
aggregation over segments, categories and seeds (the protocol: `telegate_jax.evaluate`).

- E_mpjpe (m here, mm in reports): mean over the tracked bodies (`robot.TRACKED_BODIES`
  less the pelvis, whose error in its own frame is zero) of |p - p_ref|, each relative to
  its pelvis in its pelvis frame (as the termination rule measures them);
- E_mpjae (rad): mean |q - q_ref| over the 29 joints;
- E_plve (m/frame): |v - v_ref| of the pelvis linear velocity, each in its own pelvis
  frame, times the control dt.
Errors count the frames up to a failure (the failing frame, possibly non-finite, is left
out) and pool frame-weighted: "success" over the frames of successful segments, "all"
over every counted frame; mean +- std (population) over seeds.
"""

from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np

from telegate_jax import robot
from telegate_jax.envs import frames

THRESHOLDS = tuple(round(0.1 + 0.05 * i, 2) for i in range(9))   # 0.10 .. 0.50 m
MPJPE_BODIES = np.array([b for b in robot.TRACKED_BODIES if b != 0], np.int32)


# ---------------------------------------------------------------- per-frame metrics (pure)

def frame_errors(robot_s, ref_s, dt=robot.CONTROL_DT) -> dict:
    """Errors of one frame between two `BodyState`s (SI units; vmap for batches):
    mpjpe (m), mpjae (rad), plve (m/frame) and body_max (m, the largest tracked-body
    error, for SR versus threshold)."""
    body = frames.pos_errors(robot_s, ref_s)
    v = frames.pelvis_frame(robot_s, robot_s.body_lin_vel[0])
    v_ref = frames.pelvis_frame(ref_s, ref_s.body_lin_vel[0])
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
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column is NaN, silently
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
