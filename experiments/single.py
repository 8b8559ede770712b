"""Baseline (Table 3): one policy trained on all four groups. No motion prior, as the
paper's integration comparison excludes the VAE (set --config.use_vae=True to keep it)."""

from telegate_jax import robot
from telegate_jax.stages.expert import expert_config


def get_config():
    c = expert_config(groups=robot.EXPERT_GROUPS, name="single")
    c.use_vae = False
    return c
