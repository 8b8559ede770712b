"""Gating network (paper Stage III): MLP (512, 512, 256, 256, 128), ReLU, on the
normalised (o_t, m_t) -> K logits, one per frozen expert. Small initial logits start
the gate near the uniform choice."""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from telegate_jax.nets.policy import HIDDEN, MLP


class Gate(nn.Module):
    num_experts: int = 4
    hidden: tuple = HIDDEN

    @nn.compact
    def __call__(self, proprio, ref):
        x = jnp.concatenate([proprio, ref], axis=-1)
        return MLP(self.hidden, self.num_experts, out_scale=0.01)(x)
