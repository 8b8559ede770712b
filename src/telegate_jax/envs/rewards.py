"""Reward terms of the paper's Table (13 tracking terms, 9 penalties), each a pure function.

`r_t = dt * (sum_i w_i r_i^track + sum_j w_j r_j^reg)` with the paper's weights
(`RewardWeights`) and dt = 0.02 s; each tracking term is exp(-s_i * error_i) with its
scale s_i in `RewardScales`. Both live in the env config (`env.reward_weights`,
`env.reward_scales`) and in `EnvParams`, so a weight or a scale is changed in one place
(`--config.env.reward_scales.foot_pos=5`) without recompiling. Tracking terms lie in (0, 1] and equal 1 at the
reference; penalties are non-negative magnitudes with negative weights.

Frames. Body positions are compared relative to the pelvis in each side's own pelvis
frame (as the termination rule and E_mpjpe are); body rotations in the world frame after
turning the reference about z by the heading difference of the two pelvises (so pelvis
roll and pitch errors count, a heading drift does not); body and root velocities in each
side's pelvis frame; heights in the world frame. The heading difference is the twist
about world z of the pelvises' relative rotation (the turn about z that leaves the least
rotation), and the roll-pitch term compares the pelvises' projected gravity: both equal
their ZYX Euler forms to first order about upright, and unlike those stay defined for a
robot lying on its front or back, where fall-and-get-up references spend their time.

Normalising the sums. The paper writes every term as exp(-s * sum of errors). Taken
literally over 17 upper-body links or 30 rotations, a typical 5 cm / 0.1 rad error per
link drives exp() to ~1e-4, where the term has no gradient left. So terms whose sum runs
over many elements use the mean over those elements (`mean` below), keeping the paper's
scale s per element; the others keep the plain sum. The position means run over every
link of each half (`robot.LOWER_BODY`, `robot.UPPER_BODY`), bodies fixed in the pelvis
frame included (the pelvis and both hip-pitch links of the 13 lower-body bodies; the
waist links, within 5 mm, of the 17 upper-body ones), so the scale on the bodies that
move is about 0.8 s. With typical mid-training errors the arguments then sit in about
0.1..2:

| term | error per element | reduction | s | typical s*err |
| upper / lower body position | |dx| (m) | mean | 10 | 0.5 |
| foot position | |dx| (m) | sum | 10 | 1.0 |
| body rotation | angle (rad) | mean | 10 | 1.0 |
| body linear velocity | |dv|^2 | sum | 0.2 | 0.5 |
| body angular velocity | |dw|^2 | sum | 0.02 | 0.6 |
| joint position | |dq| | sum | 0.1 | 0.3 |
| joint velocity | |dqd| | mean | 1.0 | 0.5 |
| root linear / angular velocity | |dv_i|, |dw_i| | sum | 1.0 / 0.1 | 0.3 / 0.1 |
| roll-pitch | |d projected gravity| | sum | 5 | 0.5 |
| root height, foot height | |dz| | sum | 10 | 0.3 |

Penalties: soft joint limits are the middle 90 % of each range; the velocity limit is the
motor's; torque is the mean of tau^2 over the substeps; joint acceleration is the change
of joint velocity over one control step; a foot is in contact when one of its sole
capsules touches the floor; self-collision counts the self pairs in contact.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from telegate_jax import robot
from telegate_jax.envs import frames, quat
from telegate_jax.envs.frames import BodyState

UPPER = jnp.asarray(robot.UPPER_BODY)
LOWER = jnp.asarray(robot.LOWER_BODY)
FEET = jnp.asarray(robot.FEET)
SOFT_LIMIT_FACTOR = 0.9


@struct.dataclass
class RewardWeights:
    upper_body_pos: float = 1.0
    lower_body_pos: float = 0.5
    foot_pos: float = 2.1
    body_rot: float = 0.5
    body_lin_vel: float = 0.5
    body_ang_vel: float = 0.5
    joint_pos: float = 0.75
    joint_vel: float = 0.5
    root_lin_vel: float = 1.0
    root_ang_vel: float = 1.0
    roll_pitch: float = 1.0
    root_height: float = 1.0
    foot_height: float = 1.0
    action_rate: float = -0.5
    torque: float = -2e-5
    joint_pos_limit: float = -10.0
    joint_vel_limit: float = -5.0
    self_collision: float = -10.0
    termination: float = -200.0
    foot_slip: float = -0.5
    foot_contact_ang_vel: float = -0.3
    joint_smoothness: float = -1e-6


@struct.dataclass
class RewardScales:
    """s_i of the tracking terms exp(-s_i * error_i) (the table above)."""

    upper_body_pos: float = 10.0
    lower_body_pos: float = 10.0
    foot_pos: float = 10.0
    body_rot: float = 10.0
    body_lin_vel: float = 0.2
    body_ang_vel: float = 0.02
    joint_pos: float = 0.1
    joint_vel: float = 1.0
    root_lin_vel: float = 1.0
    root_ang_vel: float = 0.1
    roll_pitch: float = 5.0
    root_height: float = 10.0
    foot_height: float = 10.0


TRACKING_TERMS = ("upper_body_pos", "lower_body_pos", "foot_pos", "body_rot", "body_lin_vel",
                  "body_ang_vel", "joint_pos", "joint_vel", "root_lin_vel", "root_ang_vel",
                  "roll_pitch", "root_height", "foot_height")
PENALTY_TERMS = ("action_rate", "torque", "joint_pos_limit", "joint_vel_limit", "self_collision",
                 "termination", "foot_slip", "foot_contact_ang_vel", "joint_smoothness")


def tracking_errors(robot_s: BodyState, ref_s: BodyState) -> dict:
    """The error each tracking term penalises (the table above), by term."""
    pos_err = frames.pos_errors(robot_s, ref_s)
    # the turn about z that best aligns the reference pelvis with the robot's: the twist of
    # their difference (ZYX yaw is singular lying down and leaves part of a tilt as heading)
    heading = quat.twist_z(quat.mul(robot_s.body_quat[0], quat.conj(ref_s.body_quat[0])))
    ref_rot = quat.mul(heading[None], ref_s.body_quat)
    rot_err = quat.angle(quat.mul(quat.conj(ref_rot), robot_s.body_quat))
    local = frames.pelvis_frame
    lin_err = local(robot_s, robot_s.body_lin_vel) - local(ref_s, ref_s.body_lin_vel)
    ang_err = local(robot_s, robot_s.body_ang_vel) - local(ref_s, ref_s.body_ang_vel)
    # the pelvis's tilt as its projected gravity: to first order about upright the same
    # |d roll| + |d pitch| as Euler angles, and defined lying down too (Euler roll is not)
    rp_err = quat.projected_gravity(robot_s.body_quat[0]) - quat.projected_gravity(ref_s.body_quat[0])
    foot_h = robot_s.body_pos[FEET, 2] - ref_s.body_pos[FEET, 2]
    return {
        "upper_body_pos": pos_err[UPPER].mean(),
        "lower_body_pos": pos_err[LOWER].mean(),
        "foot_pos": pos_err[FEET].sum(),
        "body_rot": rot_err.mean(),
        "body_lin_vel": jnp.sum(lin_err**2),
        "body_ang_vel": jnp.sum(ang_err**2),
        "joint_pos": jnp.abs(robot_s.joint_pos - ref_s.joint_pos).sum(),
        "joint_vel": jnp.abs(robot_s.joint_vel - ref_s.joint_vel).mean(),
        "root_lin_vel": jnp.abs(lin_err[0]).sum(),
        "root_ang_vel": jnp.abs(ang_err[0]).sum(),
        "roll_pitch": jnp.abs(rp_err).sum(),
        "root_height": jnp.abs(robot_s.body_pos[0, 2] - ref_s.body_pos[0, 2]),
        "foot_height": jnp.abs(foot_h).sum(),
    }


def tracking_terms(robot_s: BodyState, ref_s: BodyState, scales: RewardScales | None = None) -> dict:
    """The 13 tracking terms, each in (0, 1], 1 at the reference."""
    scales = RewardScales() if scales is None else scales
    return {k: jnp.exp(-getattr(scales, k) * e) for k, e in tracking_errors(robot_s, ref_s).items()}


def soft_limits():
    lo, hi = robot.JOINT_LIMITS[:, 0], robot.JOINT_LIMITS[:, 1]
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * SOFT_LIMIT_FACTOR
    return jnp.asarray(mid - half), jnp.asarray(mid + half)


def penalty_terms(robot_s: BodyState, *, action, prev_action, torque_sq, prev_joint_vel, dt,
                  foot_contact, self_contacts, terminated) -> dict:
    """The 9 penalties as non-negative magnitudes (zero at rest at the target pose)."""
    lo, hi = soft_limits()
    q, qd = robot_s.joint_pos, robot_s.joint_vel
    qdd = (qd - prev_joint_vel) / dt
    contact = foot_contact.astype(q.dtype)
    foot_v = jnp.linalg.norm(robot_s.body_lin_vel[FEET, :2], axis=-1)
    foot_w = jnp.linalg.norm(robot_s.body_ang_vel[FEET], axis=-1)
    return {
        "action_rate": jnp.sum((action - prev_action) ** 2),
        "torque": jnp.sum(torque_sq),
        "joint_pos_limit": jnp.sum(jnp.maximum(0.0, q - hi) + jnp.maximum(0.0, lo - q)),
        "joint_vel_limit": jnp.sum(jnp.maximum(0.0, jnp.abs(qd) - jnp.asarray(robot.VELOCITY_LIMITS))),
        "self_collision": jnp.sum(self_contacts.astype(q.dtype)),
        "termination": terminated.astype(q.dtype),
        "foot_slip": jnp.sum(foot_v * contact),
        "foot_contact_ang_vel": jnp.sum(foot_w * contact),
        "joint_smoothness": jnp.sum(0.02 * qd**2 + qdd**2),
    }


# penalties a ramp scales (`ramp_penalties`); the termination penalty stays whole, since it
# is what makes staying up worth more than falling
RAMPED_PENALTIES = tuple(k for k in PENALTY_TERMS if k != "termination")


def penalty_ramp(update, start: float, updates: int):
    """The penalty weights' factor at `update` (0-based): `start` rising linearly to 1 over
    `updates` updates, 1 when `updates` <= 0. Early, an exploring policy's jerk and contact
    penalties outweigh its tracking terms, so every step it stays up costs reward."""
    if updates <= 0:
        return jnp.ones((), jnp.float32)
    frac = jnp.clip(jnp.asarray(update, jnp.float32) / updates, 0.0, 1.0)
    return start + (1.0 - start) * frac


def ramp_penalties(weights: RewardWeights, scale) -> RewardWeights:
    """`weights` with every penalty but termination's multiplied by `scale`."""
    return weights.replace(**{k: getattr(weights, k) * scale for k in RAMPED_PENALTIES})


def action_rate_noise_share(weight, action_var_sum, first_step):
    """The expected share of the weighted action-rate penalty that the exploration noise
    alone makes (a non-positive number, before dt). With a_t = mean_t + sigma * eps_t,
    E|a_t - a_{t-1}|^2 = |mean_t - mean_{t-1}|^2 + 2 * sum(sigma^2): each of the two
    actions brings its noise. On an episode's first step the previous action is the
    reset's zeros, which bring none. `action_var_sum`: sum(sigma^2) over the joints."""
    return weight * action_var_sum * jnp.where(first_step, 1.0, 2.0)


def combine(weights: RewardWeights, tracking: dict, penalties: dict, dt: float):
    """Weighted terms (for logging) and the total reward, scaled by dt."""
    weighted = {k: getattr(weights, k) * v for k, v in {**tracking, **penalties}.items()}
    total = dt * sum(weighted.values())
    return total, weighted
