"""The teleoperation runtime: packets, stream filtering, watchdog, closed loop vs the JAX env, UDP."""

import json
import socket
import threading
import time

import jax
import numpy as np
import pytest
import train_helpers

from telegate_jax import deploy, export, robot
from telegate_jax.envs import observations
from telegate_jax.envs.tracking import TrackingEnv, default_config
from telegate_jax.motion import formats, library
from telegate_jax.stages.runs import load_run
from telegate_jax.teleop import __main__ as teleop_cli
from telegate_jax.teleop import loop, send, source
from telegate_jax.teleop import packet as pk
from telegate_jax.teleop.reference import ReferenceBuilder, ReferenceStream

CLIP_SECONDS = 5.0


@pytest.fixture(scope="module")
def policy_dir(tiny_expert_runs, tmp_path_factory):
    return export.export_run(tiny_expert_runs["walk_run"], tmp_path_factory.mktemp("teleop") / "policy")


@pytest.fixture(scope="module")
def clip():
    return train_helpers.sway_clip(seconds=CLIP_SECONDS)


@pytest.fixture(scope="module")
def clip_file(clip, tmp_path_factory):
    path = tmp_path_factory.mktemp("clips") / "walk_sway.npz"
    formats.write_npz(clip, path)
    return path


def _pose(clip, i):
    return clip.root_pos[i], clip.root_quat[i], clip.joint_pos[i]


# ------------------------------------------------------------------ packets

def test_packet_round_trip_and_every_rejection_reason(clip):
    p, q, j = _pose(clip, 7)
    data = pk.encode(7, 12.5, p, q, j)
    assert len(data) == pk.SIZE == 164 and data[:4] == b"TGRP"
    got = pk.decode(data)
    assert got.seq == 7 and got.stamp == 12.5
    np.testing.assert_allclose(got.joint_pos, j, atol=1e-6)
    np.testing.assert_allclose(got.root_quat, q, atol=1e-6)
    bad_joint = j.copy()
    bad_joint[3] = robot.JOINT_LIMITS[3, 1] + 0.5
    nan_joint = j.copy()
    nan_joint[0] = np.nan
    cases = {
        "size": [data[:-1], data + b"\0", b"", b"x" * 2000],
        "magic": [b"XXXX" + data[4:]],
        "version": [pk.encode(7, 0.0, p, q, j, version=2)],
        "nonfinite": [pk.encode(7, 0.0, p, q, nan_joint), pk.encode(7, np.inf, p, q, j)],
        "quaternion": [pk.encode(7, 0.0, p, 1.1 * q, j), pk.encode(7, 0.0, p, np.zeros(4), j)],
        "root_range": [pk.encode(7, 0.0, [0, 0, 9.0], q, j), pk.encode(7, 0.0, [5e3, 0, 0.8], q, j)],
        "joint_range": [pk.encode(7, 0.0, p, q, bad_joint)],
    }
    assert set(cases) == set(pk.REASONS)
    for reason, datagrams in cases.items():
        for d in datagrams:
            with pytest.raises(pk.PacketError) as exc:
                pk.decode(d)
            assert exc.value.reason == reason
    # slightly off unit norm and inside the joint margin: accepted, quaternion renormalised
    inside = j.copy()
    inside[3] = robot.JOINT_LIMITS[3, 1] + 0.05
    ok = pk.decode(pk.encode(8, 0.0, p, 1.005 * q, inside))
    assert abs(np.linalg.norm(ok.root_quat) - 1.0) < 1e-9


def test_packet_filter_orders_and_counts(clip):
    f = source.PacketFilter(late_s=0.02, restart_after=5)
    enc = lambda s, stamp: pk.encode(s, stamp, *_pose(clip, s % clip.num_frames))  # noqa: E731
    assert f.feed(enc(0, 0.00), 0.001).seq == 0
    assert f.feed(enc(1, 0.02), 0.021).seq == 1
    assert f.feed(enc(1, 0.02), 0.022) is None             # duplicate
    assert f.feed(enc(3, 0.06), 0.061).seq == 3            # seq 2 lost
    assert f.feed(enc(2, 0.04), 0.062) is None             # reordered: older than 3
    assert f.feed(enc(4, 0.08), 0.130).seq == 4            # 49 ms over the 1 ms minimum delay: late
    assert f.feed(b"junk", 0.14) is None
    assert f.feed(enc((1 << 32) - 1, 0.1), 0.15) is None   # far older (wrap-around arithmetic)
    s = f.stats
    assert (s.received, s.accepted, s.duplicate, s.reordered, s.lost, s.late) == (8, 4, 1, 2, 1, 1)
    assert s.invalid["size"] == 1 and s.dropped == 4
    # a restarted sender (seq from 0 again) is a new stream after `restart_after` tries
    got = [f.feed(enc(k, 1.0 + k * 0.02), 1.0 + k * 0.02) for k in range(5)]
    assert got[:3] == [None] * 3 and got[-1] is not None and f.stats.restarts == 1
    assert source.seq_delta(2, (1 << 32) - 1) == 3


