"""Expert for the jump group, default (fast) recipe: 8192 envs (a GPU run).

`--config.recipe=paper` gives the paper's appendix settings (32768 envs; stages/recipes.py)."""

from telegate_jax.stages.expert import expert_config


def get_config():
    return expert_config(groups=("jump",), name="jump")
