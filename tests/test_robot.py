"""robot.py's tables against the MJCF they describe."""

import mujoco
import numpy as np
import pytest

from telegate_jax import robot


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(robot.scene_xml()))


def test_joint_and_body_order_match_mjcf(model):
    joints = [model.joint(i).name for i in range(model.njnt)]
    assert joints[0] == "floating_base_joint"
    assert tuple(joints[1:]) == robot.JOINT_NAMES
    bodies = [model.body(i).name for i in range(1, model.nbody)]
    assert tuple(bodies) == robot.BODY_NAMES
    assert sorted(robot.ISAACLAB_JOINT_NAMES) == sorted(robot.JOINT_NAMES)
    assert sorted(robot.ISAACLAB_BODY_NAMES) == sorted(robot.BODY_NAMES)


def test_limits_armature_and_torques_match_mjcf(model):
    np.testing.assert_allclose(model.jnt_range[1:], robot.JOINT_LIMITS)
    np.testing.assert_allclose(model.dof_armature[6:], robot.ARMATURE)
    assert (model.dof_frictionloss[6:] > 0).all()
    assert [model.actuator(i).trnid[0] for i in range(model.nu)] == list(range(1, 30))
    np.testing.assert_allclose(model.actuator_ctrlrange[:, 1], robot.TORQUE_LIMITS)
    np.testing.assert_allclose(model.actuator_ctrlrange[:, 0], -robot.TORQUE_LIMITS)
    np.testing.assert_allclose(model.actuator_gear[:, 0], 1.0)


def test_gains_follow_the_design_formula():
    w = 2 * np.pi * 10
    np.testing.assert_allclose(robot.KP, robot.ARMATURE * w**2)
    np.testing.assert_allclose(robot.KD, 2 * 2.0 * robot.ARMATURE * w)
    knee = robot.joint_index("left_knee_joint")
    assert robot.KP[knee] == pytest.approx(0.025101925 * w**2)


def test_standing_keyframe_is_the_default_pose_with_soles_on_floor(model):
    key = model.key("stand")
    np.testing.assert_allclose(key.qpos[7:], robot.DEFAULT_JOINT_POS)
    assert key.qpos[2] == pytest.approx(robot.DEFAULT_ROOT_HEIGHT)
    from telegate_jax.motion import checks

    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_kinematics(model, data)
    low = checks._lowest_points(model, data)
    low[model.geom_group != 0] = np.inf
    low[model.geom("floor").id] = np.inf
    assert abs(low.min()) < 1e-3


def test_contacts_only_through_explicit_pairs(model):
    assert (model.geom_contype == 0).all() and (model.geom_conaffinity == 0).all()
    types = {mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_BOX,
             mujoco.mjtGeom.mjGEOM_PLANE}
    assert set(model.geom_type.tolist()) <= {int(t) for t in types}, "primitives only"
    floor = model.geom("floor").id
    floor_partners = {model.geom(int(g)).name for g1, g2 in model.pair_geom1.reshape(-1, 1).tolist()
                      and zip(model.pair_geom1, model.pair_geom2, strict=True)
                      for g in (g1, g2) if floor in (g1, g2) and g != floor}
    for part in ("foot", "shin", "knee", "thigh", "pelvis", "torso", "head", "elbow", "hand"):
        for side in ("left_", "right_") if part not in ("pelvis", "torso", "head") else ("",):
            assert any(n.startswith(side + part) for n in floor_partners), side + part
    self_pairs = [(model.geom(int(a)).name, model.geom(int(b)).name)
                  for a, b in zip(model.pair_geom1, model.pair_geom2, strict=True)
                  if floor not in (a, b)]
    assert 1 <= len(self_pairs) <= 8


