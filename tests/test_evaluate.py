"""Evaluation: the metric functions against known truth, the rollout's bookkeeping, the CLI
and its report (table, plots), switching statistics of gated agents."""

import dataclasses
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import train_helpers
from flax import struct

from telegate_jax import evaluate, robot
from telegate_jax.envs import terminations
from telegate_jax.envs.frames import reference_state
from telegate_jax.envs.tracking import TrackingEnv
from telegate_jax.evaluate import cli as eval_cli
from telegate_jax.motion import kinematics, library
from telegate_jax.stages import runs

# ---------------------------------------------------------------- pure metric functions

def _moving_clip(seconds=2.0):
    """Walking forward while turning, arms and waist moving: every metric has work to do."""
    fps = 50.0
    T = int(round(seconds * fps)) + 1
    t = np.arange(T) / fps
    joints = np.tile(robot.DEFAULT_JOINT_POS, (T, 1))
    for j in robot.ARM_JOINTS:
        joints[:, j] += 0.3 * np.sin(1.5 * t + j)
    joints[:, robot.WAIST_JOINTS[0]] += 0.2 * np.sin(t)
    yaw = 0.4 * t
    quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], -1)
    pos = np.stack([0.5 * t, 0.1 * t, robot.DEFAULT_ROOT_HEIGHT + 0.02 * np.sin(3 * t)], -1)
    return kinematics.make_clip("walk_turn", pos, quat, joints, fps, category="walk")


@struct.dataclass
class _Data:
    """The MjData fields `TrackingEnv.robot_state` reads, stacked over frames."""
    qpos: jax.Array
    qvel: jax.Array
    xpos: jax.Array
    xquat: jax.Array
    cvel: jax.Array
    subtree_com: jax.Array


def _kinematic_playback(lib):
    """The reference played kinematically through CPU MuJoCo: qpos/qvel from the library,
    body states from MuJoCo's own forward pass (not the library's FK tables)."""
    m = mujoco.MjModel.from_xml_path(str(robot.scene_xml()))
    d = mujoco.MjData(m)
    rows = {k: [] for k in _Data.__dataclass_fields__}
    ang_b = np.zeros(3)
    for f in range(lib.num_frames):
        d.qpos[:] = np.concatenate([lib.root_pos[f], lib.root_quat[f], lib.joint_pos[f]])
        q_inv = np.asarray(lib.root_quat[f], float) * [1, -1, -1, -1]
        # the free joint's angular velocity is in the body frame
        mujoco.mju_rotVecQuat(ang_b, np.asarray(lib.body_ang_vel_w[f, 0], float), q_inv)
        d.qvel[:] = np.concatenate([lib.body_lin_vel_w[f, 0], ang_b, lib.joint_vel[f]])
        mujoco.mj_forward(m, d)
        for k in rows:
            rows[k].append(np.array(getattr(d, k)))
    return _Data(**{k: jnp.asarray(np.stack(v), jnp.float32) for k, v in rows.items()})


def _stats_of_playback(robot_s, lib, frames, dt=0.02):
    ref_s = jax.vmap(reference_state, in_axes=(None, 0))(lib, frames)
    err = jax.vmap(evaluate.frame_errors)(robot_s, ref_s)
    qpos = jnp.concatenate([robot_s.body_pos[:, 0], robot_s.body_quat[:, 0], robot_s.joint_pos], -1)
    fail = jax.vmap(terminations.failure)(robot_s, ref_s, qpos, robot_s.joint_vel)
    terminated = fail["body"] | fail["shoulder"] | fail["nan"]
    truncated = frames >= frames[-1]
    return err, evaluate.segment_stats(err, terminated, truncated)


