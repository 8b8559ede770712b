"""The MJX tracking env: rewards, observations, terminations, randomisation, curriculum."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from telegate_jax import robot
from telegate_jax.envs import curriculum, observations, randomization, rewards, terminations
from telegate_jax.envs.frames import reference_state
from telegate_jax.envs.tracking import TrackingEnv, default_config
from telegate_jax.motion import kinematics, library

NUM_ENVS = 8


def _clip(name, seconds, category, phase=0.0, speed=0.3):
    fps = 50.0
    T = int(round(seconds * fps)) + 1
    t = np.arange(T) / fps
    joints = np.tile(robot.DEFAULT_JOINT_POS, (T, 1))
    for j in robot.ARM_JOINTS:
        joints[:, j] += 0.3 * np.sin(1.5 * t + phase + j)
    joints[:, robot.WAIST_JOINTS[0]] += 0.2 * np.sin(t + phase)
    yaw = 0.2 * t
    quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], -1)
    pos = np.stack([speed * t, 0 * t, robot.DEFAULT_ROOT_HEIGHT + 0 * t], -1)
    return kinematics.make_clip(name, pos, quat, joints, fps, category=category)


@pytest.fixture(scope="module")
def lib():
    return library.build_library([_clip("walk_a", 4.0, "walk"), _clip("dance_b", 12.0, "dance", 1.0),
                                  _clip("jump_c", 3.0, "jump", 2.0, speed=0.0)])


@pytest.fixture(scope="module")
def env():
    return TrackingEnv(default_config())


@pytest.fixture(scope="module")
def jitted(env):
    reset = jax.jit(lambda p, L, k: env.reset_batch(p, L, k, NUM_ENVS))
    step = jax.jit(env.step_batch)
    return reset, step


def _ref_state(lib, frame):
    return jax.tree_util.tree_map(jnp.asarray, reference_state(lib, frame))


# ------------------------------------------------------------------ kinematics

def test_the_reset_s_body_kinematics_match_mujoco_s_at_random_poses(env):
    """A reset's body poses come from `body_fk.BodyChain`, not mjx.kinematics: at random
    root poses and joint angles over each joint's range they equal C MuJoCo's
    mj_kinematics (float32 rounding), for the env's own model."""
    import mujoco

    m = env.mj_model
    d = mujoco.MjData(m)
    fk = jax.jit(jax.vmap(env.body_fk))
    rng = np.random.default_rng(0)
    qpos = np.tile(m.qpos0, (32, 1))
    qpos[:, :3] = rng.normal(size=(32, 3))
    quat = rng.normal(size=(32, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, 7:] = rng.uniform(m.jnt_range[1:, 0], m.jnt_range[1:, 1], size=(32, m.nq - 7))
    pos, rot = map(np.asarray, fk(jnp.asarray(qpos, jnp.float32)))
    for i in range(32):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(pos[i], d.xpos[1:], atol=2e-6)
        np.testing.assert_allclose(rot[i], d.xquat[1:], atol=2e-6)


def test_body_chain_names_a_body_with_a_joint_it_does_not_take():
    import mujoco

    from telegate_jax.envs.body_fk import BodyChain

    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body name='torso'><freejoint/><geom size='.1'/>"
        "<body name='arm'><joint type='ball'/><geom size='.1'/></body></body></worldbody></mujoco>")
    with pytest.raises(ValueError, match="'arm'"):
        BodyChain(m)


# ------------------------------------------------------------------ rewards

def test_tracking_terms_are_maximal_at_the_reference_and_fall_with_offset(lib):
    w = rewards.RewardWeights()
    ref = _ref_state(lib, 120)
    terms = rewards.tracking_terms(ref, ref)
    assert set(terms) == set(rewards.TRACKING_TERMS) and len(terms) == 13
    for name, value in terms.items():
        assert float(value) == pytest.approx(1.0, abs=1e-5), name
    _, weighted = rewards.combine(w, terms, {}, 0.02)
    for name in rewards.TRACKING_TERMS:
        assert float(weighted[name]) == pytest.approx(getattr(w, name), rel=1e-5)

    def offset(kind, eps):
        s = ref
        if kind == "pos":  # move every body but the pelvis
            s = s.replace(body_pos=s.body_pos.at[1:, 0].add(eps))
        elif kind == "rot":  # tilt the whole robot about x around the pelvis
            q = jnp.array([np.cos(eps / 2), np.sin(eps / 2), 0, 0])
            s = s.replace(body_quat=jax.vmap(lambda b: rewards.quat.mul(q, b))(s.body_quat))
        elif kind == "vel":
            s = s.replace(body_lin_vel=s.body_lin_vel + eps, body_ang_vel=s.body_ang_vel + eps)
        elif kind == "joint":
            s = s.replace(joint_pos=s.joint_pos + eps, joint_vel=s.joint_vel + eps)
        elif kind == "height":
            s = s.replace(body_pos=s.body_pos.at[:, 2].add(eps))
        return rewards.tracking_terms(s, ref)

    affected = {"pos": ["upper_body_pos", "lower_body_pos", "foot_pos"], "rot": ["body_rot", "roll_pitch"],
                "vel": ["body_lin_vel", "body_ang_vel", "root_lin_vel", "root_ang_vel"],
                "joint": ["joint_pos", "joint_vel"], "height": ["root_height", "foot_height"]}
    for kind, names in affected.items():
        series = [offset(kind, eps) for eps in (0.0, 0.02, 0.05, 0.1, 0.2, 0.4)]
        for name in names:
            values = [float(s[name]) for s in series]
            assert all(a > b for a, b in zip(values, values[1:], strict=False)), (name, values)


