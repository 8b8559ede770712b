"""Synthetic G1 motion library: the embedded default data set (all six categories).

Pipeline per clip: a category planner (`locomotion`, `dance`, `martial`, `fall`,
`jump`) samples its parameters from the clip's seed and plans contact schedules
and end-effector / pelvis trajectories on the 50 Hz grid (`motifs.Motion`);
`ik.Solver` turns the plan into joint angles with mink, frame by frame,
warm-started; `kinematics.make_clip` adds body poses and velocities;
`checks.analyse` must report no problem before the clip is written.

    from telegate_jax.motion.synth import generate_library, CATEGORY_MINUTES
    manifest = generate_library("data/synth", minutes=6.0, seed=0)

Design choices: planned kinematics plus IK (not physics simulation), because the
bounds are kinematic (floor, foot slide, limits, ballistic flight) and it is
fast (~1 ms per frame); stance feet are heavy IK tasks and the pelvis height a
light one, so the height comes out of the legs; flight phases are exact
parabolas. See each module's docstring for its category.
"""

from telegate_jax.motion.synth.library import (
    CATEGORY_MINUTES,
    category_seconds,
    generate_library,
    make_synthetic_clip,
)

__all__ = ["CATEGORY_MINUTES", "category_seconds", "generate_library", "make_synthetic_clip"]
