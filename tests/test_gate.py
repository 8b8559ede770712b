"""Gate stage and the expert-integration baselines."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import train_helpers

from telegate_jax import robot
from telegate_jax.envs.tracking import TrackingEnv
from telegate_jax.ppo import runner
from telegate_jax.stages import gate, runs

GROUPS = train_helpers.EXPERT_GROUPS


def _tiny(cfg, **kw):
    base = train_helpers.tiny_config()
    for k in ("num_envs", "unroll_length", "num_minibatches", "update_epochs", "checkpoint_every",
              "tensorboard"):
        cfg[k] = base[k]
    cfg.num_updates = 2
    for k, v in kw.items():
        cfg[k] = v
    return cfg


@pytest.fixture(scope="module")
def gate_setup(tiny_expert_runs):
    cfg = _tiny(gate.gate_config(), experts=",".join(str(tiny_expert_runs[g]) for g in GROUPS))
    gate.resolve_config(cfg)
    env = TrackingEnv(cfg.env)
    lib = train_helpers.two_group_library()
    params = env.default_params(lib)
    state = jax.jit(lambda p, L, k: env.reset_batch(p, L, k, 6))(
        params, lib.to_device(), jax.random.PRNGKey(3))
    return cfg, env, lib, state.obs


def _agent(cfg, mode, obs):
    c = cfg.copy_and_resolve_references()
    c.gate_mode = mode
    agent = runs.make_agent(c)
    return agent, agent.init(jax.random.PRNGKey(0), jax.tree_util.tree_map(lambda x: x[:1], obs))


@pytest.fixture(scope="module")
def obs(gate_setup):
    return gate_setup[3]


def test_stacked_experts_give_each_experts_own_action(gate_setup, obs, tiny_expert_runs):
    cfg = gate_setup[0]
    agent, params = _agent(cfg, "top1", obs)
    actions = agent.expert_actions(params, obs)            # (envs, K, 29)
    for k, g in enumerate(GROUPS):
        run = runs.load_run(tiny_expert_runs[g])
        own = run.agent.deterministic(run.params, run.normalizer, obs)
        np.testing.assert_allclose(actions[:, k], own, atol=1e-6)
        # the one-hot contraction returns exactly (bitwise) the chosen expert's action
        chosen = agent.select(jnp.full(obs.group.shape, k), actions)
        np.testing.assert_array_equal(chosen, actions[:, k])


def test_argmax_evaluation_is_deterministic(gate_setup, obs):
    agent, params = _agent(gate_setup[0], "top1", obs)
    norm = agent.init_normalizer(obs)
    a1, a2 = agent.deterministic(params, norm, obs), agent.deterministic(params, norm, obs)
    np.testing.assert_array_equal(a1, a2)
    k = np.argmax(np.asarray(agent.logits(params, norm, obs)), -1)
    np.testing.assert_array_equal(agent.choice(params, norm, obs), k)
    np.testing.assert_array_equal(a1, np.asarray(agent.expert_actions(params, obs))[np.arange(len(k)), k])


def test_oracle_picks_the_labelled_expert(gate_setup, obs):
    agent, params = _agent(gate_setup[0], "oracle", obs)
    norm = agent.init_normalizer(obs)
    groups = np.asarray(obs.group)
    assert set(groups.tolist()) == {robot.group_index(g) for g in GROUPS}  # both groups present
    expected = [GROUPS.index(robot.EXPERT_GROUPS[g]) for g in groups]
    np.testing.assert_array_equal(agent.choice(params, norm, obs), expected)


@pytest.mark.parametrize("mode", ["top1", "top2", "oracle"])
def test_sample_on_a_batch_gives_each_env_the_log_prob_evaluate_gives(gate_setup, obs, mode):
    """`sample` takes any leading batch shape (the Agent interface): one log-prob per env,
    the one `evaluate` gives the same choice and action (the PPO ratio's numerator)."""
    agent, params = _agent(gate_setup[0], mode, obs)
    norm = agent.init_normalizer(obs)
    action, extras, logp = agent.sample(params, norm, obs, jax.random.PRNGKey(5))
    n = obs.proprio.shape[0]
    assert action.shape == (n, 29) and logp.shape == (n,)
    again, _, _, _ = agent.evaluate(params, norm, obs, extras, action)
    np.testing.assert_allclose(logp, again, atol=1e-5)


def test_top2_exploration_starts_at_the_configured_std(gate_setup, obs):
    cfg = gate_setup[0].copy_and_resolve_references()
    assert cfg.init_std == 0.1                      # the gate's own default, not the expert's 0.3
    cfg.init_std = 0.25
    _, params = _agent(cfg, "top2", obs)
    np.testing.assert_allclose(np.exp(params["log_std"]), np.full(29, 0.25), rtol=1e-6)


def test_experts_of_one_gate_must_share_physics_and_action_scale(gate_setup, tiny_expert_runs,
                                                                 tmp_path):
    import json
    import shutil

    first, second = (tiny_expert_runs[g] for g in GROUPS)
    odd = tmp_path / "odd_alpha"
    shutil.copytree(second, odd)
    cfg_file = odd / "config.json"
    data = json.loads(cfg_file.read_text())
    data["env"]["alpha"] = 0.5
    cfg_file.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"env\.alpha = 0\.5.*odd_alpha|odd_alpha.*env\.alpha = 0\.5"):
        gate.load_experts([first, odd])
    # the gate's env takes the experts' residual scale and profile
    cfg = _tiny(gate.gate_config(), experts=f"{first},{second}")
    cfg.env.alpha = 0.7
    told = []
    gate.resolve_config(cfg, note=told.append)
    assert cfg.env.alpha == 1.0 and any("env.alpha" in line for line in told)


