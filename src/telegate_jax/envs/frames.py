"""The kinematic frames every part of the env compares the robot with its reference in.

`BodyState` holds world-frame body kinematics (of the robot, `TrackingEnv.robot_state`,
or of the reference, `reference_state`). Positions are compared relative to the pelvis
in each side's own pelvis frame (`body_pos_local`, `pos_errors`): the termination rule,
the position rewards, the critic's body errors and E_mpjpe all use this one definition.
Velocities are compared in each side's pelvis frame (`pelvis_frame`). The numpy twin
for the jax-free runtime is `deploy.body_pos_local` (tested equal).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from telegate_jax.envs import quat


@struct.dataclass
class BodyState:
    """World-frame kinematics of the robot or of the reference at one instant."""

    body_pos: jax.Array      # (30, 3)
    body_quat: jax.Array     # (30, 4)
    body_lin_vel: jax.Array  # (30, 3)
    body_ang_vel: jax.Array  # (30, 3)
    joint_pos: jax.Array     # (29,)
    joint_vel: jax.Array     # (29,)


def reference_state(library, frame) -> BodyState:
    """The reference's `BodyState` at global library frame `frame`."""
    return BodyState(library.body_pos_w[frame], library.body_quat_w[frame],
                     library.body_lin_vel_w[frame], library.body_ang_vel_w[frame],
                     library.joint_pos[frame], library.joint_vel[frame])


def body_pos_local(body_pos, body_quat):
    """Body positions relative to the pelvis (body 0), in the pelvis frame: (30, 3)."""
    return quat.rotate_inv(body_quat[0], body_pos - body_pos[0])


def pelvis_frame(s: BodyState, v):
    """World vectors `v` (..., 3) expressed in the state's pelvis frame."""
    return quat.rotate_inv(s.body_quat[0], v)


def pos_errors(robot_s: BodyState, ref_s: BodyState):
    """|p - p_ref| per body (30,), each relative to its pelvis in its pelvis frame."""
    return jnp.linalg.norm(body_pos_local(robot_s.body_pos, robot_s.body_quat)
                           - body_pos_local(ref_s.body_pos, ref_s.body_quat), axis=-1)
