"""Motion readers, writers, validation, resampling and forward kinematics."""

import pickle
import zipfile

import numpy as np
import pytest

from telegate_jax import robot
from telegate_jax.motion import formats, kinematics
from telegate_jax.motion.formats import MotionFormatError


def _synthetic_rows(T=40, fps=30.0):
    """A smooth little motion: a slow turn, a sway and two swinging joints (CSV rows)."""
    t = np.arange(T) / fps
    yaw = 0.3 * t
    quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], -1)  # wxyz
    joints = np.tile(robot.DEFAULT_JOINT_POS, (T, 1))
    joints[:, robot.joint_index("left_elbow_joint")] += 0.4 * np.sin(2 * t)
    joints[:, robot.joint_index("waist_yaw_joint")] += 0.2 * np.sin(t)
    pos = np.stack([0.1 * t, 0.05 * np.sin(t), 0.78 + 0 * t], -1)
    return np.concatenate([pos, kinematics.wxyz_to_xyzw(quat), joints], 1)


@pytest.fixture()
def csv_clip(tmp_path):
    path = tmp_path / "walk_test.csv"
    np.savetxt(path, _synthetic_rows(), delimiter=",", fmt="%.10g")
    return path


def test_fk_matches_the_datasets_own_body_positions(g1_moves):
    """g1_moves' npz is the dataset's FK of the CSV at 60 fps; compare without resampling."""
    ref = np.load(g1_moves / "npz" / "M_ShortMove14.npz")
    clip = formats.load_clip(g1_moves / "csv" / "M_ShortMove14.csv", fps=60, fps_out=None)
    T = len(ref["body_pos_w"])
    assert clip.num_frames >= T
    assert np.abs(clip.body_pos_w[:T] - ref["body_pos_w"]).max() < 1e-5
    # quaternions up to sign
    dots = np.abs(np.sum(clip.body_quat_w[:T] * ref["body_quat_w"], -1))
    assert dots.min() > 1 - 1e-6  # the reference is float32


def test_resampling_to_50hz_is_accurate_for_smooth_motion(tmp_path):
    fps_in = 60.0
    t_in = np.arange(121) / fps_in
    rows = np.tile(_synthetic_rows(1)[0], (len(t_in), 1))
    j = 7 + robot.joint_index("left_knee_joint")
    rows[:, j] = 0.5 + 0.3 * np.sin(2 * np.pi * 0.7 * t_in)
    yaw = 0.8 * t_in
    rows[:, 3:7] = np.stack([0 * t_in, 0 * t_in, np.sin(yaw / 2), np.cos(yaw / 2)], -1)
    path = tmp_path / "sine.csv"
    np.savetxt(path, rows, delimiter=",", fmt="%.12g")
    clip = formats.load_clip(path, fps=fps_in)
    assert clip.fps == 50 and clip.num_frames == 101  # 2 s at 50 Hz, both ends included
    t = np.arange(101) / 50
    knee = robot.joint_index("left_knee_joint")
    assert np.abs(clip.joint_pos[:, knee] - (0.5 + 0.3 * np.sin(2 * np.pi * 0.7 * t))).max() < 1e-4
    yaw_out = 2 * np.arctan2(clip.root_quat[:, 3], clip.root_quat[:, 0])
    assert np.abs(yaw_out - 0.8 * t).max() < 1e-9  # slerp of a constant-rate turn is exact
    # velocities: d/dt of the sine, and the constant yaw rate in the world frame
    qd = 0.3 * 2 * np.pi * 0.7 * np.cos(2 * np.pi * 0.7 * t)
    assert np.abs(clip.joint_vel[2:-2, knee] - qd[2:-2]).max() < 0.01
    np.testing.assert_allclose(clip.body_ang_vel_w[:, 0, 2], 0.8, atol=1e-6)


def test_csv_npz_csv_roundtrip_keeps_joint_angles(csv_clip, tmp_path):
    clip = formats.load_clip(csv_clip, fps=30, fps_out=None)
    npz = tmp_path / "a.npz"
    formats.write_npz(clip, npz)
    back = formats.load_clip(npz, fps_out=None)
    assert back.source_format == "mjlab-npz (mujoco order)"
    formats.write_csv(back, tmp_path / "b.csv")
    rows_in = np.loadtxt(csv_clip, delimiter=",")
    rows_out = np.loadtxt(tmp_path / "b.csv", delimiter=",")
    assert np.abs(rows_out[:, 7:] - rows_in[:, 7:]).max() < 1e-6
    assert np.abs(rows_out[:, :3] - rows_in[:, :3]).max() < 1e-6
    # the sidecar carries the rate, so reading b.csv needs no fps
    assert formats.load_clip(tmp_path / "b.csv", fps_out=None).fps == 30


def test_npz_writer_is_byte_deterministic(csv_clip, tmp_path):
    clip = formats.load_clip(csv_clip, fps=30)
    formats.write_npz(clip, tmp_path / "1.npz")
    formats.write_npz(clip, tmp_path / "2.npz")
    assert (tmp_path / "1.npz").read_bytes() == (tmp_path / "2.npz").read_bytes()


def test_gmr_pickle_roundtrip(tmp_path):
    rows = _synthetic_rows()
    quat = kinematics.xyzw_to_wxyz(rows[:, 3:7])
    path = tmp_path / "clip.pkl"
    formats.write_pickle(path, 30, rows[:, :3], quat, rows[:, 7:])
    with open(path, "rb") as f:
        raw = pickle.load(f)
    np.testing.assert_allclose(raw["root_rot"], rows[:, 3:7])  # GMR stores x y z w
    clip = formats.load_clip(path, fps_out=None)
    assert clip.source_format == "gmr-pkl"
    np.testing.assert_allclose(clip.joint_pos, rows[:, 7:])
    np.testing.assert_allclose(clip.root_quat, quat, atol=1e-12)


