"""Walking and running: a velocity command, a footstep schedule, then swing curves.

`gait` is the shared stepping engine (also used by dance and martial arts):

1. the command (forward / lateral speed, yaw rate per frame) is integrated into a
   pelvis path;
2. steps alternate every `Ts` frames, each foot swinging for `Tsw` frames
   (`Tsw < Ts`: walking with double support; `Tsw > Ts`: running with a flight
   phase); a foot lands where the path will be at the middle of its next stance,
   offset sideways by half the stance width, so the pelvis stays between the feet;
3. a swing foot moves horizontally only in the middle of its swing, while it is
   well above the 2 cm stance band, so it never slides near the floor;
4. pelvis height: walking, a speed-dependent target (soft, the legs decide);
   running, an exact ballistic parabola over every flight phase joined by cubic
   Hermite dips through the stance phases (C1 at touchdown and take-off);
5. arms swing opposite to the legs, driven by the fore-aft foot offset.

Steps keep going after the command stops until both feet stand side by side
under the final pose, so every gait segment ends in the standing pose.
"""

from __future__ import annotations

import numpy as np

from telegate_jax import robot
from telegate_jax.motion.synth import motifs as mf
from telegate_jax.motion.synth.motifs import DT, FOOT_Z, FPS, STAND_FOOT, STAND_Z, G


