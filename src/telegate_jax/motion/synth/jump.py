"""Jumps: two-footed vertical and long jumps, jumps with a turn, one-legged hops.

Each jump is planned as a pelvis-height track of cubic Hermite pieces and one
exact parabola:

    stand -> crouch (rest) -> push (Hermite to take-off height with v0)
          -> flight (z0 + v0 t - g t^2 / 2, feet free) -> touchdown at the
          take-off height with -v0 -> absorb (Hermite to a crouch at rest) -> stand

The take-off height is chosen from the apex so the knee extension speed at
take-off stays near 15 rad/s: a leg of two 0.3 m segments extends at
v = 0.3 sin(knee / 2) * knee_rate, so higher jumps leave from deeper knees.
In flight the feet keep their offset to the pelvis, tuck up a little and move
horizontally with a quintic (at rest relative to the floor at both contacts);
long jumps carry the pelvis forward at a constant speed in the air.
"""

from __future__ import annotations

import numpy as np

from telegate_jax import robot
from telegate_jax.motion.synth import motifs as mf
from telegate_jax.motion.synth.locomotion import clearance
from telegate_jax.motion.synth.motifs import DT, FOOT_Z, FPS, STAND_Z, G

KNEE_RATE = 14.0   # rad/s at take-off / touchdown


def takeoff_height(apex_above_stand: float) -> tuple[float, float]:
    """(pelvis take-off height, take-off speed) for an apex above the standing height."""
    best = None
    for knee in np.linspace(0.6, 1.8, 61):
        z_to = 0.138 + 0.6 * np.cos(knee / 2)          # leg of 2 x 0.3 m, hip 0.1 below pelvis
        rise = STAND_Z + apex_above_stand - z_to
        v0 = np.sqrt(2 * G * max(rise, 1e-3))
        rate = v0 / (0.3 * np.sin(knee / 2))
        if rate <= KNEE_RATE:
            best = (z_to, v0)
            break
    if best is None:
        best = (z_to, v0)
    return best


