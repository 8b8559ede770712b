"""Small, fast training setups shared by the training tests (not collected by pytest)."""

import numpy as np

from telegate_jax import robot
from telegate_jax.motion import kinematics, library
from telegate_jax.stages import expert


def sway_clip(seconds=3.0, name="walk_sway"):
    """Standing with the arms and waist swaying: easy to track, cheap to build."""
    fps = 50.0
    T = int(round(seconds * fps)) + 1
    t = np.arange(T) / fps
    joints = np.tile(robot.DEFAULT_JOINT_POS, (T, 1))
    for j in robot.ARM_JOINTS:
        joints[:, j] += 0.2 * np.sin(1.2 * t + j)
    pos = np.stack([0 * t, 0 * t, robot.DEFAULT_ROOT_HEIGHT + 0 * t], -1)
    quat = np.tile([1.0, 0, 0, 0], (T, 1))
    return kinematics.make_clip(name, pos, quat, joints, fps, category="walk")


def tiny_library():
    return library.build_library([sway_clip()])


def tiny_config(**overrides):
    c = expert.expert_config(name="test")
    c.num_envs = 4
    c.unroll_length = 4
    c.num_minibatches = 2
    c.update_epochs = 1
    c.num_updates = 4
    c.checkpoint_every = 0
    c.tensorboard = False
    for k, v in overrides.items():
        setattr(c, k, v)
    return c
