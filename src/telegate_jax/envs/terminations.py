"""Episode ends: failure (termination) and time limits (truncation, flagged apart).

Failure (the paper's rule): any tracked body more than 0.5 m from its reference, both
taken relative to their pelvis in the pelvis frame; or a shoulder's height more than
0.3 m off the reference's; or a non-finite state. Truncation: the segment's last frame
or 500 control steps; the learner bootstraps on truncation, not on failure.
"""

from __future__ import annotations

import jax.numpy as jnp

from telegate_jax import robot
from telegate_jax.envs.frames import BodyState, pos_errors

TRACKED = jnp.asarray(robot.TRACKED_BODIES)
SHOULDERS = jnp.asarray(robot.SHOULDERS)


def failure(robot_s: BodyState, ref_s: BodyState, qpos, qvel, body_threshold=0.5,
            shoulder_threshold=0.3) -> dict:
    body = jnp.any(pos_errors(robot_s, ref_s)[TRACKED] > body_threshold)
    shoulder_err = jnp.abs(robot_s.body_pos[SHOULDERS, 2] - ref_s.body_pos[SHOULDERS, 2])
    shoulder = jnp.any(shoulder_err > shoulder_threshold)
    nan = ~(jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel)))
    return {"body": body, "shoulder": shoulder, "nan": nan}


def truncation(frame, seg_end, step_count, max_steps):
    return (frame >= seg_end) | (step_count >= max_steps)
