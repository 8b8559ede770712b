"""Training: exact resume, data parallelism, learning, the CLI."""

import csv
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
import train_helpers

from telegate_jax.envs import curriculum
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
    t0 = time.monotonic()
    first, straight = runner.run(cfg, env, agent, lib, tmp_path / "straight", quiet=True,
                                 compiled=compiled)
    elapsed = time.monotonic() - t0
    # the setup's phases (the ready line's split) are disjoint parts of the call's time
    assert {"env_s", "reset_s", "init_s"} <= set(first["setup_s"])
    assert min(first["setup_s"].values()) >= 0
    assert sum(first["setup_s"].values()) + first["wall_s"] <= elapsed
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
    assert all(float(r["curriculum/penalty_scale"]) == 1.0 for r in rows)  # no ramp in `fast`


def _truncate_largest(step_dir):
    f = max((f for f in step_dir.rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)
    f.write_bytes(f.read_bytes()[:100])
    return f


def test_the_update_compiled_ahead_beside_the_setup_trains_the_same_bits(setup, tmp_path):
    """--config.compile_ahead: the update compiles in a thread for the state's abstract
    shapes while the setup runs, as two programs (--config.split_update: collect and
    learn, compiled side by side); 2 updates, a resume (its setup waiting for the thread's
    trace, --config.ahead_trace_first), 2 more equal 4 updates of the one-program update
    compiled lazily, bit for bit."""
    from telegate_jax.ppo import train

    cfg, env, agent, lib = setup
    lazy_cfg = cfg.copy_and_resolve_references()
    lazy_cfg.compile_ahead, lazy_cfg.split_update = False, False
    lazy_fns = {}
    _, lazy = runner.run(lazy_cfg, env, agent, lib, tmp_path / "lazy", quiet=True, compiled=lazy_fns)
    assert not any(isinstance(f, train.SplitUpdate) for f in lazy_fns.values())
    ahead = cfg.copy_and_resolve_references()
    assert ahead.compile_ahead and ahead.split_update   # the defaults
    half = ahead.copy_and_resolve_references()
    half.num_updates = 2
    ahead_fns = {}
    first, _ = runner.run(half, env, agent, lib, tmp_path / "ahead", quiet=True, compiled=ahead_fns)
    assert "ahead_s" in first["setup_s"]   # the thread's path, not the lazy one
    [ahead_fn] = [f for f in ahead_fns.values() if isinstance(f, runner.AheadCompile)]
    assert isinstance(ahead_fn._executable, train.SplitCompiled)   # both halves, compiled
    # the first update's time split: what it waited for the thread, and its own run
    parts = first["first_update_parts"]
    assert parts["lower_s"] > 0 and parts["compile_s"] > 0 and parts["run_s"] > 0
    assert 0 <= parts["waited_s"] <= parts["lower_s"] + parts["compile_s"]
    assert parts["waited_s"] + parts["run_s"] == pytest.approx(first["first_update_s"])
    # each half's compile, side by side inside the thread's: neither longer than the whole
    halves = parts["collect_compile_s"], parts["learn_compile_s"]
    assert all(0 < h <= parts["compile_s"] for h in halves)
    assert max(halves) >= 0.5 * parts["compile_s"]
    line = runner.first_update_line(first["first_update_s"], parts)   # the console's
    assert f"XLA {parts['compile_s']:.0f} s (collect {halves[0]:.0f} s, learn {halves[1]:.0f} s" in line
    assert f"{parts['run_s']:.0f} s its run" in line
    assert runner.first_update_line(12.3, {}) == "first update 12 s (compile and first run)"
    # resumed with the setup waiting for the thread's trace first (--config.ahead_trace_first)
    trace_first = ahead.copy_and_resolve_references()
    trace_first.ahead_trace_first = True
    second, resumed = runner.run(trace_first, env, agent, lib, tmp_path / "ahead", resume=True, quiet=True)
    assert second["setup_s"]["ahead_s"] >= second["first_update_parts"]["lower_s"]
    assert int(resumed.update) == cfg.num_updates
    for a, b in zip(_leaves(lazy), _leaves(resumed), strict=True):
        np.testing.assert_array_equal(a, b)


def test_the_setup_programs_run_on_the_host_when_the_default_device_is_another(setup, monkeypatch):
    """On a GPU the env's contact-slot forward and the jitted parameter and optimiser inits
    run on the host CPU (`telegate_jax.host`). Simulated by a default backend that reports
    "gpu": the setup device is then the CPU, and the env's contact slots and the initial
    state are the default path's, bit for bit."""
    from telegate_jax import host
    from telegate_jax.ppo import train

    cfg, env, agent, lib = setup
    mesh, params = train.make_mesh(), env.default_params(lib)
    assert host.setup_device() is None  # the CPU is this process's default backend
    ref = runner.init_state(env, agent, cfg, params, lib.to_device(), mesh)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert host.setup_device() == jax.devices("cpu")[0]
    other = TrackingEnv(cfg.env)
    np.testing.assert_array_equal(other.foot_slots, env.foot_slots)
    np.testing.assert_array_equal(other.self_slots, env.self_slots)
    assert env.foot_slots.size and env.self_slots.size
    got = runner.init_state(env, agent, cfg, params, lib.to_device(), mesh)
    for name in ("params", "opt_state", "normalizer"):
        jax.tree_util.tree_map(np.testing.assert_array_equal, getattr(got, name), getattr(ref, name))


def test_a_damaged_latest_checkpoint_falls_back_to_the_newest_intact_one(setup, compiled, tmp_path):
    """Updates 1 and 2 checkpointed, the latest truncated: the resume names it in one line,
    continues from checkpoint 1 and logs updates 2.. again (metrics.csv keeps one row each)."""
    from telegate_jax.ppo import checkpoint, train

    cfg, env, agent, lib = setup
    half = cfg.copy_and_resolve_references()
    half.num_updates, half.checkpoint_every = 2, 1
    runner.run(half, env, agent, lib, tmp_path / "run", quiet=True, compiled=compiled)
    _truncate_largest(tmp_path / "run" / "checkpoints" / "2")
    run = tmp_path / "run"
    why = checkpoint.damage(run / "checkpoints" / "2", run / "checkpoints.sums" / "2.json")
    assert "has 100 bytes, " in why
    lines = []
    ckpt = checkpoint.Checkpointer(tmp_path / "run", warn=lines.append)
    fresh = runner.init_state(env, agent, cfg, env.default_params(lib), lib.to_device(), train.make_mesh())
    restored = ckpt.restore(fresh)
    ckpt.close()
    assert int(restored.update) == 1
    assert lines[0].startswith(f"{tmp_path / 'run' / 'checkpoints' / '2'}: damaged checkpoint: ")
    assert "trying the previous one" in lines[0] and "newest intact" in lines[1]
    summary, _ = runner.run(cfg, env, agent, lib, tmp_path / "run", resume=True, quiet=True,
                            compiled=compiled)
    assert summary["updates"] == cfg.num_updates
    updates = [int(r["update"]) for r in csv.DictReader(open(tmp_path / "run" / "metrics.csv"))]
    assert updates == list(range(1, cfg.num_updates + 1))


def test_no_intact_checkpoint_is_one_clear_error(setup, compiled, tmp_path):
    from telegate_jax.ppo import checkpoint

    cfg, env, agent, lib = setup
    half = cfg.copy_and_resolve_references()
    half.num_updates = 1
    runner.run(half, env, agent, lib, tmp_path / "run", quiet=True, compiled=compiled)
    _truncate_largest(tmp_path / "run" / "checkpoints" / "1")
    with pytest.raises(checkpoint.CheckpointError, match=r"no intact checkpoint to resume from \(tried 1\)"):
        runner.run(cfg, env, agent, lib, tmp_path / "run", resume=True, quiet=True, compiled=compiled)


def test_two_devices_give_the_same_update_as_one():
    env = dict(os.environ)
    proc = subprocess.run([sys.executable, str(HERE / "multidevice_check.py")], capture_output=True,
                          text=True, env=env, timeout=1200)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    print(proc.stdout.strip().splitlines()[-1])


def _evaluation_finds_the_training_motions(run_dir, motions, capsys):
    """The run's config names its --motions (absolute), so evaluate without --motions
    uses them while they exist, and says so when they do not."""
    from telegate_jax.evaluate import cli as eval_cli
    from telegate_jax.stages.runs import load_run

    cfg = json.loads((run_dir / "config.json").read_text())
    assert cfg["motions"] == str(motions.resolve())
    lib, label = eval_cli._library([load_run(run_dir)], None, None)
    assert lib.num_clips == 1 and str(motions.resolve()) in label and "training motions" in label
    motions.rename(motions.with_suffix(".moved"))
    capsys.readouterr()
    lib, label = eval_cli._library([load_run(run_dir)], None, None)
    assert label.startswith("synthetic") and lib.num_clips > 1
    assert "training motions are not here" in capsys.readouterr().err


def test_train_cli_smoke_run(tmp_path, capsys):
    out = tmp_path / "cli"
    motions = tmp_path / "clip.npz"
    from telegate_jax.motion import formats

    formats.write_npz(train_helpers.sway_clip(), motions)
    smoke = str(HERE.parent / "experiments" / "smoke.py")
    cmd = [sys.executable, "-m", "telegate_jax.train", "--config", smoke,
           "--config.num_envs=4", "--config.unroll_length=4", "--config.num_minibatches=2",
           "--config.update_epochs=1", "--config.num_updates=2", "--config.tensorboard=True",
           "--config.checkpoint_every=1", "--config.eval_every=1", "--config.eval_seeds=1",
           "--config.env.max_episode_steps=30", "--config.eval_compile=beside_update",
           f"--motions={motions}", "--run_dir=cli"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # paths below the working directory are printed relative to it, as the user gave them
    assert f"checkpoint: {Path('cli', 'checkpoints', '2')} (portable: {Path('cli', 'portable')})" \
        in proc.stdout, proc.stdout
    assert (out / "checkpoints" / "2").is_dir()
    assert "Waiting for previous save" not in proc.stderr     # orbax's noise stays out of the progress line
    # stderr is a pipe here, not a terminal: one whole progress line per update, no redraws
    updates = [re.search(r"update (\d+/\d+)", line)[1] for line in proc.stderr.splitlines()
               if line.startswith("[")]
    assert updates == ["1/2", "2/2"] and "\r" not in proc.stderr, proc.stderr[-2000:]
    assert "compiling the training update" in proc.stderr     # said before the long first update
    assert "; SR " in proc.stdout                             # the in-training evaluation ran
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [r["eval/sr"] != "nan" for r in rows] == [True, True]
    # --config.eval_compile=beside_update: its compile ran beside the update's
    assert json.loads((out / "summary.json").read_text())["eval_compile"] == "beside_update"
    assert (out / "metrics.csv").is_file() and any((out / "tb").iterdir())
    # its portable folder continued for no update (README: a GPU run's weights brought
    # back): a full checkpoint for evaluate and export, and a line that says so
    back = subprocess.run(cmd[:-1] + ["--init_from=cli/portable", "--run_dir=back", "--config.num_envs=2",
                                      "--config.compile_ahead=false"],
                          capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert back.returncode == 0, back.stderr[-3000:]
    assert "nothing to train: the run is at update 2 of 2" in back.stdout, back.stdout
    assert (tmp_path / "back" / "checkpoints" / "2").is_dir()
    _evaluation_finds_the_training_motions(out, motions, capsys)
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
    # the start bins' hazards: failures per step, in bins that hold frames of their segment
    hazard, cur = np.asarray(ts.curriculum.bin_hazard), jax.device_get(ts.curriculum)
    assert ((hazard >= 0) & (hazard <= 1)).all()
    assert hazard.any() == (cur.failures.sum() > 0)
    bins = np.arange(hazard.shape[1])[None, :] * env.frames_per_bin(lib)
    assert not hazard[bins >= lib.seg_length[:, None]].any()
    assert not hazard[cur.failures == 0].any()


def test_the_noise_offset_adds_back_the_action_rate_noise_share_on_each_step(setup):
    """The same rollout (same keys, so the same actions and states) with the offset of the
    policy's sigma^2 and with a zero one: the rewards differ by dt * 0.5 * sum(sigma^2)
    per step, twice that where the step's previous action was sampled too, not the
    reset's zeros: the rollout's first step and each step after an episode ended."""
    import types

    from telegate_jax.ppo import train

    cfg, env, agent, lib = setup
    T, n, lib_d = 12, 4, lib.to_device()
    # a 3 cm body threshold ends some episodes within the rollout, so both kinds of step occur
    env_params = env.default_params(lib).replace(body_threshold=np.float32(0.03))
    obs0 = train_helpers.example_observation(n)
    params = jax.jit(agent.init)(jax.random.PRNGKey(1), obs0)  # eager init: ~250 small compiles
    params["actor"]["params"]["log_std"] = np.log(np.linspace(0.2, 0.6, 29)).astype(np.float32)
    norm = jax.jit(lambda o: agent.update_normalizer(agent.init_normalizer(o), o))(obs0)
    keys = jax.random.split(jax.random.PRNGKey(3), n)

    @jax.jit  # one program: the reset and both rollouts
    def run(v):
        state = env.reset_batch(env_params, lib_d, jax.random.PRNGKey(2), n)
        return train.rollout(env, agent, params, norm, env_params, lib_d, state, keys, T,
                             action_var_sum=v)[2]

    var_sum = float(agent.action_var_sum(params))
    np.testing.assert_allclose(var_sum, np.sum(np.linspace(0.2, 0.6, 29) ** 2), rtol=1e-5)
    with_offset, zero = jax.device_get(run(var_sum)), jax.device_get(run(0.0))
    np.testing.assert_array_equal(with_offset.action, zero.action)
    ended = zero.terminated | zero.truncated
    first = np.concatenate([np.ones((1, n), bool), ended[:-1]], 0)
    assert first[1:].any() and not first.all()
    expected = env.dt * 0.5 * var_sum * np.where(first, 1.0, 2.0)
    np.testing.assert_allclose(with_offset.reward - zero.reward, expected, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(with_offset.metrics["reward/action_rate_noise_removed"],
                               expected / env.dt, rtol=1e-4)
    bad = cfg.copy_and_resolve_references()
    bad.action_rate_noise_offset = True
    with pytest.raises(ValueError, match="Gaussian policy"):
        train.make_update(env, types.SimpleNamespace(), bad, None)


def test_net_precision_reaches_the_update_s_network_dots_but_not_the_physics(monkeypatch):
    """Lowered as for a GPU, the whole training update carries the networks' algorithm on
    some dots (forwards, and their gradients) and not on the rest (MJX's physics)."""
    from telegate_jax.ppo import train

    lib = train_helpers.tiny_library()

    def dots(precision):
        # a float32 VAE: the bfloat16 one's own dots take bfloat16 inputs whatever the algorithm
        cfg = train_helpers.tiny_config(net_precision=precision, vae_dtype="float32")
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


def test_portable_checkpoint_restores_every_field_bitwise_and_continues(setup, compiled, tmp_path):
    """RUN/portable holds everything but the envs; --init_from continues from it with fresh
    envs: every restored field equals the saved one bit for bit, training goes on from
    the saved update, and the new run's metrics.csv continues the first one's."""
    from telegate_jax.ppo import checkpoint, train

    cfg, env, agent, lib = setup
    half = cfg.copy_and_resolve_references()
    half.num_updates = 2
    _, saved = runner.run(half, env, agent, lib, tmp_path / "a", quiet=True, compiled=compiled)
    portable = tmp_path / "a" / "portable"
    manifest = checkpoint.read_portable_manifest(portable)
    assert manifest["meta"]["update"] == 2 and manifest["meta"]["wall_min"] > 0
    assert all(f.stat().st_size <= checkpoint.PORTABLE_SHARD_BYTES for f in portable.iterdir())
    fresh = runner.init_state(env, agent, cfg, env.default_params(lib), lib.to_device(), train.make_mesh())
    restored, meta = checkpoint.load_portable(portable, fresh)
    for field in checkpoint.PORTABLE_FIELDS:
        a, b = jax.device_get((getattr(saved, field), getattr(restored, field)))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
    summary, cont = runner.run(cfg, env, agent, lib, tmp_path / "b", init_from=portable, quiet=True,
                               compiled=compiled)
    assert int(cont.update) == cfg.num_updates and summary["wall_min"] > meta["wall_min"]
    # the continued run's metrics.csv starts with the first run's rows (the portable
    # checkpoint carries them), so its learning curve starts at update 1
    rows = list(csv.DictReader(open(tmp_path / "b" / "metrics.csv")))
    first = list(csv.DictReader(open(tmp_path / "a" / "metrics.csv")))
    assert [int(r["update"]) for r in rows] == [1, 2, 3, 4]
    assert rows[:2] == first
    # continued for no further update, it still writes the full checkpoint that evaluate
    # and export read: a portable checkpoint brought back from a GPU is exported so
    from telegate_jax.stages.run_files import load_trees

    _, same = runner.run(cfg, env, agent, lib, tmp_path / "c", init_from=tmp_path / "b" / "portable",
                         quiet=True, compiled=compiled)
    step, params, normalizer = load_trees(tmp_path / "c")
    assert step == cfg.num_updates == int(same.update)
    for x, y in zip(jax.tree_util.tree_leaves(jax.device_get(cont.params)),
                    jax.tree_util.tree_leaves(params), strict=True):
        np.testing.assert_array_equal(x, np.asarray(y))


def test_portable_checkpoint_of_the_paper_sized_expert_fits_its_limits(tmp_path):
    """The walk_run expert's parameters and Adam state (no envs) in shards of <= 15 MiB,
    <= 60 MiB in all; a checkpoint of another architecture is refused naming the field."""
    from telegate_jax.ppo import checkpoint, train

    cfg = expert.expert_config()
    agent = expert.make_agent(cfg)
    obs = train_helpers.example_observation()
    params = agent.init(jax.random.PRNGKey(0), obs)
    opt = train.make_optimizer(cfg)
    ts = train.TrainState(params=params, opt_state=opt.init(params),
                          normalizer=agent.init_normalizer(obs), curriculum=curriculum.init(19),
                          env_state=None, policy_keys=None, key=jax.random.PRNGKey(1),
                          update=jax.numpy.zeros((), jax.numpy.int32))
    # with the metrics of a long run (3000 updates, 120 columns of full-precision floats)
    rng = np.random.default_rng(0)
    history = tmp_path / "metrics.csv"
    rows = [",".join(["update"] + [f"m{j}" for j in range(119)])]
    rows += [",".join([str(u)] + [repr(float(x)) for x in rng.normal(size=119)]) for u in range(1, 3001)]
    history.write_text("\n".join(rows) + "\n")
    files = checkpoint.save_portable(tmp_path / "p", ts, {"update": 0}, history=history)
    sizes = [f.stat().st_size for f in files]
    assert max(sizes) <= 15 * 2**20 and sum(sizes) <= 60 * 2**20, sizes
    assert checkpoint.copy_portable_history(tmp_path / "p", tmp_path / "back.csv")
    assert (tmp_path / "back.csv").read_bytes() == history.read_bytes()
    from telegate_jax.nets.policy import Actor

    def like(hidden):
        a = expert.make_agent(train_helpers.tiny_config())
        a.actor = Actor(hidden=hidden)
        p = a.init(jax.random.PRNGKey(0), obs)
        return ts.replace(params=p, opt_state=opt.init(p))

    # a checkpoint written before the start bins existed continues with fresh ones; one
    # missing any other field is refused
    import json

    manifest = json.loads((tmp_path / "p" / "manifest.json").read_text())
    for name, optional in (("['curriculum'].bin_hazard", True), ("['curriculum'].failures", False)):
        kept = [e for e in manifest["leaves"] if e["name"] != name]
        assert len(kept) == len(manifest["leaves"]) - 1
        (tmp_path / "p" / "manifest.json").write_text(json.dumps({**manifest, "leaves": kept}))
        if optional:
            other = ts.replace(curriculum=ts.curriculum.replace(bin_hazard=ts.curriculum.bin_hazard + 0.5))
            restored, _ = checkpoint.load_portable(tmp_path / "p", other)
            np.testing.assert_array_equal(restored.curriculum.bin_hazard, other.curriculum.bin_hazard)
            np.testing.assert_array_equal(restored.curriculum.failure_rate, ts.curriculum.failure_rate)
        else:
            with pytest.raises(checkpoint.PortableCheckpointError, match=r"missing \["):
                checkpoint.load_portable(tmp_path / "p", ts)
    (tmp_path / "p" / "manifest.json").write_text(json.dumps(manifest))

    error = checkpoint.PortableCheckpointError
    gz = tmp_path / "p" / checkpoint.PORTABLE_HISTORY
    gz.write_bytes(gz.read_bytes()[:1000])                                         # cut short
    with pytest.raises(error, match=r"metrics\.csv\.gz: cannot read"):
        checkpoint.copy_portable_history(tmp_path / "p", tmp_path / "back.csv")
    with pytest.raises(error, match=r"manifest.json: does not fit this config"):
        checkpoint.load_portable(tmp_path / "p", like((64, 64)))                   # other layers
    with pytest.raises(error, match=r"part-\d+\.npz: field .*actor.* is float32"):
        checkpoint.load_portable(tmp_path / "p", like((512, 512, 256, 256, 64)))   # other widths


def test_resume_drops_rows_logged_after_the_restored_checkpoint(setup, compiled, tmp_path):
    """A run killed after logging update 3 but before its checkpoint resumes from update 2;
    metrics.csv must not hold update 3 twice."""
    cfg, env, agent, lib = setup
    half = cfg.copy_and_resolve_references()
    half.num_updates = 2
    runner.run(half, env, agent, lib, tmp_path / "r", quiet=True, compiled=compiled)
    path = tmp_path / "r" / "metrics.csv"
    rows = list(csv.reader(open(path)))
    with open(path, "a", newline="") as f:
        csv.writer(f).writerow(["3"] + rows[-1][1:])   # logged, never checkpointed
    runner.run(cfg, env, agent, lib, tmp_path / "r", resume=True, quiet=True, compiled=compiled)
    updates = [int(r["update"]) for r in csv.DictReader(open(path))]
    assert updates == [1, 2, 3, 4]


def test_in_training_evaluation_logs_the_evaluate_protocol(setup, compiled, tmp_path):
    """eval/* columns appear every eval_every updates and after the last one, NaN between,
    and equal what `evaluate` reports for the same parameters."""
    from telegate_jax import evaluate
    from telegate_jax.evaluate.in_training import TrainingEvaluator
    from telegate_jax.stages.runs import LoadedRun

    cfg, env, agent, lib = setup
    run_cfg = cfg.copy_and_resolve_references()
    run_cfg.num_updates, run_cfg.eval_every, run_cfg.eval_seeds = 3, 2, 2
    run_cfg.env.max_episode_steps = 40   # short evaluation episodes: a cheap CPU test
    evaluator = TrainingEvaluator(run_cfg, agent, lib, compiled=compiled)
    _, ts = runner.run(run_cfg, env, agent, lib, tmp_path / "e", quiet=True, compiled=compiled,
                       evaluator=evaluator)
    rows = list(csv.DictReader(open(tmp_path / "e" / "metrics.csv")))
    evaluated = [int(r["update"]) for r in rows if r["eval/sr"] != "nan"]
    assert evaluated == [2, 3]
    assert all(float(r["time/wall_min"]) > 0 for r in rows)
    last = rows[-1]
    loaded = LoadedRun(tmp_path / "e", 3, run_cfg, agent, ts.params, ts.normalizer)
    ref = evaluate.evaluate_run(loaded, lib, evaluate.Settings(seeds=2), compiled=compiled, progress=False)
    overall = ref["summary"]["overall"]
    assert float(last["eval/sr"]) == pytest.approx(overall["sr"]["mean"])
    assert float(last["eval/mpjpe_all_mm"]) == pytest.approx(overall["all"]["mpjpe"]["mean"], rel=1e-5)
    # per category: every row has the columns, the last equals evaluate's category table
    cats = ref["summary"]["categories"]
    assert cats and set(evaluator.categories) == set(cats)
    for cat, m in cats.items():
        assert all(f"eval/sr/{cat}" in r for r in rows) and rows[0][f"eval/sr/{cat}"] == "nan"
        assert float(last[f"eval/sr/{cat}"]) == pytest.approx(m["sr"]["mean"])


def test_the_evaluation_compiled_from_shapes_beside_the_update_gives_the_same_metrics(setup, compiled):
    """--config.eval_compile=beside_update: the evaluation's rollout compiles for the
    parameters' abstract shapes once the update's lowering is done (an event); evaluating
    the real parameters with it gives what the evaluation compiled after the first update,
    for the parameters themselves, gives."""
    import threading

    from telegate_jax.evaluate import in_training
    from telegate_jax.ppo import train

    cfg, env, agent, lib = setup
    ecfg = cfg.copy_and_resolve_references()
    ecfg.eval_every, ecfg.eval_seeds, ecfg.eval_compile = 1, 1, "beside_update"
    ecfg.env.max_episode_steps = 40   # short evaluation episodes: a cheap CPU test
    args = (env, agent, ecfg, env.default_params(lib), lib.to_device(), train.make_mesh(), compiled)
    shapes = runner.init_state(*args, abstract=True)
    ts = runner.init_state(*args)
    beside = in_training.TrainingEvaluator(ecfg, agent, lib, compiled=compiled)
    assert beside.beside_update and not beside.started
    lowered = threading.Event()
    beside.start(shapes.params, shapes.normalizer, after=lowered)
    time.sleep(0.5)
    assert beside.started and beside._compiled is None   # waits for the update's lowering
    lowered.set()
    got = beside(ts.params, ts.normalizer)
    assert beside._compiled is not None                   # ran the executable built from shapes
    ecfg.eval_compile = "after_first_update"
    after = in_training.TrainingEvaluator(ecfg, agent, lib, compiled=compiled)
    assert not after.beside_update
    after.start(ts.params, ts.normalizer)
    want = after(ts.params, ts.normalizer)
    assert got.keys() == want.keys()
    np.testing.assert_array_equal([got[k] for k in want], [want[k] for k in want])
    assert cfg.eval_compile == "after_first_update"    # the default
    ecfg.eval_compile = "early"
    with pytest.raises(ValueError, match="eval_compile 'early'"):
        in_training.TrainingEvaluator(ecfg, agent, lib, compiled=compiled)


def test_recipe_switch_moves_only_the_fields_left_at_the_recipe(monkeypatch):
    from telegate_jax.stages import recipes

    base = train_helpers.tiny_config()            # the file set num_envs=4 (not the recipe's)
    cfg = base.copy_and_resolve_references()
    cfg.recipe = "paper"
    cfg.learning_rate = 5e-4                      # set on the command line too
    recipes.switch(cfg, base, overridden={"recipe", "learning_rate"})
    assert cfg.num_envs == 4 and cfg.learning_rate == 5e-4
    assert cfg.lr_schedule == "constant" and cfg.env.profile == "default" and cfg.env.start_frame == "first"
    assert base.env.solver_ls_iterations == 6 and cfg.env.solver_ls_iterations == 0   # the scene's 8
    assert cfg.num_minibatches == 2               # tiny_config's own value stays
    assert cfg.update_epochs == 4                 # tiny_config's 1 is fast's own, so it moves
    assert (base.vae_dtype, base.vae_recon_fraction, base.env.contacts) == ("bfloat16", 0.25, "lower_legs")
    assert (cfg.vae_dtype, cfg.vae_recon_fraction, cfg.env.contacts) == ("float32", 1.0, "whole")
    horizon = expert.expert_config(recipe="fast_horizon")
    assert (horizon.gamma, horizon.penalty_ramp_start, horizon.penalty_ramp_updates) == (0.99, 0.25, 200)
    assert horizon.action_rate_noise_offset and not base.action_rate_noise_offset
    assert (horizon.update_epochs, horizon.num_minibatches) == (1, 8)
    fast = expert.expert_config()
    assert fast.recipe == "fast" and (fast.update_epochs, fast.num_minibatches) == (1, 8)
    assert horizon.num_envs == 8192 and horizon.vae_dtype == "bfloat16"     # fast's other settings
    back = horizon.copy_and_resolve_references()
    back.recipe = "paper"
    recipes.switch(back, horizon, overridden={"recipe"})
    assert (back.gamma, back.penalty_ramp_start, back.penalty_ramp_updates) == (0.97, 1.0, 0)
    assert not back.action_rate_noise_offset and (back.update_epochs, back.num_minibatches) == (4, 32)
    assert back.num_envs == 32768 and back.lr_schedule == "constant"
    assert (horizon.lr_max, back.lr_max) == (3e-3, 1e-2)
    paper = expert.expert_config(recipe="paper")
    assert (paper.num_envs, paper.num_minibatches, paper.learning_rate) == (32768, 32, 3e-4)
    # the fall and get-up motions lie on the floor: the whole scene, whatever the recipe,
    # and a switch to the paper's keeps it (the config set it)
    floor = expert.expert_config(groups=("fall_getup",))
    assert floor.env.contacts == "whole" and floor.vae_dtype == "bfloat16"
    moved = floor.copy_and_resolve_references()
    moved.recipe = "paper"
    recipes.switch(moved, floor, overridden={"recipe"})
    assert moved.env.contacts == "whole" and moved.vae_dtype == "float32"
    with pytest.raises(ValueError, match="recipe 'fastest'"):
        expert.expert_config(recipe="fastest")


def test_adaptive_kl_schedule_moves_the_learning_rate_by_the_policy_change():
    from telegate_jax.ppo import train

    cfg = train_helpers.tiny_config()
    lr = jax.numpy.float32(1e-3)
    assert float(train.adapt_learning_rate(lr, 0.05, cfg)) == pytest.approx(1e-3 / 1.5)    # KL > 2 x 0.01
    assert float(train.adapt_learning_rate(lr, 0.001, cfg)) == pytest.approx(1.5e-3)       # KL < 0.005
    assert float(train.adapt_learning_rate(lr, 0.01, cfg)) == pytest.approx(1e-3)
    # the update's first minibatch: its KL is rounding (not exactly 0 at TF32), no rise
    assert float(train.adapt_learning_rate(lr, 1e-6, cfg, first=True)) == pytest.approx(1e-3)
    assert float(train.adapt_learning_rate(lr, 0.05, cfg, first=True)) == pytest.approx(1e-3 / 1.5)
    # the cap: the recipe's 3e-3 (a rate run to 1e-2 collapsed the policy's std on GPU runs)
    assert cfg.lr_max == 3e-3
    assert float(train.adapt_learning_rate(jax.numpy.float32(2.5e-3), 1e-4, cfg)) == pytest.approx(3e-3)
    cfg.lr_max = 1e-2
    assert float(train.adapt_learning_rate(jax.numpy.float32(2.5e-3), 1e-4, cfg)) == pytest.approx(3.75e-3)
    assert float(train.adapt_learning_rate(jax.numpy.float32(1e-2), 1e-4, cfg)) == pytest.approx(1e-2)


def test_train_help_exits_0_and_lists_the_flags():
    proc = subprocess.run([sys.executable, "-m", "telegate_jax.train", "--help"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "--config: experiment config file (required)" in proc.stdout
    assert "--init_from" in proc.stdout and "--category" in proc.stdout
    assert "default: 'None'" not in proc.stdout


def test_progress_line_names_what_the_plot_names_and_hides_what_is_not_known():
    """The first update's time is its compile: no ETA from it; no ended episode: "-", not
    "nan"; the reward shown is the tracking reward the learning curve plots."""
    metrics = {"rollout/tracking_reward": 4.71, "rollout/episode_length": float("nan"),
               "error/body_pos": 0.05, "eval/sr": 0.25}
    first = runner._progress(1, 30, 160, 2.0, None, metrics)
    assert "eta    -   min" in first and "ep len     -" in first and "nan" not in first
    assert "tracking reward  4.71" in first and "SR 25 %" in first
    later = runner._progress(2, 30, 320, 150.0, 90.0, {**metrics, "rollout/episode_length": 12.0})
    assert "eta    1.5 min" in later and "ep len  12.0" in later


def test_a_gpu_sized_config_on_the_cpu_gets_a_note_naming_the_cpu_sized_one():
    """The default recipe's 8192 x 24 update on the CPU: a note that says so and names the
    smoke config; none for the smoke config's size or on a GPU."""
    from telegate_jax.stages import recipes

    cfg = expert.expert_config()
    note = recipes.cpu_note("cpu", cfg.num_envs, cfg.unroll_length)
    assert note and "8192 envs x 24 steps" in note and "experiments/smoke.py" in note
    assert recipes.cpu_note("gpu", cfg.num_envs, cfg.unroll_length) is None
    import importlib.util

    smoke_py = Path(__file__).parents[1] / "experiments" / "smoke.py"
    spec = importlib.util.spec_from_file_location("_smoke", smoke_py)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    smoke = module.get_config()
    assert recipes.cpu_note("cpu", smoke.num_envs, smoke.unroll_length) is None
