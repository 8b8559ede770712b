"""GAE and the clipped PPO loss, as small pure functions (brax's shape, our extensions).

GAE over a (T, N) rollout: `values` are V(s_t); `bootstrap` is V of the state the
transition ended in *before* any auto-reset (the env's `final_critic`), so a truncated
episode bootstraps from its true last state and a terminated one from zero:

    delta_t = r_t + gamma * (1 - terminated_t) * bootstrap_t - values_t
    A_t     = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}

The episode boundary (done = terminated or truncated) cuts the recursion: the next row
belongs to a new episode.

PPO loss (per minibatch): advantages normalised to zero mean and unit std; surrogate
-mean(min(r A, clip(r, 1 - eps, 1 + eps) A)); value loss value_coef * mean((R - V)^2);
entropy bonus -entropy_coef * mean(H). Agent-specific terms (the VAE's reconstruction
and KL) are added by the caller with their weights.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def compute_gae(rewards, values, bootstrap, terminated, truncated, gamma=0.97, lam=0.95):
    """Advantages and returns, arrays shaped (T, ...) with time first."""
    terminated = terminated.astype(rewards.dtype)
    done = jnp.maximum(terminated, truncated.astype(rewards.dtype))
    # where: a terminated transition may end in a non-finite state (the env terminates on
    # it), whose value is NaN, and (1 - 1) * NaN would still be NaN
    deltas = rewards + gamma * jnp.where(terminated > 0, 0.0, bootstrap) - values

    def backward(next_adv, x):
        delta, d = x
        adv = delta + gamma * lam * (1.0 - d) * next_adv
        return adv, adv

    _, adv = jax.lax.scan(backward, jnp.zeros_like(values[0]), (deltas, done), reverse=True)
    return adv, adv + values


def ppo_terms(logp, old_logp, advantages, values, returns, entropy, *, clip=0.2,
              value_coef=0.5, entropy_coef=0.01, normalize_advantages=True, axis_name=None):
    """(total loss, metrics) of the PPO objective on one minibatch.

    With `axis_name` the minibatch is spread over devices and the advantages are
    normalised with the statistics of the whole minibatch, not of each device's part."""
    if normalize_advantages:
        mean, sq = advantages.mean(), jnp.mean(advantages**2)
        if axis_name is not None:
            mean, sq = jax.lax.pmean(mean, axis_name), jax.lax.pmean(sq, axis_name)
        std = jnp.sqrt(jnp.maximum(sq - mean**2, 0.0))
        advantages = (advantages - mean) / (std + 1e-8)
    log_ratio = logp - old_logp
    ratio = jnp.exp(log_ratio)
    surrogate = jnp.minimum(ratio * advantages, jnp.clip(ratio, 1 - clip, 1 + clip) * advantages)
    policy_loss = -surrogate.mean()
    value_loss = value_coef * jnp.mean((returns - values) ** 2)
    entropy_loss = -entropy_coef * entropy.mean()
    metrics = {
        "loss/policy": policy_loss, "loss/value": value_loss, "loss/entropy": entropy_loss,
        "ppo/clip_fraction": jnp.mean(jnp.abs(ratio - 1) > clip),
        "ppo/approx_kl": jnp.mean((ratio - 1) - log_ratio),
        "ppo/entropy": entropy.mean(),
    }
    return policy_loss + value_loss + entropy_loss, metrics


def gaussian_log_prob(x, mean, log_std):
    return jnp.sum(-0.5 * ((x - mean) / jnp.exp(log_std)) ** 2 - log_std
                   - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def gaussian_entropy(log_std):
    return jnp.sum(log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e), axis=-1)