# ------------------------------------------------------------------ watchdog and reference

def _frame(clip, i, t):
    p, q, j = _pose(clip, i)
    return source.Frame(seq=i, stamp=t, recv=t, root_pos=p, root_quat=q, joint_pos=j)


def test_stale_stream_holds_then_blends_to_standing_and_resumes_smoothly(clip):
    dt = 0.02
    ws = ReferenceStream(dt, stale_s=0.1, hold_s=0.4, blend_s=1.0, resume_s=0.5)
    assert ws.update(None, 0.0) is None and ws.mode == "waiting"
    out, frame = [], None
    for k in range(250):                                   # frames stop after t = 1.0 s
        t = k * dt
        if t <= 1.0 + 1e-9:
            frame = _frame(clip, k, t)
        out.append((t, ws.update(frame, t)))
    last = _frame(clip, 50, 1.0)
    by_mode = {}
    for t, r in out:
        by_mode.setdefault(r.mode, []).append((t, r))
    assert [m for m in dict.fromkeys(r.mode for _, r in out)] == ["live", "hold", "blend", "stand"]
    assert ws.stale_events == 1
    t_hold = [t for t, _ in by_mode["hold"]]
    assert 1.09 < min(t_hold) < 1.13 and 1.47 < max(t_hold) < 1.51   # stale after 0.1 s, held 0.4 s
    for _, r in by_mode["hold"]:
        np.testing.assert_array_equal(r.pose.joint_pos, last.joint_pos)
        assert not r.joint_vel.any() and not r.lin_vel_w.any()
    assert 2.49 < min(t for t, _ in by_mode["stand"]) < 2.53          # then a 1 s blend
    stand = by_mode["stand"][-1][1]
    np.testing.assert_allclose(stand.pose.joint_pos, robot.DEFAULT_JOINT_POS)
    assert stand.pose.root_pos[2] == pytest.approx(robot.DEFAULT_ROOT_HEIGHT)
    np.testing.assert_allclose(stand.pose.root_quat, [1, 0, 0, 0], atol=1e-9)  # upright, heading kept
    joints = np.array([r.pose.joint_pos for _, r in out])
    assert np.abs(np.diff(joints, axis=0)).max() < 0.05     # the blend never jumps
    # the stream comes back: a ramp to the live frames, then live
    back = []
    for k in range(40):
        t = 5.0 + k * dt
        back.append(ws.update(_frame(clip, 100 + k, t), t))
    assert back[0].mode == "resume" and back[-1].mode == "live"
    steps = np.abs(np.diff([stand.pose.joint_pos] + [r.pose.joint_pos for r in back], axis=0)).max()
    assert steps < 0.1
    np.testing.assert_array_equal(back[-1].pose.joint_pos, clip.joint_pos[139])


def test_streamed_reference_matches_the_library_frames(clip):
    lib = library.build_library([clip])
    want = np.asarray(observations.reference_frames(lib, np.arange(lib.num_frames)))
    src = source.FileSource(clip.root_pos, clip.root_quat, clip.joint_pos)
    ws, builder = ReferenceStream(0.02), ReferenceBuilder()
    got = []
    for i in range(lib.num_frames):
        m, body_pos, _ = builder(ws.update(src.poll(i * 0.02), i * 0.02))
        got.append(m)
        np.testing.assert_allclose(body_pos, clip.body_pos_w[i], atol=1e-5)
    got = np.array(got)
    lay = observations.REF_LAYOUT
    exact = np.r_[slice(*lay["gravity"]), slice(*lay["joint_pos"]), slice(*lay["pelvis_height"]),
                  slice(*lay["feet_height"])]
    np.testing.assert_allclose(got[:, exact], want[:, exact], atol=1e-5)
    # velocities: backward differences of the stream (an independent computation here)
    jv = np.diff(clip.joint_pos, axis=0) * 50.0
    np.testing.assert_allclose(got[1:, slice(*lay["joint_vel"])], jv, atol=1e-4)
    assert not got[0, slice(*lay["joint_vel"])].any()
    # ... which stay within a half-frame lag of the library's central differences
    lag = np.abs(got[2:-1, slice(*lay["joint_vel"])] - want[2:-1, slice(*lay["joint_vel"])]).max()
    assert lag < 0.02


