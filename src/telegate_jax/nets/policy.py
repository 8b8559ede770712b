"""Actor and critic MLPs (paper appendix): hidden (512, 512, 256, 256, 128), ReLU.

The actor maps (o_t, m_t, z_t) to the mean of a diagonal Gaussian over the 29 residual
actions, tanh(.) in [-1, 1]; the env scales the action by alpha once, in the PD target
q_ref + alpha a (the paper names alpha at the actor's output and in the target; applied
at both, a run's alpha would act as alpha squared). Its log standard deviation is a free parameter vector
(state-independent), initialised at log(init_std). The critic maps the privileged
observation to a scalar value.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

HIDDEN = (512, 512, 256, 256, 128)


class MLP(nn.Module):
    hidden: tuple = HIDDEN
    out_dim: int = 1
    out_scale: float = 1.0  # small initial outputs keep early residuals near zero

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        init = nn.initializers.variance_scaling(self.out_scale, "fan_in", "truncated_normal")
        return nn.Dense(self.out_dim, kernel_init=init)(x)


def with_log_std(module: nn.Module, mean, init_std: float):
    """(mean, log std): the module's state-independent `log_std` parameter, initialised at
    log(init_std), broadcast to the mean's shape (shared by every Gaussian actor)."""
    log_std = module.param("log_std", nn.initializers.constant(jnp.log(init_std)), (mean.shape[-1],))
    return mean, jnp.broadcast_to(log_std, mean.shape)


class Actor(nn.Module):
    action_dim: int = 29
    init_std: float = 0.3
    hidden: tuple = HIDDEN

    @nn.compact
    def __call__(self, proprio, ref, z):
        x = jnp.concatenate([proprio, ref, z], axis=-1)
        mean = jnp.tanh(MLP(self.hidden, self.action_dim, out_scale=0.01)(x))
        return with_log_std(self, mean, self.init_std)


class Critic(nn.Module):
    hidden: tuple = HIDDEN

    @nn.compact
    def __call__(self, critic_obs):
        return MLP(self.hidden, 1)(critic_obs)[..., 0]
