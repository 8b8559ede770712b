"""World poses of the robot's bodies from qpos alone: the forward kinematics a reset needs.

A reset's first observation needs the robot's body positions and orientations. MJX's
`kinematics` computes them along with every other position-dependent field (geoms,
sites, joint anchors and axes), and the auto-reset inside every env step builds an
initial state, so the training update carried it too. `mjx.step` recomputes every field
from qpos and qvel, so the reset needs the body poses alone.

`BodyChain` composes the body frames as MuJoCo's `mj_kinematics` does, and nothing else:
a body's frame is its parent's moved by the body's `pos` and `quat`, then by its joint (a
free joint sets the frame from qpos; a hinge rotates it by qpos - qpos0 about its axis
through its anchor). The G1 has one joint per body, which the constructor checks. Bodies
of one depth go at once: on the 2-core CPU the reset compiled in 10-12 s against MJX's
13-14 s, and one body at a time in 17-19 s (bench/README.md §3).
"""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np

from telegate_jax.envs import quat


class BodyChain:
    """Forward kinematics of a tree of bodies with one free or hinge joint each (constants
    from an `MjModel`); `__call__(qpos)` -> (xpos, xquat) of bodies 1.. (world excluded)."""

    def __init__(self, m: mujoco.MjModel):
        free, hinge = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_HINGE)
        self.parent = [int(p) for p in m.body_parentid]
        self.joint = []
        for b in range(1, m.nbody):
            if m.body_jntnum[b] != 1:
                raise ValueError(f"body {b} ({m.body(b).name!r}) has {m.body_jntnum[b]} joints; "
                                 f"BodyChain takes one free or hinge joint per body")
            j = int(m.body_jntadr[b])
            kind = int(m.jnt_type[j])
            if kind not in (free, hinge) or (kind == free and self.parent[b] != 0):
                raise ValueError(f"body {b} ({m.body(b).name!r}): joint type {kind}; BodyChain "
                                 f"takes a free joint on a root body or a hinge")
            self.joint.append((kind == free, int(m.jnt_qposadr[j])))
        self.body_pos = np.asarray(m.body_pos, np.float32)
        self.body_quat = np.asarray(m.body_quat, np.float32)
        self.jnt_pos = np.asarray(m.jnt_pos[m.body_jntadr[1:]], np.float32)
        self.axis = np.asarray(m.jnt_axis[m.body_jntadr[1:]], np.float32)
        self.qpos0 = np.asarray(m.qpos0, np.float32)
        depth = [0] * m.nbody
        for b in range(1, m.nbody):
            depth[b] = depth[self.parent[b]] + 1
        # per depth: the root's (body, qpos address), or the hinged bodies, their parents
        # and qpos addresses as index arrays
        self.levels = []
        for level in range(1, max(depth) + 1):
            bodies = [b for b in range(1, m.nbody) if depth[b] == level]
            roots = [b for b in bodies if self.joint[b - 1][0]]
            for b in roots:
                self.levels.append(((b, self.joint[b - 1][1]), None))
            hinged = [b for b in bodies if not self.joint[b - 1][0]]
            if hinged:
                self.levels.append((None, (np.array(hinged), np.array([self.parent[b] for b in hinged]),
                                           np.array([self.joint[b - 1][1] for b in hinged]))))

    def __call__(self, qpos):
        # level by level from the root: the bodies of one depth at once (9 levels for the
        # G1's 30 bodies), so the program has a few ops per level, not per body
        n = len(self.parent)
        xpos = jnp.zeros((n, 3), qpos.dtype)
        xquat = jnp.zeros((n, 4), qpos.dtype).at[0, 0].set(1.0)
        for free, bodies in self.levels:
            if free is not None:   # the root: its frame is qpos's
                b, adr = free
                q = qpos[adr + 3:adr + 7]
                xpos, xquat = xpos.at[b].set(qpos[adr:adr + 3]), xquat.at[b].set(q / jnp.linalg.norm(q))
                continue
            b, p, adr = bodies
            pos = xpos[p] + quat.rotate(xquat[p], self.body_pos[b])
            rot = quat.mul(xquat[p], self.body_quat[b])
            jpos, axis = self.jnt_pos[b - 1], self.axis[b - 1]
            anchor = pos + quat.rotate(rot, jpos)
            half = 0.5 * (qpos[adr] - self.qpos0[adr])
            rot = quat.mul(rot, jnp.concatenate([jnp.cos(half)[:, None], jnp.sin(half)[:, None] * axis], -1))
            pos = anchor - quat.rotate(rot, jpos)
            rot = rot / jnp.linalg.norm(rot, axis=-1, keepdims=True)
            xpos, xquat = xpos.at[b].set(pos), xquat.at[b].set(rot)
        return xpos[1:], xquat[1:]
