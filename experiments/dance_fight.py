"""Expert for the dance_fight group (dance and martial arts clips), `fast_horizon` recipe.

`fast_horizon` is the default `fast` recipe with gamma 0.99, the penalties ramped in over
200 updates and the action-rate penalty's noise share added back (stages/recipes.py): on
these clips, more SR in its first 20 minutes than `fast` (bench/README.md §1), at a larger
tracking error. `--config.recipe=fast`
or `=paper` switch back.

G1 Moves' 47 dance and karate clips: `make gpu-prep` packs them into .gpu_data/dance_fight;
`--motions .gpu_data/dance_fight` (or the CSV folder) trains on them. A GPU run."""

from telegate_jax.stages.expert import expert_config


def get_config():
    c = expert_config(groups=("dance_fight",), name="dance_fight", recipe="fast_horizon")
    # the in-training evaluation of G1 Moves' 178 segments takes ~5 s on an H200 whatever
    # the batch (500 sequential steps); every 25 updates of 1.7 s that was 12.7 % of the
    # training time, every 50 it is ~6 %
    c.eval_every = 50
    return c
