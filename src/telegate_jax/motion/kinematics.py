"""Forward kinematics, resampling and velocities of G1 motion clips (numpy + CPU MuJoCo).

A `Clip` is one motion at a fixed frame rate with everything the tracking env
needs: root pose, joint angles and velocities, and the world pose and velocity of
all 30 bodies. `make_clip` builds it from root pose + joint angles:

1. resample to the target rate (50 Hz by default): cubic splines for positions and
   joint angles (scipy's `CubicSpline`, not-a-knot), slerp for the root rotation;
2. forward kinematics with CPU MuJoCo (`mj_kinematics`) on `robots/g1/g1.xml` for
   body positions (`xpos`) and orientations (`xquat`, w x y z);
3. velocities by central finite differences (`np.gradient`, one-sided at the ends);
   angular velocities from quaternion differences `log(q[t+1] q[t-1]^-1) / (2 dt)`,
   in the world frame.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np
from scipy.interpolate import CubicSpline

from telegate_jax import robot

TARGET_FPS = 50.0


@dataclasses.dataclass
class Clip:
    """One motion clip at `fps`. Arrays are float64/float32 numpy, time first."""

    name: str
    fps: float
    root_pos: np.ndarray        # (T, 3) world, m
    root_quat: np.ndarray       # (T, 4) w x y z
    joint_pos: np.ndarray       # (T, 29) rad, MuJoCo G1 order
    joint_vel: np.ndarray       # (T, 29) rad/s
    body_pos_w: np.ndarray      # (T, 30, 3)
    body_quat_w: np.ndarray     # (T, 30, 4) w x y z
    body_lin_vel_w: np.ndarray  # (T, 30, 3)
    body_ang_vel_w: np.ndarray  # (T, 30, 3)
    category: str | None = None
    source: str = ""
    source_format: str = ""
    source_fps: float = 0.0

    @property
    def num_frames(self) -> int:
        return int(self.joint_pos.shape[0])

    @property
    def seconds(self) -> float:
        return (self.num_frames - 1) / self.fps


# ---------------------------------------------------------------- quaternions (w x y z)

def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of unit quaternions, shortest path."""
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    scale = np.where(s > 1e-12, angle / np.maximum(s, 1e-12), 2.0)
    return v * scale


def quat_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs along time so consecutive quaternions lie in one hemisphere."""
    q = q.copy()
    for t in range(1, len(q)):
        if np.dot(q[t], q[t - 1]) < 0:
            q[t] = -q[t]
    return q


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    u = u[..., None]
    small = sin < 1e-8
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / np.where(small, 1.0, sin))
    w1 = np.where(small, u, np.sin(u * theta) / np.where(small, 1.0, sin))
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return q[..., [3, 0, 1, 2]]


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return q[..., [1, 2, 3, 0]]


# ---------------------------------------------------------------- resampling

def resample(root_pos, root_quat, joint_pos, fps_in: float, fps_out: float = TARGET_FPS):
    """Resample a motion to `fps_out` over the same time span [0, (T-1)/fps_in]."""
    n_in = len(joint_pos)
    if n_in < 2 or abs(fps_in - fps_out) < 1e-9:
        return root_pos.copy(), root_quat.copy(), joint_pos.copy()
    t_in = np.arange(n_in) / fps_in
    n_out = int(np.floor(t_in[-1] * fps_out + 1e-9)) + 1
    t_out = np.arange(n_out) / fps_out
    if n_in >= 4:
        pos = CubicSpline(t_in, root_pos, axis=0)(t_out)
        jnt = CubicSpline(t_in, joint_pos, axis=0)(t_out)
    else:
        pos = np.stack([np.interp(t_out, t_in, root_pos[:, k]) for k in range(3)], -1)
        jnt = np.stack([np.interp(t_out, t_in, joint_pos[:, k])
                        for k in range(joint_pos.shape[1])], -1)
    x = t_out * fps_in
    i0 = np.clip(np.floor(x).astype(int), 0, n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    q = quat_continuous(root_quat)
    quat = slerp(q[i0], q[i1], x - i0)
    return pos, quat, jnt


# ---------------------------------------------------------------- forward kinematics

@functools.lru_cache(maxsize=1)
def _fk_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(robot.g1_xml()))


def forward_kinematics(root_pos, root_quat, joint_pos):
    """World positions (T,30,3) and quaternions (T,30,4, wxyz) of all bodies."""
    model = _fk_model()
    data = mujoco.MjData(model)
    T = len(joint_pos)
    pos = np.empty((T, robot.NUM_BODIES, 3))
    quat = np.empty((T, robot.NUM_BODIES, 4))
    qpos = np.concatenate([root_pos, root_quat, joint_pos], axis=1)
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        pos[t] = data.xpos[1:]
        quat[t] = data.xquat[1:]
    return pos, quat


def angular_velocity(quat: np.ndarray, fps: float) -> np.ndarray:
    """World-frame angular velocity of a (T, ..., 4) wxyz quaternion sequence."""
    if len(quat) < 2:
        return np.zeros(quat.shape[:-1] + (3,))
    q = quat
    nxt = np.concatenate([q[1:], q[-1:]], 0)
    prv = np.concatenate([q[:1], q[:-1]], 0)
    span = np.full(len(q), 2.0)
    span[0] = span[-1] = 1.0
    span = span.reshape((-1,) + (1,) * (q.ndim - 1))
    return quat_log(quat_mul(nxt, quat_conj(prv))) * fps / span


def make_clip(name, root_pos, root_quat, joint_pos, fps_in, *, fps_out=TARGET_FPS,
              category=None, source="") -> Clip:
    """Resample root pose + joints to `fps_out` (None keeps the rate) and derive the rest."""
    fps = fps_in if fps_out is None else fps_out
    root_pos = np.asarray(root_pos, np.float64)
    root_quat = np.asarray(root_quat, np.float64)
    joint_pos = np.asarray(joint_pos, np.float64)
    pos, quat, jnt = resample(root_pos, root_quat, joint_pos, fps_in, fps)
    quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    body_pos, body_quat = forward_kinematics(pos, quat, jnt)
    edge = 2 if len(jnt) > 2 else 1
    grad = (lambda x: np.gradient(x, 1.0 / fps, axis=0, edge_order=edge)) if len(jnt) > 1 \
        else np.zeros_like
    return Clip(
        name=name, fps=float(fps), root_pos=pos, root_quat=quat, joint_pos=jnt,
        joint_vel=grad(jnt), body_pos_w=body_pos, body_quat_w=body_quat,
        body_lin_vel_w=grad(body_pos), body_ang_vel_w=angular_velocity(body_quat, fps),
        category=category, source=source,
    )
