"""From the newest streamed frame to the reference the policy tracks, once per 50 Hz tick.

`ReferenceStream` is the stale-stream watchdog. Its modes, by the age of the newest
frame (receiver clock):

- "waiting": nothing received yet (the caller keeps the robot standing);
- "live": age <= stale_s (0.1 s): the newest frame;
- "hold": stale: the last frame, held still, for hold_s (0.4 s) - a short dropout of
  the wireless link costs nothing;
- "blend": then, over blend_s (1 s), from the held pose to standing (the default
  joint pose, the standing pelvis height, upright at the held heading and xy), with
  a smoothstep weight so the reference starts and ends at rest;
- "stand": the standing pose, until frames come again;
- "resume": frames again after hold/blend/stand: from the last output pose to the
  live stream over resume_s (0.5 s), never a jump.

Reference velocities come from the stream by backward finite differences: when live,
between the two newest distinct frames over their sender-time gap (so network jitter
does not zero or double them; the gap is clamped to 5-100 ms); in every other mode,
between this tick's and the last tick's output pose (zero while holding). Training used
central differences of the clip; backward ones lag by half a frame, which the velocity
noise of training (+-0.5 m/s, rad/s) covers.

`ReferenceBuilder` turns a pose + velocities into m_t (70) with forward kinematics of
the G1 model (feet heights) and gives the reference body positions for the tracking
error.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from telegate_jax import deploy, robot

MODES = ("waiting", "live", "hold", "blend", "stand", "resume")


@dataclass(frozen=True)
class Pose:
    root_pos: np.ndarray
    root_quat: np.ndarray
    joint_pos: np.ndarray


@dataclass(frozen=True)
class Reference:
    pose: Pose
    lin_vel_w: np.ndarray
    ang_vel_w: np.ndarray
    joint_vel: np.ndarray
    mode: str
    seq: int                 # newest frame's seq (-1: none)


# ---------------------------------------------------------------- quaternion helpers

def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def quat_conj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_log(q):
    """Rotation vector of a unit quaternion, shortest path."""
    q = -q if q[0] < 0 else q
    s = np.linalg.norm(q[1:])
    return q[1:] * (2.0 * np.arctan2(s, q[0]) / s if s > 1e-12 else 2.0)


def slerp(q0, q1, u):
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + u * (q1 - q0)
    else:
        th = np.arccos(min(dot, 1.0))
        q = (np.sin((1 - u) * th) * q0 + np.sin(u * th) * q1) / np.sin(th)
    return q / np.linalg.norm(q)


def yaw_only(q):
    w, x, y, z = q
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def angular_velocity(q_new, q_old, dt):
    """World-frame angular velocity taking q_old to q_new in dt (kinematics.angular_velocity)."""
    return quat_log(quat_mul(q_new, quat_conj(q_old))) / dt


# ---------------------------------------------------------------- poses

def blend_pose(a: Pose, b: Pose, w: float) -> Pose:
    return Pose(a.root_pos + w * (b.root_pos - a.root_pos), slerp(a.root_quat, b.root_quat, w),
                a.joint_pos + w * (b.joint_pos - a.joint_pos))


def standing_pose(like: Pose) -> Pose:
    pos = np.array([like.root_pos[0], like.root_pos[1], robot.DEFAULT_ROOT_HEIGHT])
    return Pose(pos, yaw_only(like.root_quat), robot.DEFAULT_JOINT_POS.copy())


def smoothstep(u):
    u = min(max(u, 0.0), 1.0)
    return u * u * (3 - 2 * u)


def frame_pose(frame) -> Pose:
    return Pose(np.asarray(frame.root_pos, np.float64), np.asarray(frame.root_quat, np.float64),
                np.asarray(frame.joint_pos, np.float64))


class ReferenceStream:
    """The watchdog: newest frame + time -> the reference of this tick (see module doc)."""

    def __init__(self, dt: float = robot.CONTROL_DT, *, stale_s=0.1, hold_s=0.4, blend_s=1.0, resume_s=0.5):
        self.dt, self.stale_s, self.hold_s = dt, stale_s, hold_s
        self.blend_s, self.resume_s = blend_s, resume_s
        self.stale_events = 0
        self.mode = "waiting"
        self._last = None        # newest frame seen
        self._prev = None        # the distinct frame before it
        self._out: Pose | None = None
        self._blend_from: Pose | None = None
        self._resume_from: Pose | None = None
        self._resume_t0 = 0.0
        self._vel = (np.zeros(3), np.zeros(3), np.zeros(robot.NUM_JOINTS))

    def _frame_velocity(self):
        a, b = self._last, self._prev
        if b is None:
            return np.zeros(3), np.zeros(3), np.zeros(robot.NUM_JOINTS)
        gap = float(np.clip(a.stamp - b.stamp, 0.005, 0.1))
        return ((a.root_pos - b.root_pos) / gap, angular_velocity(a.root_quat, b.root_quat, gap),
                (a.joint_pos - b.joint_pos) / gap)

    def _tick_velocity(self, new: Pose):
        old = self._out
        if old is None:
            return np.zeros(3), np.zeros(3), np.zeros(robot.NUM_JOINTS)
        return ((new.root_pos - old.root_pos) / self.dt,
                angular_velocity(new.root_quat, old.root_quat, self.dt),
                (new.joint_pos - old.joint_pos) / self.dt)

    def update(self, frame, now: float) -> Reference | None:
        if frame is not None and frame is not self._last:
            self._prev, self._last = self._last, frame
            if self._prev is not None and frame.stamp <= self._prev.stamp:
                self._prev = None  # a restarted sender: no difference across the restart
        if self._last is None:
            return None
        age = now - self._last.recv
        if age <= self.stale_s:
            if self.mode in ("hold", "blend", "stand"):
                self.mode, self._resume_from, self._resume_t0 = "resume", self._out, now
            live = frame_pose(self._last)
            if self.mode == "resume":
                w = smoothstep((now - self._resume_t0) / self.resume_s)
                if w >= 1.0:
                    self.mode = "live"
                else:
                    pose = blend_pose(self._resume_from, live, w)
                    vel = self._tick_velocity(pose)
                    return self._emit(pose, vel)
            self.mode = "live"
            return self._emit(live, self._frame_velocity())
        # stale
        if self.mode in ("live", "resume", "waiting"):
            self.stale_events += 1
            self._blend_from = self._out if self._out is not None else frame_pose(self._last)
        since = age - self.stale_s
        if since < self.hold_s:
            self.mode, pose = "hold", self._blend_from
        elif since < self.hold_s + self.blend_s:
            w = smoothstep((since - self.hold_s) / self.blend_s)
            self.mode, pose = "blend", blend_pose(self._blend_from, standing_pose(self._blend_from), w)
        else:
            self.mode, pose = "stand", standing_pose(self._blend_from)
        return self._emit(pose, self._tick_velocity(pose))

    def _emit(self, pose: Pose, vel) -> Reference:
        self._out = pose
        return Reference(pose, *vel, mode=self.mode, seq=self._last.seq)


# ---------------------------------------------------------------- observations

class ReferenceBuilder:
    """Pose + velocities -> m_t (70) and the reference body positions (FK, CPU MuJoCo)."""

    def __init__(self, model: mujoco.MjModel | None = None):
        self.model = model or mujoco.MjModel.from_xml_path(str(robot.g1_xml()))
        self.data = mujoco.MjData(self.model)
        self.body_ids = np.array([self.model.body(n).id for n in robot.BODY_NAMES])

    def kinematics(self, pose: Pose):
        self.data.qpos[:] = np.concatenate([pose.root_pos, pose.root_quat, pose.joint_pos])
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.xpos[self.body_ids].copy(), self.data.xquat[self.body_ids].copy()

    def __call__(self, ref: Reference):
        body_pos, body_quat = self.kinematics(ref.pose)
        m = deploy.reference_frame(ref.pose.root_quat, ref.lin_vel_w, ref.ang_vel_w, ref.pose.joint_pos,
                                   ref.joint_vel, ref.pose.root_pos[2], body_pos[robot.FEET, 2])
        return m, body_pos, body_quat
