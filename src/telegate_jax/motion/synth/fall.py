"""Fall recovery: controlled descents to the floor, a rest, and getting back up.

Planned as key poses (robot frame at the clip start: x forward, y left) joined
by smoothstep blends: pelvis position and orientation, torso orientation, and
the contacts (palms, knees, chest, feet). A contact held over consecutive keys
stays exactly where it is; the IK's floor limit keeps every collision geom above
the floor while hands, knees, back and pelvis are driven onto it. Feet are
either planted flat (heavy stance task, never moving) or lifted clear of the
2 cm stance band before they move (the `foot_clear` constraint), so they never
slide. Variants:

- sit:    squat, hands behind, sit on the pelvis (0.15 m), rest, back up;
- supine: as sit, then roll back onto the back, knees up, rest, sit up, stand;
- kneel:  squat, hands on the floor, kneel on both knees, sit back on the
          floor to one side (pelvis ~0.15 m), rest, back to kneeling, a foot
          forward (half kneel), stand;
- prone:  squat, hands down, all fours, lie face down, rest, push up to all
          fours, half kneel, stand.
"""

from __future__ import annotations

import numpy as np

from telegate_jax.motion.synth import motifs as mf
from telegate_jax.motion.synth.motifs import FOOT_Z, FPS, HAND_Z, KNEE_Z, STAND_Z

VARIANTS = ("sit", "supine", "prone")
W_CONTACT = 120.0
W_FREE = 30.0
CHEST_Z = 0.094   # torso capsule centre lying on the floor (radius 0.09)

FEET0 = ((-0.026, 0.1185, FOOT_Z, 0.0), (-0.026, -0.1185, FOOT_Z, 0.0))
ARMS_FWD = mf.arm_pose(-1.0, 0.2, 0, 0.5, -1.0, -0.2, 0, 0.5)
ARMS_DOWN = mf.arm_pose(-0.4, 0.3, 0, 0.3, -0.4, -0.3, 0, 0.3)
ARMS_BACK = mf.arm_pose(0.6, 0.3, 0, 0.3, 0.6, -0.3, 0, 0.3)


def key(n, pelvis, prpy=(0, 0, 0), trpy=None, hands=(None, None), knees=(None, None),
        chest=None, feet=FEET0, arms=None, zcost=mf.W_PELVIS_Z):
    return dict(n=n, pelvis=np.array(pelvis, float), prpy=np.array(prpy, float),
                trpy=np.array(prpy if trpy is None else trpy, float), hands=hands, knees=knees,
                chest=chest, feet=[np.array(f, float) for f in feet], arms=arms, zcost=zcost)


def _points(prev, cur, n, name, rest_z):
    """(n,2,3) targets and (n,2) costs of two contact points between two keys."""
    pos = np.zeros((n, 2, 3))
    cost = np.zeros((n, 2))
    u = mf.ramp(n)
    for k in range(2):
        a, b = prev[name][k], cur[name][k]
        if b is None and a is None:
            continue
        a = b if a is None else a
        b = a if b is None else b
        a, b = np.asarray(a, float), np.asarray(b, float)
        pos[:, k] = a + (b - a) * u[:, None]
        on_a, on_b = a[2] <= rest_z + 1e-6, b[2] <= rest_z + 1e-6
        fade_in = cur[name][k] is not None
        w = np.where(u > 0.5, W_CONTACT if on_b else W_FREE, W_CONTACT if on_a else W_FREE)
        if prev[name][k] is None:
            w = w * u
        if not fade_in:
            w = w * (1 - u)
        cost[:, k] = w
    return pos, cost


