"""The Unitree G1 (29 DoF): names, orders, limits, gains and groups.

Everything here is plain numpy/python data read once from the fixed tables
below; nothing depends on jax, so `deploy` and `teleop` may import it.

Joint order is the MuJoCo G1 order (docs/design.md); body order is the depth-first
order of `robots/g1/g1.xml` with body 0 = pelvis (the world body is dropped).
The tables are checked against the MJCF by `tests/test_robot.py`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

NUM_JOINTS = 29
NUM_BODIES = 30

JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint",
    "left_knee_joint", "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint",
    "right_knee_joint", "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint", "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
)

BODY_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip_pitch_link", "left_hip_roll_link", "left_hip_yaw_link", "left_knee_link",
    "left_ankle_pitch_link", "left_ankle_roll_link",
    "right_hip_pitch_link", "right_hip_roll_link", "right_hip_yaw_link", "right_knee_link",
    "right_ankle_pitch_link", "right_ankle_roll_link",
    "waist_yaw_link", "waist_roll_link", "torso_link",
    "left_shoulder_pitch_link", "left_shoulder_roll_link", "left_shoulder_yaw_link",
    "left_elbow_link", "left_wrist_roll_link", "left_wrist_pitch_link", "left_wrist_yaw_link",
    "right_shoulder_pitch_link", "right_shoulder_roll_link", "right_shoulder_yaw_link",
    "right_elbow_link", "right_wrist_roll_link", "right_wrist_pitch_link", "right_wrist_yaw_link",
)

# IsaacLab orders joints breadth-first across the two legs, waist and arms; BeyondMimic
# npz files exported from IsaacLab use it. Readers map it to ours by name.
ISAACLAB_JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint", "right_hip_pitch_joint", "waist_yaw_joint",
    "left_hip_roll_joint", "right_hip_roll_joint", "waist_roll_joint",
    "left_hip_yaw_joint", "right_hip_yaw_joint", "waist_pitch_joint",
    "left_knee_joint", "right_knee_joint",
    "left_shoulder_pitch_joint", "right_shoulder_pitch_joint",
    "left_ankle_pitch_joint", "right_ankle_pitch_joint",
    "left_shoulder_roll_joint", "right_shoulder_roll_joint",
    "left_ankle_roll_joint", "right_ankle_roll_joint",
    "left_shoulder_yaw_joint", "right_shoulder_yaw_joint",
    "left_elbow_joint", "right_elbow_joint",
    "left_wrist_roll_joint", "right_wrist_roll_joint",
    "left_wrist_pitch_joint", "right_wrist_pitch_joint",
    "left_wrist_yaw_joint", "right_wrist_yaw_joint",
)
ISAACLAB_BODY_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip_pitch_link", "right_hip_pitch_link", "waist_yaw_link",
    "left_hip_roll_link", "right_hip_roll_link", "waist_roll_link",
    "left_hip_yaw_link", "right_hip_yaw_link", "torso_link",
    "left_knee_link", "right_knee_link",
    "left_shoulder_pitch_link", "right_shoulder_pitch_link",
    "left_ankle_pitch_link", "right_ankle_pitch_link",
    "left_shoulder_roll_link", "right_shoulder_roll_link",
    "left_ankle_roll_link", "right_ankle_roll_link",
    "left_shoulder_yaw_link", "right_shoulder_yaw_link",
    "left_elbow_link", "right_elbow_link",
    "left_wrist_roll_link", "right_wrist_roll_link",
    "left_wrist_pitch_link", "right_wrist_pitch_link",
    "left_wrist_yaw_link", "right_wrist_yaw_link",
)

# (lower, upper) in rad, from the MJCF (Unitree's published ranges).
JOINT_LIMITS = np.array([
    (-2.5307, 2.8798), (-0.5236, 2.9671), (-2.7576, 2.7576),
    (-0.087267, 2.8798), (-0.87267, 0.5236), (-0.2618, 0.2618),
    (-2.5307, 2.8798), (-2.9671, 0.5236), (-2.7576, 2.7576),
    (-0.087267, 2.8798), (-0.87267, 0.5236), (-0.2618, 0.2618),
    (-2.618, 2.618), (-0.52, 0.52), (-0.52, 0.52),
    (-3.0892, 2.6704), (-1.5882, 2.2515), (-2.618, 2.618),
    (-1.0472, 2.0944), (-1.97222, 1.97222), (-1.61443, 1.61443), (-1.61443, 1.61443),
    (-3.0892, 2.6704), (-2.2515, 1.5882), (-2.618, 2.618),
    (-1.0472, 2.0944), (-1.97222, 1.97222), (-1.61443, 1.61443), (-1.61443, 1.61443),
], dtype=np.float64)

# Motor of each joint. Ankles and waist roll/pitch are driven by two 5020s through a
# parallel linkage; their armature is taken as the sum of both (nominal 1:1).
_MOTOR_OF_JOINT = (
    "7520_14", "7520_22", "7520_14", "7520_22", "5020x2", "5020x2",
    "7520_14", "7520_22", "7520_14", "7520_22", "5020x2", "5020x2",
    "7520_14", "5020x2", "5020x2",
    "5020", "5020", "5020", "5020", "5020", "4010", "4010",
    "5020", "5020", "5020", "5020", "5020", "4010", "4010",
)
MOTOR_ARMATURE = {  # kg m^2, reflected rotor inertia (docs/design.md)
    "5020": 0.003609725, "7520_14": 0.010177520, "7520_22": 0.025101925,
    "4010": 0.00425, "5020x2": 0.0072195,
}
MOTOR_VELOCITY_LIMIT = {  # rad/s, Unitree motor specs
    "5020": 37.0, "7520_14": 32.0, "7520_22": 20.0, "4010": 22.0, "5020x2": 37.0,
}
ARMATURE = np.array([MOTOR_ARMATURE[m] for m in _MOTOR_OF_JOINT])
VELOCITY_LIMITS = np.array([MOTOR_VELOCITY_LIMIT[m] for m in _MOTOR_OF_JOINT])

TORQUE_LIMITS = np.array([  # N m
    88, 139, 88, 139, 50, 50,
    88, 139, 88, 139, 50, 50,
    88, 50, 50,
    25, 25, 25, 25, 25, 5, 5,
    25, 25, 25, 25, 25, 5, 5,
], dtype=np.float64)

# PD gains as a critically over-damped 10 Hz second-order system on the armature:
# kp = J w^2, kd = 2 zeta J w (BeyondMimic / mjlab convention).
NATURAL_FREQUENCY = 2.0 * np.pi * 10.0
DAMPING_RATIO = 2.0
KP = ARMATURE * NATURAL_FREQUENCY**2
KD = 2.0 * DAMPING_RATIO * ARMATURE * NATURAL_FREQUENCY

# Standing pose: knees slightly bent, arms relaxed (the MJCF keyframe "stand").
DEFAULT_JOINT_POS = np.zeros(NUM_JOINTS)
for _name, _value in {
    "left_hip_pitch_joint": -0.1, "right_hip_pitch_joint": -0.1,
    "left_knee_joint": 0.3, "right_knee_joint": 0.3,
    "left_ankle_pitch_joint": -0.2, "right_ankle_pitch_joint": -0.2,
    "left_shoulder_pitch_joint": 0.2, "right_shoulder_pitch_joint": 0.2,
    "left_shoulder_roll_joint": 0.2, "right_shoulder_roll_joint": -0.2,
    "left_elbow_joint": 1.28, "right_elbow_joint": 1.28,
}.items():
    DEFAULT_JOINT_POS[JOINT_NAMES.index(_name)] = _value
DEFAULT_ROOT_HEIGHT = 0.7842


def _indices(names: tuple[str, ...], wanted) -> np.ndarray:
    return np.array([names.index(n) for n in wanted], dtype=np.int32)


def body_index(name: str) -> int:
    return BODY_NAMES.index(name)


def joint_index(name: str) -> int:
    return JOINT_NAMES.index(name)


# Body groups (indices into BODY_NAMES).
LOWER_BODY = _indices(BODY_NAMES, [n for n in BODY_NAMES if "hip" in n or "knee" in n
                                   or "ankle" in n] + ["pelvis"])
UPPER_BODY = _indices(BODY_NAMES, [n for n in BODY_NAMES if "waist" in n or "torso" in n
                                   or "shoulder" in n or "elbow" in n or "wrist" in n])
FEET = _indices(BODY_NAMES, ["left_ankle_roll_link", "right_ankle_roll_link"])
SHOULDERS = _indices(BODY_NAMES, ["left_shoulder_roll_link", "right_shoulder_roll_link"])
HANDS = _indices(BODY_NAMES, ["left_wrist_yaw_link", "right_wrist_yaw_link"])
# Bodies whose errors terminate an episode and enter E_mpjpe: the ones a mocap suit sees.
TRACKED_BODIES = _indices(BODY_NAMES, [
    "pelvis", "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link",
    "right_hip_roll_link", "right_knee_link", "right_ankle_roll_link", "torso_link",
    "left_shoulder_roll_link", "left_elbow_link", "left_wrist_yaw_link",
    "right_shoulder_roll_link", "right_elbow_link", "right_wrist_yaw_link",
])
LEG_JOINTS = np.arange(0, 12, dtype=np.int32)
WAIST_JOINTS = np.arange(12, 15, dtype=np.int32)
ARM_JOINTS = np.arange(15, 29, dtype=np.int32)

# The sole is 0.035 m below the ankle-roll frame (foot capsules at z=-0.025, r=0.01).
SOLE_OFFSET = np.array([0.04, 0.0, -0.035])

# The policy acts every CONTROL_DT seconds (50 Hz, the paper's rate); the physics
# profiles (envs.tracking.PROFILES) split it into substeps.
CONTROL_DT = 0.02

# Slices of the reference frame m_t (70) and the proprioception o_t (96) (docs/design.md): the
# env builds them in this order; evaluation, plots and the export read them from here,
# without jax.
REF_LAYOUT = {"gravity": (0, 3), "lin_vel": (3, 6), "ang_vel": (6, 9), "joint_pos": (9, 38),
              "joint_vel": (38, 67), "pelvis_height": (67, 68), "feet_height": (68, 70)}
PROPRIO_LAYOUT = {"gravity": (0, 3), "lin_vel": (3, 6), "gyro": (6, 9), "joint_pos": (9, 38),
                  "joint_vel": (38, 67), "prev_target": (67, 96)}

# Motion categories and the expert groups of the paper (Sec. III-C).
CATEGORIES: tuple[str, ...] = ("walk", "run", "dance", "martial_arts", "fall_recovery", "jump")
EXPERT_GROUPS: tuple[str, ...] = ("walk_run", "dance_fight", "fall_getup", "jump")
GROUP_OF_CATEGORY = {
    "walk": "walk_run", "run": "walk_run",
    "dance": "dance_fight", "martial_arts": "dance_fight",
    "fall_recovery": "fall_getup", "jump": "jump",
}


def category_index(name: str) -> int:
    if name not in CATEGORIES:
        raise ValueError(f"unknown motion category {name!r}; expected one of {CATEGORIES}")
    return CATEGORIES.index(name)


def group_index(name: str) -> int:
    if name not in EXPERT_GROUPS:
        raise ValueError(f"unknown expert group {name!r}; expected one of {EXPERT_GROUPS}")
    return EXPERT_GROUPS.index(name)


def robots_dir() -> Path:
    """The folder holding `g1/`: $TELEGATE_ROBOTS, else the repository's `robots/`."""
    env = os.environ.get("TELEGATE_ROBOTS")
    here = Path(env) if env else Path(__file__).resolve().parents[2] / "robots"
    if not (here / "g1" / "scene.xml").is_file():
        raise FileNotFoundError(
            f"G1 model not found under {here}/g1; set TELEGATE_ROBOTS to the robots/ folder")
    return here