def test_tracking_lag_finds_the_delay_of_a_delayed_copy():
    """A robot that replays the reference 3 ticks late (or 2 early), with noise, has that
    lag; the error at the found shift is the noise's, the unshifted one is larger; too few
    frames for the shifts give None."""
    rng = np.random.default_rng(0)
    t = np.arange(260) * 0.02
    freq, phase = rng.uniform(0.5, 2.0, (14, 3)), rng.uniform(0, 2 * np.pi, (14, 3))
    ref = 0.2 * np.sin(2 * np.pi * freq * t[:, None, None] + phase)
    for shift in (3, -2, 0):
        robot_local = np.roll(ref, shift, axis=0)[20:-20] + rng.normal(0, 1e-3, (220, 14, 3))
        lag, at_lag, unshifted = loop.tracking_lag(robot_local, ref[20:-20], max_shift=10)
        assert lag == shift
        assert at_lag < 2e-3 and at_lag <= unshifted
        assert (unshifted > 5e-3) == (shift != 0)
    assert loop.tracking_lag(ref[:20], ref[:20], max_shift=10) is None


def test_targets_reaching_the_pd_are_clamped_and_filtered(policy_dir):
    meta = json.loads((policy_dir / "policy.json").read_text())
    sim = loop.Simulator(meta)
    a = sim.a
    assert a == pytest.approx(1 - np.exp(-2 * np.pi * 37.5 * meta["control"]["physics_dt"]))
    start = sim.filtered.copy()
    target = robot.JOINT_LIMITS[:, 1] + 1.0                  # beyond every upper limit
    sim.substeps = 1
    sim.step(target)
    hi = robot.JOINT_LIMITS[:, 1]
    np.testing.assert_allclose(sim.filtered, np.minimum(start + a * (target - start), hi))
    for _ in range(100):
        sim.step(target)
    np.testing.assert_allclose(sim.filtered, robot.JOINT_LIMITS[:, 1])


# ------------------------------------------------------------------ closed loop vs the JAX env

def jax_rollout(run, clip, steps):
    """Per-step body error (m) and pelvis height of the policy in TrackingEnv on `clip`: noise,
    randomisation and pushes off, from the clip's first frame, no auto-reset."""
    cfg = default_config()
    cfg.noise_scale, cfg.randomize_scale, cfg.pushes, cfg.auto_reset = 0.0, 0.0, False, False
    env = TrackingEnv(cfg)
    lib = library.build_library([clip])
    env_params = env.default_params(lib)
    dlib = lib.to_device()

    @jax.jit
    def roll(params, norm):
        state = env.reset(env_params, dlib, jax.random.PRNGKey(0), segment=0)

        def body(s, _):
            s = env.step(env_params, dlib, s, run.agent.deterministic(params, norm, s.obs))
            return s, (s.metrics["error/body_pos"], s.data.qpos[2])

        return jax.lax.scan(body, state, None, length=steps)[1]

    err, z = jax.device_get(roll(run.params, run.normalizer))
    return np.asarray(err), np.asarray(z)