def test_top2_weights_sum_to_one_over_two_experts():
    agent = gate.GateAgent(4, None, mode="top2")
    logits = jax.random.normal(jax.random.PRNGKey(0), (64, 4))
    w = np.asarray(gate.Top2.weights(logits, agent.num_experts))
    np.testing.assert_allclose(w.sum(-1), 1.0, atol=1e-6)
    assert ((w > 0).sum(-1) == 2).all()
    top2 = np.argsort(np.asarray(logits), -1)[:, -2:]
    assert (np.take_along_axis(w, top2, -1) > 0).all()


def test_choice_metrics_count_switches_within_episodes():
    choice = jnp.asarray([[0, 1], [1, 1], [1, 0], [0, 0]])  # (T=4, N=2)
    group = jnp.zeros((4, 2), jnp.int32)
    done = jnp.asarray([[False, False], [False, True], [False, False], [False, False]])
    m = jax.jit(lambda c, g, d: jax.shard_map(
        lambda c, g, d: gate.choice_metrics(c, g, d, 2, "data", 0.02),
        mesh=jax.sharding.Mesh(np.array(jax.devices()[:1]), ("data",)),
        in_specs=(jax.sharding.PartitionSpec(),) * 3, out_specs=jax.sharding.PartitionSpec(),
        check_vma=False)(c, g, d))(choice, group, done)
    # env 0 switches 0->1, 1->1, 1->0: 2 of 3; env 1: 1->1, (reset), 0->0: 0 of 2 pairs
    assert float(m["gate/switches_per_s"]) == pytest.approx(2 / 5 / 0.02)
    assert float(m["gate/walk_run_expert0"]) == pytest.approx(4 / 8)
    assert np.isnan(float(m["gate/jump_expert0"]))


def test_gate_training_leaves_experts_bitwise_unchanged(gate_setup, tmp_path, session_compiled):
    cfg, env, lib, _ = gate_setup
    agent = runs.make_agent(cfg)
    summary, ts = runner.run(cfg, env, agent, lib, tmp_path / "gate", quiet=True,
                             compiled=session_compiled)
    assert summary["updates"] == 2
    frozen = agent.load_frozen()
    for a, b in zip(jax.tree_util.tree_leaves(frozen), jax.tree_util.tree_leaves(ts.params["experts"]),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    init = agent.init(jax.random.split(jax.random.PRNGKey(cfg.seed), 4)[2],
                      jax.tree_util.tree_map(lambda x: x[:1], ts.env_state.obs))
    moved = [not np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(init["gate"]),
                                                       jax.tree_util.tree_leaves(ts.params["gate"]))]
    assert any(moved), "the gate did not train"
    final = summary["final"]
    assert np.isfinite(final["gate/switches_per_s"])
    assert final["gate/walk_run_expert0"] + final["gate/walk_run_expert1"] == pytest.approx(1.0)
    # the run loads back, without the expert folders, and acts like the trained state
    loaded = runs.load_run(tmp_path / "gate")
    obs = ts.env_state.obs
    np.testing.assert_array_equal(
        loaded.agent.deterministic(loaded.params, loaded.normalizer, obs),
        agent.deterministic(ts.params, ts.normalizer, obs))


