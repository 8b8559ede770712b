"""Per-frame whole-body inverse kinematics of planned motions with mink.

A planner (one module per category) describes a clip as a `Plan`: per frame,
world targets for a handful of body points (pelvis, ankle frames, palms, knees,
...), orientation targets (pelvis, torso, feet), a joint-space posture target
(arm styles live here) and the frames where the robot is airborne. `solve_plan`
turns it into root pose + 29 joint angles, frame by frame, warm-started from
the previous frame so a few Gauss-Newton/QP iterations suffice.

Design choices:

- mink's differential IK (`solve_ik`, daqp QP) over our own G1 model, with
  `ConfigurationLimit(min_distance_from_limits=0.05 + eps)` so every joint stays
  outside the 0.05 rad band that `checks.py` rejects.
- Point targets are a custom mink task in *world* axes (`WorldPointsTask`):
  mink's `FrameTask` weighs position error in the body frame, but we want
  per-world-axis weights (e.g. the pelvis height weighs little while the stance
  feet weigh a lot, so the pelvis height comes out of the legs).
- Stance feet are high-weight tasks rather than hard equality constraints: an
  equality plus joint and floor inequalities can make the QP infeasible; with a
  1000:1 weight ratio the stance foot moves well under 1 mm per frame.
- `FloorLimit`: a linearised inequality keeping the lowest surface point of
  every collision geom above z = 0 (the same lowest-point geometry as
  `checks.py`). Rows are only added for geoms within `FLOOR_ACTIVE` of the floor,
  which keeps the QP small.
- In flight the root follows the planned ballistic parabola exactly: the IK
  tracks it with a large weight and the solved root height is then replaced by
  the analytic value, so the finite-difference acceleration is exactly -g.
"""

from __future__ import annotations

import dataclasses
import functools

import mink
import mujoco
import numpy as np
from mink.limits.limit import Constraint, Limit

from telegate_jax import robot

LIMIT_MARGIN = 0.05 + 0.01   # rad: checks reject 0.05; a little extra for linearisation
FLOOR_ACTIVE = 0.08          # m: geoms closer to the floor than this get a floor row
FLOOR_MIN = 0.003            # m: lowest allowed surface height (slack for linearisation)
HEAVY_COST = 500.0           # point costs from here on count as contacts (iterate until met)
POINT_NAMES = ("pelvis", "left_foot", "right_foot", "left_hand", "right_hand",
               "left_knee", "right_knee", "torso")
# body and local offset of each target point
_POINT_FRAMES = {
    "pelvis": ("pelvis", (0.0, 0.0, 0.0)),
    "left_foot": ("left_ankle_roll_link", (0.0, 0.0, 0.0)),
    "right_foot": ("right_ankle_roll_link", (0.0, 0.0, 0.0)),
    # hand capsule centres: a target height of radius + a few mm lays the hand flat
    "left_hand": ("left_wrist_yaw_link", (0.11, -0.01, 0.0)),
    "right_hand": ("right_wrist_yaw_link", (0.11, 0.01, 0.0)),
    "left_knee": ("left_knee_link", (0.01, 0.0, 0.0)),          # knee sphere centre
    "right_knee": ("right_knee_link", (0.01, 0.0, 0.0)),
    "torso": ("torso_link", (0.01, 0.0, 0.14)),                 # torso capsule centre
}
ORIENT_NAMES = ("pelvis", "torso_link", "left_ankle_roll_link", "right_ankle_roll_link")


@dataclasses.dataclass
class Plan:
    """Per-frame IK targets of one clip at `fps` (T frames).

    points: (T, P, 3) world targets of POINT_NAMES; point_cost: (T, P, 3) per world axis.
    orient: (T, O, 4) wxyz targets of ORIENT_NAMES; orient_cost: (T, O, 3) per local axis.
    posture: (T, 29) joint targets; posture_cost: (T, 29).
    flight: (T,) frames whose root height is the ballistic `points[:, 0, 2]`.
    foot_clear: minimum height of each foot's capsules (swing feet stay clear of the
        2 cm stance band even when they pitch), default the floor.
    params: the generator parameters (go to the manifest).
    """

    fps: float
    points: np.ndarray
    point_cost: np.ndarray
    orient: np.ndarray
    orient_cost: np.ndarray
    posture: np.ndarray
    posture_cost: np.ndarray
    flight: np.ndarray
    foot_clear: np.ndarray | None = None   # (T, 2) minimum sole height of each foot
    params: dict = dataclasses.field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.points)


