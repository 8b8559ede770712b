"""The shipped experts (models/walk_run, models/dance_fight): they load with numpy alone
and track synthetic clips they never saw in the numpy teleop loop (the dance expert also a
real G1 Moves clip, where the clips are found); the loop says when a robot fails by the
env's termination rule."""

import json
from pathlib import Path

import numpy as np
import pytest

from telegate_jax import deploy, robot
from telegate_jax.motion import formats
from telegate_jax.motion.synth import generate_library
from telegate_jax.teleop import loop, source

MODELS = Path(__file__).resolve().parents[1] / "models"
MODEL = MODELS / "walk_run"
DANCE_MODEL = MODELS / "dance_fight"
SECONDS = 5.0


@pytest.fixture(scope="module")
def walk_clip(tmp_path_factory):
    """A synthetic walk of another seed than the training library's (seed 0)."""
    return _synthetic_clip(tmp_path_factory, "walk")


def _synthetic_clip(tmp_path_factory, category):
    folder = tmp_path_factory.mktemp(f"{category}7")
    generate_library(folder, minutes=0.2, seed=7, categories=[category], workers=1)
    clip = formats.load_clip(sorted(folder.glob(f"{category}_*.npz"))[0])
    assert clip.joint_pos.shape[0] / clip.fps >= SECONDS
    return clip


def _replay(policy, clip, seconds=SECONDS):
    src = source.FileSource(clip.root_pos, clip.root_quat, clip.joint_pos, clip.fps, clip.name)
    return loop.TeleopLoop(policy, src, loop.LoopConfig(duration=seconds, live_every=0.0)).run()


@pytest.mark.parametrize("group", ["walk_run", "dance_fight"])
def test_the_shipped_export_describes_itself(group):
    model = MODELS / group
    meta = json.loads((model / deploy.JSON_NAME).read_text())
    assert meta["kind"] == "expert" and meta["expert_groups"] == [group]
    assert meta["termination"]["body_threshold"] == 0.5 and meta["termination"]["shoulder_threshold"] == 0.3
    assert (model / deploy.NPZ_NAME).stat().st_size < 20e6
    for name in ("table.md", "learning_curve.png", "README.md"):
        assert (model / name).is_file(), name


def test_the_shipped_walk_run_expert_tracks_a_walk_in_the_numpy_teleop_loop(walk_clip):
    report = _replay(deploy.load_policy(MODEL), walk_clip)
    tracking = report["tracking"]
    assert tracking["failed_at_s"] is None, tracking
    assert tracking["ticks"] >= int(SECONDS * 50) - 2
    assert tracking["body_pos_mm"]["mean"] < 60.0, tracking
    assert report["nonfinite_actions"] == 0
    # the lag is searched within +-0.2 s; the best shift never matches worse than none
    assert abs(tracking["lag_s"]) <= loop.MAX_LAG_S + 1e-9
    assert tracking["lag_window_mm"]["at_lag"] <= tracking["lag_window_mm"]["unshifted"]
    assert "lag" in loop.format_report(report)
    # per tracked body: the pelvis is its own frame's origin; the bodies' means average to
    # the overall mean (every tick weighs every body alike)
    per_body = tracking["per_body_mm"]
    assert list(per_body) == [robot.BODY_NAMES[b] for b in robot.TRACKED_BODIES]
    assert per_body["pelvis"] < 1e-3
    assert np.mean(list(per_body.values())) == pytest.approx(tracking["body_pos_mm"]["mean"], rel=1e-4)
    assert "worst bodies" in loop.format_report(report)


def _assert_tracks(report, max_mean_mm=60.0):
    tracking = report["tracking"]
    assert tracking["failed_at_s"] is None, tracking
    assert tracking["ticks"] >= int(SECONDS * 50) - 2
    assert tracking["body_pos_mm"]["mean"] < max_mean_mm, tracking
    assert report["nonfinite_actions"] == 0


def test_the_shipped_dance_fight_expert_dances_a_synthetic_dance(tmp_path_factory):
    _assert_tracks(_replay(deploy.load_policy(DANCE_MODEL), _synthetic_clip(tmp_path_factory, "dance")))