def test_file_teleop_tracks_like_the_jax_env(policy_dir, tiny_expert_runs, clip, clip_file):
    """Tolerance: per step the two differ by MJX (float32) vs MuJoCo (float64) numerics,
    the 37.5 Hz target filter (teleop only), backward vs central reference velocities
    and the start at rest vs at the reference velocity. The tiny policy cannot balance,
    so both robots fall. The body errors are compared while both pelvises are above
    0.3 m: on the floor the limbs' contacts make small differences grow (measured: 0.9 mm
    on the mean body error, 1.1 mm RMS and 2.1 mm at most over the first 60 steps, then
    up to 10 mm apart lying down), while the same loop with the policy's actions zeroed
    differs from the env by 38 mm, 42 mm and 62 mm over those steps. The bounds 3 mm and
    5 mm separate them. The pelvis height is compared over the whole run: 1.7 cm at most
    (it drops at ~3 m/s: a few ms of timing), 31 cm with zeroed actions; bound 8 cm."""
    policy = deploy.load_policy(policy_dir)
    t0 = time.perf_counter()
    tl = loop.TeleopLoop(policy, source.FileSource.from_file(clip_file), loop.LoopConfig(live_every=0))
    report = tl.run()
    assert time.perf_counter() - t0 < 30
    steps = clip.num_frames - 1
    assert report["ticks"] == clip.num_frames and report["tracking"]["ticks"] == steps
    assert report["stream"]["accepted"] == clip.num_frames and report["stream"]["dropped"] == 0
    assert report["experts"] == {"walk_run": 1.0} and report["final_mode"] == "live"
    err_t, z_t = np.array(tl.log["error"]), np.array(tl.log["root_height"])
    err_j, z_j = jax_rollout(load_run(tiny_expert_runs["walk_run"]), clip, steps)
    assert report["tracking"]["body_pos_mm"]["mean"] == pytest.approx(err_t.mean() * 1e3)
    standing = np.flatnonzero((z_t < 0.3) | (z_j < 0.3))
    w = int(standing[0]) if standing.size else steps
    assert w >= 40, w                       # enough of the run before the robots lie down
    assert abs(err_t[:w].mean() - err_j[:w].mean()) < 3e-3, (err_t[:w].mean(), err_j[:w].mean())
    assert np.sqrt(np.mean((err_t[:w] - err_j[:w]) ** 2)) < 5e-3
    assert np.abs(z_t - z_j).max() < 0.08   # the same motion of the pelvis (here: a fall)


# ------------------------------------------------------------------ UDP end to end

def _junk(rng, n):
    out = []
    for _ in range(n):
        d = rng.bytes(int(rng.integers(0, 300)))
        if d[:4] == pk.MAGIC:
            d = b"X" + d[1:]
        out.append(d)
    return out


def test_udp_end_to_end_survives_bad_input_and_counts_it(policy_dir, clip):
    policy = deploy.load_policy(policy_dir)
    src = source.UdpSource("127.0.0.1", 0)
    addr = src.address
    rng = np.random.default_rng(0)
    junk = _junk(rng, 10_000)
    p, q, j = _pose(clip, 0)
    bad_joint = j.copy()
    bad_joint[0] = 10.0
    malformed = [b"XXXX" + pk.encode(0, 0, p, q, j)[4:], pk.encode(0, 0, p, q, j, version=9),
                 pk.encode(0, 0, p, q, j * np.nan), pk.encode(0, 0, p, 2 * q, j),
                 pk.encode(0, 0, [0, 0, 50.0], q, j), pk.encode(0, 0, p, q, bad_joint),
                 b"\x01" * 10, pk.encode(0, 0, p, q, j) + b"\0" * 2000]
    n_frames = 100
    done = threading.Event()

    def wait_drained(expected, timeout=2.0):
        end = time.monotonic() + timeout
        while src.filter.stats.received < expected and time.monotonic() < end:
            time.sleep(0.001)

    def sender():
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sent, start = 0, time.monotonic()

        def put(d):
            nonlocal sent
            sock.sendto(d, addr)
            sent += 1

        for i in range(n_frames):
            time.sleep(max(0.0, start + i * 0.02 - time.monotonic()))
            frame = pk.encode(i, time.time(), *_pose(clip, i))
            if i == 31:
                continue                                   # already sent, ahead of 30
            if i == 30:
                put(pk.encode(31, time.time(), *_pose(clip, 31)))
            if i == 60:
                frame = pk.encode(i, time.time() - 0.5, *_pose(clip, i))   # arrives 0.5 s late
            put(frame)
            if i == 20:
                put(frame)                                 # duplicate
            if i == 10:
                for d in malformed:
                    put(d)
            if 40 <= i < 60:                               # 10 000 junk datagrams over 0.4 s
                for d in junk[(i - 40) * 500:(i - 39) * 500]:
                    put(d)
            wait_drained(sent)                             # no kernel buffer overflow
        sock.close()
        done.set()

    th = threading.Thread(target=sender, daemon=True)
    tl = loop.TeleopLoop(policy, src, loop.LoopConfig(duration=5.0, live_every=0))
    th.start()
    report = tl.run()
    th.join(timeout=5)
    assert done.is_set()
    assert report["ticks"] == 250 and report["realtime"]
    s = report["stream"]
    sizes = [len(d) for d in junk]
    expect_size = sum(n != pk.SIZE for n in sizes) + 2
    expect_magic = sum(n == pk.SIZE for n in sizes) + 1
    assert s["received"] == n_frames + 1 + len(malformed) + len(junk)
    assert s["invalid"] == {"size": expect_size, "magic": expect_magic, "version": 1, "nonfinite": 1,
                            "quaternion": 1, "root_range": 1, "joint_range": 1}
    assert (s["accepted"], s["duplicate"], s["reordered"], s["lost"]) == (n_frames - 1, 1, 1, 1)
    assert s["dropped"] == len(malformed) + len(junk) + 2
    assert s["late"] >= 1                                  # the injected one (loaded CPUs add more)
    assert s["stale_events"] >= 1 and report["final_mode"] == "stand"
    assert {"live", "hold", "blend", "stand"} <= set(report["modes"])
    assert np.isfinite(report["tracking"]["body_pos_mm"]["mean"])
    # within two 20 ms ticks: `make test` runs this beside the core tests' XLA compiles on
    # two cores, which starve it (25.6 ms seen; unloaded a step is ~1.3 ms, bench/README §5)
    assert report["latency_ms"]["p50"] < 40