BASELINES = {  # config file, needs the expert runs, extra overrides
    "top2": ("top2.py", True, {}),
    "oracle": ("oracle.py", True, {}),
    "dagger": ("dagger.py", True, {}),
    "single": ("single.py", False, {}),
    "moe": ("moe.py", False, {}),
    "random_partition": ("random_partition.py", False, {"partition_parts": 2, "partition_index": 1}),
}


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_baseline_config_trains_through_the_cli(name, tiny_expert_runs, tmp_path):
    """Each baseline: its experiments/ config through `python -m telegate_jax.train` (a
    fresh process each: the compiles of six different programs stay out of the test
    process), one update of the shared PPO runner, a run that loads back."""
    import csv
    import os
    import subprocess
    import sys

    from conftest import REPO

    from telegate_jax.motion import library

    file, needs_experts, extra = BASELINES[name]
    lib_path = tmp_path / "lib.npz"
    library.save(train_helpers.two_group_library(), lib_path)
    args = [sys.executable, "-m", "telegate_jax.train", "--config", str(REPO / "experiments" / file),
            "--motions", str(lib_path), "--run_dir", str(tmp_path / name)]
    if needs_experts:
        args.append("--config.experts=" + ",".join(str(tiny_expert_runs[g]) for g in GROUPS))
    base = train_helpers.tiny_config()
    tiny = {k: base[k] for k in ("num_envs", "unroll_length", "num_minibatches", "update_epochs",
                                 "checkpoint_every", "tensorboard")}
    # eval_every=0: the in-training evaluation has tests of its own (test_train.py)
    args += [f"--config.{k}={v}" for k, v in {**tiny, "num_updates": 1, "eval_every": 0, **extra}.items()]
    out = subprocess.run(args, capture_output=True, text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"},
                         timeout=1200)
    assert out.returncode == 0, out.stderr[-3000:]
    loaded = runs.load_run(tmp_path / name)
    assert loaded.step == 1
    expected = {"dagger": "DaggerAgent", "moe": "MoEAgent", "single": "ExpertAgent",
                "random_partition": "ExpertAgent"}.get(name, "GateAgent")
    assert type(loaded.agent).__name__ == expected
    row = next(csv.DictReader(open(tmp_path / name / "metrics.csv")))
    assert np.isfinite(float(row["loss/total"]))
    if name == "dagger":
        assert np.isfinite(float(row["distill/kl"]))
    if name == "random_partition":
        assert "motions: 1 clips" in out.stderr  # one of the two clips in its half


def test_gate_cli_sets_up_the_run(tiny_expert_runs, tmp_path):
    """The gate through `python -m telegate_jax.train`: experts resolved, config written,
    envs reset (0 updates: the update itself is exercised in-process above)."""
    import os
    import subprocess
    import sys

    from conftest import REPO

    from telegate_jax.motion import library

    lib_path = tmp_path / "lib.npz"
    library.save(train_helpers.two_group_library(), lib_path)
    args = [sys.executable, "-m", "telegate_jax.train", "--config", str(REPO / "experiments/gate.py"),
            "--motions", str(lib_path), "--run_dir", str(tmp_path / "gate"),
            "--config.experts=" + ",".join(str(tiny_expert_runs[g]) for g in GROUPS)]
    base = train_helpers.tiny_config()
    args += [f"--config.{k}={base[k]}" for k in ("num_envs", "unroll_length", "num_minibatches",
                                                 "update_epochs", "checkpoint_every", "tensorboard")]
    args += ["--config.num_updates=0"]
    out = subprocess.run(args, capture_output=True, text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"},
                         timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "nothing to train: the run is at update 0 of 0" in out.stdout
    assert runs.load_config(tmp_path / "gate").expert_groups == ",".join(GROUPS)
    bad = subprocess.run(args[:-1] + ["--config.experts=" + str(tmp_path / "missing")],
                         capture_output=True, text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert bad.returncode == 2 and "missing" in bad.stderr
