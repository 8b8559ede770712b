"""Quaternion helpers in jnp (w x y z), batched over leading axes."""

from __future__ import annotations

import jax.numpy as jnp


def mul(a, b):
    aw, ax, ay, az = jnp.moveaxis(a, -1, 0)
    bw, bx, by, bz = jnp.moveaxis(b, -1, 0)
    return jnp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def conj(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def rotate(q, v):
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def rotate_inv(q, v):
    """Express world vectors v in the frame of q: R(q)^T v."""
    return rotate(conj(q), v)


def angle(q):
    """Rotation angle in [0, pi] of unit quaternions (sign-invariant): 2 acos(|w|)."""
    w = jnp.clip(jnp.abs(q[..., 0]), 0.0, 1.0)
    # arccos has an infinite slope at 1; the atan2 form is exact and smooth there
    return 2.0 * jnp.arctan2(jnp.linalg.norm(q[..., 1:], axis=-1), w)


def twist_z(q):
    """The twist of unit quaternions about world z (swing-twist split: q = swing twist,
    the swing about a horizontal axis): (w, 0, 0, z) normalised. Of all turns about z,
    conj(twist) q is the smallest rotation left; identity where q is a half turn about a
    horizontal axis (w = z = 0), where every turn about z leaves the same."""
    t = q * jnp.array([1.0, 0.0, 0.0, 1.0])
    norm = jnp.linalg.norm(t, axis=-1, keepdims=True)
    ident = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0]), q.shape)
    return jnp.where(norm > 1e-6, t / jnp.maximum(norm, 1e-6), ident)


def from_yaw(yaw):
    z = jnp.zeros_like(yaw)
    return jnp.stack([jnp.cos(yaw / 2), z, z, jnp.sin(yaw / 2)], -1)


GRAVITY_W = jnp.array([0.0, 0.0, -1.0])


def projected_gravity(q):
    """Unit gravity direction in the frame of q."""
    return rotate_inv(q, jnp.broadcast_to(GRAVITY_W, q.shape[:-1] + (3,)))
