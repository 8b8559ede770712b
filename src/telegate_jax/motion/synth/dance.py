"""Dance: a random sequence of moves, each blending in and out of standing.

Moves: hip sways (pelvis side to side over planted feet, knee bounce), squats,
marching / stepping in place, turns on the spot (the gait engine with a yaw-rate
command and no forward speed), with an arm pattern per move (waves, pumps,
alternating swings, arms out). Arm patterns are joint-space sinusoids under a
0.3-0.5 s envelope, so every move starts and ends at the standing arm pose.
"""

from __future__ import annotations

import numpy as np

from telegate_jax.motion.synth import motifs as mf
from telegate_jax.motion.synth.locomotion import command_profile, gait
from telegate_jax.motion.synth.motifs import FPS, STAND_Z

ARM_STYLES = ("wave", "pump", "swing", "out", "rest")
MOVES = ("sway", "squat", "march", "turn")


def envelope(n: int, edge: int) -> np.ndarray:
    e = np.ones(n)
    edge = min(edge, n // 2)
    if edge > 1:
        e[:edge] = mf.ramp(edge)
        e[-edge:] = mf.ramp(edge)[::-1]
    return e


def arm_pattern(style: str, n: int, freq: float, amp: float, phase: float = 0.0) -> np.ndarray:
    """(n, 14) arm targets of a style, blended in and out of the standing arms."""
    t = np.arange(n) / FPS
    w = 2 * np.pi * freq * t + phase
    base = np.tile(mf.ARMS0, (n, 1))
    if style == "wave":      # arms out to the sides and up, elbows waving
        pose = mf.arm_pose(-0.3, 1.3 * amp + 0.3, 0, 0.6, -0.3, -1.3 * amp - 0.3, 0, 0.6)
        q = np.tile(pose, (n, 1))
        q[:, 3] += 0.45 * np.sin(w)
        q[:, 10] += 0.45 * np.sin(w + np.pi)
        q[:, 1] += 0.2 * np.sin(w)
        q[:, 8] -= 0.2 * np.sin(w)
    elif style == "pump":    # fists pumping forward-up
        q = np.tile(mf.arm_pose(-0.8, 0.3, 0, 1.6, -0.8, -0.3, 0, 1.6), (n, 1))
        q[:, 0] += -0.6 * amp * (0.5 + 0.5 * np.sin(w))
        q[:, 7] += -0.6 * amp * (0.5 + 0.5 * np.sin(w))
        q[:, 3] -= 0.5 * amp * (0.5 + 0.5 * np.sin(w))
        q[:, 10] -= 0.5 * amp * (0.5 + 0.5 * np.sin(w))
    elif style == "swing":   # alternating front-back swings
        q = base.copy()
        q[:, 0] += 0.9 * amp * np.sin(w)
        q[:, 7] -= 0.9 * amp * np.sin(w)
        q[:, 3] -= 0.4
        q[:, 10] -= 0.4
    elif style == "out":     # arms held out, slow rise and fall
        q = np.tile(mf.arm_pose(0.0, 1.2, 0, 0.3, 0.0, -1.2, 0, 0.3), (n, 1))
        q[:, 1] += 0.3 * amp * np.sin(w)
        q[:, 8] -= 0.3 * amp * np.sin(w)
    else:
        q = base.copy()
    e = envelope(n, int(0.4 * FPS))[:, None]
    return mf.clamp_joints(base + e * (q - base))


def _sway(m, rng, n):
    t = np.arange(n) / FPS
    f = rng.uniform(0.5, 1.0)
    e = envelope(n, int(0.5 * FPS))
    amp = rng.uniform(0.03, 0.06)
    R = mf.rot2(m.heading)
    lat = amp * np.sin(2 * np.pi * f * t) * e
    xy = m.last["pelvis"][:2] + np.outer(lat, R @ [0.0, 1.0])
    z = m.last["pelvis"][2] - rng.uniform(0.0, 0.04) * (0.5 - 0.5 * np.cos(4 * np.pi * f * t)) * e
    roll = -3.0 * lat
    yaw = np.full(n, m.last["pelvis_rpy"][2])
    m.append(n, pelvis=np.column_stack([xy, z]),
             pelvis_rpy=np.column_stack([roll * 0.5, np.zeros(n), yaw]),
             torso_rpy=np.column_stack([-roll, np.zeros(n), yaw]))
    return {"freq": round(float(f), 3), "amp": round(float(amp), 3)}


def _squat(m, rng, n):
    reps = max(1, int(n / FPS / 1.6))
    depth = rng.uniform(0.12, 0.22)
    t = np.linspace(0, 1, n)
    z = STAND_Z - depth * 0.5 * (1 - np.cos(2 * np.pi * reps * t))
    pitch = 0.35 * (STAND_Z - z) / depth
    yaw = np.full(n, m.last["pelvis_rpy"][2])
    xy = np.repeat(m.last["pelvis"][None, :2], n, 0) - np.outer(0.3 * (STAND_Z - z),
                                                                mf.rot2(m.heading) @ [1.0, 0])
    m.append(n, pelvis=np.column_stack([xy, z]),
             pelvis_rpy=np.column_stack([np.zeros(n), pitch, yaw]),
             torso_rpy=np.column_stack([np.zeros(n), 0.6 * pitch, yaw]))
    return {"reps": reps, "depth": round(float(depth), 3)}


def _steps(m, rng, n, turn: bool, arms_fn):
    Ts = int(rng.integers(18, 30))
    Tsw = int(Ts * rng.uniform(0.6, 0.75))
    n_cmd = max(n - 2 * Ts, 2 * Ts)
    w = 0.0
    if turn:
        total = rng.choice([-1, 1]) * rng.uniform(np.pi / 2, 2 * np.pi)
        w = total / (n_cmd / FPS)
        w = float(np.clip(w, -1.5, 1.5))
    gait(m, np.zeros(n_cmd), np.zeros(n_cmd), command_profile(n_cmd, w, int(0.4 * FPS)),
         Ts=Ts, Tsw=Tsw, width=rng.uniform(0.22, 0.28), lift=rng.uniform(0.06, 0.14),
         height_of_speed=lambda s: STAND_Z - 0.02, sway=rng.uniform(0.01, 0.03),
         arms_fn=arms_fn)
    return {"Ts": Ts, "Tsw": Tsw, "yaw_rate": round(w, 3)}


def plan_dance(rng: np.random.Generator, seconds: float):
    m = mf.Motion()
    total = int(round(seconds * FPS)) + 1
    m.hold(int(rng.integers(10, 25)))
    moves = []
    while total - m.n > int(2.2 * FPS):
        n = int(min(total - m.n - 20, rng.uniform(1.8, 3.5) * FPS))
        move = MOVES[int(rng.integers(len(MOVES)))]
        style = ARM_STYLES[int(rng.integers(len(ARM_STYLES)))]
        freq, amp = rng.uniform(0.6, 1.4), rng.uniform(0.5, 1.0)
        phase = rng.uniform(0, 2 * np.pi)
        start = m.n
        if move in ("march", "turn"):
            p = _steps(m, rng, n, move == "turn",
                       lambda L, a0, style=style, freq=freq, amp=amp, phase=phase:
                       arm_pattern(style, L, freq, amp, phase))
        else:
            fn = _sway if move == "sway" else _squat
            p = fn(m, rng, n)
            # arms over the frames just appended
            arms = arm_pattern(style, m.n - start, freq, amp, phase)
            m.chunks[-1]["arms"] = arms
            m.last["arms"] = arms[-1].copy()
        moves.append({"move": move, "arms": style, "arm_freq": round(float(freq), 3),
                      "arm_amp": round(float(amp), 3), **p})
        mf.to_stand(m, int(rng.integers(12, 20)))
    m.hold(max(total - m.n, 15))
    return m, {"moves": moves}
