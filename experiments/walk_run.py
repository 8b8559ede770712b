"""Expert for the walk_run group: the paper's hyperparameters, 32768 envs (a GPU run)."""

from telegate_jax.stages.expert import expert_config


def get_config():
    return expert_config(groups=("walk_run",), name="walk_run")
