"""Baseline (Table 3): DAgger distillation of the frozen experts into one student; the
segment's group label picks the teacher, the loss is KL(teacher || student).

    python -m telegate_jax.train --config experiments/dagger.py \\
        --config.experts=runs/walk_run,runs/dance_fight,runs/fall_getup,runs/jump
"""

from telegate_jax.stages.gate import gate_config


def get_config():
    c = gate_config(mode="oracle", name="dagger")
    c.stage = "dagger"
    c.ppo_weight = 0.0     # distillation only; the critic is unused
    c.use_vae = False      # the student's prior (paper: baselines without VAE)
    c.num_updates = 229
    return c
