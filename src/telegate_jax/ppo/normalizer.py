"""Running observation normalisation (count, mean, sum of squared deviations per feature).

Statistics are merged with Chan's parallel formula, so a batch split across devices and
combined with `psum` gives the same statistics as the whole batch at once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

CLIP = 10.0
EPS = 1e-4


@struct.dataclass
class RunningStats:
    count: jax.Array  # ()
    mean: jax.Array   # (D,)
    m2: jax.Array     # (D,) sum of squared deviations

    @property
    def std(self):
        return jnp.sqrt(self.m2 / jnp.maximum(self.count, 1.0) + EPS)


def init(dim: int) -> RunningStats:
    # host zeros: an eager jnp.zeros compiles a program per shape at setup
    zeros = lambda *shape: jnp.asarray(np.zeros(shape, np.float32))  # noqa: E731
    return RunningStats(zeros(), zeros(dim), zeros(dim))


def batch_moments(x, axis_name=None):
    """(count, mean, m2) of the rows of x (any leading shape), summed over `axis_name`."""
    x = x.reshape(-1, x.shape[-1]).astype(jnp.float32)
    n = jnp.asarray(x.shape[0], jnp.float32)
    s = x.sum(0)
    if axis_name is not None:
        n, s = jax.lax.psum(n, axis_name), jax.lax.psum(s, axis_name)
    mean = s / n
    m2 = jnp.sum((x - mean) ** 2, 0)
    if axis_name is not None:
        m2 = jax.lax.psum(m2, axis_name)
    return n, mean, m2


def update(stats: RunningStats, x, axis_name=None) -> RunningStats:
    n_b, mean_b, m2_b = batch_moments(x, axis_name)
    n = stats.count + n_b
    delta = mean_b - stats.mean
    mean = stats.mean + delta * n_b / n
    m2 = stats.m2 + m2_b + delta**2 * stats.count * n_b / n
    return RunningStats(n, mean, m2)


def normalize(stats: RunningStats, x):
    return jnp.clip((x - stats.mean) / stats.std, -CLIP, CLIP)
