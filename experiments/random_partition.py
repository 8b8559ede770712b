"""Baseline (Table 3): expert k of a seeded random 4-way split of the clips (categories
ignored). Train k = 0..3, then a gate over them:

    for k in 0 1 2 3; do python -m telegate_jax.train --config experiments/random_partition.py \\
        --config.partition_index=$k --run_dir runs/random$k; done
    python -m telegate_jax.train --config experiments/gate.py --run_dir runs/random_gate \\
        --config.experts=runs/random0,runs/random1,runs/random2,runs/random3
"""

from telegate_jax import robot
from telegate_jax.stages.expert import expert_config


def get_config():
    c = expert_config(groups=robot.EXPERT_GROUPS, name="random_partition")
    c.use_vae = False
    c.partition_parts = 4
    c.partition_index = 0
    c.partition_seed = 0
    return c