def _euler_quat(roll, pitch, yaw):
    """w x y z of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    axis = lambda a, i: np.array([np.cos(a / 2)] + [np.sin(a / 2) * (k == i) for k in range(3)])
    def mul(a, b):
        return np.asarray(rewards.quat.mul(jnp.asarray(a), jnp.asarray(b)))
    return mul(axis(yaw, 2), mul(axis(pitch, 1), axis(roll, 0)))


def _euler_roll_pitch(q):
    """ZYX roll and pitch of w x y z (numpy; singular at pitch +-90 deg)."""
    w, x, y, z = q
    return np.array([np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                     np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))])


@pytest.mark.parametrize("pitch_deg", [0.0, 45.0, 85.0, 89.0, 91.0])
def test_orientation_errors_measure_the_tilt_also_lying_down(lib, pitch_deg):
    """A 3 deg tilt of the whole robot (about a horizontal world axis) is about 3 deg of
    body_rot and roll_pitch error also at the pelvis pitch of a body lying on its front,
    where ZYX Euler angles are singular; a turn about the vertical costs neither; standing,
    roll_pitch is the Euler angles' |d roll| + |d pitch| to first order."""
    ref = _ref_state(lib, 120)

    def turned(q, s):  # the whole robot of state s turned by q about its pelvis
        return s.replace(body_quat=jax.vmap(lambda b: rewards.quat.mul(q, b))(s.body_quat))

    # the reference with its pelvis at (roll 0, pitch p, yaw 0.4)
    pelvis = jnp.asarray(_euler_quat(0.0, np.radians(pitch_deg), 0.4))
    reference = turned(rewards.quat.mul(pelvis, rewards.quat.conj(ref.body_quat[0])), ref)
    tilt = np.radians(3.0)
    for axis in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.6, -0.8, 0.0)):
        q = jnp.asarray([np.cos(tilt / 2), *(np.sin(tilt / 2) * np.asarray(axis))])
        robot_s = turned(q, reference)
        err = rewards.tracking_errors(robot_s, reference)
        assert float(err["body_rot"]) == pytest.approx(tilt, rel=0.05), axis
        assert 0.95 * tilt < float(err["roll_pitch"]) < 1.75 * tilt, axis
        if pitch_deg == 0.0:
            d = _euler_roll_pitch(np.asarray(robot_s.body_quat[0])) - _euler_roll_pitch(np.asarray(pelvis))
            assert float(err["roll_pitch"]) == pytest.approx(np.abs(d).sum(), rel=0.05), axis
    spun = turned(jnp.asarray([np.cos(0.5), 0.0, 0.0, np.sin(0.5)]), reference)  # 1 rad about z
    err = rewards.tracking_errors(spun, reference)
    assert float(err["body_rot"]) < 1e-5 and float(err["roll_pitch"]) < 1e-5


def test_reward_scales_come_from_the_env_config(lib):
    """A term is exp(-s * error) with s from `env.reward_scales`: s = 0 makes it 1 whatever
    the error, doubling s squares it; the config reaches EnvParams."""
    ref = _ref_state(lib, 120)
    moved = ref.replace(body_pos=ref.body_pos.at[1:, 0].add(0.05))
    base = rewards.tracking_terms(moved, ref)
    off = rewards.tracking_terms(moved, ref, rewards.RewardScales(foot_pos=0.0))
    twice = rewards.tracking_terms(moved, ref, rewards.RewardScales(upper_body_pos=20.0))
    assert float(base["foot_pos"]) < 0.99 and float(off["foot_pos"]) == pytest.approx(1.0)
    assert float(twice["upper_body_pos"]) == pytest.approx(float(base["upper_body_pos"]) ** 2, rel=1e-5)
    cfg = default_config()
    cfg.reward_scales.foot_pos = 3.0
    assert float(TrackingEnv(cfg).default_params(lib).reward_scales.foot_pos) == 3.0


