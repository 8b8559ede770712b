"""Shared building blocks of the planners: timing curves, the frame builder, steps.

Everything is planned directly on the 50 Hz output grid in integer frames, so
contact events (lift-off, touchdown) fall on frames and a ballistic phase is
exactly a parabola sampled at the frames `checks.py` differentiates.

`Motion` collects per-frame *channels* (feet, pelvis, arms, hands, ...) that
segment functions append; each segment starts from `Motion.last` (the previous
segment's final targets), so segments chain without jumps. `Motion.plan()` turns
the channels into an `ik.Plan` with the category-independent task weights below.
"""

from __future__ import annotations

import numpy as np

from telegate_jax import robot
from telegate_jax.motion.synth.ik import ORIENT_NAMES, POINT_NAMES, Plan

FPS = 50.0
DT = 1.0 / FPS
G = 9.81
FOOT_Z = 0.038                     # ankle-roll frame height with the sole 3 mm above the floor
HAND_Z = 0.040                     # palm height with the hand capsule just above the floor
KNEE_Z = 0.055                     # knee-sphere centre height when kneeling
STAND_Z = robot.DEFAULT_ROOT_HEIGHT
STAND_FOOT = np.array([-0.026, 0.1185])  # left ankle xy in the pelvis frame (stand keyframe)
ARMS0 = robot.DEFAULT_JOINT_POS[15:].copy()
WAIST0 = np.zeros(3)

# Task weights: the stance feet dominate so they stay put to well under 1 mm/frame;
# the pelvis height weighs little (it comes out of the legs) except in flight.
W_STANCE, W_STANCE_ROT = 1000.0, 300.0
W_SWING, W_SWING_ROT = 50.0, 20.0
W_PELVIS_XY, W_PELVIS_Z, W_PELVIS_FLIGHT, W_PELVIS_ROT = 100.0, 30.0, 1000.0, 20.0
W_TORSO_ROT = 8.0
W_POSTURE_LEGS, W_POSTURE_WAIST, W_POSTURE_ARMS = 0.1, 3.0, 10.0


# ---------------------------------------------------------------- curves

def smooth(u):
    """Quintic smoothstep on [0, 1] (zero velocity and acceleration at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def ramp(n: int) -> np.ndarray:
    """n samples of a smoothstep from 0 (first) to 1 (last)."""
    return smooth(np.linspace(0.0, 1.0, n)) if n > 1 else np.ones(n)


def hermite(z0, v0, z1, v1, n: int) -> np.ndarray:
    """Cubic Hermite through frames 0..n (n+1 samples) with end values and rates (per s)."""
    T = n * DT
    s = np.linspace(0.0, 1.0, n + 1)
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    return h00 * z0 + h10 * T * v0 + h01 * z1 + h11 * T * v1


def ballistic(z0, v0, n: int) -> np.ndarray:
    """Root height over frames 0..n of a free flight starting at (z0, v0)."""
    t = np.arange(n + 1) * DT
    return z0 + v0 * t - 0.5 * G * t * t


def rot2(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def rpy_quat(rpy: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw -> (..., 4) wxyz of Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (rpy[..., k] * 0.5 for k in range(3))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                     cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr], -1)


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def lowpass(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Gaussian smoothing along time with edge padding (keeps end values)."""
    if sigma_frames <= 0:
        return x
    r = int(3 * sigma_frames) + 1
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)], 0)
    out = np.apply_along_axis(lambda c: np.convolve(c, k, mode="valid"), 0, pad)
    return out


# ---------------------------------------------------------------- frame builder

CHANNELS = {   # name: (per-frame shape, default when a segment omits it: None = hold last)
    "feet": ((2, 3), None), "feet_yaw": ((2,), None), "feet_pitch": ((2,), 0.0),
    "stance": ((2,), True), "foot_cost": ((2,), 1.0), "foot_pitch_free": ((2,), 0.0),
    "pelvis": ((3,), None), "pelvis_rpy": ((3,), None), "pelvis_zcost": ((), W_PELVIS_Z),
    "torso_rpy": ((3,), None), "torso_cost": ((), W_TORSO_ROT),
    "arms": ((14,), None), "waist": ((3,), None),
    "legs": ((12,), robot.DEFAULT_JOINT_POS[:12]), "legs_cost": ((12,), W_POSTURE_LEGS),
    "hands": ((2, 3), None), "hands_cost": ((2,), 0.0),
    "knees": ((2, 3), None), "knees_cost": ((2,), 0.0),
    "chest": ((3,), None), "chest_cost": ((), 0.0),
    "flight": ((), False), "foot_clear": ((2,), 0.0),
}