def _jump(m: mf.Motion, rng, apex: float, distance: float, turn: float, one_leg: int | None,
          hops: int):
    """Append one jump (or a series of hops) from standing back to standing."""
    z_to, v0 = takeoff_height(apex)
    n_fl = int(round(2 * v0 / G * FPS))          # frames take-off .. touchdown
    v0 = 0.5 * G * n_fl * DT                      # exact on the frame grid
    crouch = z_to - rng.uniform(0.10, 0.14)
    n_down = int(rng.integers(25, 40))
    n_push = max(6, int(round(2.2 * (z_to - crouch) / v0 * FPS)))
    n_abs = max(8, int(round(2.6 * (z_to - crouch) / v0 * FPS)))
    n_up = int(rng.integers(25, 40))
    feet0 = m.last["feet"].copy()
    support = [0, 1] if one_leg is None else [one_leg]
    free = 1 - one_leg if one_leg is not None else None

    # one-legged: shift over the support foot and lift the other first
    pel0 = m.last["pelvis"].copy()
    if one_leg is not None:
        shift = feet0[one_leg, :2] - pel0[:2]
        n_sh = 30
        u = mf.ramp(n_sh)[:, None]
        pel = pel0 + np.concatenate([shift * 0.85, [0.0]]) * u
        feet = np.repeat(feet0[None], n_sh, 0)
        feet[:, free, 2] = FOOT_Z + 0.15 * mf.smooth(np.linspace(-1, 1, n_sh))
        stance = np.ones((n_sh, 2), bool)
        stance[n_sh // 2:, free] = False
        legs = np.tile(m.last["legs"], (n_sh, 1))
        legs[:, 6 * free + 3] += 1.0 * u[:, 0]
        m.append(n_sh, pelvis=pel, feet=feet, stance=stance, legs=legs,
                 legs_cost=np.where(np.arange(12) == 6 * free + 3, 2.0, mf.W_POSTURE_LEGS),
                 foot_clear=np.zeros((n_sh, 2)))

    arms_back = mf.arm_pose(0.8, 0.25, 0, 0.6, 0.8, -0.25, 0, 0.6)
    arms_up = mf.arm_pose(-1.6, 0.3, 0, 0.5, -1.6, -0.3, 0, 0.5)
    if hops > 1:   # quick bounces: a smaller arm swing keeps the shoulders under 25 rad/s
        arms_back = mf.ARMS0 + 0.4 * (arms_back - mf.ARMS0)
        arms_up = mf.ARMS0 + 0.4 * (arms_up - mf.ARMS0)
    for h in range(hops):
        feet_now = m.last["feet"].copy()
        fyaw_now = m.last["feet_yaw"].copy()
        pel_now = m.last["pelvis"].copy()
        hop_d = distance
        dir_xy = mf.rot2(m.heading) @ np.array([1.0, 0.0])
        # crouch (first hop from rest, later hops bounce straight out of the landing)
        if h == 0:
            z = mf.hermite(pel_now[2], 0.0, crouch, 0.0, n_down)[1:]
            m.append(n_down, pelvis=np.column_stack([np.repeat(pel_now[None, :2], n_down, 0), z]),
                     pelvis_rpy=np.column_stack([np.zeros(n_down), np.full(n_down, 0.25),
                                                 np.full(n_down, m.heading)]),
                     torso_rpy=np.column_stack([np.zeros(n_down), np.full(n_down, 0.35),
                                                np.full(n_down, m.heading)]),
                     arms=mf.blend(m.last["arms"], arms_back, n_down))
        # push: pelvis accelerates to (z_to, v0), moves forward a little
        zp = mf.hermite(m.last["pelvis"][2], 0.0, z_to, v0, n_push)[1:]
        a = 0.15 * hop_d
        vx = (hop_d - 2 * a) / (n_fl * DT)
        xp = mf.hermite(0.0, 0.0, a, vx, n_push)[1:]
        base = m.last["pelvis"][:2].copy()
        m.append(n_push, pelvis=np.column_stack([base + xp[:, None] * dir_xy, zp]),
                 pelvis_rpy=np.column_stack([np.zeros(n_push), np.linspace(0.25, 0.1, n_push),
                                             np.full(n_push, m.heading)]),
                 torso_rpy=np.column_stack([np.zeros(n_push), np.linspace(0.35, 0.1, n_push),
                                            np.full(n_push, m.heading)]),
                 arms=mf.blend(m.last["arms"], 0.5 * (arms_back + arms_up), n_push))
        # flight
        t0_pel = m.last["pelvis"].copy()
        zf = mf.ballistic(z_to, v0, n_fl)[1:]
        s = np.arange(1, n_fl + 1) / n_fl
        x = t0_pel[:2] + (vx * DT * np.arange(1, n_fl + 1))[:, None] * dir_xy
        yaw_air = m.heading + turn * mf.smooth(s)
        feet_land = feet_now.copy()
        centre = feet_now[:, :2].mean(0)
        for k in range(2):
            rel = feet_now[k, :2] - centre
            feet_land[k, :2] = centre + hop_d * dir_xy + mf.rot2(turn) @ rel
        u = mf.smooth(s)[:, None]
        feet = feet_now[None] * (1 - u[..., None]) + feet_land[None] * u[..., None]
        # feet rise with the pelvis (and tuck), landing back at the floor
        rise = zf - z_to
        tuck = rng.uniform(0.03, 0.10) * np.sin(np.pi * s)
        feet[:, support, 2] = FOOT_Z + (rise + tuck)[:, None]
        if free is not None:
            feet[:, free, 2] = np.maximum(feet[:, free, 2], FOOT_Z + 0.12) + rise
        fyaw = fyaw_now[None] + turn * mf.smooth(s)[:, None]
        stance = np.zeros((n_fl, 2), bool)
        stance[-1, support] = True
        clear = clearance(feet[:, :, 2])
        clear[-3:, support] = 0.0
        m.append(n_fl, pelvis=np.column_stack([x, zf]), feet=feet, feet_yaw=fyaw, stance=stance,
                 pelvis_rpy=np.column_stack([np.zeros(n_fl), np.full(n_fl, 0.1), yaw_air]),
                 torso_rpy=np.column_stack([np.zeros(n_fl), np.full(n_fl, 0.1), yaw_air]),
                 flight=np.r_[np.ones(n_fl - 1, bool), True], foot_clear=clear,
                 pelvis_zcost=mf.W_PELVIS_FLIGHT,
                 arms=mf.blend(m.last["arms"], arms_up, n_fl))
        # mark the take-off frame as ballistic too (the parabola starts there)
        m.chunks[-2]["flight"][-1] = True
        # absorb
        land = m.last["pelvis"].copy()
        za = mf.hermite(z_to, -v0, crouch, 0.0, n_abs)[1:]
        xa = mf.hermite(0.0, vx, a, 0.0, n_abs)[1:]
        last_hop = h == hops - 1
        m.append(n_abs, pelvis=np.column_stack([land[:2] + xa[:, None] * dir_xy, za]),
                 pelvis_rpy=np.column_stack([np.zeros(n_abs), np.linspace(0.1, 0.25, n_abs),
                                             np.full(n_abs, m.heading)]),
                 torso_rpy=np.column_stack([np.zeros(n_abs), np.linspace(0.1, 0.35, n_abs),
                                            np.full(n_abs, m.heading)]),
                 arms=mf.blend(m.last["arms"], mf.ARMS0 if last_hop else arms_back, n_abs))
    # stand up
    pel = m.last["pelvis"].copy()
    if one_leg is not None:
        # the free foot is put down beside the support foot
        side = 1.0 if free == 0 else -1.0
        put = m.last["feet"].copy()
        put[free, :2] = m.last["feet"][one_leg, :2] + mf.rot2(m.heading) @ np.array(
            [0.0, side * 0.237])
        put[free, 2] = FOOT_Z
        n_put = 30
        s = np.linspace(0, 1, n_put)
        feet = np.repeat(m.last["feet"][None], n_put, 0)
        feet[:, free, :2] = m.last["feet"][free, :2] + (put[free, :2] - m.last["feet"][free, :2]) * \
            mf.smooth((s - 0.1) / 0.6)[:, None]
        feet[:, free, 2] = m.last["feet"][free, 2] + (FOOT_Z - m.last["feet"][free, 2]) * mf.smooth(s / 0.9)
        stance = np.ones((n_put, 2), bool)
        stance[:-3, free] = False
        m.append(n_put, feet=feet, stance=stance,
                 legs=mf.blend(m.last["legs"], robot.DEFAULT_JOINT_POS[:12], n_put),
                 legs_cost=mf.W_POSTURE_LEGS, foot_clear=np.zeros((n_put, 2)),
                 feet_yaw=np.full((n_put, 2), m.last["feet_yaw"][one_leg]))
        target_xy = m.neutral_pelvis()
    else:
        target_xy = m.neutral_pelvis()
    z = mf.hermite(pel[2], 0.0, STAND_Z, 0.0, n_up)[1:]
    u = mf.ramp(n_up)[:, None]
    xy = pel[:2] * (1 - u) + target_xy * u
    m.append(n_up, pelvis=np.column_stack([xy, z]),
             pelvis_rpy=mf.blend(m.last["pelvis_rpy"], [0, 0, m.heading], n_up),
             torso_rpy=mf.blend(m.last["torso_rpy"], [0, 0, m.heading], n_up),
             arms=mf.blend(m.last["arms"], mf.ARMS0, n_up))
    return {"apex": round(float(apex), 3), "distance": round(float(distance), 3),
            "turn": round(float(turn), 3), "one_leg": one_leg, "hops": hops,
            "takeoff_z": round(float(z_to), 3), "v0": round(float(v0), 3)}


JUMP_KINDS = ("vertical", "long", "turn", "hop")


def plan_jump(rng: np.random.Generator, seconds: float):
    m = mf.Motion()
    total = int(round(seconds * FPS)) + 1
    m.hold(int(rng.integers(15, 30)))
    jumps = []
    while total - m.n > 150 or not jumps:
        kind = JUMP_KINDS[int(rng.integers(len(JUMP_KINDS)))]
        if kind == "vertical":
            p = _jump(m, rng, rng.uniform(0.15, 0.35), 0.0, 0.0, None, 1)
        elif kind == "long":
            p = _jump(m, rng, rng.uniform(0.15, 0.22), rng.uniform(0.2, 0.6), 0.0, None, 1)
        elif kind == "turn":
            p = _jump(m, rng, rng.uniform(0.18, 0.3), 0.0,
                      rng.choice([-1, 1]) * rng.uniform(0.5, 1.6), None, 1)
        else:
            p = _jump(m, rng, rng.uniform(0.15, 0.2), rng.uniform(0.0, 0.25), 0.0,
                      int(rng.integers(2)), int(rng.integers(2, 4)))
        jumps.append({"kind": kind, **p})
        m.hold(int(rng.integers(10, 25)))
    m.hold(max(total - m.n, 15))
    return m, {"jumps": jumps}