def test_the_shipped_dance_fight_expert_dances_a_g1_moves_clip(g1_moves):
    """A karate clip the expert trained on, from the dataset's own CSV (60 fps)."""
    clip = formats.load_clip(g1_moves / "csv" / "M_ShortMove14.csv", fps=60.0)
    _assert_tracks(_replay(deploy.load_policy(DANCE_MODEL), clip))


def test_the_loop_reports_when_the_robot_fails(walk_clip):
    """A policy that commands the joints far from the reference makes the robot fall:
    the report's failed_at_s says when, and the live line says FAILED."""
    policy = deploy.load_policy(MODEL)
    act = policy.act
    policy.act = lambda o, m, h: (np.full(robot.NUM_JOINTS, 1.5), act(o, m, h)[1])
    report = _replay(policy, walk_clip)
    failed_at = report["tracking"]["failed_at_s"]
    assert failed_at is not None and 0.0 < failed_at < SECONDS
    assert "FAILED at" in loop.format_report(report)


def test_failure_rule_matches_the_env_rule_on_simple_poses():
    """Standing on the reference: not failed; a tracked body 0.6 m off (pelvis frame):
    failed; the whole robot lowered 0.35 m with the same posture (lying, small pelvis-frame
    errors): failed by the shoulder-height rule; a NaN: failed."""
    pos = np.zeros((robot.NUM_BODIES, 3))
    pos[:, 2] = 0.8
    pos[robot.SHOULDERS, 2] = 1.2
    quat = np.tile([1.0, 0, 0, 0], (robot.NUM_BODIES, 1))
    assert not loop.failed(pos, quat, pos, quat)
    moved = pos.copy()
    moved[robot.HANDS[0], 0] += 0.6
    assert loop.failed(moved, quat, pos, quat)
    assert loop.failed(pos - [0, 0, 0.35], quat, pos, quat)
    assert not loop.failed(pos - [0, 0, 0.25], quat, pos, quat)
    nan = pos.copy()
    nan[3, 1] = np.nan
    assert loop.failed(nan, quat, pos, quat)


def test_the_simulator_takes_the_solver_cap_the_policy_was_trained_under():
    meta = json.loads((MODEL / deploy.JSON_NAME).read_text())
    opt = loop.Simulator(meta).model.opt
    assert (opt.iterations, opt.ls_iterations) == (4, 8)        # the scene's own
    meta["control"]["solver_iterations"] = 3
    meta["control"]["solver_ls_iterations"] = 2
    opt = loop.Simulator(meta).model.opt
    assert (opt.iterations, opt.ls_iterations) == (3, 2)


def test_solver_quality_bench_replays_under_each_cap(capsys):
    """bench/solver_quality.py: a row per cap and clip group (and all clips), the shipped
    expert tracking unseen clips, with a lag inside the searched +-0.2 s."""
    from conftest import bench_module

    assert bench_module("solver_quality").main(["--minutes", "0.2", "--caps", "4", "3",
                                                "--ls-caps", "2"]) == 0
    rows = [[c.strip() for c in ln.split("|")[1:7]] for ln in capsys.readouterr().out.splitlines()
            if ln.startswith(("| 4 |", "| 3 |"))]
    every = [r for r in rows if r[2] == "all"]
    assert [(int(r[0]), int(r[1])) for r in every] == [(4, 8), (3, 8), (4, 2)]
    assert len(rows) > len(every)                                   # the groups' rows too
    assert all(float(r[3]) < 80.0 for r in every), rows             # mm: all still track
    assert all(abs(float(r[5])) <= 200 for r in rows), rows         # lag (ms)


