"""Failure-rate curriculum over segments (the paper's Sec. III-B).

Each segment i keeps a failure rate f_i in percent, an exponential moving average over
the episodes that started at it and ended (by failure or by truncation) in one update;
its sampling weight is w_i = T_i (1 + min(gamma f_i, beta)) with T_i its duration,
gamma = 0.6 and beta = 19 (so a segment failing 32 % of the time or more is sampled at
20x its share by length). The state lives outside the per-env env state: the training
loop updates it from finished episodes and hands `log_weights` to `reset`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class CurriculumState:
    failure_rate: jax.Array   # (S,) percent
    episodes: jax.Array       # (S,) finished episodes seen
    failures: jax.Array       # (S,) of which failed


def init(num_segments: int) -> CurriculumState:
    z = jnp.zeros((num_segments,), jnp.float32)
    return CurriculumState(z, z, z)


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
    return CurriculumState(rate, state.episodes + n, state.failures + k)


def weights(state: CurriculumState, seg_seconds, gamma=0.6, beta=19.0):
    return seg_seconds * (1.0 + jnp.minimum(gamma * state.failure_rate, beta))


def log_weights(state: CurriculumState, seg_seconds, gamma=0.6, beta=19.0):
    return jnp.log(weights(state, seg_seconds, gamma, beta))


def sample(key, log_w):
    return jax.random.categorical(key, log_w)