def test_penalties_are_zero_at_rest(lib):
    ref = _ref_state(lib, 0)
    rest = ref.replace(body_lin_vel=jnp.zeros_like(ref.body_lin_vel),
                       body_ang_vel=jnp.zeros_like(ref.body_ang_vel),
                       joint_pos=jnp.asarray(robot.DEFAULT_JOINT_POS, jnp.float32),
                       joint_vel=jnp.zeros(29))
    a = jnp.zeros(29)
    pen = rewards.penalty_terms(rest, action=a, prev_action=a, torque_sq=jnp.zeros(()),
                                prev_joint_vel=jnp.zeros(29), dt=0.02,
                                foot_contact=jnp.array([True, True]),
                                self_contacts=jnp.zeros(4, bool), terminated=jnp.array(False))
    assert set(pen) == set(rewards.PENALTY_TERMS) and len(pen) == 9
    for name, value in pen.items():
        assert float(value) == 0.0, name
    moving = rest.replace(joint_vel=jnp.full(29, 40.0))
    pen = rewards.penalty_terms(moving, action=a + 0.1, prev_action=a, torque_sq=jnp.ones(()),
                                prev_joint_vel=jnp.zeros(29), dt=0.02,
                                foot_contact=jnp.array([True, False]),
                                self_contacts=jnp.array([True, False, False, False]),
                                terminated=jnp.array(True))
    for name in ("action_rate", "torque", "joint_vel_limit", "self_collision", "termination",
                 "joint_smoothness"):
        assert float(pen[name]) > 0, name


def test_penalty_ramp_scales_every_penalty_but_termination_up_to_the_paper_weights():
    ramp = [float(rewards.penalty_ramp(u, 0.25, 200)) for u in (0, 100, 200, 500)]
    np.testing.assert_allclose(ramp, [0.25, 0.625, 1.0, 1.0], rtol=1e-6)
    assert float(rewards.penalty_ramp(0, 0.25, 0)) == 1.0   # off: the paper's weights
    w = rewards.RewardWeights()
    half = rewards.ramp_penalties(w, 0.5)
    tracking = {k: 1.0 for k in rewards.TRACKING_TERMS}
    penalties = {k: 2.0 for k in rewards.PENALTY_TERMS}
    total, _ = rewards.combine(half, tracking, penalties, 0.02)
    # by hand from the paper's weights: tracking whole, termination whole, the rest halved
    hand = (sum(getattr(w, k) for k in rewards.TRACKING_TERMS) + 2.0 * w.termination
            + 0.5 * 2.0 * sum(getattr(w, k) for k in rewards.PENALTY_TERMS if k != "termination"))
    np.testing.assert_allclose(float(total), 0.02 * hand, rtol=1e-6)


def test_action_rate_noise_share_is_what_the_noise_adds_to_the_penalty_by_sampling():
    """Sampled actions mean + sigma * eps: the weighted penalty's sample mean less the share
    is the penalty of the means, both after a noisy previous action and after the reset's
    zeros."""
    rng = np.random.default_rng(0)
    n, w = 400_000, -0.5
    sigma = rng.uniform(0.1, 0.4, robot.NUM_JOINTS)
    mean_prev, mean = rng.normal(0, 0.2, (2, robot.NUM_JOINTS))
    a_prev = mean_prev + sigma * rng.standard_normal((n, robot.NUM_JOINTS))
    a = mean + sigma * rng.standard_normal((n, robot.NUM_JOINTS))
    var_sum = float(np.sum(sigma ** 2))
    later = w * np.mean(np.sum((a - a_prev) ** 2, -1)) - float(
        rewards.action_rate_noise_share(w, var_sum, False))
    first = w * np.mean(np.sum(a ** 2, -1)) - float(rewards.action_rate_noise_share(w, var_sum, True))
    np.testing.assert_allclose(later, w * np.sum((mean - mean_prev) ** 2), rtol=0.01)
    np.testing.assert_allclose(first, w * np.sum(mean ** 2), rtol=0.01)


# ------------------------------------------------------------------ observations

def _rot_inv(q, v):
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return R.T @ v


