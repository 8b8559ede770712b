"""Domain randomisation (the paper's table), resampled per env at every reset.

Ranges are a pytree (`RandomizationRanges`); `scale` 0 turns all of it off (nominal
model). Multiplicative items scale the model's nominal values: contact friction
(sliding coefficients of every contact pair) x U(0.5, 1.5), joint frictionloss
x U(0.7, 1.5) and armature x U(1.0, 1.05) per joint; torso centre of mass
+ U(-0.1, 0.1) m per axis; torso mass + U(-1.5, 2.0) kg; initial joint positions
+ U(-0.02, 0.02) rad. Pushes: a horizontal velocity kick of U(0.1, 1.0) m/s in a
uniformly random direction, every U(8, 15) s. The paper's text also names the PD gains
among the randomised items, but its table gives them no range; they stay nominal here
(`TrackingEnv.kp`, `kd`) rather than a range of our own invention.

The per-env values live in the env state (`DomainParams`) and are written into the MJX
model inside the vmapped step (`apply`), so one compiled step serves every env.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from telegate_jax import robot

TORSO = robot.body_index("torso_link") + 1  # MuJoCo body id (world is 0)


@struct.dataclass
class RandomizationRanges:
    friction: tuple = (0.5, 1.5)
    frictionloss: tuple = (0.7, 1.5)
    armature: tuple = (1.0, 1.05)
    torso_com: tuple = (-0.10, 0.10)
    torso_mass: tuple = (-1.5, 2.0)
    init_joint: tuple = (-0.02, 0.02)
    push_speed: tuple = (0.1, 1.0)
    push_interval: tuple = (8.0, 15.0)


@struct.dataclass
class DomainParams:
    friction: jax.Array       # ()
    frictionloss: jax.Array   # (29,) scale
    armature: jax.Array       # (29,) scale
    torso_com: jax.Array      # (3,) m
    torso_mass: jax.Array     # () kg

    def vector(self) -> jax.Array:
        """Flat (63,) for the critic."""
        return jnp.concatenate([self.friction[None], self.frictionloss, self.armature,
                                self.torso_com, self.torso_mass[None]])


DOMAIN_DIM = 63


def _between(key, lo_hi, shape, scale, nominal):
    lo, hi = lo_hi
    u = jax.random.uniform(key, shape, minval=lo, maxval=hi)
    return nominal + scale * (u - nominal)


def sample(key, ranges: RandomizationRanges, scale) -> DomainParams:
    k = jax.random.split(key, 5)
    n = robot.NUM_JOINTS
    return DomainParams(
        friction=_between(k[0], ranges.friction, (), scale, 1.0),
        frictionloss=_between(k[1], ranges.frictionloss, (n,), scale, 1.0),
        armature=_between(k[2], ranges.armature, (n,), scale, 1.0),
        torso_com=_between(k[3], ranges.torso_com, (3,), scale, 0.0),
        torso_mass=_between(k[4], ranges.torso_mass, (), scale, 0.0),
    )


def nominal() -> DomainParams:
    n = robot.NUM_JOINTS
    return DomainParams(jnp.ones(()), jnp.ones(n), jnp.ones(n), jnp.zeros(3), jnp.zeros(()))


def apply(model, domain: DomainParams):
    """The MJX model with this env's parameters written in (nominal values from `model`)."""
    friction = model.pair_friction.at[:, :2].multiply(domain.friction)
    frictionloss = model.dof_frictionloss.at[6:].multiply(domain.frictionloss)
    armature = model.dof_armature.at[6:].multiply(domain.armature)
    ipos = model.body_ipos.at[TORSO].add(domain.torso_com)
    mass = model.body_mass.at[TORSO].add(domain.torso_mass)
    return model.replace(pair_friction=friction, dof_frictionloss=frictionloss,
                         dof_armature=armature, body_ipos=ipos, body_mass=mass)


def initial_joint_offset(key, ranges: RandomizationRanges, scale):
    lo, hi = ranges.init_joint
    return scale * jax.random.uniform(key, (robot.NUM_JOINTS,), minval=lo, maxval=hi)


def push_interval(key, ranges: RandomizationRanges):
    lo, hi = ranges.push_interval
    return jax.random.uniform(key, (), minval=lo, maxval=hi)


def push_velocity(key, ranges: RandomizationRanges):
    """A horizontal root velocity kick (3,): speed U(lo, hi), direction uniform."""
    k1, k2 = jax.random.split(key)
    lo, hi = ranges.push_speed
    speed = jax.random.uniform(k1, (), minval=lo, maxval=hi)
    angle = jax.random.uniform(k2, (), minval=-jnp.pi, maxval=jnp.pi)
    return jnp.stack([speed * jnp.cos(angle), speed * jnp.sin(angle), 0.0])