class Motion:
    """Per-frame channel arrays appended segment by segment."""

    def __init__(self, heading: float = 0.0, origin=(0.0, 0.0)):
        R = rot2(heading)
        origin = np.asarray(origin, float)
        feet = np.array([[*(origin + R @ STAND_FOOT), FOOT_Z],
                         [*(origin + R @ (STAND_FOOT * [1, -1])), FOOT_Z]])
        self.last = {
            "feet": feet, "feet_yaw": np.full(2, heading), "feet_pitch": np.zeros(2),
            "stance": np.ones(2, bool), "foot_cost": np.ones(2), "foot_pitch_free": np.zeros(2),
            "pelvis": np.array([*origin, STAND_Z]), "pelvis_rpy": np.array([0, 0, heading]),
            "pelvis_zcost": W_PELVIS_Z,
            "torso_rpy": np.array([0, 0, heading]), "torso_cost": W_TORSO_ROT,
            "arms": ARMS0.copy(), "waist": WAIST0.copy(),
            "legs": robot.DEFAULT_JOINT_POS[:12].copy(), "legs_cost": np.full(12, W_POSTURE_LEGS),
            "hands": np.zeros((2, 3)), "hands_cost": np.zeros(2),
            "knees": np.zeros((2, 3)), "knees_cost": np.zeros(2),
            "chest": np.zeros(3), "chest_cost": 0.0, "flight": False, "foot_clear": np.zeros(2),
        }
        self.chunks: list[dict] = []
        self.n = 0

    # -- state helpers
    @property
    def heading(self) -> float:
        y = self.last["feet_yaw"]
        return float(np.arctan2(np.sin(y).sum(), np.cos(y).sum()))

    def neutral_pelvis(self, feet=None, yaw=None) -> np.ndarray:
        """Pelvis xy standing over the given (default: current) feet."""
        feet = self.last["feet"] if feet is None else feet
        yaw = self.heading if yaw is None else yaw
        return feet[:, :2].mean(0) - rot2(yaw) @ np.array([STAND_FOOT[0], 0.0])

    def append(self, n: int, **ch):
        """Append n frames; omitted channels hold their last value (or default)."""
        if n <= 0:
            return
        chunk = {}
        for name, (shape, default) in CHANNELS.items():
            if name in ch:
                v = np.asarray(ch[name], dtype=bool if name in ("stance", "flight") else float)
                v = np.broadcast_to(v, (n, *shape)).copy()
            elif default is None:
                v = np.broadcast_to(self.last[name], (n, *shape)).copy()
            else:
                v = np.broadcast_to(np.asarray(default), (n, *shape)).copy()
            chunk[name] = v
            self.last[name] = v[-1].copy()
        self.chunks.append(chunk)
        self.n += n

    def hold(self, n: int, **ch):
        """Stand still (both feet down) for n frames, optionally blending other channels."""
        self.append(n, **ch)

    def channel(self, name) -> np.ndarray:
        return np.concatenate([c[name] for c in self.chunks], 0)

    # -- to IK plan
    def plan(self, params: dict) -> Plan:
        c = {k: self.channel(k) for k in CHANNELS}
        T = self.n
        stance = c["stance"]
        fc = c["foot_cost"]
        w_pos = np.where(stance, W_STANCE, W_SWING) * fc
        w_rot = np.where(stance, W_STANCE_ROT, W_SWING_ROT) * fc
        points = np.zeros((T, len(POINT_NAMES), 3))
        cost = np.zeros_like(points)
        flight = c["flight"]
        points[:, 0] = c["pelvis"]
        cost[:, 0, :2] = W_PELVIS_XY
        cost[:, 0, 2] = np.where(flight, W_PELVIS_FLIGHT, c["pelvis_zcost"])
        points[:, 1:3] = c["feet"]
        cost[:, 1:3] = w_pos[..., None]
        points[:, 3:5] = c["hands"]
        cost[:, 3:5] = c["hands_cost"][..., None]
        points[:, 5:7] = c["knees"]
        cost[:, 5:7] = c["knees_cost"][..., None]
        points[:, 7] = c["chest"]
        cost[:, 7] = c["chest_cost"][:, None]
        orient = np.zeros((T, len(ORIENT_NAMES), 4))
        ocost = np.zeros((T, len(ORIENT_NAMES), 3))
        orient[:, 0] = rpy_quat(c["pelvis_rpy"])
        ocost[:, 0] = W_PELVIS_ROT
        orient[:, 1] = rpy_quat(c["torso_rpy"])
        ocost[:, 1] = c["torso_cost"][:, None]
        for k in range(2):
            z = np.zeros(T)
            orient[:, 2 + k] = rpy_quat(np.stack([z, c["feet_pitch"][:, k], c["feet_yaw"][:, k]], -1))
            ocost[:, 2 + k] = w_rot[:, k, None]
            # a swing foot may pitch with the leg (a flat foot behind a bent knee is
            # outside the ankle range); foot_pitch_free in [0, 1] releases it
            ocost[:, 2 + k, 1] *= 1.0 - c["foot_pitch_free"][:, k]
        posture = np.tile(robot.DEFAULT_JOINT_POS, (T, 1))
        posture[:, :12] = c["legs"]
        posture[:, 12:15] = c["waist"]
        posture[:, 15:] = c["arms"]
        pcost = np.empty((T, 29))
        pcost[:, :12] = c["legs_cost"]
        pcost[:, 12:15] = W_POSTURE_WAIST
        pcost[:, 15:] = W_POSTURE_ARMS
        # an arm whose hand has a target follows the hand, its posture only regularises
        for k in range(2):
            rel = 1.0 - 0.7 * np.clip(c["hands_cost"][:, k] / 30.0, 0.0, 1.0)
            pcost[:, 15 + 7 * k:22 + 7 * k] *= rel[:, None]
        return Plan(fps=FPS, points=points, point_cost=cost, orient=orient, orient_cost=ocost,
                    posture=posture, posture_cost=pcost, flight=flight,
                    foot_clear=c["foot_clear"], params=params)