def _segment(m: mf.Motion, prev, cur):
    n = cur["n"]
    u = mf.ramp(n)[:, None]
    lerp = lambda a, b: a + (b - a) * u
    feet = np.zeros((n, 2, 3))
    pitch = np.zeros((n, 2))
    stance = np.zeros((n, 2), bool)
    clear = np.zeros((n, 2))
    pfree = np.zeros((n, 2))
    cost = np.ones((n, 2))
    for k in range(2):
        a, b = prev["feet"][k], cur["feet"][k]
        planted = a[2] <= FOOT_Z + 1e-6 and b[2] <= FOOT_Z + 1e-6 and np.allclose(a, b)
        if planted:
            feet[:, k] = a[:3]
            stance[:, k] = True
        else:
            # vertical first near the floor: horizontal motion only once clear
            s = np.linspace(0, 1, n)
            z = a[2] + (b[2] - a[2]) * mf.smooth(s)
            if a[2] <= FOOT_Z + 1e-6:      # lift off: rise first
                z = np.maximum(z, FOOT_Z + 0.06 * np.sin(np.pi * s) ** 0.5) if b[2] <= FOOT_Z + 1e-6 \
                    else np.maximum(z, FOOT_Z + (b[2] - FOOT_Z) * np.clip(s / 0.3, 0, 1))
            if b[2] <= FOOT_Z + 1e-6 and a[2] > FOOT_Z + 1e-6:   # touchdown: come down last
                z = np.maximum(z, FOOT_Z + (a[2] - FOOT_Z) * np.clip((1 - s) / 0.3, 0, 1))
            h = mf.smooth((s - 0.2) / 0.6)[:, None]
            feet[:, k, :2] = a[:2] + (b[:2] - a[:2]) * h
            feet[:, k, 2] = z
            stance[:, k] = False
            if b[2] <= FOOT_Z + 1e-6:
                stance[-1, k] = True
                cost[-3:, k] = mf.W_STANCE / mf.W_SWING
            if a[2] <= FOOT_Z + 1e-6:
                stance[0, k] = True
                cost[:3, k] = mf.W_STANCE / mf.W_SWING
            clear[:, k] = np.clip(z - FOOT_Z - 0.015, 0.0, 0.03)
            pfree[:, k] = 0.7 * np.clip((z - FOOT_Z) / 0.05, 0, 1)
        pitch[:, k] = a[3] + (b[3] - a[3]) * u[:, 0]
    hands, hc = _points(prev, cur, n, "hands", HAND_Z)
    knees, kc = _points(prev, cur, n, "knees", KNEE_Z)
    chest_prev, chest_cur = prev["chest"], cur["chest"]
    chest = np.zeros((n, 3))
    cc = np.zeros(n)
    if chest_prev is not None or chest_cur is not None:
        a = np.asarray(chest_cur if chest_prev is None else chest_prev, float)
        b = np.asarray(chest_prev if chest_cur is None else chest_cur, float)
        chest = lerp(a, b)
        cc = W_CONTACT * (u[:, 0] if chest_prev is None else (1 - u[:, 0]) if chest_cur is None
                          else np.ones(n))
    arms_a = prev["arms"] if prev["arms"] is not None else mf.ARMS0
    arms_b = cur["arms"] if cur["arms"] is not None else mf.ARMS0
    # while a hand is on the floor its arm follows the hand, not the posture target
    legs_cost = np.full((n, 12), mf.W_POSTURE_LEGS)
    m.append(n, feet=feet, feet_yaw=np.zeros((n, 2)), feet_pitch=pitch, stance=stance,
             foot_cost=cost, foot_clear=clear, foot_pitch_free=pfree,
             pelvis=lerp(prev["pelvis"], cur["pelvis"]), pelvis_rpy=lerp(prev["prpy"], cur["prpy"]),
             torso_rpy=lerp(prev["trpy"], cur["trpy"]), pelvis_zcost=cur["zcost"],
             hands=hands, hands_cost=hc, knees=knees, knees_cost=kc, chest=chest, chest_cost=cc,
             arms=mf.clamp_joints(lerp(arms_a, arms_b)), legs_cost=legs_cost)


