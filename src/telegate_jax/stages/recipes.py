"""Training recipes: named sets of the settings that decide how fast an expert learns.

`paper` is the paper's appendix exactly (32768 envs x 20 steps, 4 epochs x 32
minibatches, learning rate 3e-4, physics 0.002 s x 10, every episode from its segment's
first frame). `fast` (the default) keeps the method -- observations, reward terms,
the VAE prior in the PPO loss, the failure curriculum, the terminations -- and changes
only how the samples are gathered and used, after the public G1 tracking recipe of
BeyondMimic (README, "Training recipes", has the measurements):

| setting | paper | fast | why |
|---|---|---|---|
| num_envs x unroll_length | 32768 x 20 | 8192 x 24 | ~4x more policy updates a minute |
| update_epochs x num_minibatches | 4 x 32 | 1 x 8 | 8 large steps on each sample once, not 128 small ones |
| learning_rate, lr_schedule | 3e-4 constant | 1e-3 adaptive KL (0.01) | the step follows the policy |
| lr_max | 1e-2 (unused) | 3e-3 | a rate that ran to 1e-2 collapsed the policy's std |
| env.profile | default (2 ms x 10) | fast (5 ms x 4) | 2.5x the physics rate |
| env.start_frame | first | uniform | every phase practised at once |
| net_precision (GPU) | float32 | tensorfloat32 | tensor cores for the networks |
| env.solver_ls_iterations | 0 (the scene's 8) | 6 | same solves (4 of 1,600 differ), ~1.1x env step |
| vae_dtype | float32 | bfloat16 | the VAE is 91 % of the learning FLOPs; float32 parameters |
| vae_attention | einsum | auto | broadcast sums on a GPU (same attention, ~3 % faster), einsum on a CPU |
| vae_recon_fraction | 1.0 | 0.25 | the decoder on a random quarter of each minibatch (unbiased) |
| env.contacts | whole | lower_legs | only the soles' and shins' floor pairs (and self contacts) |

The vae_dtype, vae_recon_fraction and contacts rows together: 1.54x the training rate on
dance_fight (H200) and the same curve per env step.

lr_max: every dance_fight run whose adaptive-KL rate reached a cap of 1e-2 in its first
updates (3 of 11, among them `fast_horizon` itself on an H100) saw its policy's std fall
to ~0.21 by update 200 and learned a fraction as much (SR 1-6 % at update 200, against
10-38 % in the other 8). Those 8 peaked at 1.5-7.4e-3 and spent at most 13 updates each
above 3e-3; the walk_run runs peaked at 1.2-3.1e-3. The cap of 3e-3 keeps the rate where the good
runs stayed (bench/README.md §1, "... the learning rate's cap"). With it the same
dance_fight command on an H100 (21.9 % at 20 minutes under 1e-2) had SR 80.9 % at 17.9 minutes.

update_epochs x num_minibatches: 5 x 4 until 1 x 8 matched it a minute. walk_run on an H100
(two seeds of 1 x 8, one 9-minute process each, the second with the compilation cache
warm; 5 x 4 one seed): SR 94.7 % at 7.9 and 7.1 minutes, 100 and 97.4 % at 9.1 and 8.6
(5 x 4: 92.1 % at 7.7, 100 % at 8.6); less SR an update (94.7 % at updates 200 and 275
against 100 % at 200) in 1.27 s an update instead of 1.84, so training runs at 0.80 of the
env step instead of 0.55; the same tracked-body error (5.2 against 5.4 cm), and the
9-minute checkpoint's evaluation E_mpjpe 45.6 against 48.5 mm (SR 100 % both). On
dance_fight (`fast_horizon`) the same SR a minute as 2 x 4 and a lower tracking error
(below).

`fast_horizon` (experiments/dance_fight.py's) is `fast` with three more changes:

| setting | paper, fast | fast_horizon | why |
|---|---|---|---|
| gamma | 0.97 | 0.99 | a 2 s horizon instead of 0.66 s: a fall is seen coming |
| penalty_ramp_* | 1.0, 0 | 0.25, 200 | penalties but termination's: 1/4 to whole by update 200 |
| action_rate_noise_offset | False | True | the penalty's share of the sampling noise added back |

Early on, an exploring policy's action-rate, foot and smoothness penalties outweigh its
tracking terms, so with the whole penalties every step it stays up loses reward; the ramp
keeps staying up worth it while it learns to. On dance_fight the two together gave twice
the SR per update up to update 200 (19.9 against 9.6 %) and 52 against 47 % at update 500,
with a tracked-body error that stopped falling at 5.1 cm (fast: 4.7 cm and falling), one
seed each (bench/README.md §1). The noise share is a cost per step alive that the
deployed, deterministic policy never pays (~2.3 of the ~4.9 per step of penalties); added
back, SR at 20 minutes of an H100 went from 52-53 % to 60 % and at 28 minutes to 76 %
(65 % at 27), at a ~5 mm larger E_mpjpe for the same SR. With the adaptive-KL schedule
holding each update's KL at its target, 3 epochs learned as much per update as 5 (the
learning rate settling ~2x higher) in 1.57 s an update instead of 1.85: SR 63 % at 20.7
minutes (5 epochs: 60 % at 20.6) and 75 % at 22.9 (69 % at 23.9), with a tracked-body
error 3 mm larger. 2 epochs then learned more per update than 3 (SR 61.8 against 51.7 % at
update 400, 38.2 against 28.4 % at update 200; the learning rate settling ~1.2x higher, the
KL at 0.0105 against 0.013) for ~6 % less time an update, with the same tracked-body
error; a KL target of 0.02 instead drove the learning rate to its 1e-2 ceiling and
learned almost nothing (7 % at update 400). One epoch of 8 minibatches keeps 2 x 4's
8 SGD steps an update but uses each sample once: 1.27 s an update on an H100 instead of
1.38 (training at 0.80 of the env step), 8.4 GB of GPU memory instead of 12.9. In one
20-minute process it had the same SR a minute (50.0 % at 10.0 minutes, 84.0 % at 20.1;
2 x 4: 48.9 % at 10.0, 86.2 % at 20.5), 0-11 points less at equal updates (6 at the
median), and a tracked-body error that stayed at 6.1 cm where 2 x 4's drifted to 6.8-7.2
(E_mpjpe 51 against 59 mm at 84-86 % SR); one seed each. So `fast` took 1 x 8 too, after
the walk_run runs above.
`expert_config` keeps the whole scene for a config whose groups include fall_getup, whose
motions lie on the floor (the evaluation always judges in the whole scene).

A config records its recipe in `recipe`. `--config.recipe=paper` on the training CLI
switches every field of this table that neither the config file nor the command line
set to something else (`switch`).
"""