class WorldPointsTask(mink.Task):
    """Several body points to world targets, cost per world axis (error = p - p*)."""

    def __init__(self, model, frames):
        self._bodies = np.array([model.body(b).id for b, _ in frames])
        self._offsets = np.array([o for _, o in frames], dtype=np.float64)
        k = 3 * len(frames)
        super().__init__(cost=np.zeros(k), gain=1.0)
        self.k = k
        self.target = np.zeros((len(frames), 3))
        self._jac = np.zeros((3, model.nv))

    def set(self, target, cost):
        self.target = target
        self.cost = np.ascontiguousarray(cost, dtype=np.float64).reshape(-1)

    def _points(self, data):
        R = data.xmat[self._bodies].reshape(-1, 3, 3)
        return data.xpos[self._bodies] + np.einsum("kij,kj->ki", R, self._offsets)

    def compute_error(self, configuration):
        return (self._points(configuration.data) - self.target).reshape(-1)

    def compute_jacobian(self, configuration):
        model, data = configuration.model, configuration.data
        pts = self._points(data)
        J = np.zeros((self.k, model.nv))
        for i, (b, p) in enumerate(zip(self._bodies, pts)):
            if self.cost[3 * i:3 * i + 3].any():
                mujoco.mj_jac(model, data, self._jac, None, p, b)
                J[3 * i:3 * i + 3] = self._jac
        return J


class FloorLimit(Limit):
    """Lowest surface point of each collision sphere/capsule stays above the floor."""

    def __init__(self, model):
        self.model = model
        kinds = (int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE))
        self.geoms = np.array([g for g in range(model.ngeom) if model.geom_group[g] == 0
                               and int(model.geom_type[g]) in kinds], dtype=int)
        self.capsule = model.geom_type[self.geoms] == int(mujoco.mjtGeom.mjGEOM_CAPSULE)
        self._jac = np.zeros((3, model.nv))
        names = [model.geom(g).name for g in self.geoms]
        self.foot_of_geom = np.array([0 if n.startswith("left_foot") else
                                      1 if n.startswith("right_foot") else -1 for n in names])
        self.zmin = np.full(len(self.geoms), FLOOR_MIN)

    def set_foot_clearance(self, clear):
        """Minimum height of the left / right foot capsules (others: the floor)."""
        self.zmin[:] = FLOOR_MIN
        for k in range(2):
            self.zmin[self.foot_of_geom == k] = max(FLOOR_MIN, clear[k])

    def lowest(self, data):
        """(G,) lowest surface z and (G, 3) the point realising it."""
        z, pts = self.end_points(data)
        lower = z[:, 1] < z[:, 0]
        return np.where(lower, z[:, 1], z[:, 0]), np.where(lower[:, None], pts[:, 1], pts[:, 0])

    def end_points(self, data):
        """(G, 2) surface heights below both capsule ends (spheres: twice the centre)."""
        c = data.geom_xpos[self.geoms]
        axis = data.geom_xmat[self.geoms].reshape(-1, 3, 3)[:, :, 2]
        half = np.where(self.capsule, self.model.geom_size[self.geoms, 1], 0.0)[:, None]
        pts = np.stack([c + axis * half, c - axis * half], 1)
        return pts[..., 2] - self.model.geom_size[self.geoms, 0][:, None], pts

    def compute_qp_inequalities(self, configuration, dt):
        del dt
        data = configuration.data
        # both ends of a capsule get a row: a capsule lying flat switches its lowest end
        z, pts = self.end_points(data)
        zmin = self.zmin[:, None]
        active = np.argwhere((z < zmin + FLOOR_ACTIVE) & ((np.arange(2) == 0) | self.capsule[:, None]))
        if not len(active):
            return Constraint()
        G = np.empty((len(active), self.model.nv))
        h = np.empty(len(active))
        for r, (i, e) in enumerate(active):
            g = self.geoms[i]
            mujoco.mj_jac(self.model, data, self._jac, None, pts[i, e], self.model.geom_bodyid[g])
            G[r] = -self._jac[2]
            h[r] = z[i, e] - self.zmin[i]
        return Constraint(G=G, h=h)


KNEE_MIN = 0.12  # rad: IK-only lower knee bound, keeps legs off the straight-knee singularity