def test_reference_frame_equals_a_hand_computation(lib):
    t = 77
    q = np.asarray(lib.body_quat_w[t, 0], np.float64)
    expected = np.concatenate([
        _rot_inv(q, [0, 0, -1.0]), _rot_inv(q, lib.body_lin_vel_w[t, 0]),
        _rot_inv(q, lib.body_ang_vel_w[t, 0]), lib.joint_pos[t], lib.joint_vel[t],
        [lib.root_pos[t, 2]], lib.body_pos_w[t, robot.FEET, 2]])
    m = np.asarray(observations.reference_frames(jax.device_put(lib), jnp.asarray(t)))
    assert m.shape == (70,)
    np.testing.assert_allclose(m, expected, atol=1e-5)
    # yaw rate 0.2 rad/s about world z, seen in an upright pelvis frame: (0, 0, 0.2)
    np.testing.assert_allclose(m[6:9], [0, 0, 0.2], atol=1e-4)


def test_history_clamps_at_clip_start_and_future_at_clip_end(lib):
    s = int(lib.clip_start[1])
    e = s + int(lib.clip_length[1]) - 1
    np.testing.assert_array_equal(library.history_indices(lib, s + 3), [s, s, s, s + 2, s + 3])
    np.testing.assert_array_equal(library.future_indices(lib, e - 4), [e, e, e])
    np.testing.assert_array_equal(library.future_indices(lib, e - 12), [e - 7, e - 2, e])


# ------------------------------------------------------------------ terminations

def test_body_shoulder_and_nan_terminations(lib):
    ref = _ref_state(lib, 30)
    q, v = jnp.zeros(36), jnp.zeros(35)
    hand = robot.body_index("left_wrist_yaw_link")

    def fails(state, qpos=q):
        out = terminations.failure(state, ref, qpos, v)
        return {k: bool(x) for k, x in out.items()}

    for dist, expect in ((0.4, False), (0.6, True)):
        moved = ref.replace(body_pos=ref.body_pos.at[hand, 1].add(dist))
        assert fails(moved)["body"] is expect
    shoulders = jnp.asarray(robot.SHOULDERS)
    for dz, expect in ((0.25, False), (0.35, True)):
        # everything moves up together: pelvis-frame positions unchanged, heights not
        up = ref.replace(body_pos=ref.body_pos.at[:, 2].add(dz))
        out = fails(up)
        assert out["shoulder"] is expect and out["body"] is False
    assert fails(ref)["nan"] is False
    assert fails(ref, q.at[9].set(jnp.nan))["nan"] is True
    assert shoulders.shape == (2,)


# ------------------------------------------------------------------ randomisation

def test_randomised_parameters_in_range_differ_across_envs_and_change_at_reset(env, lib, jitted):
    reset, step = jitted
    params = env.default_params(lib)
    dlib = lib.to_device()
    s = reset(params, dlib, jax.random.PRNGKey(3))
    r = params.ranges
    d = jax.tree_util.tree_map(np.asarray, s.domain)
    for value, (lo, hi) in ((d.friction, r.friction), (d.frictionloss, r.frictionloss),
                            (d.armature, r.armature), (d.torso_com, r.torso_com),
                            (d.torso_mass, r.torso_mass)):
        assert value.min() >= lo and value.max() <= hi
        flat = value.reshape(NUM_ENVS, -1)
        assert len({tuple(row) for row in flat.round(6)}) == NUM_ENVS  # every env its own
    # initial joint offsets within +-0.02 of the reference
    ref_q = lib.joint_pos[np.asarray(s.frame)]
    off = np.asarray(s.data.qpos[:, 7:]) - ref_q
    assert np.abs(off).max() <= 0.02 + 1e-6 and np.abs(off).max() > 0.005
    # force a failure on every step: each env resets and draws new parameters
    always_fail = params.replace(body_threshold=jnp.float32(-1.0))
    s2 = step(always_fail, dlib, s, jnp.zeros((NUM_ENVS, 29)))
    assert np.asarray(s2.terminated).all()
    assert (np.asarray(s2.domain.friction) != d.friction).all()
    assert (np.asarray(s2.step_count) == 0).all()