def g1_xml() -> Path:
    return robots_dir() / "g1" / "g1.xml"


def scene_xml() -> Path:
    return robots_dir() / "g1" / "scene.xml"


# The scene's explicit contact pairs (scene.xml: floor pairs; g1.xml: self pairs).
SOLE_FLOOR_PAIRS = ("floor_left_foot_in", "floor_left_foot_out", "floor_right_foot_in",
                    "floor_right_foot_out")
SHIN_FLOOR_PAIRS = ("floor_left_shin", "floor_right_shin")
SELF_PAIRS = ("left_hand_left_thigh", "right_hand_right_thigh", "foot_foot", "shin_shin")
# Contact sets: the pairs a model keeps (None: all of them). `lower_legs` keeps the floor
# pairs of the soles and shins and every self pair: in the 47 G1 Moves dance and karate
# clips the shins come within 2.8 cm of the floor and every other body stays 7 cm or more
# above it, so while a robot tracks such a motion the dropped pairs are apart. `feet`
# (the benchmarks' lower bound) keeps the four sole pairs alone.
CONTACT_SETS = {"whole": None,
                "lower_legs": SOLE_FLOOR_PAIRS + SHIN_FLOOR_PAIRS + SELF_PAIRS,
                "feet": SOLE_FLOOR_PAIRS}