def command_profile(n: int, value: float, ramp_frames: int) -> np.ndarray:
    """n frames of a command ramping up from 0, holding `value`, ramping down to 0."""
    r = min(ramp_frames, n // 2)
    out = np.full(n, float(value))
    if r > 1:
        up = mf.ramp(r)
        out[:r] *= up
        out[-r:] *= up[::-1]
    return out


def _swing(from_xyyaw, to_xyyaw, n, height, window, profile):
    """(n+1, 4) x, y, z, yaw of a swing over frames 0..n."""
    s = np.linspace(0.0, 1.0, n + 1)
    w = np.clip((s - window) / (1.0 - 2.0 * window), 0.0, 1.0)
    # running: cubic (lower peak speed, less lag behind the pelvis); walking: quintic
    u = w * w * (3 - 2 * w) if profile == "sin" else mf.smooth(w)
    a, b = np.asarray(from_xyyaw, float), np.asarray(to_xyyaw, float)
    xy = a[:2] + (b[:2] - a[:2]) * u[:, None]
    yaw = a[2] + mf.wrap(b[2] - a[2]) * u
    if profile == "sin":   # running: fast lift-off so both feet clear the floor in flight
        z = height * np.sin(np.pi * s)
    else:                   # walking: gentle quartic bump, zero vertical speed at contact
        z = height * 16.0 * s * s * (1 - s) ** 2
    return np.column_stack([xy, FOOT_Z + z, yaw])


def clearance(target_z: np.ndarray) -> np.ndarray:
    """Minimum sole height of swing feet: out of the 2 cm stance band once the ankle
    target is high enough, whatever the foot's pitch (toes would dip otherwise)."""
    return np.clip(target_z - FOOT_Z - 0.015, 0.0, 0.03)


def _z_track(knots, flights, n):
    """Pelvis height over n frames from (frame, z, vz) knots; flights are parabolas."""
    z = np.empty(n)
    fl = {a: b for a, b in flights}
    knots = sorted(knots)
    for (f0, z0, v0), (f1, z1, v1) in zip(knots[:-1], knots[1:]):
        if f0 in fl and fl[f0] == f1:
            z[f0:f1 + 1] = mf.ballistic(z0, v0, f1 - f0)
        else:
            z[f0:f1 + 1] = mf.hermite(z0, v0, z1, v1, f1 - f0)
    return z


def gait(m: mf.Motion, v, vy, omega, *, Ts: int, Tsw: int, width: float, lift: float,
         height_of_speed, run: bool = False, lean: float = 0.0, sway: float = 0.02,
         arm_amp: float = 0.4, elbow: float = 1.28, first: int | None = None,
         arms_fn=None, knee_swing: float = 0.5):
    """Append a gait segment following the command (v, vy, omega per frame)."""
    N = len(v)
    yaw0 = m.heading
    yaw = yaw0 + np.cumsum(omega) * DT
    vel = np.einsum("nij,nj->ni", mf.rot2(yaw), np.stack([v, vy], -1))
    p0 = m.neutral_pelvis()
    path = p0 + np.cumsum(vel, 0) * DT
    path = np.concatenate([p0[None], path[:-1]], 0)
    yaw = np.concatenate([[yaw0], yaw[:-1]])
    if first is None:   # lead with the foot on the side we move / turn to
        lateral = float(np.sum(vy)) + 0.3 * float(np.sum(omega))
        first = 0 if lateral >= 0 else 1
    Tst = 2 * Ts - Tsw
    feet = m.last["feet"].copy()
    fyaw = m.last["feet_yaw"].copy()
    steps = []  # (foot, start, end, from, to)
    placed_final = [False, False]
    k = 0
    while not all(placed_final) and k < 400:
        f = (first + k) % 2
        s0 = k * Ts
        tm = min(s0 + Tsw + Tst // 2, N - 1)
        side = 1.0 if f == 0 else -1.0
        target_xy = path[tm] + mf.rot2(yaw[tm]) @ np.array([STAND_FOOT[0], side * width / 2])
        start = np.array([*feet[f, :2], fyaw[f]])
        target = np.array([*target_xy, yaw[tm]])
        steps.append((f, s0, s0 + Tsw, start, target))
        feet[f, :2], fyaw[f] = target_xy, yaw[tm]
        placed_final[f] = tm >= N - 1
        k += 1
    L = max(N, steps[-1][2] + 1)
    foot_tr = np.empty((2, L, 4))
    stance = np.ones((L, 2), bool)
    pitch_free = np.zeros((L, 2))
    legs = np.tile(robot.DEFAULT_JOINT_POS[:12], (L, 1))
    legs_cost = np.full((L, 12), mf.W_POSTURE_LEGS)
    foot_cost = np.ones((L, 2))
    for f in range(2):
        foot_tr[f, :, :3] = m.last["feet"][f]
        foot_tr[f, :, 3] = m.last["feet_yaw"][f]
    for f, s0, s1, a, b in steps:
        # horizontal motion starts once the foot is clear of the 2 cm stance band
        window = 2.5 / (s1 - s0) if run else 0.2
        tr = _swing(a, b, s1 - s0, lift, window, "sin" if run else "quartic")
        # lift-off and touchdown frames weigh like stance: no dragging near the floor
        foot_cost[s0:s0 + 3, f] = foot_cost[s1 - 2:s1 + 1, f] = mf.W_STANCE / mf.W_SWING
        foot_tr[f, s0:s1 + 1] = tr
        foot_tr[f, s1 + 1:] = tr[-1]
        stance[s0 + 1:s1, f] = False
        bump = np.sin(np.linspace(0, np.pi, s1 - s0 + 1))
        pitch_free[s0:s1 + 1, f] = bump ** 0.5
        # bias the swing knee to flex: keeps the IK off the straight-knee singularity
        legs[s0:s1 + 1, 6 * f + 3] += knee_swing * bump
        legs_cost[s0:s1 + 1, 6 * f + 3] = 2.0
        # with its pitch released the foot follows the shin: the ankle stays near neutral
        legs_cost[s0:s1 + 1, 6 * f + 4] = 3.0 * bump
    path = np.concatenate([path, np.repeat(path[-1:], L - N, 0)], 0)
    yaw = np.concatenate([yaw, np.repeat(yaw[-1:], L - N)])
    speed = np.concatenate([np.hypot(v, vy), np.zeros(L - N)])

    # pelvis: path + lateral sway towards the support foot
    support = mf.lowpass(stance[:, 0].astype(float) - stance[:, 1], Ts / 3)
    R = mf.rot2(yaw)
    pelvis_xy = path + np.einsum("nij,j->ni", R, [0.0, 1.0]) * (sway * support)[:, None]
    z_nominal = mf.lowpass(np.array([height_of_speed(s) for s in speed]), Ts / 2)
    z_nominal[0] = m.last["pelvis"][2]
    flight = np.zeros(L, bool)
    if run:
        both = ~stance[:, 0] & ~stance[:, 1]
        edges = np.diff(np.concatenate([[0], both.astype(int), [0]]))
        starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
        knots = [(0, z_nominal[0], 0.0), (L - 1, STAND_Z, 0.0)]
        flights = []
        for a, b in zip(starts, ends):
            t0, t1 = a - 1, b          # last frame on the floor .. touchdown frame
            zt = z_nominal[t0]
            v0 = 0.5 * G * (t1 - t0) * DT
            knots += [(t0, zt, v0), (t1, zt, -v0)]
            flights.append((t0, t1))
            flight[t0:t1 + 1] = True
        pelvis_z = _z_track(knots, flights, L)
    else:
        pelvis_z = z_nominal
    env = np.clip(speed / max(speed.max(), 1e-6), 0, 1) if speed.max() > 0 else np.zeros(L)
    env = mf.lowpass(env, Ts / 2)
    pitch = lean * env
    # arms: opposite to the legs, from the fore-aft offset of the feet in the heading frame
    rel = np.einsum("nji,nj->ni", R, foot_tr[0, :, :2] - foot_tr[1, :, :2])[:, 0]
    swing_sig = mf.lowpass(np.clip(rel / 0.5, -1.5, 1.5), 2.0)
    arms = np.tile(m.last["arms"], (L, 1))
    arms0 = m.last["arms"]
    if arms_fn is None:
        arms[:, 0] = arms0[0] + arm_amp * swing_sig              # left arm back when left foot ahead
        arms[:, 7] = arms0[7] - arm_amp * swing_sig
        el = arms0[3] + (elbow - arms0[3]) * env
        arms[:, 3] = el
        arms[:, 10] = el
    else:
        arms = arms_fn(L, arms0)
    waist = np.zeros((L, 3))
    waist[:, 0] = -0.15 * swing_sig * min(1.0, arm_amp / 0.4)  # counter-rotation
    m.append(L, feet=np.moveaxis(foot_tr[:, :, :3], 0, 1), feet_yaw=foot_tr[:, :, 3].T,
             stance=stance, foot_cost=foot_cost, foot_clear=clearance(foot_tr[:, :, 2].T),
             foot_pitch_free=pitch_free, legs=legs, legs_cost=legs_cost,
             pelvis=np.column_stack([pelvis_xy, pelvis_z]),
             pelvis_rpy=np.column_stack([np.zeros(L), pitch, yaw]),
             torso_rpy=np.column_stack([np.zeros(L), 1.3 * pitch, yaw]),
             arms=mf.clamp_joints(arms), waist=waist, flight=flight,
             pelvis_zcost=np.where(flight, mf.W_PELVIS_FLIGHT, mf.W_PELVIS_Z))
    return {"steps": len(steps), "Ts": Ts, "Tsw": Tsw}


# ---------------------------------------------------------------- categories

WALK_MODES = ("straight", "curve", "turn", "side", "back")


def walk_timing(speed: float):
    cadence = 1.6 + 0.8 * speed          # steps/s
    Ts = int(round(FPS / cadence))
    # double support shrinks from ~28 % to ~13 % of a step with speed: longer swings
    # keep the swing leg's joint speeds down at 1.5 m/s
    return Ts, int(round(Ts * (0.72 + 0.1 * min(speed, 1.5))))


def plan_walk(rng: np.random.Generator, seconds: float):
    m = mf.Motion()
    total = int(round(seconds * FPS)) + 1
    m.hold(int(rng.integers(15, 30)))
    n_legs = int(rng.integers(1, 4)) if seconds > 7 else int(rng.integers(1, 3))
    legs = []
    for i in range(n_legs):
        remaining = total - m.n - 25
        budget = remaining // (n_legs - i)
        mode = WALK_MODES[int(rng.integers(len(WALK_MODES)))]
        v = vy = w = 0.0
        if mode == "straight":
            v = rng.uniform(0.3, 1.5)
        elif mode == "curve":
            v, w = rng.uniform(0.3, 1.2), rng.choice([-1, 1]) * rng.uniform(0.3, 0.8)
        elif mode == "turn":
            w = rng.choice([-1, 1]) * rng.uniform(0.6, 1.2)
        elif mode == "side":
            vy = rng.choice([-1, 1]) * rng.uniform(0.3, 0.4)
        else:
            v = -rng.uniform(0.3, 0.7)
        speed = np.hypot(v, vy)
        Ts, Tsw = walk_timing(speed if mode != "side" else 1.2)
        width = 0.237 if mode != "side" else 0.28
        lift = rng.uniform(0.06, 0.10)
        n_cmd = max(budget - 2 * Ts - 12, 3 * Ts)
        ramp = int(0.6 * FPS)
        drop = 0.05 * speed + rng.uniform(0.0, 0.03)   # lower pelvis when faster (longer steps)
        speed_ref = max(speed, 1e-6)
        info = gait(m, command_profile(n_cmd, v, ramp), command_profile(n_cmd, vy, ramp),
                    command_profile(n_cmd, w, ramp), Ts=Ts, Tsw=Tsw, width=width, lift=lift,
                    height_of_speed=lambda s, d=drop, sp=speed_ref: STAND_Z - d * min(s / sp, 1),
                    lean=0.05 * max(v, 0.0), sway=rng.uniform(0.01, 0.03),
                    arm_amp=rng.uniform(0.15, 0.45) * min(1.0, 0.3 + speed))
        legs.append({"mode": mode, "v": round(float(v), 3), "vy": round(float(vy), 3),
                     "yaw_rate": round(float(w), 3), "lift": round(float(lift), 3),
                     "Ts": info["Ts"], "Tsw": info["Tsw"]})
        m.hold(int(rng.integers(8, 16)))
    m.hold(max(total - m.n, 20))
    return m, {"legs": legs}


# Runs by generator version: the commanded speed's range (m/s) and the most the pelvis may
# travel over a stance foot (m). Above ~2.8 m/s, or past ~0.25 m of stance travel, the
# synthetic runs ask for more than the G1 has: knee torques beyond the motor limit and the
# stance ankle at its dorsiflexion limit, where the IK's pelvis zig-zags by 2-6 cm a frame
# (bench/README §1).
RUN_SPEEDS = {1: (2.0, 4.0), 2: (2.0, 2.8)}
RUN_STANCE_TRAVEL = {1: np.inf, 2: 0.24}


def plan_run(rng: np.random.Generator, seconds: float, speeds=RUN_SPEEDS[1],
             stance_travel: float = RUN_STANCE_TRAVEL[1]):
    m = mf.Motion()
    total = int(round(seconds * FPS)) + 1
    m.hold(int(rng.integers(15, 25)))
    v = rng.uniform(*speeds)
    w = rng.choice([0.0, rng.uniform(-0.5, 0.5)])
    cadence = 2.8 + 0.2 * v + rng.uniform(-0.1, 0.2)
    Ts = int(round(FPS / cadence))
    Tst = int(round(Ts * rng.uniform(0.26, 0.33)))
    Tst = max(4, min(Tst, int(stance_travel / (v * DT)) if np.isfinite(stance_travel) else Tst))
    Tsw = 2 * Ts - Tst
    n_cmd = max(total - m.n - 2 * Ts - 30, 4 * Ts)
    ramp = int(rng.uniform(1.0, 1.4) * FPS)
    z_run = rng.uniform(0.69, 0.72) - 0.025 * (v - 2.0)
    gait(m, command_profile(n_cmd, v, ramp), np.zeros(n_cmd),
                command_profile(n_cmd, w, ramp), Ts=Ts, Tsw=Tsw, width=0.22,
                lift=rng.uniform(0.18, 0.26) - 0.02 * (v - 2.0), run=True,
                height_of_speed=lambda s: STAND_Z + (z_run - STAND_Z) * min(s / 1.0, 1.0),
                lean=rng.uniform(0.08, 0.2), sway=0.0, arm_amp=rng.uniform(0.5, 0.8),
                knee_swing=1.1,
                elbow=rng.uniform(1.4, 1.7))
    m.hold(max(total - m.n, 20))
    return m, {"speed": round(float(v), 3), "yaw_rate": round(float(w), 3),
               "cadence": round(float(cadence), 3), "Ts": Ts, "Tsw": Tsw,
               "pelvis_z": round(float(z_run), 3)}
