"""What a reference motion asks of the G1: floating-base inverse dynamics of each clip's
frames, the ground reaction spread over the soles that touch the floor.

    python bench/reference_effort.py [--minutes 3] [--seed 0] [--version 1] [--categories walk run]
        [--motions PATH ...] [--mu 1.0] [--alpha 1.0] [--json FILE]

Per frame: qvel and qacc by central differences of the reference's qpos (MuJoCo's
`mj_differentiatePos`), the generalized force M qacc + c - passive (`mj_inverse` with the
constraints off), and a ground reaction that supplies the floating base's 6 rows as well as
it can: non-negative weights on a friction pyramid (`--mu`, the sole pairs' 1.0; the env
randomises it to 0.5-1.5) at both ends of every sole capsule within `CONTACT_HEIGHT` of the
floor, by non-negative least squares. What the reaction cannot supply is the base's residual
wrench: a reference that floats, slides, pushes off a foot in the air or leans past its
soles. The joint torques left over are compared with the motors' limits (the PD law clips
there), and with what the PD law gives a robot that sits exactly on the reference,
tau = kp (target - q_ref) - kd qd_ref: the residual the policy would have to command,
target - q_ref = (tau + kd qd_ref) / kp, which the actor's tanh keeps below alpha. In a
double stance the split between the feet is not determined by the motion; the least-norm
split is taken, so the leg figures there are one feasible demand, not the only one.
Joint friction (0.02-0.1 N m) is left out. Also the reference's own kinks: the 99th percentile
of the second difference of the leg joints and the pelvis. It asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import mujoco
import numpy as np
from scipy.optimize import nnls

from telegate_jax import robot
from telegate_jax.motion import formats
from telegate_jax.motion.synth import generate_library
from telegate_jax.motion.synth.library import VERSION, VERSIONS

# m: a sole point this close to the floor may push on it. Generous, since the least-squares
# reaction stays zero where the motion needs none; G1 Moves' right sole hovers ~2 cm.
CONTACT_HEIGHT = 0.05
SOLE_GEOMS = ("left_foot_in_col", "left_foot_out_col", "right_foot_in_col", "right_foot_out_col")
REGULARISATION = 1e-3  # least-norm tie-break between the points that could carry the load


def scene_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(robot.scene_xml()))


def reference_qpos(clip) -> np.ndarray:
    """(T, 36) MuJoCo qpos of a clip: root position, root quaternion (w x y z), joints."""
    return np.concatenate([clip.root_pos, clip.root_quat, clip.joint_pos], axis=1).astype(np.float64)


def gaussian_smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """x (T, n) convolved along time with a unit-sum Gaussian, edges held."""
    if sigma_frames <= 0:
        return x
    r = int(np.ceil(3 * sigma_frames))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
    padded = np.pad(x, ((r, r), (0, 0)), mode="edge")
    return np.stack([np.convolve(padded[:, i], k / k.sum(), mode="valid") for i in range(x.shape[1])], 1)


def finite_differences(model, qpos: np.ndarray, dt: float, smooth_s: float = 0.0):
    """(qvel, qacc) of the interior frames 1..T-2: half-step velocities from consecutive
    frames (Gaussian-smoothed over `smooth_s` seconds), their mean and their difference
    over dt."""
    half = np.zeros((len(qpos) - 1, model.nv))
    for t in range(len(qpos) - 1):
        mujoco.mj_differentiatePos(model, half[t], dt, qpos[t], qpos[t + 1])
    half = gaussian_smooth(half, smooth_s / dt)
    return 0.5 * (half[1:] + half[:-1]), (half[1:] - half[:-1]) / dt


def sole_points(model) -> list[tuple[int, np.ndarray]]:
    """(body id, point in the body frame) at both ends of each sole capsule, its radius
    below the axis: where a flat foot meets the floor."""
    points = []
    for name in SOLE_GEOMS:
        g = model.geom(name)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, g.quat)
        axis = rot.reshape(3, 3)[:, 2] * g.size[1]
        for end in (g.pos + axis, g.pos - axis):
            points.append((int(g.bodyid[0]), end - np.array([0.0, 0.0, g.size[0]])))
    return points


def pyramid(mu: float) -> np.ndarray:
    """(4, 3) edges of the friction pyramid about +z (MuJoCo's pyramidal cone, condim 3)."""
    return np.array([[mu, 0, 1], [-mu, 0, 1], [0, mu, 1], [0, -mu, 1]], dtype=np.float64)


def frame_effort(model, data, qpos, qvel, qacc, points, edges) -> dict:
    """One frame: joint torques, the base's residual wrench, how many sole points touch."""
    data.qpos[:], data.qvel[:], data.qacc[:] = qpos, qvel, qacc
    mujoco.mj_inverse(model, data)
    qfrc = data.qfrc_inverse.copy()
    columns = []
    jac = np.zeros((3, model.nv))
    for body, local in points:
        world = data.xpos[body] + data.xmat[body].reshape(3, 3) @ local
        if world[2] > CONTACT_HEIGHT:
            continue
        mujoco.mj_jac(model, data, jac, None, world, body)
        columns.append(jac.T @ edges.T)             # (nv, 4): each edge's generalized force
    if columns:
        basis = np.concatenate(columns, axis=1)
        a = np.vstack([basis[:6], np.sqrt(REGULARISATION) * np.eye(basis.shape[1])])
        weights, _ = nnls(a, np.concatenate([qfrc[:6], np.zeros(basis.shape[1])]), maxiter=2000)
        reaction = basis @ weights
    else:
        reaction = np.zeros(model.nv)
    left = qfrc - reaction
    return {"tau": left[6:], "base_force": left[:3], "base_torque": left[3:6], "points": len(columns)}


def clip_effort(model, clip, mu: float, smooth_s: float = 0.0) -> dict:
    """Per interior frame of a clip: joint torques, residual base wrench, joint velocities."""
    data = mujoco.MjData(model)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    qpos = reference_qpos(clip)
    qvel, qacc = finite_differences(model, qpos, 1.0 / clip.fps, smooth_s)
    points, edges = sole_points(model), pyramid(mu)
    frames = [frame_effort(model, data, q, v, a, points, edges)
              for q, v, a in zip(qpos[1:-1], qvel, qacc)]
    return {k: np.array([f[k] for f in frames]) for k in frames[0]} | {"joint_vel": qvel[:, 6:]}


def effort_stats(efforts: list, alpha: float, weight: float) -> dict:
    """Over every frame of the clips: per joint the torque's 95th percentile, its share of
    frames at the limit, the PD residual's 95th percentile and share beyond alpha; the
    base's residual force (in body weights) and torque; the share of frames in the air."""
    tau = np.concatenate([e["tau"] for e in efforts])
    qd = np.concatenate([e["joint_vel"] for e in efforts])
    residual = (tau + robot.KD * qd) / robot.KP
    force = np.linalg.norm(np.concatenate([e["base_force"] for e in efforts]), axis=1) / weight
    torque = np.linalg.norm(np.concatenate([e["base_torque"] for e in efforts]), axis=1)
    airborne = np.concatenate([e["points"] for e in efforts]) == 0
    return {"frames": len(tau),
            "tau_p95": np.percentile(np.abs(tau), 95, axis=0),
            "over_limit": (np.abs(tau) > robot.TORQUE_LIMITS).mean(0),
            "residual_p95": np.percentile(np.abs(residual), 95, axis=0),
            "over_alpha": (np.abs(residual) > alpha).mean(0),
            "base_force_bw": {"p50": float(np.median(force)), "p95": float(np.percentile(force, 95))},
            "base_torque_nm": {"p50": float(np.median(torque)), "p95": float(np.percentile(torque, 95))},
            "airborne": float(airborne.mean())}


KINK_JOINTS = ("hip_pitch", "knee", "ankle_pitch")


def kink_stats(clips: list) -> dict:
    """Frame-to-frame kinks of the reference itself, over every interior frame of the clips:
    the 99th percentile of the second difference of the leg joints named in `KINK_JOINTS`
    (degrees, both legs pooled) and of the pelvis position (mm, the norm)."""
    out = {}
    for name in KINK_JOINTS:
        cols = [j for j, n in enumerate(robot.JOINT_NAMES) if n.endswith(f"_{name}_joint")]
        second = np.concatenate([np.diff(c.joint_pos[:, cols], 2, axis=0).ravel() for c in clips])
        out[f"{name}_deg"] = float(np.degrees(np.percentile(np.abs(second), 99)))
    pelvis = np.concatenate([np.linalg.norm(np.diff(c.root_pos, 2, axis=0), axis=1) for c in clips])
    out["pelvis_mm"] = float(1e3 * np.percentile(pelvis, 99))
    return out


def group_of(clip) -> str:
    return clip.category or clip.name.split("_")[0]


def print_tables(tables: dict, alpha: float) -> None:
    groups = list(tables)
    print("| | " + " | ".join(groups) + " |\n|---|" + "---:|" * len(groups))
    rows = {"frames": lambda s: f"{s['frames']}", "airborne": lambda s: f"{100 * s['airborne']:.1f} %",
            "base residual force p50 / p95 (body weights)":
                lambda s: f"{s['base_force_bw']['p50']:.2f} / {s['base_force_bw']['p95']:.2f}",
            "base residual torque p50 / p95 (N m)":
                lambda s: f"{s['base_torque_nm']['p50']:.1f} / {s['base_torque_nm']['p95']:.1f}"}
    rows |= {f"kink p99: {k.replace('_deg', ' (deg)').replace('_mm', ' (mm)')}":
             (lambda s, k=k: f"{s['kinks'][k]:.1f}") for k in tables[groups[0]]["kinks"]}
    for label, cell in rows.items():
        print(f"| {label} | " + " | ".join(cell(tables[g]) for g in groups) + " |")
    print(f"\nper joint: |tau| p95 (N m) / share of frames over the motor limit; PD residual "
          f"p95 (rad) / share of frames over alpha = {alpha:g}")
    print("| joint | limit (N m) | kp (N m/rad) | " + " | ".join(groups) + " |\n|---|---:|---:|"
          + "---:|" * len(groups))
    for j, name in enumerate(robot.JOINT_NAMES):
        cells = (f"{s['tau_p95'][j]:.0f} / {100 * s['over_limit'][j]:.1f} %; "
                 f"{s['residual_p95'][j]:.2f} / {100 * s['over_alpha'][j]:.1f} %"
                 for s in (tables[g] for g in groups))
        print(f"| {name.removesuffix('_joint')} | {robot.TORQUE_LIMITS[j]:.0f} | {robot.KP[j]:.1f} | "
              + " | ".join(cells) + " |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python bench/reference_effort.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=3.0, help="synthetic motion to analyse")
    p.add_argument("--seed", type=int, default=0, help="synthetic library seed (0: the training library's)")
    p.add_argument("--categories", nargs="+", default=["walk", "run"])
    p.add_argument("--motions", nargs="+", help="motion files or folders instead of synthetic clips")
    p.add_argument("--mu", type=float, default=1.0, help="floor friction of the pyramid")
    p.add_argument("--smooth", type=float, default=0.02, help="Gaussian sigma (s) on the velocities "
                   "before the accelerations: a 50 Hz policy and a 10 Hz PD follow no faster "
                   "frame-to-frame kink (0: raw differences)")
    p.add_argument("--alpha", type=float, default=1.0, help="the action scale (the paper's 1.0)")
    p.add_argument("--version", type=int, default=VERSION,
                   help=f"the synthetic generator's version, one of {VERSIONS}")
    p.add_argument("--json")
    args = p.parse_args(argv)
    if args.motions:
        clips = [formats.load_clip(f) for f in formats.list_motion_files(args.motions)]
    else:
        with tempfile.TemporaryDirectory() as tmp:
            generate_library(tmp, minutes=args.minutes, seed=args.seed, categories=args.categories, workers=1,
                             version=args.version)
            clips = [formats.load_clip(f) for f in sorted(Path(tmp).glob("*.npz"))]
    clips = [c for c in clips if c.num_frames >= 3]
    if not clips:
        p.error("no clip of 3 frames or more to analyse")
    model = scene_model()
    weight = float(mujoco.mj_getTotalmass(model)) * -model.opt.gravity[2]
    efforts = {c.name: (group_of(c), clip_effort(model, c, args.mu, args.smooth)) for c in clips}
    groups = sorted({g for g, _ in efforts.values()})
    tables = {g: effort_stats([e for gg, e in efforts.values() if g in (gg, "all")], args.alpha, weight)
                 | {"kinks": kink_stats([c for c in clips if g in (group_of(c), "all")])}
              for g in groups + ["all"]}
    print(f"{len(clips)} clips ({sum(c.seconds for c in clips):.0f} s), mu {args.mu:g}, "
          f"smoothing {args.smooth:g} s\n")
    print_tables(tables, args.alpha)
    if args.json:
        Path(args.json).write_text(json.dumps(tables, indent=1, default=lambda a: np.asarray(a).tolist()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