def test_curriculum_samples_in_the_formula_ratio():
    seg_seconds = jnp.array([10.0, 10.0, 5.0])
    cur = curriculum.init(3)
    # segment 1 failed in 20 % of its episodes (EMA rate 1 from 0 -> 20 % with ema=1)
    cur = curriculum.update(cur, jnp.array([1, 1, 1, 1, 1, 0, 2]),
                            jnp.ones(7, bool), jnp.array([1, 0, 0, 0, 0, 0, 0], bool), ema=1.0)
    np.testing.assert_allclose(cur.failure_rate, [0.0, 20.0, 0.0])
    w = np.asarray(curriculum.weights(cur, seg_seconds))
    np.testing.assert_allclose(w, [10.0, 10.0 * (1 + min(0.6 * 20, 19)), 5.0])
    keys = jax.random.split(jax.random.PRNGKey(0), 200_000)
    draws = np.asarray(jax.vmap(curriculum.sample, in_axes=(0, None))(
        keys, curriculum.log_weights(cur, seg_seconds)))
    share = np.bincount(draws, minlength=3) / len(draws)
    np.testing.assert_allclose(share, w / w.sum(), atol=0.005)
    # the cap: a 100 % failure rate weighs 20x, not 61x
    cap = curriculum.update(curriculum.init(1), jnp.array([0]), jnp.array([True]),
                            jnp.array([True]), ema=1.0)
    assert float(curriculum.weights(cap, jnp.array([1.0]))[0]) == pytest.approx(20.0)



