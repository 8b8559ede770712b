"""Baseline (Table 2, GMT-style): a joint mixture of 4 expert heads and a router,
trained end to end on all groups by PPO (with the VAE prior)."""

from telegate_jax import robot
from telegate_jax.stages.expert import expert_config


def get_config():
    c = expert_config(groups=robot.EXPERT_GROUPS, name="moe")
    c.stage = "moe"
    c.num_experts = 4
    return c
