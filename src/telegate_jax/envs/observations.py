"""Observations of the tracking env (docs/design.md "Tracking env").

- reference frame m_t (70): gravity in the reference pelvis frame 3, reference pelvis
  linear 3 and angular 3 velocity in the pelvis frame, reference joint positions 29 and
  velocities 29, reference pelvis height 1, reference feet heights 2 (z of the two
  ankle-roll bodies);
- proprioception o_t (96): gravity in the base frame 3, base linear velocity in the
  base frame 3, gyro 3 (the free joint's angular velocity, body frame), joint
  positions 29, joint velocities 29, previous motor target 29;
- history M_t^- (5 x 70): m at t-20, t-10, t-5, t-1, t, clamped at the clip start;
- future M_t^+ (3 x 70): m at t+5, t+10, t+20, clamped at the clip end (critic and
  VAE target only: teleoperation has no future);
- critic (531): noise-free o_t 96, m_t 70, M_t^+ 210, body position errors in the
  pelvis frame 90, foot contacts 2, the env's randomised parameters 63.

Noise (the paper's table, uniform in +-scale, scaled by `noise_scale`, 0 for noise-free):
joint position 0.02 rad, joint velocity 1.5 rad/s, gyro 0.1 rad/s, gravity x U(0.97,
1.03) per component, reference root linear and angular velocity 0.5 each (on m_t and on
every history frame). The base linear velocity has no entry in the table and gets none.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from telegate_jax import robot
from telegate_jax.envs import quat
from telegate_jax.envs.frames import body_pos_local
from telegate_jax.motion.library import FUTURE_OFFSETS, HISTORY_OFFSETS, MotionLibrary

REF_DIM = 70
PROPRIO_DIM = 96
NUM_HISTORY = len(HISTORY_OFFSETS)
NUM_FUTURE = len(FUTURE_OFFSETS)
FEET = jnp.asarray(robot.FEET)

# slices of m_t and o_t (robot.py keeps them, jax-free)
REF_LAYOUT = robot.REF_LAYOUT
PROPRIO_LAYOUT = robot.PROPRIO_LAYOUT


@struct.dataclass
class NoiseScales:
    joint_pos: float = 0.02
    joint_vel: float = 1.5
    gravity: float = 0.03
    gyro: float = 0.1
    ref_lin_vel: float = 0.5
    ref_ang_vel: float = 0.5


@struct.dataclass
class Observation:
    proprio: jax.Array   # (96,) noisy o_t
    ref: jax.Array       # (70,) noisy m_t
    history: jax.Array   # (5, 70) noisy M_t^-
    future: jax.Array    # (3, 70) clean M_t^+
    critic: jax.Array    # (531,)
    # the reference clip's expert group (int32): a label, never a network input; the
    # oracle baseline and the DAgger teacher read it
    group: jax.Array = 0


def _lookup(library: MotionLibrary, idx):
    return (library.body_quat_w[idx, 0], library.body_lin_vel_w[idx, 0],
            library.body_ang_vel_w[idx, 0], library.joint_pos[idx], library.joint_vel[idx],
            library.root_pos[idx, 2:3], library.body_pos_w[idx][..., FEET, 2])


def reference_frames(library: MotionLibrary, idx) -> jax.Array:
    """m for global frame indices `idx` (any shape) -> idx.shape + (70,)."""
    q, v, w, jp, jv, h, feet = _lookup(library, idx)
    return jnp.concatenate([quat.projected_gravity(q), quat.rotate_inv(q, v),
                            quat.rotate_inv(q, w), jp, jv, h, feet], axis=-1)


def proprioception(qpos, qvel, prev_target) -> jax.Array:
    q = qpos[3:7]
    return jnp.concatenate([quat.projected_gravity(q), quat.rotate_inv(q, qvel[0:3]), qvel[3:6],
                            qpos[7:], qvel[6:], prev_target])


def noisy_proprio(o, key, noise: NoiseScales, scale):
    k1, k2, k3, k4 = jax.random.split(key, 4)
    u = lambda k, n: jax.random.uniform(k, (n,), minval=-1.0, maxval=1.0)  # noqa: E731
    gravity = o[0:3] * (1.0 + scale * noise.gravity * u(k1, 3))
    gyro = o[6:9] + scale * noise.gyro * u(k2, 3)
    jp = o[9:38] + scale * noise.joint_pos * u(k3, 29)
    jv = o[38:67] + scale * noise.joint_vel * u(k4, 29)
    return jnp.concatenate([gravity, o[3:6], gyro, jp, jv, o[67:96]])


def noisy_ref(m, key, noise: NoiseScales, scale):
    """Noise on the reference root velocities of m (..., 70): the mocap stream's error."""
    k1, k2 = jax.random.split(key)
    shape = m.shape[:-1] + (3,)
    dv = scale * noise.ref_lin_vel * jax.random.uniform(k1, shape, minval=-1.0, maxval=1.0)
    dw = scale * noise.ref_ang_vel * jax.random.uniform(k2, shape, minval=-1.0, maxval=1.0)
    return m.at[..., 3:6].add(dv).at[..., 6:9].add(dw)


def observe(library, frame, history_idx, future_idx, qpos, qvel, prev_target, robot_body_pos,
            robot_body_quat, foot_contact, domain_vector, key, noise: NoiseScales, noise_scale):
    """All observations at global reference frame `frame` for the robot state given."""
    k1, k2 = jax.random.split(key)
    o = proprioception(qpos, qvel, prev_target)
    frames = reference_frames(library, jnp.concatenate([history_idx, future_idx]))
    history, future = frames[:NUM_HISTORY], frames[NUM_HISTORY:]
    m = history[-1]  # history ends at t
    ref_body_pos = library.body_pos_w[frame]
    ref_body_quat = library.body_quat_w[frame]
    body_err = (body_pos_local(robot_body_pos, robot_body_quat)
                - body_pos_local(ref_body_pos, ref_body_quat))
    critic = jnp.concatenate([o, m, future.reshape(-1), body_err.reshape(-1),
                              foot_contact.astype(o.dtype), domain_vector])
    noisy_hist = noisy_ref(history, k2, noise, noise_scale)
    group = library.clip_group[library.frame_clip[frame]].astype(jnp.int32)
    return Observation(proprio=noisy_proprio(o, k1, noise, noise_scale), ref=noisy_hist[-1],
                       history=noisy_hist, future=future, critic=critic, group=group)
