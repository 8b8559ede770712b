"""Expert for the dance_fight group (dance and martial arts clips), default (fast) recipe.

G1 Moves' 47 dance and karate clips: `make gpu-prep` packs them into .gpu_data/dance_fight;
`--motions .gpu_data/dance_fight` (or the CSV folder) trains on them. A GPU run."""

from telegate_jax.stages.expert import expert_config


def get_config():
    return expert_config(groups=("dance_fight",), name="dance_fight")
