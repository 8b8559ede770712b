"""Physical plausibility of a clip: floor penetration, foot sliding, joint limits and speeds.

All measures use the collision primitives of `robots/g1/g1.xml` (their lowest
surface point), not body origins, so "below the floor" means a capsule or sphere
of the robot really passes through z = 0.

- floor clearance: per frame, the lowest surface point of any collision geom;
- stance-foot slide: a foot is in stance while its sole (lowest point of the two
  foot capsules) is within `STANCE_HEIGHT` of the floor; slide is the horizontal
  speed of the foot's sole centre during stance (m/s);
- joint limits: frames x joints outside [lower + margin, upper - margin];
- joint speeds: max |qdot| over legs (joints 0-11) and over waist + arms;
- flight: frames with every geom above `FLIGHT_HEIGHT`; the root's vertical
  acceleration there should equal gravity.
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from telegate_jax import robot
from telegate_jax.motion.kinematics import Clip

STANCE_HEIGHT = 0.02   # m
FLIGHT_HEIGHT = 0.03   # m: every geom this high is airborne
GRAVITY = 9.81

# Bounds of the synthetic-library acceptance (issue "synthetic library").
MAX_PENETRATION = 0.01      # m
MAX_STANCE_SLIDE = 0.05     # m/s (95th percentile over stance frames)
LIMIT_MARGIN = 0.05         # rad
MAX_LEG_SPEED = 20.0        # rad/s
MAX_ARM_SPEED = 25.0        # rad/s
FLIGHT_ACC_TOLERANCE = 0.10  # relative


@dataclasses.dataclass
class ClipReport:
    name: str
    frames: int
    seconds: float
    min_height: float            # m, lowest geom surface over the clip
    below_floor_share: float     # share of frames with a geom more than 1 cm below z=0
    slide_median: float          # m/s over stance frames (nan without stance)
    slide_p95: float
    max_leg_speed: float
    max_arm_speed: float
    limit_violations: int        # frames x joints outside the limits (no margin)
    margin_violations: int       # frames x joints inside the 0.05 rad margin band
    flight_frames: int
    flight_acc_error: float      # relative error of mean vertical root acc in flight, nan if none

    def problems(self) -> list[str]:
        """Which synthetic-library bounds this clip breaks (empty if none)."""
        out = []
        if self.min_height < -MAX_PENETRATION:
            out.append(f"body {-self.min_height * 100:.1f} cm below the floor")
        if np.isfinite(self.slide_p95) and self.slide_p95 > MAX_STANCE_SLIDE:
            out.append(f"stance feet slide {self.slide_p95 * 100:.1f} cm/s")
        if self.margin_violations:
            out.append(f"{self.margin_violations} joint values within {LIMIT_MARGIN} rad of a limit")
        if self.max_leg_speed > MAX_LEG_SPEED:
            out.append(f"leg joint speed {self.max_leg_speed:.1f} rad/s")
        if self.max_arm_speed > MAX_ARM_SPEED:
            out.append(f"arm joint speed {self.max_arm_speed:.1f} rad/s")
        if np.isfinite(self.flight_acc_error) and self.flight_acc_error > FLIGHT_ACC_TOLERANCE:
            out.append(f"flight acceleration off gravity by {self.flight_acc_error:.0%}")
        return out


@functools.lru_cache(maxsize=1)
def _model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(robot.g1_xml()))


def _foot_geoms(model, side):
    return [model.geom(f"{side}_foot_in_col").id, model.geom(f"{side}_foot_out_col").id]


def _lowest_points(model, data):
    """Lowest surface z of every geom: spheres and capsules; other types never collide here."""
    radius = model.geom_size[:, 0]
    half = model.geom_size[:, 1]
    axis_z = np.abs(data.geom_xmat[:, 8])  # z component of each geom's own z axis
    capsule = model.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE
    sphere = model.geom_type == mujoco.mjtGeom.mjGEOM_SPHERE
    z = data.geom_xpos[:, 2] - radius - np.where(capsule, axis_z * half, 0.0)
    return np.where(capsule | sphere, z, np.inf)


def geom_heights(clip: Clip):
    """(T, ngeom) lowest surface heights of collision geoms, and (T, 2, 3) sole centres."""
    model = _model()
    data = mujoco.MjData(model)
    collide = model.geom_group == 0
    feet = [_foot_geoms(model, s) for s in ("left", "right")]
    T = clip.num_frames
    heights = np.empty((T, model.ngeom))
    soles = np.empty((T, 2, 3))
    qpos = np.concatenate([clip.root_pos, clip.root_quat, clip.joint_pos], axis=1)
    for t in range(T):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        heights[t] = _lowest_points(model, data)
        for k, ids in enumerate(feet):
            soles[t, k] = data.geom_xpos[ids].mean(0)
            soles[t, k, 2] = heights[t, ids].min()
    heights[:, ~collide] = np.inf
    return heights, soles


def analyse(clip: Clip) -> ClipReport:
    heights, soles = geom_heights(clip)
    lowest = heights.min(axis=1)
    dt = 1.0 / clip.fps
    sole_vel = np.gradient(soles[..., :2], dt, axis=0) if clip.num_frames > 1 \
        else np.zeros_like(soles[..., :2])
    speed = np.linalg.norm(sole_vel, axis=-1)
    stance = soles[..., 2] < STANCE_HEIGHT
    slides = speed[stance]
    lo, hi = robot.JOINT_LIMITS[:, 0], robot.JOINT_LIMITS[:, 1]
    q = clip.joint_pos
    qd = np.abs(clip.joint_vel)
    flight = lowest > FLIGHT_HEIGHT
    acc_err = np.nan
    if flight.sum() >= 3 and clip.num_frames > 4:
        acc = np.gradient(np.gradient(clip.root_pos[:, 2], dt), dt)
        # interior flight frames only: the second difference smears across touchdown
        inner = flight & np.roll(flight, 1) & np.roll(flight, -1)
        inner[[0, -1]] = False
        if inner.sum() >= 1:
            acc_err = abs(acc[inner].mean() + GRAVITY) / GRAVITY
    return ClipReport(
        name=clip.name, frames=clip.num_frames, seconds=clip.seconds,
        min_height=float(lowest.min()),
        below_floor_share=float((lowest < -MAX_PENETRATION).mean()),
        slide_median=float(np.median(slides)) if slides.size else float("nan"),
        slide_p95=float(np.percentile(slides, 95)) if slides.size else float("nan"),
        max_leg_speed=float(qd[:, robot.LEG_JOINTS].max()),
        max_arm_speed=float(qd[:, 12:].max()),
        limit_violations=int(((q < lo) | (q > hi)).sum()),
        margin_violations=int(((q < lo + LIMIT_MARGIN) | (q > hi - LIMIT_MARGIN)).sum()),
        flight_frames=int(flight.sum()),
        flight_acc_error=float(acc_err),
    )
