"""Training: exact resume, data parallelism, learning, the CLI."""

import csv
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
import train_helpers

from telegate_jax.envs.tracking import TrackingEnv
from telegate_jax.ppo import runner
from telegate_jax.stages import expert

HERE = Path(__file__).parent


@pytest.fixture(scope="module")
def setup():
    cfg = train_helpers.tiny_config()
    return cfg, TrackingEnv(cfg.env), expert.make_agent(cfg), train_helpers.tiny_library()


@pytest.fixture(scope="module")
def compiled():
    return {}  # one compiled update shared by the runs below


def _leaves(ts):
    return jax.tree_util.tree_leaves(jax.device_get((ts.params, ts.opt_state, ts.normalizer,
                                                     ts.curriculum, ts.env_state.data.qpos,
                                                     ts.env_state.obs, ts.policy_keys, ts.key)))


def test_resume_continues_exactly(setup, compiled, tmp_path):
    cfg, env, agent, lib = setup
    _, straight = runner.run(cfg, env, agent, lib, tmp_path / "straight", quiet=True, compiled=compiled)
    half = cfg.copy_and_resolve_references()
    half.num_updates = 2
    runner.run(half, env, agent, lib, tmp_path / "resumed", quiet=True, compiled=compiled)
    with pytest.raises(FileExistsError, match="--resume"):
        runner.run(cfg, env, agent, lib, tmp_path / "resumed", quiet=True, compiled=compiled)
    summary, resumed = runner.run(cfg, env, agent, lib, tmp_path / "resumed", resume=True,
                                  quiet=True, compiled=compiled)
    assert summary["updates"] == 4 and int(resumed.update) == 4
    for a, b in zip(_leaves(straight), _leaves(resumed), strict=True):
        np.testing.assert_array_equal(a, b)  # bitwise
    rows = list(csv.DictReader(open(tmp_path / "resumed" / "metrics.csv")))
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4]


def test_corrupt_checkpoint_gives_a_clear_error(setup, compiled, tmp_path):
    cfg, env, agent, lib = setup
    half = cfg.copy_and_resolve_references()
    half.num_updates = 1
    runner.run(half, env, agent, lib, tmp_path / "run", quiet=True, compiled=compiled)
    for f in (tmp_path / "run" / "checkpoints" / "1").rglob("*"):
        if f.is_file() and f.stat().st_size > 1000:
            f.write_bytes(b"\0" * 10)
    with pytest.raises(RuntimeError, match=r"checkpoints/1: cannot restore"):
        runner.run(cfg, env, agent, lib, tmp_path / "run", resume=True, quiet=True, compiled=compiled)


def test_two_devices_give_the_same_update_as_one():
    env = dict(os.environ)
    proc = subprocess.run([sys.executable, str(HERE / "multidevice_check.py")], capture_output=True,
                          text=True, env=env, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    print(proc.stdout.strip().splitlines()[-1])


def test_train_cli_smoke_run(tmp_path):
    out = tmp_path / "cli"
    motions = tmp_path / "clip.npz"
    from telegate_jax.motion import formats

    formats.write_npz(train_helpers.sway_clip(), motions)
    smoke = str(HERE.parent / "experiments" / "smoke.py")
    cmd = [sys.executable, "-m", "telegate_jax.train", "--config", smoke,
           "--config.num_envs=4", "--config.unroll_length=4", "--config.num_minibatches=2",
           "--config.update_epochs=1", "--config.num_updates=2", "--config.tensorboard=True",
           f"--motions={motions}", f"--run_dir={out}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "checkpoint:" in proc.stdout and (out / "checkpoints" / "2").is_dir()
    assert (out / "metrics.csv").is_file() and any((out / "tb").iterdir())
    bad = subprocess.run(cmd[:5] + ["--motions=/nonexistent.csv", f"--run_dir={tmp_path / 'x'}"],
                         capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "nonexistent.csv: file: not found" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_a_few_updates_raise_episode_length_and_tracking_reward(setup, compiled, tmp_path):
    """On one easy clip (standing, arms swaying), 16 smoke updates make the deterministic
    policy survive longer and track better than the initial one (fixed seed, noise,
    randomisation and pushes off in the evaluation)."""
    _, env, agent, lib = setup
    cfg = train_helpers.tiny_config(num_envs=32, unroll_length=16, num_minibatches=4, update_epochs=4,
                                    num_updates=16, learning_rate=1e-3, init_std=0.1)
    learner = expert.make_agent(cfg)
    start = cfg.copy_and_resolve_references()
    start.num_updates = 0
    _, ts0 = runner.run(start, env, learner, lib, tmp_path / "r", quiet=True, compiled=compiled)
    before = train_helpers.deterministic_score(env, learner, ts0.params, ts0.normalizer, lib)
    _, ts = runner.run(cfg, env, learner, lib, tmp_path / "r2", quiet=True, compiled=compiled)
    after = train_helpers.deterministic_score(env, learner, ts.params, ts.normalizer, lib)
    print(f"survival {before[0]:.0f} -> {after[0]:.0f} steps, "
          f"tracking reward {before[1]:.3f} -> {after[1]:.3f}")
    assert after[0] > before[0]
    assert after[1] > before[1]


def test_net_precision_reaches_the_update_s_network_dots_but_not_the_physics(monkeypatch):
    """Lowered as for a GPU, the whole training update carries the networks' algorithm on
    some dots (forwards, and their gradients) and not on the rest (MJX's physics)."""
    from telegate_jax.ppo import train

    lib = train_helpers.tiny_library()

    def dots(precision):
        cfg = train_helpers.tiny_config(net_precision=precision)
        env, agent = TrackingEnv(cfg.env), expert.make_agent(cfg)
        mesh = train.make_mesh(jax.devices()[:1])
        params, dlib = env.default_params(lib), lib.to_device()
        ts = runner.init_state(env, agent, cfg, params, dlib, mesh)
        fn = train.compile_update(env, agent, cfg, train.make_optimizer(cfg), mesh, ts)
        return [ln for ln in fn.lower(ts, params, dlib).as_text().splitlines() if "dot_general" in ln]

    monkeypatch.setattr(train.jax, "default_backend", lambda: "gpu")
    plain, bf16x3 = dots(""), dots("BF16_BF16_F32_X3")
    tagged = [ln for ln in bf16x3 if "bf16" in ln]
    assert len(plain) == len(bf16x3) and not any("bf16" in ln for ln in plain)
    assert 0 < len(tagged) < len(bf16x3)