# ---------------------------------------------------------------- arm styles

def arm_pose(l_pitch=0.2, l_roll=0.2, l_yaw=0.0, l_elbow=1.28,
             r_pitch=0.2, r_roll=-0.2, r_yaw=0.0, r_elbow=1.28):
    """14 arm joint targets from shoulder pitch/roll/yaw + elbow per side (wrists 0)."""
    return np.array([l_pitch, l_roll, l_yaw, l_elbow, 0, 0, 0,
                     r_pitch, r_roll, r_yaw, r_elbow, 0, 0, 0], float)


def blend(a, b, n: int) -> np.ndarray:
    """n frames from a to b (smoothstep), as (n, ...) array."""
    u = ramp(n).reshape((n,) + (1,) * np.ndim(a))
    return np.asarray(a) * (1 - u) + np.asarray(b) * u


def clamp_joints(q14: np.ndarray) -> np.ndarray:
    """Clamp arm targets inside the limits minus a margin (posture targets stay feasible)."""
    lo, hi = robot.JOINT_LIMITS[15:, 0] + 0.1, robot.JOINT_LIMITS[15:, 1] - 0.1
    return np.clip(q14, lo, hi)


# ---------------------------------------------------------------- single steps

def step(m: Motion, foot: int, target_xy, target_yaw: float, n: int, lift: float = 0.08,
         shift: float = 0.6, pelvis_z=None, arms=None):
    """One slow step of `foot` to (target_xy, target_yaw) in n frames.

    The pelvis leans over the support foot while the other swings (share `shift` of
    the way) and ends centred over the new feet; the swing foot only moves
    horizontally while it is clear of the floor (middle 60 % of the swing).
    """
    s = np.linspace(0.0, 1.0, n)
    feet = np.repeat(m.last["feet"][None], n, 0)
    fyaw = np.repeat(m.last["feet_yaw"][None], n, 0)
    a = m.last["feet"][foot].copy()
    u = smooth((s - 0.2) / 0.6)
    feet[:, foot, :2] = a[:2] + (np.asarray(target_xy) - a[:2]) * u[:, None]
    feet[:, foot, 2] = FOOT_Z + lift * 16.0 * s * s * (1 - s) ** 2
    fyaw[:, foot] = m.last["feet_yaw"][foot] + wrap(target_yaw - m.last["feet_yaw"][foot]) * u
    new_feet = feet[-1]
    yaw_new = float(np.arctan2(np.sin(fyaw[-1]).sum(), np.cos(fyaw[-1]).sum()))
    p0 = m.last["pelvis"][:2]
    p1 = m.neutral_pelvis(new_feet, yaw_new)
    support = m.last["feet"][1 - foot, :2]
    base = p0 + (p1 - p0) * ramp(n)[:, None]
    bump = np.sin(np.pi * s) ** 2
    xy = base + shift * bump[:, None] * (support - base)
    z = np.full(n, m.last["pelvis"][2]) if pelvis_z is None else pelvis_z
    stance = np.ones((n, 2), bool)
    stance[1:-1, foot] = False
    cost = np.ones((n, 2))
    cost[:3, foot] = cost[-3:, foot] = W_STANCE / W_SWING
    clear = np.zeros((n, 2))
    clear[:, foot] = np.clip(feet[:, foot, 2] - FOOT_Z - 0.015, 0.0, 0.03)
    yaw = m.last["pelvis_rpy"][2] + wrap(yaw_new - m.last["pelvis_rpy"][2]) * ramp(n)
    rpy = np.column_stack([np.zeros(n), np.full(n, m.last["pelvis_rpy"][1]), yaw])
    trpy = np.column_stack([np.zeros(n), np.full(n, m.last["torso_rpy"][1]), yaw])
    ch = dict(feet=feet, feet_yaw=fyaw, stance=stance, foot_cost=cost, foot_clear=clear,
              pelvis=np.column_stack([xy, z]), pelvis_rpy=rpy, torso_rpy=trpy)
    if arms is not None:
        ch["arms"] = arms
    m.append(n, **ch)


def to_stand(m: Motion, n: int, z: float = STAND_Z):
    """Blend pelvis, torso and arms back to the standing pose over the current feet."""
    yaw = m.last["pelvis_rpy"][2] + wrap(m.heading - m.last["pelvis_rpy"][2])
    m.append(n, pelvis=blend(m.last["pelvis"], [*m.neutral_pelvis(), z], n),
             pelvis_rpy=blend(m.last["pelvis_rpy"], [0, 0, yaw], n),
             torso_rpy=blend(m.last["torso_rpy"], [0, 0, yaw], n),
             arms=blend(m.last["arms"], ARMS0, n), waist=blend(m.last["waist"], WAIST0, n))
