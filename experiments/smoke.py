"""CPU-sized expert training on synthetic walking: minutes on a laptop, same code path."""

from telegate_jax.stages.expert import expert_config


def get_config():
    c = expert_config(groups=("walk_run",), name="smoke")
    c.num_envs = 16
    c.unroll_length = 10
    c.num_minibatches = 4
    c.update_epochs = 2
    c.num_updates = 30
    c.checkpoint_every = 10
    c.synth_minutes = 2.0
    c.eval_every = 15                    # SR on the synthetic walks at updates 15 and 30
    c.eval_seeds = 1
    return c
