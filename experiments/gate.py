"""TeleGate's gate (Stage III, top-1): PPO over K frozen experts, ~150 M env steps.

    python -m telegate_jax.train --config experiments/gate.py \\
        --config.experts=runs/walk_run,runs/dance_fight,runs/fall_getup,runs/jump
"""

from telegate_jax.stages.gate import gate_config


def get_config():
    return gate_config(mode="top1", name="gate")
