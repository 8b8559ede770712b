"""Mixture-of-experts actor (the GMT-style baseline): K MLP heads on (o_t, m_t, z_t) mixed
by a learned softmax router on the same input, trained end to end. Each head and the
router have the actor's hidden sizes; the mixed mean stays in [-1, 1] because it is a
convex combination of tanh heads (the env applies alpha, as for `policy.Actor`)."""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from telegate_jax.nets.policy import HIDDEN, MLP, with_log_std


class MoEActor(nn.Module):
    num_experts: int = 4
    action_dim: int = 29
    init_std: float = 0.3
    hidden: tuple = HIDDEN

    @nn.compact
    def __call__(self, proprio, ref, z):
        x = jnp.concatenate([proprio, ref, z], axis=-1)
        weights = nn.softmax(MLP(self.hidden, self.num_experts, out_scale=0.01, name="router")(x))
        heads = jnp.stack([jnp.tanh(MLP(self.hidden, self.action_dim, out_scale=0.01,
                                        name=f"head{k}")(x)) for k in range(self.num_experts)], -2)
        return with_log_std(self, jnp.einsum("...k,...kj->...j", weights, heads), self.init_std)