def _np(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def test_kinematic_reference_playback_scores_zero_error_and_full_success():
    lib = library.build_library([_moving_clip()])
    data = _kinematic_playback(lib)
    lib = lib.to_device()
    robot_s = jax.vmap(TrackingEnv.robot_state)(data)
    frames = jnp.arange(1, lib.num_frames)     # the frames reached after each control step
    robot_s = jax.tree_util.tree_map(lambda x: x[1:], robot_s)
    err, stats = _stats_of_playback(robot_s, lib, frames)
    assert float(jnp.max(err["mpjpe"])) < 1e-5    # m: MuJoCo FK vs the library's FK, float32
    assert float(jnp.max(err["mpjae"])) == 0.0
    assert float(jnp.max(err["plve"])) < 1e-5     # m/frame
    # the pelvis really moves in its own frame: a frozen robot would show it
    still = robot_s.replace(body_lin_vel=jnp.zeros_like(robot_s.body_lin_vel))
    ref_s = jax.vmap(reference_state, in_axes=(None, 0))(lib, frames)
    assert float(jnp.mean(jax.vmap(evaluate.frame_errors)(still, ref_s)["plve"])) > 0.005
    summary = evaluate.summarize(_np({k: v[None] for k, v in stats.items()}), [0], ["walk"])
    o = summary["overall"]
    assert o["sr"]["mean"] == 1.0
    assert int(stats["frames"]) == lib.num_frames - 1
    for which in ("success", "all"):
        assert o[which]["mpjpe"]["mean"] < 0.01       # mm
        assert o[which]["mpjae"]["mean"] == 0.0
        assert o[which]["plve"]["mean"] < 0.01        # mm/frame
    assert o["sr_vs_threshold"]["mean"] == [1.0] * len(evaluate.THRESHOLDS)
    assert set(summary["categories"]) == {"walk"}


@pytest.fixture(scope="module")
def ref_state():
    lib = library.build_library([_moving_clip(0.5)]).to_device()
    return reference_state(lib, 10)


def test_constant_joint_offset_gives_offset_over_29(ref_state):
    knee = robot.joint_index("left_knee_joint")
    offset = ref_state.replace(joint_pos=ref_state.joint_pos.at[knee].add(0.1))
    e = evaluate.frame_errors(offset, ref_state)
    assert float(e["mpjae"]) == pytest.approx(0.1 / 29, rel=1e-5)
    assert float(e["mpjpe"]) == 0.0 and float(e["plve"]) == 0.0   # bodies untouched


def test_body_and_velocity_errors_use_the_pelvis_frame(ref_state):
    # a world-frame shift of the whole robot, or of the pelvis velocity's frame, is no error
    shifted = ref_state.replace(body_pos=ref_state.body_pos + jnp.array([3.0, -1.0, 0.2]))
    assert float(evaluate.frame_errors(shifted, ref_state)["mpjpe"]) < 1e-6
    # one tracked body 13 mm off: 13 tracked bodies besides the pelvis -> 1 mm
    wrist = robot.body_index("left_wrist_yaw_link")
    moved = ref_state.replace(body_pos=ref_state.body_pos.at[wrist, 2].add(0.013))
    e = evaluate.frame_errors(moved, ref_state)
    assert float(e["mpjpe"]) == pytest.approx(0.013 / 13, rel=1e-3)
    assert float(e["body_max"]) == pytest.approx(0.013, rel=1e-3)
    # an untracked body does not count
    untracked = robot.body_index("left_hip_pitch_link")
    assert untracked not in robot.TRACKED_BODIES
    e = evaluate.frame_errors(ref_state.replace(body_pos=ref_state.body_pos.at[untracked, 2].add(0.1)),
                              ref_state)
    assert float(e["mpjpe"]) == 0.0
    # pelvis 0.5 m/s too fast (any direction): 0.5 * 0.02 s = 10 mm/frame
    fast = ref_state.replace(body_lin_vel=ref_state.body_lin_vel.at[0].add(jnp.array([0.3, 0.4, 0.0])))
    assert float(evaluate.frame_errors(fast, ref_state)["plve"]) == pytest.approx(0.01, rel=1e-4)


def _steps(T, value=0.01):
    return {k: jnp.full(T, value) for k in ("mpjpe", "mpjae", "plve", "body_max")}


def test_terminated_segment_counts_as_failure():
    T = 20
    err = _steps(T)
    err = {k: v.at[5:].set(jnp.nan) for k, v in err.items()}          # NaN from the fall on
    term = jnp.zeros(T, bool).at[5].set(True).at[9].set(True)         # later flags are ignored
    failed = evaluate.segment_stats(err, term, jnp.zeros(T, bool))
    assert bool(failed["failed"]) and int(failed["frames"]) == 5 and int(failed["steps"]) == 6
    assert np.isfinite(float(failed["sum_mpjpe"]))
    good_err = _steps(T, 0.02)
    ok = evaluate.segment_stats(good_err, jnp.zeros(T, bool), jnp.zeros(T, bool).at[14].set(True))
    assert not bool(ok["failed"]) and int(ok["frames"]) == 15
    stats = _np({k: jnp.stack([failed[k], ok[k]]) for k in ok})
    o = evaluate.summarize(stats, [0, 0], ["walk", "jump"])
    assert o["overall"]["sr"]["mean"] == 0.5
    assert o["categories"]["walk"]["sr"]["mean"] == 0.0
    assert o["categories"]["jump"]["sr"]["mean"] == 1.0
    assert o["overall"]["success"]["mpjpe"]["mean"] == pytest.approx(20.0)       # mm: only the good one
    assert o["overall"]["all"]["mpjpe"]["mean"] == pytest.approx((5 * 10 + 15 * 20) / 20)
    assert np.isnan(o["categories"]["walk"]["success"]["mpjpe"]["mean"])        # no success: no value


def test_sr_versus_threshold_is_monotone_and_ends_at_sr():
    assert evaluate.sr_vs_threshold([False, False, True], [0.12, 0.3, 0.45], (0.1, 0.15, 0.3, 0.5)) == \
        [0.0, pytest.approx(1 / 3), pytest.approx(2 / 3), pytest.approx(2 / 3)]
    rng = np.random.default_rng(0)
    failed = rng.random(200) < 0.2
    body_max = np.where(failed, rng.random(200), 0.5 * rng.random(200))  # survivors stay <= 0.5 m
    curve = evaluate.sr_vs_threshold(failed, body_max)
    assert all(a <= b for a, b in zip(curve, curve[1:]))
    assert curve[-1] == pytest.approx(np.mean(~failed))
    assert curve[0] < curve[-1]


def test_mean_and_std_over_seeds():
    T = 10
    ok = evaluate.segment_stats(_steps(T), jnp.zeros(T, bool), jnp.zeros(T, bool).at[-1].set(True))
    bad = evaluate.segment_stats(_steps(T), jnp.zeros(T, bool).at[0].set(True), jnp.zeros(T, bool))
    stats = _np({k: jnp.stack([ok[k], ok[k], ok[k], bad[k]]) for k in ok})
    o = evaluate.summarize(stats, [0, 0, 1, 1], ["walk"] * 4)["overall"]
    assert o["sr"] == {"mean": 0.75, "std": 0.25}


def test_switching_statistics_split_steps_at_expert_changes():
    T = 6
    choice = jnp.array([0, 0, 1, 1, 0, 1])
    dq = jnp.array([50.0, 1.0, 5.0, 1.0, 7.0, 99.0])   # step 0 (from the reference) never counts
    term = jnp.zeros(T, bool).at[4].set(True)            # step 5 is after the failure
    s = evaluate.segment_stats(_steps(T), term, jnp.zeros(T, bool), dq_deg=dq, choice=choice, num_experts=3)
    assert int(s["switch_n"]) == 2 and float(s["switch_sum"]) == 12.0
    assert int(s["other_n"]) == 2 and float(s["other_sum"]) == 2.0
    np.testing.assert_array_equal(s["expert_steps"], [3.0, 2.0, 0.0])
    sw = evaluate.seed_metrics(_np({k: v[None] for k, v in s.items()}), [True])["switching"]
    assert sw["at_switch"] == 6.0 and sw["elsewhere"] == 1.0


# ---------------------------------------------------------------- rollouts and the CLI

SEEDS = 2   # every rollout below: 2 segments x 2 seeds = one chunk of 4 envs, one compile per agent


SHORT_S = 0.6   # the dance segment: even a zero-action policy stands this long (about 1 s)


def eval_library():
    """A 3 s walk clip, which the tiny experts do not finish (they fall after about 1 s),
    and a 0.6 s dance clip, which they do: failures and successes in one small batch."""
    walk = train_helpers.sway_clip(3.0, name="walk_sway")
    short = train_helpers.sway_clip(SHORT_S, name="dance_short")
    dance = kinematics.make_clip("dance_short", short.root_pos, short.root_quat,
                                 short.joint_pos[::-1].copy(), short.fps, category="dance")
    return library.build_library([walk, dance])


@pytest.fixture(scope="module")
def motions(tmp_path_factory):
    path = tmp_path_factory.mktemp("motions") / "walk_dance.npz"
    lib = eval_library()
    library.save(lib, path)
    return path, lib


@pytest.fixture(scope="module")
def smoke_report(tiny_expert_runs, motions, tmp_path_factory, session_compiled):
    out = tmp_path_factory.mktemp("report") / "experts"
    rc = eval_cli.main(["--run", str(tiny_expert_runs["walk_run"]),
                        "--run", str(tiny_expert_runs["dance_fight"]),
                        "--motions", str(motions[0]), "--seeds", str(SEEDS), "--out", str(out)],
                       compiled=session_compiled)
    assert rc == 0
    return out, json.loads((out / "metrics.json").read_text())


def test_cli_writes_metrics_table_and_plots(smoke_report):
    out, doc = smoke_report
    import matplotlib.image as mpimg

    # two runs with a VAE prior: one prediction figure each
    for name in ("sr_vs_threshold.png", "vae_prediction_walk_run.png", "vae_prediction_dance_fight.png"):
        img = mpimg.imread(out / name)
        assert img.ndim == 3 and img.shape[0] > 100 and img[..., :3].std() > 0.01   # not blank
    assert not (out / "switching.png").exists()                 # experts are not gated
    assert "switching" not in doc["runs"]["walk_run"]["overall"]
    assert set(doc["runs"]) == {"walk_run", "dance_fight"}
    table = (out / "table.md").read_text()
    for text in ("| Method | SR ↑ | E_plve (mm/frame) ↓ | E_mpjpe (mm) ↓ | E_mpjae (rad) ↓ |",
                 "| walk_run |", "| dance_fight |", "| Walk |", "| Dance |", "| **Overall** |",
                 "VAE prediction"):
        assert text in table
    for name, r in doc["runs"].items():
        o = r["overall"]
        assert 0.0 <= o["sr"]["mean"] <= 1.0
        curve = o["sr_vs_threshold"]["mean"]
        assert all(a <= b + 1e-12 for a, b in zip(curve, curve[1:])), name
        assert curve[-1] == pytest.approx(o["sr"]["mean"])      # 0.5 m is the env's own rule
        assert o["all"]["mpjpe"]["mean"] > 0 and o["all"]["mpjae"]["mean"] > 0
        assert o["all"]["mpjpe"]["std"] > 0                       # seeds change noise and randomisation
        assert set(r["categories"]) == {"walk", "dance"}
        assert len(r["segments"]) == 2 and r["meta"]["envs"] == 2 * SEEDS
        assert r["meta"]["prior"] and not r["meta"]["gated"]
        assert len(o["vae"]["pelvis_height_mm"]["mean"]) == 3
        walk, dance = r["segments"]
        assert walk["category"] == "walk" and 0 < walk["survived_s"] < 3.0 and walk["sr"] == 0.0
        assert dance["sr"] == 1.0 and dance["survived_s"] == pytest.approx(SHORT_S)
        assert o["sr"]["mean"] == 0.5 and r["categories"]["dance"]["sr"]["mean"] == 1.0
        # errors on successful segments are the dance segment's alone
        cats = r["categories"]
        assert cats["dance"]["success"]["mpjpe"]["mean"] == pytest.approx(o["success"]["mpjpe"]["mean"])
        assert cats["walk"]["success"]["mpjpe"]["mean"] is None   # no success: no value
        assert 0 < o["success"]["mpjpe"]["mean"] < 500
    assert doc["protocol"]["seeds"] == SEEDS and doc["protocol"]["pushes"] is False


def test_rollout_stats_are_consistent_and_reproducible(tiny_expert_runs, motions, session_compiled):
    run = runs.load_run(tiny_expert_runs["walk_run"])
    lib = motions[1]
    settings = evaluate.Settings(seeds=SEEDS)
    a = evaluate.evaluate_run(run, lib, settings, compiled=session_compiled, progress=False)
    b = evaluate.evaluate_run(run, lib, settings, compiled=session_compiled, progress=False)
    for k in a["stats"]:
        np.testing.assert_array_equal(a["stats"][k], b["stats"][k])
    s = a["stats"]
    assert (s["frames"] <= s["steps"]).all() and (s["steps"] <= a["meta"]["steps"]).all()
    # a failed segment ran one step past its last counted frame; a survivor to its end
    np.testing.assert_array_equal(s["steps"] - s["frames"], s["failed"].astype(int))
    assert s["failed"].any() and (~s["failed"]).any()
    assert (s["steps"][~s["failed"]] == lib.seg_length[a["seg_ids"][~s["failed"]]] - 1).all()
    # a threshold no robot can meet: every segment fails at once, no frame counts
    strict = evaluate.evaluate_run(run, lib, settings, compiled=session_compiled, progress=False,
                                   env_overrides={"body_threshold": 1e-5})
    assert strict["stats"]["failed"].all() and (strict["stats"]["frames"] == 0).all()
    assert strict["summary"]["overall"]["sr"]["mean"] == 0.0


# ---------------------------------------------------------------- gated agents

SWITCH_JOINT = robot.joint_index("left_shoulder_pitch_joint")
BIN_SCALE = 20.0      # experts alternate every 0.05 rad of the reference's shoulder pitch
OFFSET = 0.1          # rad added to every joint's action by expert 1


def scheduled_choice(ref_joint_pos):
    """The stand-in gate's rule, on the (clean) reference joint position in m_t."""
    d = jnp.float32(robot.DEFAULT_JOINT_POS[SWITCH_JOINT])
    return (jnp.floor((ref_joint_pos - d) * BIN_SCALE).astype(jnp.int32) % 2)


class ScheduledGate:
    """A stand-in gated agent: expert 0 is a tiny trained expert, expert 1 the same policy
    with OFFSET on every joint; the expert in use follows a known schedule of the
    reference, so switch counts, expert use and the jump at switches are known."""

    num_experts = 2
    gated = True
    use_vae = False

    def __init__(self, expert):
        self.expert = expert

    def choice(self, params, norm, obs):
        return scheduled_choice(obs.ref[..., 9 + SWITCH_JOINT])

    def deterministic(self, params, norm, obs):
        a = self.expert.deterministic(params, norm, obs)
        return a + OFFSET * self.choice(params, norm, obs)[..., None].astype(a.dtype)


def test_switching_statistics_of_a_scheduled_gate(tiny_expert_runs, motions, session_compiled, tmp_path):
    lib = motions[1]
    base = runs.load_run(tiny_expert_runs["walk_run"])
    run = dataclasses.replace(base, agent=ScheduledGate(base.agent), run_dir=tmp_path / "scheduled")
    res = evaluate.evaluate_run(run, lib, evaluate.Settings(seeds=SEEDS), compiled=session_compiled,
                                progress=False)
    s, seg_ids = res["stats"], res["seg_ids"]
    assert res["meta"]["gated"] and not res["meta"]["prior"]
    q_ref = np.asarray(lib.joint_pos)[:, SWITCH_JOINT]
    expected_switches, expected_use = [], np.zeros(2)
    for e, seg in enumerate(seg_ids):
        steps = int(s["steps"][e])
        frames = int(lib.seg_start[seg]) + np.arange(steps)
        ch = np.asarray(scheduled_choice(jnp.asarray(q_ref[frames])))
        expected_switches.append(int(np.sum(ch[1:] != ch[:-1])))
        expected_use += np.bincount(ch, minlength=2)
    np.testing.assert_array_equal(s["switch_n"], expected_switches)
    assert sum(expected_switches) >= 4                      # the schedule does switch
    o = res["summary"]["overall"]
    np.testing.assert_allclose(np.sum(s["expert_steps"], 0), expected_use)
    # every switch adds (or removes) OFFSET on all 29 joints to the applied target
    jump = np.degrees(OFFSET)
    assert o["switching"]["at_switch"]["mean"] - o["switching"]["elsewhere"]["mean"] == \
        pytest.approx(jump, abs=0.3 * jump)
    trace = res["traces"]["switching"]
    assert trace is not None and trace["choice"].shape[0] == res["meta"]["steps"]
    # the traced segment is the seed-0 segment with the most switches
    first = res["seeds"] == 0
    traced = np.flatnonzero(first & (seg_ids == trace["segment"]))[0]
    assert s["switch_n"][traced] == s["switch_n"][first].max()


@pytest.fixture(scope="module")
def tiny_gate_run(tiny_expert_runs, tmp_path_factory, session_compiled):
    """A real gated run over the two tiny experts, trained 2 updates (as tests/test_gate.py)."""
    from telegate_jax.ppo import runner
    from telegate_jax.stages import gate

    cfg = gate.gate_config()
    base = train_helpers.tiny_config()
    for k in ("num_envs", "unroll_length", "num_minibatches", "update_epochs", "checkpoint_every",
              "tensorboard"):
        cfg[k] = base[k]
    cfg.num_updates = 2
    cfg.experts = ",".join(str(tiny_expert_runs[g]) for g in train_helpers.EXPERT_GROUPS)
    gate.resolve_config(cfg)
    path = tmp_path_factory.mktemp("gate") / "gate"
    runner.run(cfg, TrackingEnv(cfg.env), runs.make_agent(cfg), train_helpers.two_group_library(), path,
               quiet=True, compiled=session_compiled)
    return path


def test_cli_on_a_gated_run_reports_switching(tiny_gate_run, motions, tmp_path, session_compiled):
    out = tmp_path / "gated"
    rc = eval_cli.main(["--run", str(tiny_gate_run), "--motions", str(motions[0]), "--seeds", str(SEEDS),
                        "--out", str(out)], compiled=session_compiled)
    assert rc == 0
    doc = json.loads((out / "metrics.json").read_text())
    g = doc["runs"]["gate"]
    assert g["meta"]["gated"] and g["meta"]["num_experts"] == 2
    use = g["overall"]["expert_use"]["mean"]
    assert len(use) == 2 and sum(use) == pytest.approx(1.0)
    sw = g["overall"]["switching"]
    assert sw["steps"]["mean"] > 0 and sw["elsewhere"]["mean"] is not None
    assert not g["meta"]["prior"] and not (out / "vae_prediction.png").exists()  # the gate has no prior
    for name in ("switching.png", "sr_vs_threshold.png"):
        assert (out / name).stat().st_size > 10_000
    assert "Switching smoothness" in (out / "table.md").read_text()


# ---------------------------------------------------------------- errors

def _main_error(capsys, argv):
    rc = eval_cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err[-1] if err else ""


def test_cli_errors_are_one_line_and_exit_2(tmp_path, capsys, tiny_expert_runs, motions):
    run = str(tiny_expert_runs["walk_run"])
    rc, line = _main_error(capsys, ["--run", str(tmp_path / "nope"), "--motions", str(motions[0])])
    assert rc == 2 and "nope" in line and "no such run folder" in line
    (tmp_path / "empty").mkdir()
    rc, line = _main_error(capsys, ["--run", str(tmp_path / "empty"), "--motions", str(motions[0])])
    assert rc == 2 and "config.json" in line
    rc, line = _main_error(capsys, ["--run", run, "--motions", str(tmp_path / "missing.csv")])
    assert rc == 2 and "missing.csv" in line
    bad = tmp_path / "walk_bad.csv"
    bad.write_text("not,a,motion\n1,2\n")
    rc, line = _main_error(capsys, ["--run", run, "--motions", str(bad), "--fps", "30"])
    assert rc == 2 and "walk_bad.csv" in line
    for flags, word in ((["--seeds", "0"], "--seeds"), (["--noise-scale", "-1"], "--noise-scale"),
                        (["--batch", "0"], "--batch"), (["--limit", "0"], "--limit")):
        rc, line = _main_error(capsys, ["--run", run, "--motions", str(motions[0])] + flags)
        assert rc == 2 and word in line, line
    with pytest.raises(SystemExit) as exc:
        eval_cli.main(["--run", run, "--seeds", "many"])
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_synth_version_scores_a_run_on_that_generators_library(monkeypatch, tmp_path):
    """`--synth-version N` evaluates on version N of the synthetic library, with the run's
    minutes, seed and groups, whatever motions the run trained on; with --motions it is
    refused."""
    from telegate_jax.stages import expert

    asked = []
    monkeypatch.setattr(library, "default_library",
                        lambda **kw: asked.append(kw) or train_helpers.tiny_library())
    cfg = expert.expert_config(groups=("walk_run",))
    cfg.synth_minutes, cfg.synth_seed = 3.0, 5
    real = tmp_path / "clips"
    real.mkdir()
    cfg.motions = str(real)                  # trained on real motions that are here
    run = dataclasses.make_dataclass("Run", ["cfg"])(cfg)
    _, label = eval_cli._library([run], None, None, synth_version=2)
    _, label_1 = eval_cli._library([run], None, None, synth_version=1)
    assert [(kw["version"], kw["minutes"], kw["seed"]) for kw in asked] == [(2, 3.0, 5), (1, 3.0, 5)]
    assert "generator v2" in label and "groups walk_run" in label and "generator v1" in label_1
    assert cfg.motions == str(real) and cfg.synth_version == 1   # the run's config untouched
    with pytest.raises(eval_cli.EvaluationError, match="--synth-version"):
        eval_cli._library([run], [str(real)], None, synth_version=2)


def test_cli_subprocess_exit_code(tmp_path):
    p = subprocess.run([sys.executable, "-m", "telegate_jax.evaluate", "--run", str(tmp_path / "absent")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines()[-1] == f"error: {tmp_path / 'absent'}: no such run folder"


def test_limit_segments_spreads_over_categories():
    clips = [train_helpers.sway_clip(seconds=25.0, name="walk_long"), train_helpers.sway_clip(name="walk_b")]
    clips.append(kinematics.make_clip("jump_a", clips[1].root_pos, clips[1].root_quat, clips[1].joint_pos,
                                      50.0, category="jump"))
    lib = library.build_library(clips)
    walk = np.flatnonzero(np.asarray(lib.seg_category) == robot.category_index("walk"))
    assert len(walk) >= 4
    picked = evaluate.limit_segments(lib, 2)
    cats = np.asarray(lib.seg_category)[picked]
    assert (cats == robot.category_index("walk")).sum() == 2
    assert (cats == robot.category_index("jump")).sum() == 1
    assert picked[0] == walk[0] and walk[-1] in picked
    np.testing.assert_array_equal(evaluate.limit_segments(lib, None), np.arange(lib.num_segments))
    firsts = evaluate.first_segment_per_category(lib, picked[1:])     # the VAE plot's clips
    assert list(firsts) == ["walk", "jump"] and firsts["walk"] == picked[1]


def test_a_segment_longer_than_the_training_time_limit_is_evaluated_to_its_end():
    """Success means surviving the whole segment: the evaluation env's time limit covers
    the library's longest segment, so truncation does not end it early as a success."""
    from telegate_jax.evaluate.rollout import eval_env, num_steps_for
    from telegate_jax.stages import expert

    long_lib = library.build_library([train_helpers.sway_clip(14.0)], segment_seconds=12.0)
    assert int(long_lib.seg_length.max()) == 601
    cfg = expert.expert_config()
    assert cfg.env.max_episode_steps == 500                        # the training episodes' limit
    env = eval_env(cfg, None, long_lib)
    assert env.max_episode_steps == 600 and num_steps_for(long_lib, env.max_episode_steps) == 600
    short_lib = library.build_library([train_helpers.sway_clip(3.0)])
    assert eval_env(cfg, None, short_lib).max_episode_steps == 500  # shorter segments: unchanged
