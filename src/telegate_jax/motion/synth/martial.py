"""Martial arts: step into a stance, strike and block, kick, step back out.

A clip is: stand -> step into a fighting stance (forward stance: one foot
forward; horse stance: feet wide, pelvis low) with a guard -> a random series
of techniques -> step back to standing. Techniques:

- punches (straight, either arm): shoulder forward, elbow extends in 0.12-0.2 s,
  with a waist twist towards the punching side;
- blocks: high block (forearm above the head) or side block;
- front kicks: the pelvis moves over the support foot, the kicking foot is
  chambered, extended to 0.3-0.65 m (up to hip height) and re-chambered, then
  put back down where it came from;
- stepping: a step forward or back, switching the lead foot.
"""

from __future__ import annotations

import numpy as np

from telegate_jax import robot
from telegate_jax.motion.synth import motifs as mf
from telegate_jax.motion.synth.motifs import FOOT_Z, FPS, STAND_Z

GUARD = mf.arm_pose(-0.5, 0.25, 0.0, 1.9, -0.5, -0.25, 0.0, 1.9)
TECHNIQUES = ("punch", "punch", "block", "kick", "step")


def _punch(m, rng, arm: int):
    n_out, n_hold, n_back = int(rng.integers(9, 13)), int(rng.integers(2, 6)), int(rng.integers(12, 18))
    strike = GUARD.copy()
    k = 7 * arm
    strike[k + 0] = rng.uniform(-1.7, -1.3)        # shoulder forward to horizontal
    strike[k + 1] = (0.05 if arm == 0 else -0.05)
    strike[k + 3] = rng.uniform(0.05, 0.3)          # elbow extends
    twist = (-1 if arm == 0 else 1) * rng.uniform(0.2, 0.4)
    waist = np.array([twist, 0.0, 0.0])
    arms = np.concatenate([mf.blend(m.last["arms"], strike, n_out), np.tile(strike, (n_hold, 1)),
                           mf.blend(strike, GUARD, n_back)])
    w = np.concatenate([mf.blend(m.last["waist"], waist, n_out), np.tile(waist, (n_hold, 1)),
                        mf.blend(waist, mf.WAIST0, n_back)])
    m.append(len(arms), arms=arms, waist=w)
    return {"technique": "punch", "arm": arm}


def _block(m, rng, arm: int):
    high = bool(rng.integers(2))
    pose = GUARD.copy()
    k = 7 * arm
    side = 1.0 if arm == 0 else -1.0
    if high:
        pose[k:k + 4] = [-2.3, side * 0.5, 0.0, 1.2]
    else:
        pose[k:k + 4] = [-0.6, side * 0.9, side * 0.6, 1.5]
    n1, n2, n3 = int(rng.integers(8, 12)), int(rng.integers(6, 12)), int(rng.integers(12, 18))
    arms = np.concatenate([mf.blend(m.last["arms"], pose, n1), np.tile(pose, (n2, 1)),
                           mf.blend(pose, GUARD, n3)])
    m.append(len(arms), arms=mf.clamp_joints(arms))
    return {"technique": "block", "arm": arm, "high": high}


def _kick(m, rng, foot: int):
    sup = 1 - foot
    feet0 = m.last["feet"].copy()
    pel0 = m.last["pelvis"].copy()
    yaw = m.heading
    fwd = mf.rot2(yaw) @ [1.0, 0.0]
    # 1. weight over the support foot
    n_sh = int(rng.integers(20, 30))
    over = feet0[sup, :2] - mf.rot2(yaw) @ [mf.STAND_FOOT[0], 0.0]
    xy1 = pel0[:2] + 0.85 * (over - pel0[:2])
    z1 = min(pel0[2], STAND_Z - 0.02)
    m.append(n_sh, pelvis=mf.blend(pel0, [*xy1, z1], n_sh))
    # 2. chamber, extend, re-chamber, put down (ankle targets)
    height = rng.uniform(0.3, 0.65)
    reach = rng.uniform(0.35, 0.55)
    start = feet0[foot].copy()
    side = (start[:2] - xy1)
    chamber = np.array([*(xy1 + 0.15 * fwd + 0.5 * side), 0.25 + 0.3 * height])
    ext = np.array([*(xy1 + reach * fwd + 0.6 * side), height])
    keys = [start, chamber, ext, chamber, start]
    durs = [int(rng.integers(15, 21)), int(rng.integers(11, 15)), int(rng.integers(11, 15)),
            int(rng.integers(18, 24))]
    traj = [np.array([start])]
    for a, b, n in zip(keys[:-1], keys[1:], durs):
        traj.append(mf.blend(a, b, n + 1)[1:])
    traj = np.concatenate(traj)[1:]
    n = len(traj)
    feet = np.repeat(feet0[None], n, 0)
    feet[:, foot] = traj
    stance = np.ones((n, 2), bool)
    stance[:-1, foot] = False
    cost = np.ones((n, 2))
    cost[-3:, foot] = mf.W_STANCE / mf.W_SWING
    clear = np.zeros((n, 2))
    clear[:, foot] = np.clip(traj[:, 2] - FOOT_Z - 0.015, 0.0, 0.03)
    # lift only after the ankle clears the floor band: the first swing frames are vertical
    lift_first = np.clip((traj[:, 2] - FOOT_Z) / 0.04, 0, 1)
    feet[:, foot, :2] = start[:2] + (traj[:, :2] - start[:2]) * lift_first[:, None]
    knee = np.tile(m.last["legs"], (n, 1))
    lc = np.full((n, 12), mf.W_POSTURE_LEGS)
    ext_w = np.sin(np.linspace(0, np.pi, n))
    knee[:, 6 * foot + 3] = 0.3 + 1.0 * ext_w
    lc[:, 6 * foot + 3] = 1.0
    lc[:, 6 * foot + 4] = 3.0 * ext_w   # released foot pitch: ankle stays near neutral
    pfree = np.zeros((n, 2))
    pfree[:, foot] = ext_w
    lean = -0.25 * height * ext_w
    rpy = np.column_stack([np.zeros(n), lean, np.full(n, m.last["pelvis_rpy"][2])])
    m.append(n, feet=feet, stance=stance, foot_cost=cost, foot_clear=clear, legs=knee,
             legs_cost=lc, foot_pitch_free=pfree, pelvis_rpy=rpy,
             torso_rpy=np.column_stack([np.zeros(n), 0.5 * lean, rpy[:, 2]]))
    # 3. back to centre
    m.append(n_sh, pelvis=mf.blend(m.last["pelvis"], pel0, n_sh), legs=m.last["legs"] * 0
             + robot.DEFAULT_JOINT_POS[:12], legs_cost=mf.W_POSTURE_LEGS,
             pelvis_rpy=mf.blend(m.last["pelvis_rpy"], [0, 0, m.last["pelvis_rpy"][2]], n_sh),
             torso_rpy=mf.blend(m.last["torso_rpy"], [0, 0, m.last["pelvis_rpy"][2]], n_sh))
    return {"technique": "kick", "foot": foot, "height": round(float(height), 3),
            "reach": round(float(reach), 3)}