def test_isaaclab_order_is_detected_by_fk_and_by_names(csv_clip, tmp_path):
    clip = formats.load_clip(csv_clip, fps=30, fps_out=None)
    arrays = formats.clip_arrays(clip)
    jperm = [robot.JOINT_NAMES.index(n) for n in robot.ISAACLAB_JOINT_NAMES]
    bperm = [robot.BODY_NAMES.index(n) for n in robot.ISAACLAB_BODY_NAMES]
    arrays["joint_pos"] = arrays["joint_pos"][:, jperm]
    arrays["body_pos_w"] = arrays["body_pos_w"][:, bperm]
    arrays["body_quat_w"] = arrays["body_quat_w"][:, bperm]
    named = dict(arrays, joint_names=np.array(robot.ISAACLAB_JOINT_NAMES),
                 body_names=np.array(robot.ISAACLAB_BODY_NAMES))
    unnamed = {k: v for k, v in arrays.items() if k not in ("joint_names", "body_names")}
    for name, payload in (("named.npz", named), ("unnamed.npz", unnamed)):
        np.savez(tmp_path / name, **payload)
        back = formats.load_clip(tmp_path / name, fps_out=None)
        assert "isaaclab" in back.source_format
        np.testing.assert_allclose(back.joint_pos, clip.joint_pos, atol=1e-6)
    # a file whose bodies fit neither order is refused, not guessed
    moved = unnamed["body_pos_w"].copy()
    moved[:, 1:] += np.float32(0.05)  # limbs off their joints: no order explains them
    bad = dict(unnamed, body_pos_w=moved)
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(MotionFormatError, match="no joint/body order"):
        formats.load_clip(tmp_path / "bad.npz")


def test_holosoma_npz(csv_clip, tmp_path):
    rows = _synthetic_rows()
    qpos = np.concatenate([rows[:, :3], kinematics.xyzw_to_wxyz(rows[:, 3:7]), rows[:, 7:]], 1)
    np.savez(tmp_path / "h.npz", qpos=qpos, fps=np.array(30.0))
    clip = formats.load_clip(tmp_path / "h.npz", fps_out=None)
    assert clip.source_format == "holosoma-npz" and clip.fps == 30
    np.testing.assert_allclose(clip.joint_pos, rows[:, 7:])


class Foreign:
    """Stands for any class outside numpy: the reader must refuse it, never construct it."""


def _one_line_error(excinfo, path, field):
    text = str(excinfo.value)
    assert "\n" not in text
    assert text.startswith(str(path)) and f": {field}:" in text
    return text


def test_bad_inputs_give_one_line_errors_naming_file_and_field(csv_clip, tmp_path):
    clip = formats.load_clip(csv_clip, fps=30)
    good = tmp_path / "good.npz"
    formats.write_npz(clip, good)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(MotionFormatError) as e:
        formats.load_clip(truncated)
    _one_line_error(e, truncated, "npz")

    rows = _synthetic_rows()
    short = tmp_path / "short.csv"
    np.savetxt(short, rows[:, :35], delimiter=",")
    with pytest.raises(MotionFormatError) as e:
        formats.load_clip(short, fps=30)
    assert "got 35" in _one_line_error(e, short, "columns")

    nan = tmp_path / "nan.csv"
    bad = rows.copy()
    bad[5, 12] = np.nan
    np.savetxt(nan, bad, delimiter=",")
    with pytest.raises(MotionFormatError) as e:
        formats.load_clip(nan, fps=30)
    assert "frame 5" in _one_line_error(e, nan, "joint_pos")

    quat = tmp_path / "quat.csv"
    bad = rows.copy()
    bad[3, 3:7] *= 1.1
    np.savetxt(quat, bad, delimiter=",")
    with pytest.raises(MotionFormatError) as e:
        formats.load_clip(quat, fps=30)
    assert "frame 3" in _one_line_error(e, quat, "root_quat")

    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps({"fps": 30, "root_pos": Foreign()}))
    with pytest.raises(MotionFormatError) as e:
        formats.load_clip(evil)
    assert "refused class" in _one_line_error(e, evil, "pickle")


def test_nearly_unit_quaternions_are_normalised(tmp_path):
    rows = _synthetic_rows()
    rows[:, 3:7] *= 1.0005
    path = tmp_path / "n.csv"
    np.savetxt(path, rows, delimiter=",", fmt="%.12g")
    clip = formats.load_clip(path, fps=30, fps_out=None)
    np.testing.assert_allclose(np.linalg.norm(clip.root_quat, axis=1), 1.0, atol=1e-12)


def test_joint_limit_violations_warn_with_counts(tmp_path):
    rows = _synthetic_rows()
    rows[:4, 7 + robot.joint_index("left_knee_joint")] = 3.5
    path = tmp_path / "lim.csv"
    np.savetxt(path, rows, delimiter=",")
    with pytest.warns(formats.JointLimitWarning, match="4 values outside.*left_knee_joint 4"):
        formats.load_clip(path, fps=30)


def test_writers_never_overwrite(csv_clip, tmp_path):
    clip = formats.load_clip(csv_clip, fps=30)
    out = tmp_path / "out.npz"
    out.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        formats.write_npz(clip, out)
    with pytest.raises(FileExistsError):
        formats.write_csv(clip, csv_clip)
    assert out.read_bytes() == b"precious"
    formats.write_npz(clip, out, overwrite=True)
    assert zipfile.is_zipfile(out)