def test_sender_streams_a_clip_that_the_receiver_accepts(clip):
    src = source.UdpSource("127.0.0.1", 0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        n = send.send_clip(sock, src.address, clip.root_pos, clip.root_quat, clip.joint_pos, rate=100.0,
                           seconds=0.3)
        end = time.monotonic() + 2.0
        while src.stats()["received"] < n and time.monotonic() < end:
            time.sleep(0.005)
        st = src.stats()
    finally:
        sock.close()
        src.close()
    assert n == 31 and st["accepted"] == n and st["dropped"] == 0
    # 100 Hz from a 50 Hz clip: every frame twice, in order
    frames = [k for _, _, (_, _, jp) in send.clip_packets(clip.root_pos, clip.root_quat, clip.joint_pos,
                                                          50.0, 100.0, 0.1)
              for k in [int(np.flatnonzero((clip.joint_pos == jp).all(1))[0])]]
    assert frames == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 5]


def test_udp_refuses_a_non_loopback_bind_unless_allowed():
    with pytest.raises(ValueError, match="loopback"):
        source.UdpSource("8.8.8.8", 0)
    with pytest.raises(ValueError, match="udp://HOST:PORT"):
        source.parse_source("udp://nohost")


# ------------------------------------------------------------------ CLI

def test_teleop_cli_runs_and_reports(policy_dir, clip_file, tmp_path, capsys):
    out = tmp_path / "report.json"
    rc = teleop_cli.main(["--policy", str(policy_dir), "--source", f"file:{clip_file}", "--duration", "1.0",
                          "--report", str(out)])
    assert rc == 0
    text = capsys.readouterr()
    assert "latency" in text.out and "tracking error" in text.out and "t    1.0s" in text.err
    report = json.loads(out.read_text())
    assert report["ticks"] == 50 and report["stream"]["accepted"] == 50
    assert teleop_cli.main(["--policy", str(tmp_path / "missing"), "--source", f"file:{clip_file}"]) == 2
    assert "missing: not a folder" in capsys.readouterr().err


def test_render_writes_a_video_or_says_why_not(policy_dir, clip_file, tmp_path, capsys, monkeypatch):
    from telegate_jax import render

    out = tmp_path / "run.mp4"
    args = ["--policy", str(policy_dir), "--source", f"file:{clip_file}", "--duration", "0.2", "--quiet",
            "--render", str(out)]
    rc = teleop_cli.main(args)
    err = capsys.readouterr().err
    if rc == 2 and "render" in err:
        pytest.skip(f"no offscreen rendering here: {err.strip()[-200:]}")
    assert rc == 0 and out.stat().st_size > 1000

    def broken(*a, **k):
        raise render.RenderError("writing video needs imageio (pip install imageio imageio-ffmpeg)")

    monkeypatch.setattr(render, "write_video", broken)
    assert teleop_cli.main(args) == 2
    assert "--render: writing video needs imageio" in capsys.readouterr().err