def _stance(m, rng, kind: str, lead: int, low: float):
    """Step the lead foot from standing into a stance, lowering the pelvis."""
    yaw = m.heading
    R = mf.rot2(yaw)
    home = m.last["feet"][lead, :2].copy()
    side = 1.0 if lead == 0 else -1.0
    if kind == "forward":
        target = home + R @ [rng.uniform(0.25, 0.4), side * 0.03]
    else:
        target = home + R @ [0.0, side * rng.uniform(0.12, 0.2)]
    n = int(rng.integers(30, 40))
    z = mf.hermite(m.last["pelvis"][2], 0, STAND_Z - low, 0, n - 1)
    mf.step(m, lead, target, yaw, n, lift=0.07, pelvis_z=z, arms=mf.blend(m.last["arms"], GUARD, n))


def plan_martial_arts(rng: np.random.Generator, seconds: float):
    m = mf.Motion()
    total = int(round(seconds * FPS)) + 1
    m.hold(int(rng.integers(10, 20)))
    kind = "forward" if rng.random() < 0.6 else "horse"
    lead = int(rng.integers(2))
    low = rng.uniform(0.04, 0.12) if kind == "forward" else rng.uniform(0.08, 0.16)
    _stance(m, rng, kind, lead, low)
    techs = []
    while total - m.n > int(2.0 * FPS):
        tech = TECHNIQUES[int(rng.integers(len(TECHNIQUES)))]
        if tech == "punch":
            techs.append(_punch(m, rng, int(rng.integers(2))))
        elif tech == "block":
            techs.append(_block(m, rng, int(rng.integers(2))))
        elif tech == "kick":
            # kick with the rear foot of a forward stance, either foot of a horse stance
            foot = 1 - lead if kind == "forward" else int(rng.integers(2))
            techs.append(_kick(m, rng, foot))
        else:
            # forward stance: the rear foot steps past the lead and becomes the lead;
            # horse stance: both feet shuffle forward
            yaw = m.heading
            fwd = mf.rot2(yaw) @ [1.0, 0.0]
            rear = 1 - lead
            if kind == "forward":
                d = float((m.last["feet"][lead, :2] - m.last["feet"][rear, :2]) @ fwd)
                target = m.last["feet"][rear, :2] + 2.0 * d * fwd
                mf.step(m, rear, target, yaw, int(rng.integers(30, 40)), lift=0.08)
                lead = rear
            else:
                mf.step(m, rear, m.last["feet"][rear, :2] + 0.15 * fwd, yaw, 30, lift=0.07)
                mf.step(m, lead, m.last["feet"][lead, :2] + 0.15 * fwd, yaw, 30, lift=0.07)
            techs.append({"technique": "step"})
        m.hold(int(rng.integers(4, 12)))
    # back to standing: the lead foot returns next to the other
    yaw = m.heading
    other = 1 - lead
    side = 1.0 if lead == 0 else -1.0
    back = m.last["feet"][other, :2] + mf.rot2(yaw) @ [0.0, side * 0.237]
    n = 35
    z = mf.hermite(m.last["pelvis"][2], 0, STAND_Z, 0, n - 1)
    mf.step(m, lead, back, yaw, n, lift=0.07, pelvis_z=z, arms=mf.blend(m.last["arms"], mf.ARMS0, n))
    mf.to_stand(m, 20)
    m.hold(max(total - m.n, 15))
    return m, {"stance": kind, "lead": lead, "low": round(float(low), 3), "techniques": techs}
