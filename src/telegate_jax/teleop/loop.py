"""The closed teleoperation loop in CPU MuJoCo: stream -> watchdog -> observations ->
policy at 50 Hz -> 37.5 Hz low-pass on the targets -> PD at 500 Hz (paper Sec. V-E).

Per 50 Hz tick: poll the source for the newest frame; the watchdog (`ReferenceStream`)
gives this tick's reference; forward kinematics and finite differences make m_t, pushed
into the history ring (M_t^-, clamped at the stream start); o_t from the simulated
robot's qpos/qvel and the last target; the exported policy's action (gate argmax ->
that expert); target = clip(q_ref + alpha a, joint limits); then `substeps` physics
steps, each low-pass filtering the target (first order, exact discretisation
a = 1 - exp(-2 pi f_c dt)), clamping it to the limits again and applying
tau = clip(kp (q_f - q) - kd qd, +-tau_max) as `TrackingEnv` does.

The simulated robot stands (PD on the default pose) until the first frame arrives and
is then placed at that reference pose, at rest - the start of an evaluation episode. A
real robot would start standing; the watchdog's blends make both safe.

Measured per tick: latency = newest frame read -> PD target ready (poll, reference,
observation, policy), and the whole tick with physics; tracking error = mean over the
tracked bodies of the position error relative to the pelvis, in the pelvis frame (the
env's error/body_pos and E_mpjpe), against the reference of the tick, i.e. after the
physics of the previous tick (the env's convention), and per tracked body (`per_body_mm`:
where the error sits), plus the mean joint error; the
expert in use; ticks that overran their 20 ms slot (--realtime). The tracking lag: the
shift of the reference, within +-`MAX_LAG_S`, at which the robot's pelvis-frame bodies
match it best over the last `LAG_WINDOW_S` (positive: the robot trails the reference);
a lag is error that anticipation, not posture, would remove.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from telegate_jax import deploy, robot
from telegate_jax.teleop.reference import Pose, ReferenceBuilder, ReferenceStream


@dataclass
class LoopConfig:
    realtime: bool = False
    duration: float | None = None       # s; None: the file's length, or until Ctrl-C
    stale_s: float = 0.1
    hold_s: float = 0.4
    blend_s: float = 1.0
    resume_s: float = 0.5
    lowpass_hz: float | None = None     # None: the export's (37.5 Hz); 0: off
    live_every: float = 1.0             # s between live report lines; 0: none
    render: str | None = None           # mp4 path
    render_fps: int = 25


MAX_LAG_S = 0.2        # the shifts searched for the tracking lag: 10 ticks either way
LAG_WINDOW_S = 300.0   # the lag is measured over the last 5 minutes (bounded memory)


def lowpass_coefficient(cutoff_hz: float, dt: float) -> float:
    """First-order low-pass y += a (x - y) at step dt: a = 1 - exp(-2 pi f_c dt); 1 = off."""
    return 1.0 if not cutoff_hz else 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)


class Simulator:
    """CPU MuJoCo G1 with the PD law and the target filter of the runtime."""

    def __init__(self, meta: dict, lowpass_hz: float | None = None, xml=None):
        self.model = mujoco.MjModel.from_xml_path(str(xml or robot.scene_xml()))
        ctrl = meta["control"]
        self.model.opt.timestep = float(ctrl["physics_dt"])
        if ctrl.get("solver_iterations"):  # the caps the policy was trained under
            self.model.opt.iterations = int(ctrl["solver_iterations"])
        if ctrl.get("solver_ls_iterations"):
            self.model.opt.ls_iterations = int(ctrl["solver_ls_iterations"])
        self.substeps = int(ctrl["substeps"])
        self.data = mujoco.MjData(self.model)
        r = meta["robot"]
        self.kp, self.kd = np.asarray(r["kp"]), np.asarray(r["kd"])
        self.tau_max = np.asarray(r["torque_limits"])
        lim = np.asarray(r["joint_limits"])
        self.q_lo, self.q_hi = lim[:, 0], lim[:, 1]
        cutoff = ctrl.get("lowpass_hz", 0.0) if lowpass_hz is None else lowpass_hz
        self.a = lowpass_coefficient(cutoff, self.model.opt.timestep)
        self.body_ids = np.array([self.model.body(n).id for n in robot.BODY_NAMES])
        self.stand()

    def stand(self):
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("stand").id)
        mujoco.mj_forward(self.model, self.data)
        self.filtered = self.data.qpos[7:].copy()

    def place(self, pose: Pose):
        """Put the robot at a pose, at rest (the env's reset, velocities aside)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = np.concatenate([pose.root_pos, pose.root_quat, pose.joint_pos])
        mujoco.mj_forward(self.model, self.data)
        self.filtered = np.clip(pose.joint_pos, self.q_lo, self.q_hi)

    def step(self, target):
        d = self.data
        for _ in range(self.substeps):
            self.filtered = np.clip(self.filtered + self.a * (target - self.filtered), self.q_lo, self.q_hi)
            d.ctrl[:] = np.clip(self.kp * (self.filtered - d.qpos[7:]) - self.kd * d.qvel[6:],
                                -self.tau_max, self.tau_max)
            mujoco.mj_step(self.model, d)

    def body_state(self):
        return self.data.xpos[self.body_ids], self.data.xquat[self.body_ids]


def body_errors(robot_pos, robot_quat, ref_pos, ref_quat) -> np.ndarray:
    """Position error (m) of every body relative to the pelvis, each in its pelvis frame."""
    return np.linalg.norm(deploy.body_pos_local(robot_pos, robot_quat)
                          - deploy.body_pos_local(ref_pos, ref_quat), axis=-1)


def tracking_lag(robot_local, ref_local, max_shift: int):
    """The shift k in [-max_shift, max_shift] that minimises the mean over the frames of
    |robot_local[i] - ref_local[i - k]| (the mean tracked-body error with the reference
    delayed by k ticks; k > 0: the robot trails it), over the frames that every shift can
    compare. (T, bodies, 3) each -> (k, error at k, error at 0), or None when T leaves no
    frame to compare."""
    robot_local, ref_local = np.asarray(robot_local), np.asarray(ref_local)
    n = len(robot_local) - 2 * max_shift
    if n < 1:
        return None
    robot_mid = robot_local[max_shift:max_shift + n]
    errs = [np.linalg.norm(robot_mid - ref_local[max_shift - k:max_shift - k + n], axis=-1).mean()
            for k in range(-max_shift, max_shift + 1)]
    k = int(np.argmin(errs))
    return k - max_shift, float(errs[k]), float(errs[max_shift])


def failed(robot_pos, robot_quat, ref_pos, ref_quat, body_threshold=0.5, shoulder_threshold=0.3) -> bool:
    """The env's termination rule (`envs.terminations.failure`) in numpy: a tracked body
    more than `body_threshold` from its reference (pelvis frame), a shoulder's height more
    than `shoulder_threshold` off, or a non-finite state. A robot lying on the floor can
    keep small pelvis-frame errors; the shoulder height rule catches it."""
    if not (np.isfinite(robot_pos).all() and np.isfinite(robot_quat).all()):
        return True
    err = body_errors(robot_pos, robot_quat, ref_pos, ref_quat)[robot.TRACKED_BODIES]
    shoulder = np.abs(robot_pos[robot.SHOULDERS, 2] - ref_pos[robot.SHOULDERS, 2])
    return bool(np.any(err > body_threshold) or np.any(shoulder > shoulder_threshold))


def _pct(x) -> dict:
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


class TeleopLoop:
    """Source + exported policy + simulated robot; `run()` returns the final report."""

    def __init__(self, policy: deploy.Policy, source, config: LoopConfig | None = None, out=None):
        self.policy, self.source = policy, source
        self.cfg = dataclasses.replace(config or LoopConfig())
        if getattr(source, "realtime_only", False):
            self.cfg.realtime = True  # a live stream runs on the wall clock
        meta = policy.meta
        self.dt = float(meta["control"]["dt"])
        self.sim = Simulator(meta, self.cfg.lowpass_hz)
        self.stream = ReferenceStream(self.dt, stale_s=self.cfg.stale_s, hold_s=self.cfg.hold_s,
                                      blend_s=self.cfg.blend_s, resume_s=self.cfg.resume_s)
        self.builder = ReferenceBuilder()
        self.ring = deploy.HistoryRing(policy.history_offsets, int(meta["observation"]["ref_dim"]))
        self.out = out or sys.stderr
        self.placed = False
        self.prev_target = self.sim.data.qpos[7:].copy()
        self.log = {k: [] for k in ("latency", "tick", "error", "joint_error", "root_height", "expert",
                                      "mode", "seq")}
        self.overruns = 0
        self.nonfinite = 0
        term = meta.get("termination", {})
        self.thresholds = (float(term.get("body_threshold", 0.5)), float(term.get("shoulder_threshold", 0.3)))
        self.failed_at = None   # s since the first reference frame, by the env's termination rule
        self.frames, self.ref_frames = [], []  # robot and reference qpos per video frame
        self.ref_qpos = self.sim.data.qpos.copy()
        # pelvis-frame positions of the tracked bodies, robot and reference, for the lag
        self.local = collections.deque(maxlen=int(round(LAG_WINDOW_S / self.dt)))
        self.body_error_sum = np.zeros(len(robot.TRACKED_BODIES))  # m, per tracked body, all ticks

    # ------------------------------------------------------------ one tick

    def tick(self, now: float):
        t0 = time.perf_counter()
        frame = self.source.poll(now)
        ref = self.stream.update(frame, now)
        if ref is None:  # nothing streamed yet: stand
            self.sim.step(robot.DEFAULT_JOINT_POS)
            self.log["mode"].append("waiting")
            return
        if not self.placed:
            self.sim.place(ref.pose)
            self.prev_target = np.clip(ref.pose.joint_pos, self.sim.q_lo, self.sim.q_hi)
            self.ring.reset()
        m, ref_pos, ref_quat = self.builder(ref)
        self.ring.push(m)
        d = self.sim.data
        o = deploy.proprioception(d.qpos, d.qvel, self.prev_target)
        action, k = self.policy.act(o, m, self.ring.window())
        target = self.policy.target(action, ref.pose.joint_pos)
        if not np.isfinite(target).all():  # never pass NaN to the motors: keep the last target
            self.nonfinite += 1
            target = self.prev_target
        latency = time.perf_counter() - t0
        self.ref_qpos = np.concatenate([ref.pose.root_pos, ref.pose.root_quat, ref.pose.joint_pos])
        if self.placed:  # the robot is the outcome of the previous tick's target
            rp, rq = self.sim.body_state()
            if self.failed_at is None and failed(rp, rq, ref_pos, ref_quat, *self.thresholds):
                self.failed_at = len(self.log["error"]) * self.dt
            tracked = np.asarray(robot.TRACKED_BODIES)
            robot_local = deploy.body_pos_local(rp, rq)[tracked]
            ref_local = deploy.body_pos_local(ref_pos, ref_quat)[tracked]
            self.local.append((robot_local.astype(np.float32), ref_local.astype(np.float32)))
            per_body = np.linalg.norm(robot_local - ref_local, axis=-1)
            self.body_error_sum += per_body
            self.log["error"].append(float(per_body.mean()))
            self.log["joint_error"].append(float(np.abs(d.qpos[7:] - ref.pose.joint_pos).mean()))
            self.log["root_height"].append(float(d.qpos[2]))
        self.placed = True
        self.sim.step(target)
        self.prev_target = target
        self.log["latency"].append(latency)
        self.log["tick"].append(time.perf_counter() - t0)
        self.log["expert"].append(k)
        self.log["mode"].append(ref.mode)
        self.log["seq"].append(ref.seq)

    # ------------------------------------------------------------ the loop

    def run(self) -> dict:
        cfg = self.cfg
        duration = cfg.duration
        if duration is None and hasattr(self.source, "seconds"):
            duration = self.source.seconds
        n_ticks = None if duration is None else int(round(duration / self.dt))
        render_every = max(1, int(round(1.0 / (self.dt * cfg.render_fps)))) if cfg.render else 0
        live_every = int(round(cfg.live_every / self.dt)) if cfg.live_every else 0
        start = time.monotonic()
        i = 0
        try:
            while n_ticks is None or i < n_ticks:
                now = (time.monotonic() if cfg.realtime else start + i * self.dt)
                self.tick(now)
                if render_every and i % render_every == 0:
                    self.frames.append(self.sim.data.qpos.copy())
                    self.ref_frames.append(self.ref_qpos)
                if live_every and (i + 1) % live_every == 0:
                    print(self.live_line((i + 1) * self.dt), file=self.out, flush=True)
                i += 1
                if cfg.realtime:
                    wait = start + i * self.dt - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                    elif wait < -self.dt:
                        self.overruns += 1
        except KeyboardInterrupt:
            pass
        finally:
            self.source.close()
        report = self.report(i)
        if cfg.render:
            report["render"] = render_video(self.frames, self.ref_frames, cfg.render, cfg.render_fps)
        return report

    # ------------------------------------------------------------ reporting

    def _group(self, k):
        return self.policy.groups[k]

    def live_line(self, t: float) -> str:
        n = int(round(1.0 / self.dt))
        lat = np.asarray(self.log["latency"][-n:]) * 1e3
        err = self.log["error"][-n:]
        st = self.source.stats()
        expert = self._group(self.log["expert"][-1]) if self.log["expert"] else "-"
        lat_txt = (f"lat p50 {np.percentile(lat, 50):5.2f} p99 {np.percentile(lat, 99):5.2f} ms"
                   if lat.size else "lat -")
        err_txt = f"err {np.mean(err) * 1e3:6.1f} mm" if err else "err -"
        fail = "" if self.failed_at is None else f"  FAILED at {self.failed_at:.2f} s"
        return (f"t {t:6.1f}s  {lat_txt}  pkts {st['accepted']} ok {st['dropped']} dropped "
                f"{st['late']} late  {err_txt}  expert {expert}  [{self.log['mode'][-1]}]{fail}")

    def report(self, ticks: int) -> dict:
        err = np.asarray(self.log["error"]) * 1e3
        experts = self.log["expert"]
        counts = np.bincount(np.asarray(experts, int), minlength=len(self.policy.groups))
        usage = {g: float(c) / max(len(experts), 1) for g, c in zip(self.policy.groups, counts)}
        switches = int(sum(a != b for a, b in zip(experts[:-1], experts[1:])))
        modes = {m: self.log["mode"].count(m) for m in dict.fromkeys(self.log["mode"])}
        stats = self.source.stats()
        stats["used"] = len(set(self.log["seq"]))
        stats["stale_events"] = self.stream.stale_events
        ms = lambda x: {k: (v * 1e3 if v is not None else None) for k, v in _pct(x).items()}  # noqa: E731
        joint = self.log["joint_error"]
        max_shift = int(round(MAX_LAG_S / self.dt))
        lag = tracking_lag(*map(np.asarray, zip(*self.local)), max_shift) if self.local else None
        return {
            "ticks": ticks, "seconds": ticks * self.dt, "realtime": self.cfg.realtime,
            "latency_ms": ms(self.log["latency"]), "tick_ms": ms(self.log["tick"]),
            "overruns": self.overruns, "nonfinite_actions": self.nonfinite, "stream": stats,
            "tracking": {"body_pos_mm": {"mean": float(err.mean()) if err.size else None,
                                         "p95": float(np.percentile(err, 95)) if err.size else None,
                                         "max": float(err.max()) if err.size else None},
                         "joint_rad": float(np.mean(joint)) if joint else None,
                         "per_body_mm": {robot.BODY_NAMES[b]: float(e) * 1e3 / err.size for b, e in
                                         zip(robot.TRACKED_BODIES, self.body_error_sum)} if err.size else {},
                         "ticks": int(err.size), "failed_at_s": self.failed_at,
                         "lag_s": None if lag is None else lag[0] * self.dt,
                         "lag_window_mm": None if lag is None else {"at_lag": lag[1] * 1e3,
                                                                    "unshifted": lag[2] * 1e3},
                         "thresholds_m": {"body": self.thresholds[0], "shoulder": self.thresholds[1]}},
            "experts": usage, "switches": switches, "modes": modes,
            "final_mode": self.log["mode"][-1] if self.log["mode"] else None,
        }


def format_report(r: dict) -> str:
    s, tr, lat, tk = r["stream"], r["tracking"], r["latency_ms"], r["tick_ms"]
    f = lambda x, spec=".2f": "-" if x is None else format(x, spec)  # noqa: E731
    bad = ", ".join(f"{k} {v}" for k, v in s["invalid"].items() if v) or "none"
    lines = [
        f"teleop: {r['ticks']} ticks, {r['seconds']:.1f} s "
        f"({'realtime' if r['realtime'] else 'as fast as possible'})",
        f"  latency (frame -> target)  p50 {f(lat['p50'])}  p99 {f(lat['p99'])}  max {f(lat['max'])} ms",
        f"  tick (with physics)        p50 {f(tk['p50'])}  p99 {f(tk['p99'])}  max {f(tk['max'])} ms;"
        f" overruns {r['overruns']}",
        f"  packets: {s['received']} received, {s['accepted']} accepted, {s['dropped']} dropped "
        f"(invalid: {bad}; duplicate {s['duplicate']}, reordered {s['reordered']}), late {s['late']}, "
        f"lost {s['lost']}, used {s['used']}, stale events {s['stale_events']}"
        + ("" if "recv_buffer_bytes" not in s else
           f"; dropped by the OS (full receive buffer of {s['recv_buffer_bytes']} bytes): "
           + ("n/a" if s.get("kernel_dropped") is None else str(s["kernel_dropped"]))),
        f"  tracking error: body {f(tr['body_pos_mm']['mean'], '.1f')} mm mean, "
        f"{f(tr['body_pos_mm']['p95'], '.1f')} p95, {f(tr['body_pos_mm']['max'], '.1f')} max; "
        f"joints {f(tr['joint_rad'], '.4f')} rad; "
        + ("never failed" if tr["failed_at_s"] is None else f"FAILED at {tr['failed_at_s']:.2f} s")
        + " (the env's termination rule)"
        + ("" if tr.get("lag_s") is None else
           f"; lag {tr['lag_s'] * 1e3:+.0f} ms (body {tr['lag_window_mm']['at_lag']:.1f} mm at that "
           f"shift, {tr['lag_window_mm']['unshifted']:.1f} unshifted)"),
        *([] if not tr.get("per_body_mm") else
          ["  worst bodies: " + ", ".join(f"{name.removesuffix('_link')} {mm:.1f} mm" for name, mm in
                                          sorted(tr["per_body_mm"].items(), key=lambda x: -x[1])[:4])]),
        "  experts: " + ", ".join(f"{g} {100 * v:.0f}%" for g, v in r["experts"].items())
        + f"; switches {r['switches']}; modes {r['modes']}",
    ]
    if r.get("render"):
        lines.append(f"  video: {r['render']}")
    return "\n".join(lines)


def render_video(qpos, ref_qpos, path, fps, width=640, height=480) -> str:
    """Render the recorded frames offscreen after the loop (no effect on its latency), with
    the reference as a translucent ghost: `telegate_jax.render`'s writer (imageio)."""
    from telegate_jax import render

    try:
        render.write_video(np.asarray(qpos), np.asarray(ref_qpos), np.arange(len(qpos)), path, fps=fps,
                           width=width, height=height, progress=False)
    except render.RenderError as exc:
        raise RuntimeError(f"--render: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - no offscreen GL backend
        raise RuntimeError(f"--render: MuJoCo cannot render offscreen here ({type(exc).__name__}: "
                           f"{exc}); set MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa after "
                           "apt-get install libosmesa6") from None
    return str(path)


def write_report(r: dict, path) -> None:
    with open(path, "w") as f:
        json.dump(r, f, indent=1)
