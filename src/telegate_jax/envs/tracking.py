"""The G1 motion-tracking environment: pure `reset` and `step` over MJX.

    env = TrackingEnv(default_config())
    params = env.default_params(library)              # pytree: weights, noise, ranges, curriculum
    state = env.reset(params, library, key)           # one env; vmap or use reset_batch
    state = env.step(params, library, state, action)  # auto-resets finished episodes

`TrackingEnv` holds only constants (the MJX model, a template `Data`, static sizes);
everything that changes during training (curriculum log-weights, noise and
randomisation switches) is in `EnvParams`, and the `MotionLibrary` is an argument.

One control step (50 Hz): q_target = q_ref(t) + alpha * a (clamped to the joint
limits); `substeps` physics steps with the PD law tau = clip(kp (q_target - q) - kd qd)
computed in JAX; the reference advances to t+1; rewards, failure and truncation are
evaluated against frame t+1; observations are those of t+1. The robot's body poses come
from MJX's last forward pass, one substep (2 ms in the default profile, 5 ms in the fast)
before the end of the control step, the same lag on every step; joint and root states,
and so the actor's observations, are exact. (Replaying the shipped expert with fresh
kinematics lowers its body error by ~1 mm on runs and ~0.1 mm on walks.)

Auto-reset. Every step also builds a fresh initial state (curriculum-sampled segment,
reference pose + noise, new randomisation) with the bodies' forward kinematics only
(`body_fk`), and keeps it where the episode ended (`jnp.where` per leaf). A `lax.cond`
would run both branches under `vmap` anyway; the kinematics costs a fraction of one of
the physics substeps.
`final_critic` keeps the pre-reset critic observation for bootstrapping on truncation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import mujoco
import numpy as np
from flax import struct

from telegate_jax import host, robot
from telegate_jax.envs import body_fk, curriculum, observations, quat, randomization, rewards, terminations
from telegate_jax.envs.frames import BodyState, pos_errors, reference_state
from telegate_jax.envs.mjx_import import mjx
from telegate_jax.envs.observations import NoiseScales, Observation
from telegate_jax.envs.randomization import DomainParams, RandomizationRanges
from telegate_jax.envs.rewards import RewardScales, RewardWeights
from telegate_jax.motion.library import MotionLibrary, future_indices, history_indices

PROFILES = {"default": (0.002, 10), "fast": (0.005, 4)}  # (physics dt, substeps) per 0.02 s
START_FRAMES = ("first", "uniform", "adaptive")
CONTACTS = ("whole", "lower_legs")  # the env's contact sets (robot.CONTACT_SETS)
CONTROL_DT = robot.CONTROL_DT
CRITIC_DIM = (observations.PROPRIO_DIM + observations.REF_DIM
              + observations.NUM_FUTURE * observations.REF_DIM + 3 * robot.NUM_BODIES + 2
              + randomization.DOMAIN_DIM)


def default_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.profile = "default"
    # > 0: cap MJX's Newton solver at this many iterations (0: the scene's 4). Under vmap the
    # solver runs until the batch's slowest env converged, so a diverse batch pays the cap;
    # 3 kept the shipped walk_run expert's tracking, 2 did not (bench/solver_quality.py).
    c.solver_iterations = 0
    # > 0: cap the line search inside each Newton iteration (0: the scene's 8). MJX runs it
    # as a fixed-length scan whose steps all execute under vmap, so every env pays the cap.
    c.solver_ls_iterations = 0
    # contact pairs the physics computes (robot.CONTACT_SETS): "whole" every pair of the
    # scene; "lower_legs" the floor pairs of the soles and shins and the self pairs only --
    # what tracking a standing motion touches, for less solver work. The fall and get-up
    # expert needs "whole"; evaluation and teleop always run the whole scene.
    c.contacts = "whole"
    c.alpha = 1.0
    c.max_episode_steps = 500
    c.noise_scale = 1.0          # 0: noise-free observations
    c.randomize_scale = 1.0      # 0: nominal model, no initial joint noise
    c.pushes = True
    c.body_threshold = 0.5
    c.shoulder_threshold = 0.3
    c.curriculum_gamma = 0.6
    c.curriculum_beta = 19.0
    c.curriculum_ema = 0.1
    c.auto_reset = True          # False: finished envs keep their final state (evaluation)
    # where a training episode starts in its curriculum-sampled segment: "first" its first
    # frame (the paper), "uniform" a uniformly drawn frame leaving at least
    # `start_min_remaining` frames (reference state initialisation: every phase of a
    # segment is practised from the first update, not only its opening seconds);
    # "adaptive" a frame of a start bin drawn by its failure hazard (envs.curriculum).
    # Evaluation always starts at the first frame.
    c.start_frame = "first"
    c.start_min_remaining = 50
    c.start_bin_seconds = 1.0    # "adaptive": the start bins' length
    c.start_uniform_share = 0.1  # "adaptive": the share of starts drawn uniformly
    c.start_bin_ema = 0.1        # "adaptive": the bins' hazard EMA per update
    c.reward_weights = ml_collections.ConfigDict(
        {k: getattr(RewardWeights(), k) for k in RewardWeights.__dataclass_fields__})
    c.reward_scales = ml_collections.ConfigDict(
        {k: getattr(RewardScales(), k) for k in RewardScales.__dataclass_fields__})
    return c


@struct.dataclass
class EnvParams:
    segment_log_weights: jax.Array   # (S,) curriculum sampling, log w_i
    start_log_weights: jax.Array     # (S, B) start bins within a segment ("adaptive")
    reward_weights: RewardWeights
    reward_scales: RewardScales
    noise: NoiseScales
    ranges: RandomizationRanges
    noise_scale: jax.Array
    randomize_scale: jax.Array
    push_scale: jax.Array            # 1 pushes on, 0 off
    alpha: jax.Array
    body_threshold: jax.Array
    shoulder_threshold: jax.Array


@struct.dataclass
class State:
    data: mjx.Data
    obs: Observation
    reward: jax.Array
    terminated: jax.Array        # the transition into this state failed (then reset)
    truncated: jax.Array         # the episode hit its time limit (then reset)
    frame: jax.Array             # global library frame of the current reference, t
    segment: jax.Array
    segment_end: jax.Array       # global frame of the segment's last frame
    step_count: jax.Array
    prev_action: jax.Array
    prev_target: jax.Array
    prev_joint_vel: jax.Array
    push_timer: jax.Array        # seconds to the next push
    domain: DomainParams
    final_critic: jax.Array      # critic obs before an auto-reset (for bootstrapping)
    rng: jax.Array
    metrics: dict

    @property
    def done(self):
        return self.terminated | self.truncated


def scene_model(contacts: str = "whole") -> mujoco.MjModel:
    """The G1 scene with the contact pairs of `robot.CONTACT_SETS[contacts]`."""
    if contacts not in robot.CONTACT_SETS:
        raise ValueError(f"contacts {contacts!r}: expected one of {sorted(robot.CONTACT_SETS)}")
    spec = mujoco.MjSpec.from_file(str(robot.scene_xml()))
    keep = robot.CONTACT_SETS[contacts]
    if keep is not None:
        for pair in list(spec.pairs):
            if pair.name not in keep:
                spec.delete(pair)
    return spec.compile()


class TrackingEnv:
    def __init__(self, config: ml_collections.ConfigDict | None = None):
        self.config = config or default_config()
        if self.config.profile not in PROFILES:
            raise ValueError(f"profile {self.config.profile!r}: expected one of {sorted(PROFILES)}")
        if self.config.get("start_frame", "first") not in START_FRAMES:
            raise ValueError(f"start_frame {self.config.start_frame!r}: expected one of {START_FRAMES}")
        self.physics_dt, self.substeps = PROFILES[self.config.profile]
        self.dt = CONTROL_DT
        self.max_episode_steps = int(self.config.max_episode_steps)
        contacts = self.config.get("contacts", "whole")
        if contacts not in CONTACTS:
            raise ValueError(f"contacts {contacts!r}: expected one of {CONTACTS}")
        mj_model = scene_model(contacts)
        mj_model.opt.timestep = self.physics_dt
        for field, option in (("solver_iterations", "iterations"), ("solver_ls_iterations", "ls_iterations")):
            cap = int(self.config.get(field, 0))
            if cap < 0:
                raise ValueError(f"{field} {cap}: expected 0 (the scene's) or a positive cap")
            if cap:
                setattr(mj_model.opt, option, cap)
        self.mj_model = mj_model
        self.model = mjx.put_model(mj_model)
        self.template = mjx.put_data(mj_model, self._stand(mj_model))
        self.body_fk = body_fk.BodyChain(mj_model)   # a reset's body poses, and no other field
        self._contact_slots(mj_model)
        self.kp = jnp.asarray(robot.KP, jnp.float32)
        self.kd = jnp.asarray(robot.KD, jnp.float32)
        self.tau_max = jnp.asarray(robot.TORQUE_LIMITS, jnp.float32)
        self.q_lo = jnp.asarray(robot.JOINT_LIMITS[:, 0], jnp.float32)
        self.q_hi = jnp.asarray(robot.JOINT_LIMITS[:, 1], jnp.float32)

    # ------------------------------------------------------------ setup

    @staticmethod
    def _stand(m):
        """MuJoCo data at the `stand` keyframe, forward computed."""
        mj_data = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, mj_data, m.key("stand").id)
        mujoco.mj_forward(m, mj_data)
        return mj_data

    def _contact_slots(self, m):
        """MJX contact slots are static: find the sole-floor and the self pairs once, on
        the host CPU (on a GPU, compiling MJX's forward autotunes kernels for a program that
        runs once). Only the slots' geom ids leave the program, so XLA drops the rest of the
        forward: ~1/9 of the whole forward's compile, the same ids."""
        device = host.setup_device()
        model, data = ((self.model, self.template) if device is None
                       else (mjx.put_model(m, device=device), mjx.put_data(m, self._stand(m), device=device)))

        def slot_geoms(model, data):
            contact = mjx.forward(model, data)._impl.contact
            return contact.geom1, contact.geom2

        g1, g2 = (np.asarray(g) for g in jax.jit(slot_geoms)(model, data))  # eager MJX dispatch is slow
        floor = m.geom("floor").id
        names = [m.geom(i).name for i in range(m.ngeom)]
        feet = []
        for side in ("left", "right"):
            ids = {names.index(f"{side}_foot_in_col"), names.index(f"{side}_foot_out_col")}
            feet.append([i for i in range(len(g1)) if {g1[i], g2[i]} & ids and floor in (g1[i], g2[i])])
        if len({len(f) for f in feet}) != 1:
            raise RuntimeError("left and right soles have different contact slot counts")
        self.foot_slots = jnp.asarray(np.array(feet, np.int32))
        self.self_slots = jnp.asarray(np.array(
            [i for i in range(len(g1)) if floor not in (g1[i], g2[i])], np.int32))

    def default_params(self, library: MotionLibrary) -> EnvParams:
        c = self.config
        w = RewardWeights(**{k: float(v) for k, v in c.reward_weights.items()})
        scales = RewardScales(**{k: float(v) for k, v in c.get("reward_scales", {}).items()})
        cur = self.init_curriculum(library)

        def initial_weights(cur, seg_seconds):
            # one program: eagerly, each op of these formulas compiled on its own
            return (curriculum.log_weights(cur, seg_seconds, c.curriculum_gamma, c.curriculum_beta),
                    self.start_log_weights(cur, library))

        log_w, start_log_w = jax.jit(initial_weights)(
            cur, jnp.asarray(library.seg_seconds, jnp.float32))
        f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return EnvParams(segment_log_weights=log_w, start_log_weights=start_log_w,
                         reward_weights=w, reward_scales=scales,
                         noise=NoiseScales(),
                         ranges=RandomizationRanges(), noise_scale=f(c.noise_scale),
                         randomize_scale=f(c.randomize_scale), push_scale=f(float(c.pushes)),
                         alpha=f(c.alpha), body_threshold=f(c.body_threshold),
                         shoulder_threshold=f(c.shoulder_threshold))

    def frames_per_bin(self, library: MotionLibrary) -> int:
        return curriculum.bin_frames(library.fps, float(self.config.get("start_bin_seconds", 1.0)))

    def init_curriculum(self, library: MotionLibrary) -> curriculum.CurriculumState:
        """A fresh curriculum: per segment, and per start bin of each segment."""
        bins = curriculum.num_bins(library.seg_length, library.fps,
                                   float(self.config.get("start_bin_seconds", 1.0)))
        return curriculum.init(library.num_segments, bins)

    def start_log_weights(self, cur: curriculum.CurriculumState, library: MotionLibrary):
        """The start bins' log-weights `_initial` draws from (used by "adaptive" only)."""
        return curriculum.start_bin_log_weights(
            cur, library.seg_length, self.frames_per_bin(library),
            int(self.config.start_min_remaining), float(self.config.get("start_uniform_share", 0.1)))

    # ------------------------------------------------------------ kinematics helpers

    @staticmethod
    def robot_state(data: mjx.Data) -> BodyState:
        """World-frame body kinematics of the robot from MJX's last forward pass."""
        ang = data.cvel[1:, :3]
        # cvel's linear part is at the subtree CoM of the root; move it to each body origin
        lin = data.cvel[1:, 3:] + jnp.cross(ang, data.xpos[1:] - data.subtree_com[1])
        return BodyState(data.xpos[1:], data.xquat[1:], lin, ang, data.qpos[7:], data.qvel[6:])

    def _foot_contact(self, data: mjx.Data):
        dist = data._impl.contact.dist
        return jnp.any(dist[self.foot_slots] < 0.0, axis=-1)  # (2,)

    def _self_contacts(self, data: mjx.Data):
        return data._impl.contact.dist[self.self_slots] < 0.0

    def _observe(self, params, library, frame, qpos, qvel, body_pos, body_quat, prev_target,
                 foot_contact, domain, key):
        return observations.observe(
            library, frame, history_indices(library, frame), future_indices(library, frame),
            qpos, qvel, prev_target, body_pos, body_quat, foot_contact,
            domain.vector(), key, params.noise, params.noise_scale)

    # ------------------------------------------------------------ reset

    def _initial(self, params: EnvParams, library: MotionLibrary, key, segment=None):
        """A fresh episode: (data, obs, segment, frame, segment_end, domain, push_timer).
        `segment` None: sampled by the curriculum."""
        # a key of its own for the start frame: fold_in(key, 1) equals split(key, n)[1]
        # (k_dom) under threefry's partitionable mode, which tied the start to the friction
        k_seg, k_dom, k_q, k_push, k_obs, k_start = jax.random.split(key, 6)
        seg = (curriculum.sample(k_seg, params.segment_log_weights) if segment is None
               else jnp.asarray(segment, jnp.int32))
        seg_end = library.seg_start[seg] + library.seg_length[seg] - 1
        frame = library.seg_start[seg]
        if segment is None:
            frame = frame + self.start_offset(params, library, seg, k_start)
        domain = randomization.sample(k_dom, params.ranges, params.randomize_scale)
        q_ref = library.joint_pos[frame]
        q = q_ref + randomization.initial_joint_offset(k_q, params.ranges, params.randomize_scale)
        root_q = library.root_quat[frame]
        qpos = jnp.concatenate([library.root_pos[frame], root_q, q])
        qvel = jnp.concatenate([library.body_lin_vel_w[frame, 0],
                                quat.rotate_inv(root_q, library.body_ang_vel_w[frame, 0]),
                                library.joint_vel[frame]])
        # the other fields stay the template's: the first mjx.step recomputes them all
        data = self.template.replace(qpos=qpos, qvel=qvel, ctrl=jnp.zeros_like(self.template.ctrl),
                                     qacc_warmstart=jnp.zeros_like(self.template.qacc_warmstart))
        body_pos, body_quat = self.body_fk(qpos)
        # no contact data before the first physics step: judge from the reference's soles
        sole_z = library.body_pos_w[frame, observations.FEET, 2] + robot.SOLE_OFFSET[2]
        foot_contact = sole_z < 0.01
        obs = self._observe(params, library, frame, qpos, qvel, body_pos, body_quat, q_ref,
                            foot_contact, domain, k_obs)
        push_timer = randomization.push_interval(k_push, params.ranges)
        return data, obs, seg, frame, seg_end, domain, push_timer

    def start_offset(self, params: EnvParams, library: MotionLibrary, seg, key):
        """Where a training episode starts in segment `seg`, in frames from its first
        (`start_frame`: 0, uniform, or by the start bins' weights), leaving at least
        `start_min_remaining` frames where the segment has them."""
        start = self.config.get("start_frame", "first")
        if start == "first":
            return jnp.zeros((), jnp.int32)
        room = jnp.maximum(library.seg_length[seg] - int(self.config.start_min_remaining), 1)
        if start == "uniform":
            return jax.random.randint(key, (), 0, room)
        return curriculum.sample_start(key, params.start_log_weights[seg], room, self.frames_per_bin(library))

    def reset(self, params: EnvParams, library: MotionLibrary, key, segment=None) -> State:
        """A fresh episode; at `segment`'s first frame if given (evaluation), else at a
        curriculum-sampled segment. Later auto-resets always sample."""
        k_init, k_rng = jax.random.split(key)
        data, obs, seg, frame, seg_end, domain, push_timer = self._initial(params, library, k_init,
                                                                           segment)
        zero = jnp.zeros((), jnp.float32)
        false = jnp.zeros((), bool)
        q_ref = library.joint_pos[frame]
        return State(
            data=data, obs=obs, reward=zero, terminated=false, truncated=false, frame=frame,
            segment=seg, segment_end=seg_end, step_count=jnp.zeros((), jnp.int32),
            prev_action=jnp.zeros(robot.NUM_JOINTS), prev_target=q_ref,
            prev_joint_vel=library.joint_vel[frame], push_timer=push_timer, domain=domain,
            final_critic=obs.critic, rng=k_rng, metrics=self._zero_metrics())

    def _zero_metrics(self):
        z = jnp.zeros((), jnp.float32)
        names = (["reward/" + k for k in rewards.TRACKING_TERMS + rewards.PENALTY_TERMS]
                 + ["error/body_pos", "error/joint_pos", "error/root_height",
                    "term/body", "term/shoulder", "term/nan", "episode/length",
                    "episode/ended", "episode/failed", "episode/segment", "push"])
        return {k: z for k in names}

    # ------------------------------------------------------------ step

    def _physics(self, model, data, target):
        def substep(d, _):
            tau = jnp.clip(self.kp * (target - d.qpos[7:]) - self.kd * d.qvel[6:],
                           -self.tau_max, self.tau_max)
            return mjx.step(model, d.replace(ctrl=tau)), jnp.sum(tau**2)

        with jax.named_scope("physics"):  # labels MJX's ops in profiles
            data, tau_sq = jax.lax.scan(substep, data, None, length=self.substeps)
        return data, tau_sq.mean()

    def step(self, params: EnvParams, library: MotionLibrary, state: State, action) -> State:
        rng, k_push, k_push_t, k_obs, k_reset = jax.random.split(state.rng, 5)
        action = jnp.asarray(action, jnp.float32)
        target = jnp.clip(library.joint_pos[state.frame] + params.alpha * action,
                          self.q_lo, self.q_hi)
        # pushes: a velocity kick when the timer runs out, then a new interval
        push = (state.push_timer <= 0.0) & (params.push_scale > 0)
        kick = jnp.where(push, randomization.push_velocity(k_push, params.ranges), 0.0)
        data = state.data.replace(qvel=state.data.qvel.at[0:3].add(kick))
        timer = jnp.where(state.push_timer <= 0.0,
                          randomization.push_interval(k_push_t, params.ranges),
                          state.push_timer) - self.dt
        model = randomization.apply(self.model, state.domain)
        data, torque_sq = self._physics(model, data, target)

        frame = state.frame + 1
        step_count = state.step_count + 1
        robot_s = self.robot_state(data)
        ref_s = reference_state(library, frame)
        fail = terminations.failure(robot_s, ref_s, data.qpos, data.qvel, params.body_threshold,
                                    params.shoulder_threshold)
        terminated = fail["body"] | fail["shoulder"] | fail["nan"]
        truncated = terminations.truncation(frame, state.segment_end, step_count,
                                            self.max_episode_steps) & ~terminated
        foot_contact = self._foot_contact(data)
        tracking = rewards.tracking_terms(robot_s, ref_s, params.reward_scales)
        penalties = rewards.penalty_terms(
            robot_s, action=action, prev_action=state.prev_action, torque_sq=torque_sq,
            prev_joint_vel=state.prev_joint_vel, dt=self.dt, foot_contact=foot_contact,
            self_contacts=self._self_contacts(data), terminated=terminated)
        reward, weighted = rewards.combine(params.reward_weights, tracking, penalties, self.dt)
        # a blown-up physics state is a failure like any other: it keeps the termination
        # penalty (0 there would make blowing up the physics the cheapest way to fail)
        reward = jnp.where(jnp.isfinite(reward), reward, self.dt * weighted["termination"])
        obs = self._observe(params, library, frame, data.qpos, data.qvel, data.xpos[1:], data.xquat[1:],
                            target, foot_contact, state.domain, k_obs)

        done = terminated | truncated
        body_err = pos_errors(robot_s, ref_s)[terminations.TRACKED]
        metrics = {**{"reward/" + k: v for k, v in weighted.items()},
                   "error/body_pos": body_err.mean(),
                   "error/joint_pos": jnp.abs(robot_s.joint_pos - ref_s.joint_pos).mean(),
                   "error/root_height": jnp.abs(robot_s.body_pos[0, 2] - ref_s.body_pos[0, 2]),
                   "term/body": fail["body"].astype(jnp.float32),
                   "term/shoulder": fail["shoulder"].astype(jnp.float32),
                   "term/nan": fail["nan"].astype(jnp.float32),
                   "episode/length": step_count.astype(jnp.float32),
                   "episode/ended": done.astype(jnp.float32),
                   "episode/failed": terminated.astype(jnp.float32),
                   "episode/segment": state.segment.astype(jnp.float32),
                   "push": push.astype(jnp.float32)}
        metrics = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), metrics)

        continuing = State(
            data=data, obs=obs, reward=reward, terminated=terminated, truncated=truncated,
            frame=frame, segment=state.segment, segment_end=state.segment_end,
            step_count=step_count, prev_action=action, prev_target=target,
            prev_joint_vel=data.qvel[6:], push_timer=timer, domain=state.domain,
            final_critic=obs.critic, rng=rng, metrics=metrics)
        if not self.config.get("auto_reset", True):
            return continuing
        # auto-reset: a fresh episode wherever this one ended
        r_data, r_obs, r_seg, r_frame, r_end, r_domain, r_timer = self._initial(
            params, library, k_reset)
        # mjx.step recomputes every derived field from qpos/qvel, so a reset only needs to
        # swap those (and the solver warm start); selecting the whole Data would move far
        # more memory than the reset is worth
        reset_data = data.replace(qpos=r_data.qpos, qvel=r_data.qvel,
                                  qacc_warmstart=jnp.zeros_like(data.qacc_warmstart))
        fresh = continuing.replace(
            data=reset_data, obs=r_obs, frame=r_frame, segment=r_seg, segment_end=r_end,
            step_count=jnp.zeros((), jnp.int32), prev_action=jnp.zeros_like(action),
            prev_target=library.joint_pos[r_frame], prev_joint_vel=library.joint_vel[r_frame],
            push_timer=r_timer, domain=r_domain)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), fresh, continuing)

    # ------------------------------------------------------------ batched

    def reset_batch(self, params, library, key, num_envs: int) -> State:
        keys = jax.random.split(key, num_envs)
        return jax.vmap(self.reset, in_axes=(None, None, 0))(params, library, keys)

    def step_batch(self, params, library, state: State, action) -> State:
        return jax.vmap(self.step, in_axes=(None, None, 0, 0))(params, library, state, action)