@functools.lru_cache(maxsize=1)
def _model() -> mujoco.MjModel:
    """The G1 model the IK uses: ours, with the knees kept slightly bent.

    At a straight knee the Jacobian loses the vertical direction and the
    linearised QP cannot bend it back (pelvis height targets go unmet)."""
    model = mujoco.MjModel.from_xml_path(str(robot.g1_xml()))
    for side in ("left", "right"):
        j = model.joint(f"{side}_knee_joint").id
        model.jnt_range[j, 0] = KNEE_MIN - LIMIT_MARGIN
    return model


class Solver:
    """mink tasks and limits for the G1, reused across frames and clips."""

    def __init__(self):
        model = _model()
        self.model = model
        self.configuration = mink.Configuration(model)
        self.points = WorldPointsTask(model, [_POINT_FRAMES[n] for n in POINT_NAMES])
        self.orient = [mink.FrameTask(n, "body", position_cost=0.0, orientation_cost=0.0)
                       for n in ORIENT_NAMES]
        self.posture = mink.PostureTask(model, cost=0.0)
        self.tasks = [self.points, *self.orient, self.posture]
        self.limits = [mink.ConfigurationLimit(model, gain=0.95,
                                               min_distance_from_limits=LIMIT_MARGIN),
                       FloorLimit(model)]
        self._q = np.zeros(model.nq)
        self._pcost = np.zeros(model.nv)

    def _set_frame(self, plan: Plan, t: int):
        self.points.set(plan.points[t], plan.point_cost[t])
        for k, task in enumerate(self.orient):
            task.set_target(mink.SE3.from_rotation_and_translation(
                mink.SO3(plan.orient[t, k]), np.zeros(3)))
            task.set_orientation_cost(plan.orient_cost[t, k])
        self._q[7:] = plan.posture[t]
        self._q[3] = 1.0
        self.posture.set_target(self._q)
        self._pcost[6:] = plan.posture_cost[t]
        self.posture.set_cost(self._pcost)
        self.limits[1].set_foot_clearance(plan.foot_clear[t] if plan.foot_clear is not None
                                          else (0.0, 0.0))

    def _iterate(self, n: int):
        cfg = self.configuration
        for _ in range(n):
            v = mink.solve_ik(cfg, self.tasks, 1.0, "daqp", damping=1e-4,
                              limits=self.limits)
            cfg.integrate_inplace(v, 1.0)

    def _converged(self, plan: Plan, t: int, tol: float) -> bool:
        """Contacts (heavy points) within `tol`, other weighted points within 10 tol."""
        err = np.abs(self.points.compute_error(self.configuration).reshape(-1, 3))
        c = plan.point_cost[t]
        return bool(np.all(err[c >= HEAVY_COST] < tol) and np.all(err[c >= 20.0] < 10 * tol))

    def solve(self, plan: Plan, iters: int = 3, first_iters: int = 40, extra_iters: int = 8,
              tol: float = 3e-4) -> np.ndarray:
        """(T, nq) qpos, solved frame by frame from the standing keyframe."""
        T = plan.frames
        q0 = np.concatenate([plan.points[0, 0], plan.orient[0, 0], robot.DEFAULT_JOINT_POS])
        self.configuration.update(q0)
        out = np.empty((T, self.model.nq))
        for t in range(T):
            if t >= 2:   # warm start: extrapolate the last two frames (fast targets)
                guess = 2.0 * out[t - 1] - out[t - 2]
                guess[3:7] /= np.linalg.norm(guess[3:7])
                lo = self.model.jnt_range[1:, 0] + LIMIT_MARGIN
                hi = self.model.jnt_range[1:, 1] - LIMIT_MARGIN
                guess[7:] = np.clip(guess[7:], lo, hi)
                self.configuration.update(guess)
            self._set_frame(plan, t)
            self._iterate(first_iters if t == 0 else iters)
            # a few more iterations where the heavily weighted targets are not met yet
            for _ in range(extra_iters):
                if self._converged(plan, t, tol):
                    break
                self._iterate(1)
            q = self.configuration.q.copy()
            if plan.flight[t]:
                # ballistic root: exact parabola (the IK tracks it to well under 1 mm)
                q[2] = plan.points[t, 0, 2]
            out[t] = q
        return out


def solve_plan(plan: Plan, **kw) -> np.ndarray:
    return Solver().solve(plan, **kw)