def _keys(variant: str, rng):
    """Key poses of a variant (robot frame at the clip start), each with its blend frames.

    Reach is the binding constraint: the G1's arms are short (~0.45 m shoulder to
    palm), so hands only go to the floor once the pelvis is low enough.
    """
    j = lambda lo, hi: float(rng.uniform(lo, hi))                        # jittered value
    d = lambda lo, hi: int(rng.integers(int(lo * FPS), int(hi * FPS)))   # frames
    stand = key(1, (0, 0, STAND_Z))
    squat = key(d(0.9, 1.3), (-0.10, 0, j(0.50, 0.55)), (0, 0.45, 0), (0, 0.55, 0), arms=ARMS_FWD)
    rest_n = d(0.8, 1.8)
    if variant in ("sit", "supine"):
        # sitting with the feet planted flat: the shin may lean back only as far as the
        # ankle's 0.52 rad plantar flexion allows, so the pelvis sits ~0.22 m behind them
        px, hy = j(-0.26, -0.22), j(0.22, 0.26)
        hands = ((px - 0.14, hy, HAND_Z), (px - 0.14, -hy, HAND_Z))
        low = key(d(0.7, 1.0), (px + 0.06, 0, 0.30), (0, 0.1, 0), (0, 0.05, 0),
                  hands=((px - 0.10, hy, 0.12), (px - 0.10, -hy, 0.12)), arms=ARMS_BACK)
        sit = key(d(0.7, 1.0), (px, 0, j(0.15, 0.165)), (0, -0.25, 0), (0, -0.3, 0), hands=hands,
                  arms=ARMS_BACK)
        keys = [stand, squat, low, sit]
        if variant == "supine":
            # pelvis pitched back ~1.1 rad: it rests on its sphere with the origin ~0.11 m up
            lie = key(d(1.0, 1.4), (px - 0.04, 0, 0.12), (0, -1.1, 0), (0, -1.5, 0),
                      hands=((px + 0.05, 0.30, HAND_Z), (px + 0.05, -0.30, HAND_Z)),
                      chest=(px - 0.24, 0, CHEST_Z), arms=ARMS_DOWN)
            keys += [lie, dict(lie, n=rest_n), dict(sit, n=d(1.0, 1.4))]
        else:
            keys += [dict(sit, n=rest_n)]
        keys += [dict(low, n=d(0.7, 1.0)), dict(squat, n=d(0.7, 1.0)), dict(stand, n=d(0.9, 1.2))]
        return keys
    # prone: down through a half kneel (never both feet off the floor before a knee is
    # down, which would be an unplanned flight), all fours, face down, and back up the
    # same way. The lead foot stays planted at its standing spot.
    lead = int(rng.integers(2))
    sgn = 1.0 if lead == 0 else -1.0
    fx = FEET0[0][0]
    kx = fx - 0.30
    knees = ((kx, 0.12, KNEE_Z), (kx, -0.12, KNEE_Z))
    feet_up = ((kx - 0.27, 0.12, 0.10, 1.0), (kx - 0.27, -0.12, 0.10, 1.0))
    lead_foot = FEET0[lead]
    rise_feet = [None, None]
    rise_feet[lead] = lead_foot
    rise_feet[1 - lead] = (fx - 0.15, -sgn * 0.12, 0.14, 0.3)
    rise = key(d(1.0, 1.3), (fx - 0.08, 0, 0.62), (0, 0.35, 0), (0, 0.25, 0),
               feet=tuple(rise_feet), arms=ARMS_FWD)
    half_feet = list(feet_up)
    half_feet[lead] = lead_foot
    half_knees = list(knees)
    half_knees[lead] = None
    half = key(d(1.0, 1.3), (kx + 0.02, 0, 0.47), (0, 0.1, 0), (0, 0.05, 0),
               knees=tuple(half_knees), feet=tuple(half_feet), arms=ARMS_DOWN)
    kneel = key(d(1.0, 1.3), (kx - 0.04, 0, 0.44), (0, 0.15, 0), (0, 0.05, 0), knees=knees,
                feet=feet_up, arms=ARMS_DOWN)
    hx = kx + 0.12   # palms stay put from all fours to lying (beside the head)
    fold = key(d(0.9, 1.2), (kx - 0.16, 0, 0.30), (0, 1.0, 0), (0, 1.1, 0), knees=knees,
               feet=feet_up, hands=((hx, 0.22, HAND_Z), (hx, -0.22, HAND_Z)), arms=ARMS_FWD)
    prone = key(d(1.2, 1.6), (kx - 0.42, 0, 0.12), (0, 1.5, 0), (0, 1.5, 0),
                hands=((hx, 0.26, HAND_Z), (hx, -0.26, HAND_Z)),
                knees=((kx - 0.74, 0.11, KNEE_Z), (kx - 0.74, -0.11, KNEE_Z)),
                chest=(kx - 0.12, 0, CHEST_Z),
                # shins up: a foot can't lie flat behind a straight leg (ankle range)
                feet=((kx - 0.80, 0.11, 0.30, 0.3), (kx - 0.80, -0.11, 0.30, 0.3)),
                arms=ARMS_FWD)
    return [stand, rise, half, kneel, fold, prone, dict(prone, n=rest_n),
            dict(fold, n=d(1.2, 1.6)), dict(kneel, n=d(0.9, 1.2)), dict(half, n=d(1.0, 1.3)),
            dict(rise, n=d(1.0, 1.3)), dict(stand, n=d(0.9, 1.2))]


def plan_fall_recovery(rng: np.random.Generator, seconds: float, variant: str | None = None):
    m = mf.Motion()
    total = int(round(seconds * FPS)) + 1
    m.hold(int(rng.integers(10, 20)))
    variant = VARIANTS[int(rng.integers(len(VARIANTS)))] if variant is None else variant
    keys = _keys(variant, rng)
    n_keys = sum(k["n"] for k in keys[1:])
    # stretch the key durations to the clip length (keeps the rest share)
    avail = total - m.n - 15
    scale = avail / n_keys
    for k in keys[1:]:
        k["n"] = max(10, int(round(k["n"] * scale)))
    for prev, cur in zip(keys[:-1], keys[1:]):
        _segment(m, prev, cur)
    m.hold(max(total - m.n, 15))
    return m, {"variant": variant}