def test_solver_quality_bench_replays_a_folder_of_clips(tmp_path, capsys):
    """--motions: the folder's own clips are replayed (a row per file-name group), not
    synthetic ones; a missing folder is the motion loader's error, naming it."""
    from conftest import bench_module

    generate_library(tmp_path / "synth", minutes=0.1, seed=3, categories=["walk"], workers=1)
    first = sorted((tmp_path / "synth").glob("*.npz"))[0]
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / f"X_{first.name}").write_bytes(first.read_bytes())
    module = bench_module("solver_quality")
    assert module.main(["--motions", str(tmp_path / "mine"), "--caps", "4"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("1 clips")
    groups = [ln.split("|")[3].strip() for ln in out.splitlines() if ln.startswith("| 4 |")]
    assert groups == ["X", "all"]
    with pytest.raises(formats.MotionFormatError, match="nowhere"):
        module.main(["--motions", str(tmp_path / "nowhere"), "--caps", "4"])


def test_solver_accuracy_bench_is_exact_at_the_converged_caps_and_worse_below(capsys):
    """bench/solver_accuracy.py: the converged caps reproduce the reference exactly; one
    Newton iteration with one line-search step lands measurably further from it."""
    from conftest import bench_module

    module = bench_module("solver_accuracy")
    assert module.main(["--num-envs", "4", "--steps", "3", "--variants", "100:50", "1:1"]) == 0
    rows = {tuple(int(v) for v in ln.split("|")[1:3]): float(ln.split("|")[5])
            for ln in capsys.readouterr().out.splitlines() if ln.startswith(("| 100 |", "| 1 |"))}
    assert rows[(100, 50)] == 0.0
    assert rows[(1, 1)] > 1e-3, rows



def test_swing_stats_recover_the_offset_lag_and_gain_of_a_known_response():
    """bench/tracking_breakdown.py: a robot joint that swings half as far as the reference,
    3 ticks late and 0.1 rad off gives offset 0.1, lag 3 and gain 0.5; a copy gives 0, 0, 1."""
    from conftest import bench_module

    swing_stats = bench_module("tracking_breakdown").swing_stats
    t = np.arange(400) * 0.02
    ref = np.stack([np.sin(2 * np.pi * 1.25 * t), 0.3 * np.cos(2 * np.pi * 0.5 * t)], axis=1)
    late = np.vstack([np.repeat(ref[:1], 3, axis=0), ref[:-3]])
    stats = swing_stats([0.5 * late + 0.1], [ref], max_shift=10)
    assert stats["lag"].tolist() == [3, 3]
    np.testing.assert_allclose(stats["gain_at_lag"], 0.5, atol=1e-3)
    np.testing.assert_allclose(stats["offset"], 0.1, atol=0.01)
    np.testing.assert_allclose(stats["ref_std"], ref.std(0))
    np.testing.assert_allclose(stats["robot_std"], 0.5 * late.std(0))
    assert (stats["error_at_lag"] < stats["shape_error"]).all()
    copy = swing_stats([ref], [ref], max_shift=10)
    assert copy["lag"].tolist() == [0, 0] and np.allclose(copy["gain_at_lag"], 1.0)
    assert np.allclose(copy["offset"], 0.0) and np.allclose(copy["abs_error"], 0.0)


def test_residual_stats_count_the_ticks_at_the_actors_bound():
    """bench/tracking_breakdown.py: a residual at 0.95 alpha on a quarter of the ticks is at
    the bound a quarter of the time; 0.89 alpha never is; the sign does not matter."""
    from conftest import bench_module

    residual_stats = bench_module("tracking_breakdown").residual_stats
    r = np.zeros((400, 3))
    r[:100, 0] = 0.95 * 1.5
    r[100:200, 1] = -0.95 * 1.5
    r[:, 2] = 0.89 * 1.5
    stats = residual_stats(r, alpha=1.5)
    np.testing.assert_allclose(stats["at_bound"], [0.25, 0.25, 0.0])
    np.testing.assert_allclose(stats["residual_p95"], [1.425, 1.425, 1.335])


def test_tracking_breakdown_bench_tables_the_shipped_expert(capsys):
    """bench/tracking_breakdown.py on the shipped expert: a row per tracked body (the
    pelvis at 0, the rest tracking) and a row per joint in every joint table."""
    from conftest import bench_module

    assert bench_module("tracking_breakdown").main(["--minutes", "0.2"]) == 0
    out = capsys.readouterr().out.splitlines()
    names = [robot.BODY_NAMES[b] for b in robot.TRACKED_BODIES]
    bodies = {ln.split("|")[1].strip(): ln.split("|")[2:-1] for ln in out
              if ln.startswith(tuple(f"| {n} |" for n in names))}
    assert list(bodies) == names and float(bodies["pelvis"][-1]) == 0.0
    assert 5.0 < np.mean([float(v[-1]) for v in bodies.values()]) < 80.0
    tables = sum(ln.startswith("| joint |") for ln in out)
    joint_rows = tuple(f"| {n.removesuffix('_joint')} |" for n in robot.JOINT_NAMES)
    joints = [ln for ln in out if ln.startswith(joint_rows)]
    assert tables >= 1 and len(joints) == tables * robot.NUM_JOINTS
    at_bound = [float(ln.split("|")[-2].strip().removesuffix("%")) for ln in joints]
    residual = [float(ln.split("|")[-3]) for ln in joints]
    assert all(0.0 <= v <= 100.0 for v in at_bound) and 0.0 < max(residual) < 57.3


def test_run_speed_bench_bins_every_run_once(capsys, tmp_path):
    """bench/run_speed.py: each generated run lands in the bin of its commanded speed (v2:
    inside `RUN_SPEEDS[2]`), the bins add up to the "all" row, and the shipped expert's
    replay error is a real distance."""
    from conftest import bench_module

    from telegate_jax.motion.synth import locomotion

    out = tmp_path / "runs.json"
    assert bench_module("run_speed").main(["--minutes", "0.3", "--version", "2", "--bins", "2.4",
                                           "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    lo, hi = locomotion.RUN_SPEEDS[2]
    speeds = [c["speed"] for c in result["clips"]]
    assert speeds and all(lo <= s <= hi for s in speeds)
    rows = result["rows"]
    assert rows["all"]["clips"] == len(speeds) == sum(r["clips"] for k, r in rows.items() if k != "all")
    if "0-2.4" in rows:
        assert rows["0-2.4"]["clips"] == sum(s < 2.4 for s in speeds)
    assert all(0 < c["body_mm"] < 500 for c in result["clips"])
    assert "| all |" in capsys.readouterr().out


def test_failure_demand_sees_a_floating_reference_and_counts_steps_at_the_bound():
    """bench/failure_demand.py: a standing, swaying reference asks for no torque beyond the
    motors and almost no base wrench the soles cannot supply; the same reference lifted
    0.3 m off the floor asks the base for its whole weight. Residuals at 0.95 alpha in the
    last 0.5 s of a failed episode are at the bound there, and only there."""
    import train_helpers
    from conftest import bench_module

    from telegate_jax.motion import kinematics, library

    module = bench_module("failure_demand")
    stand = train_helpers.sway_clip(2.0, "stand")
    lifted = kinematics.make_clip("float", stand.root_pos + np.array([0.0, 0.0, 0.3]), stand.root_quat,
                                  stand.joint_pos, stand.fps, category="walk")
    demand = module.segment_demand(library.build_library([stand, lifted]), alpha=1.0)
    assert demand["over_torque"].tolist() == [0.0, 0.0]
    assert demand["base_force_p95"][0] < 0.05
    np.testing.assert_allclose(demand["base_force_p95"][1], 1.0, atol=0.05)

    calm = np.zeros((100, robot.NUM_JOINTS))
    failing = np.zeros((60, robot.NUM_JOINTS))
    failing[-10:, 4] = -0.95
    shares = module.bound_shares([calm, failing], [None, 59], alpha=1.0)
    assert shares["failures"] == 1 and shares["steps"] == 160
    np.testing.assert_allclose(shares["all"]["at_bound"][4], 10 / 160)
    np.testing.assert_allclose(shares["pre_failure"]["at_bound"][4], 10 / 26)
    assert shares["pre_failure"]["at_bound"][np.arange(robot.NUM_JOINTS) != 4].max() == 0.0