def test_start_bins_follow_the_failure_hazard_not_the_visit_count():
    """Two segments of 230 and 120 frames, bins of 50 frames, starts at least 20 frames
    before the end: fresh, the bins weigh by their startable frames (uniform over frames);
    after one update in which bins 1 and 3 of segment 0 fail at the same rate per step,
    though bin 1 saw ten times the steps, those two bins carry the adaptive share equally."""
    seg_length, fpb, min_rem, u = jnp.array([230, 120]), 50, 20, 0.1
    cur = curriculum.init(2, curriculum.num_bins(seg_length, 50.0, 1.0))
    assert cur.bin_hazard.shape == (2, 5)
    fresh = np.exp(np.asarray(curriculum.start_bin_log_weights(cur, seg_length, fpb, min_rem, u)))
    frames = np.array([[50, 50, 50, 50, 10], [50, 50, 0, 0, 0]], float)  # room 210 and 100
    np.testing.assert_allclose(fresh, frames / frames.sum(1, keepdims=True), rtol=1e-6)
    # segment 0: 1000 steps in bin 1 (100 failed), 100 in bin 3 (10 failed), 100 in bin 0
    local = np.concatenate([np.full(1000, 60), np.full(100, 160), np.full(100, 5)])
    failed = np.zeros(1200, bool)
    failed[:100] = True
    failed[1000:1010] = True
    cur = curriculum.update_bins(cur, jnp.zeros(1200, jnp.int32), jnp.asarray(local), jnp.asarray(failed),
                                 fpb, ema=0.5)
    np.testing.assert_allclose(cur.bin_hazard[0], [0.0, 0.05, 0.0, 0.05, 0.0], atol=1e-7)
    assert not np.asarray(cur.bin_hazard[1]).any()
    p = np.exp(np.asarray(curriculum.start_bin_log_weights(cur, seg_length, fpb, min_rem, u)))
    uniform0 = frames[0] / frames[0].sum()
    np.testing.assert_allclose(p[0], (1 - u) * np.array([0, 0.5, 0, 0.5, 0]) + u * uniform0, rtol=1e-6)
    np.testing.assert_allclose(p[1], frames[1] / frames[1].sum(), rtol=1e-6)  # no failure yet
    # draws: bins in their weights' ratio, every offset inside its bin and the room
    keys = jax.random.split(jax.random.PRNGKey(3), 40_000)
    logw = curriculum.start_bin_log_weights(cur, seg_length, fpb, min_rem, u)[0]
    offsets = np.asarray(jax.vmap(curriculum.sample_start, in_axes=(0, None, None, None))(
        keys, logw, 210, fpb))
    assert offsets.min() >= 0 and offsets.max() < 210
    np.testing.assert_allclose(np.bincount(offsets // fpb, minlength=5) / len(offsets), p[0], atol=0.01)
    assert offsets[offsets >= 200].size and (offsets[offsets // fpb == 4] < 210).all()
    with pytest.raises(ValueError, match="start_bin_seconds"):
        curriculum.bin_frames(50.0, 0.0)



def test_start_frames_first_uniform_and_adaptive(lib):
    """Where training episodes start in their segment: "first" at frame 0; "uniform" all
    over the startable frames (all but the last `start_min_remaining`); "adaptive" fresh
    likewise, and with every segment's weight on bin 2 (frames 100-149) only there."""
    segs = jnp.arange(512) % lib.num_segments
    keys = jax.random.split(jax.random.PRNGKey(0), 512)
    dlib = lib.to_device()

    def offsets(mode, **replace):
        cfg = default_config()
        cfg.start_frame = mode
        env = TrackingEnv(cfg)
        params = env.default_params(lib).replace(**replace)
        fn = jax.jit(jax.vmap(env.start_offset, in_axes=(None, None, 0, 0)))
        return np.asarray(fn(params, dlib, segs, keys)), env, params

    room = np.maximum(lib.seg_length - default_config().start_min_remaining, 1)[np.asarray(segs)]
    assert not offsets("first")[0].any()
    for mode in ("uniform", "adaptive"):
        off = offsets(mode)[0]
        assert (off >= 0).all() and (off < room).all() and len(np.unique(off // 50)) >= 5, mode
        assert np.mean(off >= room // 2) == pytest.approx(0.5, abs=0.08), mode
    _, _, params = offsets("adaptive")
    only_bin_2 = np.full(params.start_log_weights.shape, -np.inf, np.float32)
    only_bin_2[:, 2] = 0.0
    off = offsets("adaptive", start_log_weights=jnp.asarray(only_bin_2))[0]
    assert ((off // 50) == 2).all() and len(np.unique(off)) > 10


def test_adaptive_start_frames_are_independent_of_the_randomised_physics(lib):
    """Where an episode starts and the floor friction it gets come from independent keys
    (a shared key once started episodes at a segment's opening almost only on
    high-friction floors: correlation -0.35 here)."""
    cfg = default_config()
    cfg.start_frame = "adaptive"
    env = TrackingEnv(cfg)
    params = env.default_params(lib)
    dlib = lib.to_device()

    def start_and_friction(key):
        _, _, seg, frame, _, domain, _ = env._initial(params, dlib, key)
        room = jnp.maximum(dlib.seg_length[seg] - cfg.start_min_remaining, 1)
        return (frame - dlib.seg_start[seg]) / room, domain.friction

    where, friction = map(np.asarray, jax.jit(jax.vmap(start_and_friction))(
        jax.random.split(jax.random.PRNGKey(11), 2048)))
    assert np.ptp(where) > 0.5 and np.ptp(friction) > 0.5      # both really vary
    assert abs(np.corrcoef(where, friction)[0, 1]) < 0.08      # 2048 envs: noise ~0.022


# ------------------------------------------------------------------ rollouts

def test_pushes_come_at_the_sampled_intervals(env, lib, jitted):
    reset, step = jitted
    lo, hi = 0.1, 0.3  # short intervals so the test needs few steps; the logic is the same
    params = env.default_params(lib)
    params = params.replace(ranges=params.ranges.replace(push_interval=(lo, hi)),
                            body_threshold=jnp.float32(10.0), shoulder_threshold=jnp.float32(10.0))
    dlib = lib.to_device()
    s = reset(params, dlib, jax.random.PRNGKey(5))
    pushes = []
    for _ in range(60):
        s = step(params, dlib, s, jnp.zeros((NUM_ENVS, 29)))
        pushes.append(np.asarray(s.metrics["push"]) * ~np.asarray(s.done))
    pushes = np.array(pushes)  # (steps, envs)
    for e in range(NUM_ENVS):
        times = np.flatnonzero(pushes[:, e]) * env.dt
        assert len(times) >= 3
        gaps = np.diff(times)
        assert (gaps >= lo - 1e-6).all() and (gaps <= hi + env.dt + 1e-6).all(), gaps


def test_push_kicks_have_the_sampled_speed():
    ranges = randomization.RandomizationRanges()
    keys = jax.random.split(jax.random.PRNGKey(0), 2000)
    kicks = np.asarray(jax.vmap(randomization.push_velocity, in_axes=(0, None))(keys, ranges))
    speed = np.linalg.norm(kicks[:, :2], axis=1)
    assert speed.min() >= 0.1 and speed.max() <= 1.0 and (kicks[:, 2] == 0).all()
    angles = np.arctan2(kicks[:, 1], kicks[:, 0])
    assert np.histogram(angles, bins=4, range=(-np.pi, np.pi))[0].min() > 400


def test_100_random_steps_no_nan_resets_happen_metrics_finite(env, lib, jitted):
    reset, step = jitted
    params = env.default_params(lib)
    dlib = lib.to_device()
    s = reset(params, dlib, jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    ended = 0
    for _ in range(100):
        key, k = jax.random.split(key)
        s = step(params, dlib, s, 0.3 * jax.random.normal(k, (NUM_ENVS, 29)))
        ended += int(np.asarray(s.done).sum())
        assert np.isfinite(np.asarray(s.data.qpos)).all()
        assert np.isfinite(np.asarray(s.obs.critic)).all() and np.isfinite(np.asarray(s.reward)).all()
        for name, value in s.metrics.items():
            assert np.isfinite(np.asarray(value)).all(), name
    assert ended > 0  # random actions fail episodes and segments end: resets happen
    assert s.obs.proprio.shape == (NUM_ENVS, 96) and s.obs.ref.shape == (NUM_ENVS, 70)
    assert s.obs.history.shape == (NUM_ENVS, 5, 70) and s.obs.future.shape == (NUM_ENVS, 3, 70)
    # the env keeps tracking the segment it started: frames stay inside their segment
    start = np.asarray(dlib.seg_start)[np.asarray(s.segment)]
    assert (np.asarray(s.frame) >= start).all() and (np.asarray(s.frame) <= np.asarray(s.segment_end)).all()


def test_contact_slots_are_the_soles_floor_and_the_self_pairs_of_the_env_s_own_step(env, lib, jitted):
    """The env finds its static contact slots with a program that returns only the
    contacts' geom ids; the contacts of the env's own compiled step must give the same
    slots: for each side, every slot pairing the floor with that side's sole, and every
    slot without the floor."""
    reset, step = jitted
    params, dlib = env.default_params(lib), lib.to_device()
    s = step(params, dlib, reset(params, dlib, jax.random.PRNGKey(4)), jnp.zeros((NUM_ENVS, 29)))
    g1, g2 = (np.asarray(g)[0] for g in (s.data._impl.contact.geom1, s.data._impl.contact.geom2))
    m = env.mj_model
    floor = m.geom("floor").id
    for side, slots in zip(("left", "right"), np.asarray(env.foot_slots), strict=True):
        sole = {m.geom(f"{side}_foot_in_col").id, m.geom(f"{side}_foot_out_col").id}
        want = [i for i in range(len(g1)) if floor in (g1[i], g2[i]) and {g1[i], g2[i]} & sole]
        assert want and list(slots) == want, side
    assert list(np.asarray(env.self_slots)) == [i for i in range(len(g1)) if floor not in (g1[i], g2[i])]


def test_a_physics_blow_up_terminates_with_the_termination_penalty(env, lib, jitted):
    """An env whose physics goes non-finite fails like a fall: terminated, and its reward is
    the termination penalty (dt x weight), not 0, which would reward blowing up the physics."""
    reset, step = jitted
    params = env.default_params(lib)
    dlib = lib.to_device()
    s = reset(params, dlib, jax.random.PRNGKey(3))
    s = s.replace(data=s.data.replace(qvel=s.data.qvel.at[0].set(jnp.nan)))
    s = step(params, dlib, s, jnp.zeros((NUM_ENVS, 29)))
    penalty = env.dt * rewards.RewardWeights().termination
    assert bool(s.terminated[0]) and float(s.metrics["term/nan"][0]) == 1.0
    assert float(s.reward[0]) == pytest.approx(penalty, rel=1e-6)
    assert np.isfinite(np.asarray(s.reward)).all() and np.isfinite(np.asarray(s.data.qpos)).all()
    assert (np.asarray(s.metrics["term/nan"])[1:] == 0).all()


def test_the_env_step_s_reward_follows_the_ramped_penalty_weights(env, lib, jitted):
    """The same step with the penalties halved (weights are data: the same program): its
    reward is the full step's tracking terms and termination plus half its other penalties."""
    reset, step = jitted
    params = env.default_params(lib)
    dlib = lib.to_device()
    s0 = reset(params, dlib, jax.random.PRNGKey(5))
    action = 0.3 * jax.random.normal(jax.random.PRNGKey(6), (NUM_ENVS, 29))
    full = step(params, dlib, s0, action)
    half = step(params.replace(reward_weights=rewards.ramp_penalties(params.reward_weights, 0.5)),
                dlib, s0, action)
    m = {k: np.asarray(v) for k, v in full.metrics.items()}
    kept = sum(m["reward/" + k] for k in rewards.TRACKING_TERMS) + m["reward/termination"]
    ramped = sum(m["reward/" + k] for k in rewards.RAMPED_PENALTIES)
    assert (ramped < 0).all()
    np.testing.assert_allclose(np.asarray(half.reward), env.dt * (kept + 0.5 * ramped), rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(np.asarray(full.reward), env.dt * (kept + ramped), rtol=1e-4, atol=1e-7)


def test_standing_still_on_the_reference_gives_high_tracking_reward(env, lib, jitted):
    """Zero residual on a slow clip, noise and randomisation off: the episode survives a while
    and the tracking part of the reward is a large share of its maximum."""
    reset, step = jitted
    params = env.default_params(lib).replace(noise_scale=jnp.float32(0.0),
                                             randomize_scale=jnp.float32(0.0),
                                             push_scale=jnp.float32(0.0))
    s = reset(params, lib.to_device(), jax.random.PRNGKey(2))
    s = step(params, lib.to_device(), s, jnp.zeros((NUM_ENVS, 29)))
    track = sum(np.asarray(s.metrics["reward/" + k]) for k in rewards.TRACKING_TERMS)
    best = sum(getattr(rewards.RewardWeights(), k) for k in rewards.TRACKING_TERMS)
    assert (track > 0.5 * best).all(), track / best


def test_solver_iterations_caps_the_mjx_solver():
    scene = TrackingEnv(default_config()).model.opt
    assert (scene.iterations, scene.ls_iterations) == (4, 8)   # the scene's
    cfg = default_config()
    cfg.solver_iterations, cfg.solver_ls_iterations = 3, 2
    env3 = TrackingEnv(cfg)
    assert env3.model.opt.iterations == 3 and env3.mj_model.opt.iterations == 3
    assert env3.model.opt.ls_iterations == 2 and env3.mj_model.opt.ls_iterations == 2
    cfg.solver_iterations = -1
    with pytest.raises(ValueError, match="solver_iterations -1"):
        TrackingEnv(cfg)
    cfg.solver_iterations, cfg.solver_ls_iterations = 0, -2
    with pytest.raises(ValueError, match="solver_ls_iterations -2"):
        TrackingEnv(cfg)


def test_lower_legs_contacts_drop_only_pairs_that_standing_never_touches():
    """env.contacts=lower_legs: the named pairs of robot.CONTACT_SETS exist in the scene;
    the env keeps its sole and self slots; a robot held standing by PD for 1 s moves
    exactly as in the whole scene (the dropped pairs are apart), while a robot sunk into
    the floor touches it with hips and thighs in the whole scene and with soles and shins
    alone under lower_legs (the dropped pairs are really gone)."""
    import mujoco
    import numpy as np

    from telegate_jax import robot
    from telegate_jax.envs.tracking import scene_model

    whole, legs = scene_model("whole"), scene_model("lower_legs")
    names = {whole.pair(i).name for i in range(whole.npair)}
    for keep in robot.CONTACT_SETS.values():
        assert keep is None or set(keep) <= names
    assert {legs.pair(i).name for i in range(legs.npair)} == set(robot.CONTACT_SETS["lower_legs"])
    kp, kd = np.asarray(robot.KP), np.asarray(robot.KD)

    def hold(model, qpos0, seconds):
        d = mujoco.MjData(model)
        d.qpos[:] = qpos0
        for _ in range(int(seconds / model.opt.timestep)):
            d.ctrl[:] = np.clip(kp * (robot.DEFAULT_JOINT_POS - d.qpos[7:]) - kd * d.qvel[6:],
                                -robot.TORQUE_LIMITS, robot.TORQUE_LIMITS)
            mujoco.mj_step(model, d)
        return d

    stand = whole.key("stand").qpos
    a, b = hold(whole, stand, 1.0), hold(legs, stand, 1.0)
    np.testing.assert_allclose(a.qpos, b.qpos, atol=1e-9)
    sunk = stand.copy()
    sunk[2] = 0.1  # the pelvis 0.1 m above the floor: hips, thighs and knees in it
    a, b = mujoco.MjData(whole), mujoco.MjData(legs)
    for model, d in ((whole, a), (legs, b)):
        d.qpos[:] = sunk
        mujoco.mj_forward(model, d)

    def touching(model, d):
        return {model.geom(int(g)).name for c in d.contact[:d.ncon] if c.dist < 0
                for g in (c.geom1, c.geom2) if g != model.geom("floor").id}

    assert {"pelvis_col", "left_thigh_col"} <= touching(whole, a)
    assert all("foot" in n or "shin" in n for n in touching(legs, b))
    cfg = default_config()
    cfg.contacts = "lower_legs"
    env, env_whole = TrackingEnv(cfg), TrackingEnv(default_config())
    assert env.mj_model.npair == legs.npair
    assert env.foot_slots.shape == env_whole.foot_slots.shape
    assert env.self_slots.shape == env_whole.self_slots.shape
    # the evaluation judges in the whole scene, whatever the run trained in
    import ml_collections

    from telegate_jax.evaluate.rollout import eval_env

    assert eval_env(ml_collections.ConfigDict({"env": cfg})).mj_model.npair == whole.npair
    assert cfg.contacts == "lower_legs"   # the run's config is left as it was
    cfg.contacts = "feet"
    with pytest.raises(ValueError, match="contacts 'feet'"):
        TrackingEnv(cfg)