def test_groups_and_categories():
    assert set(robot.GROUP_OF_CATEGORY) == set(robot.CATEGORIES)
    assert set(robot.GROUP_OF_CATEGORY.values()) == set(robot.EXPERT_GROUPS)
    assert len(set(robot.UPPER_BODY) & set(robot.LOWER_BODY)) == 0
    assert len(robot.UPPER_BODY) + len(robot.LOWER_BODY) == robot.NUM_BODIES
    assert robot.BODY_NAMES[robot.FEET[0]] == "left_ankle_roll_link"
    with pytest.raises(ValueError, match="unknown motion category"):
        robot.category_index("swim")


def _forward_state(qpos, torques):
    """MuJoCo's forward dynamics at (qpos, 0 velocity) under the motor torques: qacc, and
    the model with its joint friction off (the inverse dynamics leaves it out)."""
    model = mujoco.MjModel.from_xml_path(str(robot.scene_xml()))
    model.dof_frictionloss[:] = 0.0
    data = mujoco.MjData(model)
    data.qpos[:], data.ctrl[:] = qpos, torques
    mujoco.mj_forward(model, data)
    return model, data.qacc.copy()


def _inverse(qpos, qacc):
    from conftest import bench_module

    effort = bench_module("reference_effort")
    model = effort.scene_model()
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    return effort.frame_effort(model, mujoco.MjData(model), qpos, np.zeros(model.nv), qacc,
                               effort.sole_points(model), effort.pyramid(1.0))


def test_reference_effort_recovers_the_torques_of_a_robot_in_the_air(model):
    """bench/reference_effort.py: in flight no sole may push, and the inverse dynamics of
    MuJoCo's own forward step gives back the motor torques and no base residual."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    qpos = data.qpos.copy()
    qpos[2] += 1.0
    torques = np.random.default_rng(0).uniform(-0.5, 0.5, robot.NUM_JOINTS) * robot.TORQUE_LIMITS
    _, qacc = _forward_state(qpos, torques)
    out = _inverse(qpos, qacc)
    assert out["points"] == 0
    np.testing.assert_allclose(out["tau"], torques, atol=1e-6)
    assert np.abs(out["base_force"]).max() < 1e-6 and np.abs(out["base_torque"]).max() < 1e-6


def test_reference_effort_finds_the_ground_reaction_of_a_standing_robot(model):
    """Standing on both soles under holding torques: the soles' reaction supplies the base
    (residual under 0.1 % of the weight) and the torso's joints get their torques back
    exactly (the split between the feet, which the legs' torques depend on, is free)."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    for _ in range(500):  # settle under PD about the keyframe
        pd = robot.KP * (robot.DEFAULT_JOINT_POS - data.qpos[7:]) - robot.KD * data.qvel[6:]
        data.ctrl[:] = np.clip(pd, -robot.TORQUE_LIMITS, robot.TORQUE_LIMITS)
        mujoco.mj_step(model, data)
    qpos, torques = data.qpos.copy(), data.ctrl.copy()
    free, qacc = _forward_state(qpos, torques)
    out = _inverse(qpos, qacc)
    weight = mujoco.mj_getTotalmass(free) * 9.81
    assert out["points"] == 8
    assert np.linalg.norm(out["base_force"]) < 1e-3 * weight
    torso = np.r_[robot.WAIST_JOINTS, robot.ARM_JOINTS]
    np.testing.assert_allclose(out["tau"][torso], torques[torso], atol=1e-6)
    assert np.abs(out["tau"] - torques).max() < 2.0  # N m: the least-norm split is near MuJoCo's


def test_reference_effort_bench_tables_synthetic_clips(capsys):
    from conftest import bench_module

    assert bench_module("reference_effort").main(["--minutes", "0.3", "--categories", "walk"]) == 0
    out = capsys.readouterr().out
    rows = {ln.split("|")[1].strip(): ln for ln in out.splitlines() if ln.startswith("| ")}
    assert "left_hip_pitch" in rows and "airborne" in rows, out
    assert rows["airborne"].split("|")[2].strip() == "0.0 %"  # a walk keeps a sole down
