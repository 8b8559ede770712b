"""The reference-pose packet a mocap/retargeting pipeline sends to the teleop loop.

One UDP datagram per frame, little-endian, 164 bytes, version 1:

    offset  size  type        field
    0       4     4 bytes     magic b"TGRP"
    4       2     uint16      version (1)
    6       2     uint16      reserved, 0 (receivers ignore it)
    8       4     uint32      seq: +1 per frame (wraps at 2^32)
    12      8     float64     timestamp: sender clock, seconds (any epoch)
    20      12    3 float32   root (pelvis) position in the world, m
    32      16    4 float32   root quaternion w x y z (world from pelvis)
    48      116   29 float32  joint angles, rad, MuJoCo G1 joint order (telegate_jax.robot)

A receiver (`decode`) rejects, with a reason it counts: a datagram of any other size
("size"), another magic ("magic") or version ("version"), a non-finite number
("nonfinite"), a quaternion whose norm is off 1 by more than 0.01 ("quaternion"), a root
position outside |x|, |y| <= 1000 m, -1 <= z <= 5 m ("root_range"), or a joint angle more
than 0.1 rad outside its limits ("joint_range"). Accepted quaternions are renormalised;
joint angles inside the margin pass unchanged (the PD targets are clamped to the limits
later). Sequence order (duplicates, reordering, gaps) is the stream's business, see
`source.PacketFilter`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from telegate_jax import robot

MAGIC = b"TGRP"
VERSION = 1
NUM_JOINTS = robot.NUM_JOINTS
_STRUCT = struct.Struct(f"<4sHHId3f4f{NUM_JOINTS}f")
SIZE = _STRUCT.size  # 164
QUAT_TOL = 0.01
JOINT_MARGIN = 0.1
ROOT_XY_MAX = 1000.0
ROOT_Z_RANGE = (-1.0, 5.0)
REASONS = ("size", "magic", "version", "nonfinite", "quaternion", "root_range", "joint_range")
_LO = robot.JOINT_LIMITS[:, 0] - JOINT_MARGIN
_HI = robot.JOINT_LIMITS[:, 1] + JOINT_MARGIN


class PacketError(ValueError):
    """A datagram that is not a valid reference packet; `reason` is one of REASONS."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class Packet:
    seq: int
    stamp: float
    root_pos: np.ndarray    # (3,)
    root_quat: np.ndarray   # (4,) w x y z, unit
    joint_pos: np.ndarray   # (29,)


def encode(seq: int, stamp: float, root_pos, root_quat, joint_pos, *, version: int = VERSION,
           magic: bytes = MAGIC) -> bytes:
    """One packet's bytes (version/magic overridable only to build bad packets in tests)."""
    return _STRUCT.pack(magic, version, 0, int(seq) % (1 << 32), float(stamp),
                        *np.asarray(root_pos, np.float64).reshape(3),
                        *np.asarray(root_quat, np.float64).reshape(4),
                        *np.asarray(joint_pos, np.float64).reshape(NUM_JOINTS))


def decode(data: bytes) -> Packet:
    """Parse and validate one datagram; raises PacketError."""
    if len(data) != SIZE:
        raise PacketError("size", f"{len(data)} bytes, expected {SIZE}")
    if data[:4] != MAGIC:
        raise PacketError("magic", repr(bytes(data[:4])))
    fields = _STRUCT.unpack(data)
    if fields[1] != VERSION:
        raise PacketError("version", f"{fields[1]}, expected {VERSION}")
    seq, stamp = fields[3], fields[4]
    values = np.asarray(fields[5:], np.float64)
    if not (np.isfinite(values).all() and np.isfinite(stamp)):
        raise PacketError("nonfinite")
    pos, quat, joints = values[:3], values[3:7], values[7:]
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUAT_TOL:
        raise PacketError("quaternion", f"norm {norm:.4f}")
    if np.abs(pos[:2]).max() > ROOT_XY_MAX or not ROOT_Z_RANGE[0] <= pos[2] <= ROOT_Z_RANGE[1]:
        raise PacketError("root_range", f"root position {pos.round(3).tolist()}")
    bad = np.flatnonzero((joints < _LO) | (joints > _HI))
    if bad.size:
        j = int(bad[0])
        raise PacketError("joint_range", f"{robot.JOINT_NAMES[j]} = {joints[j]:.3f} rad")
    return Packet(seq=int(seq), stamp=float(stamp), root_pos=pos, root_quat=quat / norm, joint_pos=joints)