from __future__ import annotations

RECIPES = {
    "paper": {"num_envs": 32768, "unroll_length": 20, "update_epochs": 4, "num_minibatches": 32,
              "learning_rate": 3e-4, "lr_schedule": "constant", "net_precision": "",
              "env.profile": "default", "env.start_frame": "first", "env.solver_ls_iterations": 0,
              "vae_dtype": "float32", "vae_attention": "einsum", "vae_recon_fraction": 1.0,
              "env.contacts": "whole",
              "gamma": 0.97, "penalty_ramp_start": 1.0, "penalty_ramp_updates": 0,
              "action_rate_noise_offset": False, "lr_max": 1e-2},
    "fast": {"num_envs": 8192, "unroll_length": 24, "update_epochs": 1, "num_minibatches": 8,
             "learning_rate": 1e-3, "lr_schedule": "adaptive_kl", "net_precision": "tensorfloat32",
             "env.profile": "fast", "env.start_frame": "uniform", "env.solver_ls_iterations": 6,
             "vae_dtype": "bfloat16", "vae_attention": "auto", "vae_recon_fraction": 0.25,
             "env.contacts": "lower_legs",
             "gamma": 0.97, "penalty_ramp_start": 1.0, "penalty_ramp_updates": 0,
             "action_rate_noise_offset": False, "lr_max": 3e-3},
}
# `fast` with a 2 s horizon, the penalties ramped in and the action-rate penalty's noise
# share added back: more SR a minute on dance_fight in its first 20 minutes (the second table)
RECIPES["fast_horizon"] = {**RECIPES["fast"], "gamma": 0.99, "penalty_ramp_start": 0.25,
                           "penalty_ramp_updates": 200, "action_rate_noise_offset": True}
DEFAULT = "fast"


def _get(cfg, dotted):
    for part in dotted.split("."):
        cfg = cfg[part]
    return cfg


def _set(cfg, dotted, value):
    *head, last = dotted.split(".")
    for part in head:
        cfg = cfg[part]
    cfg[last] = value


def check(name: str) -> str:
    if name not in RECIPES:
        raise ValueError(f"recipe {name!r}: expected one of {sorted(RECIPES)}")
    return name


def apply(cfg, name: str):
    """Set every recipe field of `cfg` to recipe `name`'s value (in place); returns cfg."""
    for field, value in RECIPES[check(name)].items():
        _set(cfg, field, value)
    cfg.recipe = name
    return cfg


def switch(cfg, base, overridden=()):
    """`cfg` (a config file's result `base` with command-line overrides applied) moved to
    the recipe `cfg.recipe` names, when that differs from `base.recipe`: each recipe field
    takes the new recipe's value unless the command line set it (`overridden`: dotted
    field names) or the config file had changed it from its own recipe's value. In place;
    returns cfg."""
    new, old = check(cfg.recipe), check(base.recipe)
    if new == old:
        return cfg
    for field, value in RECIPES[new].items():
        if field in overridden or _get(base, field) != RECIPES[old][field]:
            continue
        _set(cfg, field, value)
    return cfg


# env steps per update above which a CPU run is GPU-sized: a 2-core CPU steps the env at
# ~300-900 env steps/s (bench/README.md §2), so the fast recipe's 196,608 env steps an
# update take minutes of env stepping alone there
CPU_STEPS_PER_UPDATE = 16384


def cpu_note(backend: str, num_envs: int, unroll_length: int) -> str | None:
    """A line for a GPU-sized config started on the CPU (None otherwise): it runs, only
    at minutes an update, and the CPU-sized config is a flag away."""
    steps = num_envs * unroll_length
    if backend != "cpu" or steps <= CPU_STEPS_PER_UPDATE:
        return None
    return (f"note: JAX runs on the CPU here, and {num_envs} envs x {unroll_length} steps is a "
            f"GPU-sized update (minutes each on a CPU); experiments/smoke.py (`make demo`) is "
            f"CPU-sized, or lower --config.num_envs")
