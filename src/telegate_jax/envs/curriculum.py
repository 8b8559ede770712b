"""Failure-rate curriculum over segments (the paper's Sec. III-B).

Each segment i keeps a failure rate f_i in percent, an exponential moving average over
the episodes that started at it and ended (by failure or by truncation) in one update;
its sampling weight is w_i = T_i (1 + min(gamma f_i, beta)) with T_i its duration,
gamma = 0.6 and beta = 19 (so a segment failing 32 % of the time or more is sampled at
20x its share by length). The state lives outside the per-env env state: the training
loop updates it from finished episodes and hands `log_weights` to `reset`.

Within a segment (`env.start_frame = "adaptive"`, after BeyondMimic's adaptive
sampling): each segment is cut into start bins of `start_bin_seconds` (1 s) and every
bin keeps a failure hazard h_b, an EMA over updates of the failures per env step spent in
that bin's frames. An episode of the segment starts in bin b with probability
(1 - u) h_b c_b / sum_j h_j c_j + u c_b / sum_j c_j (c_b: the frames of bin b an episode
may start at, u = `start_uniform_share`), then at a uniform frame of that bin: the
phases where the robot falls are practised from their own reference state. A hazard,
not a count, so a bin sampled often does not look harder for it. With no failure seen
yet the draw is uniform over the segment's frames, as `start_frame = "uniform"`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class CurriculumState:
    failure_rate: jax.Array   # (S,) percent
    episodes: jax.Array       # (S,) finished episodes seen
    failures: jax.Array       # (S,) of which failed
    bin_hazard: jax.Array     # (S, B) failures per env step in each start bin, EMA


def init(num_segments: int, num_bins: int = 1) -> CurriculumState:
    # host zeros: an eager jnp.zeros compiles a program per shape at setup
    zeros = lambda *shape: jnp.asarray(np.zeros(shape, np.float32))  # noqa: E731
    return CurriculumState(zeros(num_segments), zeros(num_segments), zeros(num_segments),
                           zeros(num_segments, num_bins))


def bin_frames(fps: float, bin_seconds: float) -> int:
    """Frames per start bin (at least 1)."""
    if not bin_seconds > 0:
        raise ValueError(f"start_bin_seconds {bin_seconds!r}: expected a positive duration")
    return max(1, int(round(bin_seconds * fps)))


def num_bins(seg_length, fps: float, bin_seconds: float) -> int:
    """Start bins of the longest segment (host-side: a static shape)."""
    return max(1, -(-int(np.max(np.asarray(seg_length))) // bin_frames(fps, bin_seconds)))


def update(state: CurriculumState, segment, ended, failed, ema=0.1, axis_name=None) -> CurriculumState:
    """Fold a batch of episode ends into the EMA. Arrays of any shape (envs x steps);
    with `axis_name` the counts of all devices are summed first."""
    seg = segment.reshape(-1)
    ended = ended.reshape(-1).astype(jnp.float32)
    failed = failed.reshape(-1).astype(jnp.float32) * ended
    n = jnp.zeros_like(state.episodes).at[seg].add(ended)
    k = jnp.zeros_like(state.episodes).at[seg].add(failed)
    if axis_name is not None:
        n, k = jax.lax.psum(n, axis_name), jax.lax.psum(k, axis_name)
    batch_rate = 100.0 * k / jnp.maximum(n, 1.0)
    rate = jnp.where(n > 0, (1 - ema) * state.failure_rate + ema * batch_rate, state.failure_rate)
    return state.replace(failure_rate=rate, episodes=state.episodes + n, failures=state.failures + k)


def update_bins(state: CurriculumState, segment, local_frame, failed, frames_per_bin: int,
                ema=0.1, axis_name=None) -> CurriculumState:
    """Fold a rollout's env steps into the start bins' hazards: every step counts once in
    the bin of its frame (`local_frame`: frames since its segment's first), a failed step
    also as a failure. Arrays of any shape; with `axis_name` summed over devices first."""
    num_b = state.bin_hazard.shape[1]
    seg = segment.reshape(-1)
    b = jnp.clip(local_frame.reshape(-1) // frames_per_bin, 0, num_b - 1)
    n = jnp.zeros_like(state.bin_hazard).at[seg, b].add(1.0)
    k = jnp.zeros_like(state.bin_hazard).at[seg, b].add(failed.reshape(-1).astype(jnp.float32))
    if axis_name is not None:
        n, k = jax.lax.psum(n, axis_name), jax.lax.psum(k, axis_name)
    hazard = jnp.where(n > 0, (1 - ema) * state.bin_hazard + ema * k / jnp.maximum(n, 1.0),
                       state.bin_hazard)
    return state.replace(bin_hazard=hazard)


def start_bin_log_weights(state: CurriculumState, seg_length, frames_per_bin: int,
                          min_remaining: int, uniform_share=0.1):
    """(S, B) log-probabilities of each segment's start bins (module docstring); -inf
    where a bin holds no frame an episode may start at (the last `min_remaining`)."""
    num_b = state.bin_hazard.shape[1]
    room = jnp.maximum(jnp.asarray(seg_length) - min_remaining, 1)[:, None]   # startable frames
    lo = (jnp.arange(num_b) * frames_per_bin)[None, :]
    frames = jnp.clip(room - lo, 0, frames_per_bin).astype(jnp.float32)       # (S, B) c_b
    uniform = frames / frames.sum(-1, keepdims=True)
    risk = state.bin_hazard * frames
    total = risk.sum(-1, keepdims=True)
    adaptive = jnp.where(total > 0, risk / jnp.where(total > 0, total, 1.0), uniform)
    p = (1.0 - uniform_share) * adaptive + uniform_share * uniform
    return jnp.where(frames > 0, jnp.log(jnp.where(frames > 0, p, 1.0)), -jnp.inf)


def sample_start(key, bin_log_w, room, frames_per_bin: int):
    """A start offset within a segment: a bin drawn by its log-weights, then a uniform
    frame of that bin below `room` (the startable frames)."""
    k_bin, k_frame = jax.random.split(key)
    b = jax.random.categorical(k_bin, bin_log_w)
    lo = b * frames_per_bin
    width = jnp.clip(room - lo, 1, frames_per_bin)
    return lo + jax.random.randint(k_frame, (), 0, width)


def weights(state: CurriculumState, seg_seconds, gamma=0.6, beta=19.0):
    return seg_seconds * (1.0 + jnp.minimum(gamma * state.failure_rate, beta))


def log_weights(state: CurriculumState, seg_seconds, gamma=0.6, beta=19.0):
    return jnp.log(weights(state, seg_seconds, gamma, beta))


def sample(key, log_w):
    return jax.random.categorical(key, log_w)
