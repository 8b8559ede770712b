"""PPO pieces against independent references, and the VAE's losses and gradients."""

import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from telegate_jax.nets import vae as vae_lib
from telegate_jax.ppo import losses
from telegate_jax.ppo import normalizer as norm_lib


def gae_reference(r, v, boot, term, trunc, gamma, lam):
    """Plain-numpy GAE, one env at a time, written from the definition."""
    T, N = r.shape
    adv = np.zeros((T, N))
    for n in range(N):
        running = 0.0
        for t in reversed(range(T)):
            next_value = 0.0 if term[t, n] else boot[t, n]
            delta = r[t, n] + gamma * next_value - v[t, n]
            if term[t, n] or trunc[t, n]:
                running = 0.0  # the next row is another episode
            running = delta + gamma * lam * running
            adv[t, n] = running
    return adv, adv + v


def test_gae_matches_numpy_reference_with_terminations_and_truncations():
    rng = np.random.default_rng(0)
    T, N = 13, 5
    r, v, boot = rng.normal(size=(T, N)), rng.normal(size=(T, N)), rng.normal(size=(T, N))
    term = rng.random((T, N)) < 0.15
    trunc = (rng.random((T, N)) < 0.15) & ~term
    assert term.any() and trunc.any()
    adv, ret = losses.compute_gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(boot),
                                  jnp.asarray(term), jnp.asarray(trunc), 0.97, 0.95)
    ref_adv, ref_ret = gae_reference(r, v, boot, term, trunc, 0.97, 0.95)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-5, atol=1e-5)


def test_gae_ignores_a_non_finite_bootstrap_where_the_episode_terminated():
    # the env terminates an episode whose physics went non-finite, and the critic's value
    # of that last state is NaN: it must not reach any advantage
    rng = np.random.default_rng(1)
    T, N = 9, 4
    r, v, boot = rng.normal(size=(T, N)), rng.normal(size=(T, N)), rng.normal(size=(T, N))
    term = np.zeros((T, N), bool)
    term[3, 0] = term[8, 2] = True
    boot[3, 0], boot[8, 2] = np.nan, np.inf
    trunc = np.zeros((T, N), bool)
    adv, ret = losses.compute_gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(boot),
                                  jnp.asarray(term), jnp.asarray(trunc), 0.97, 0.95)
    ref_adv, ref_ret = gae_reference(r, v, boot, term, trunc, 0.97, 0.95)
    assert np.isfinite(np.asarray(adv)).all()
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-5, atol=1e-5)


def test_ppo_loss_equals_a_hand_computation_and_clipping_engages():
    old = jnp.log(jnp.array([0.5, 0.5, 0.5, 0.5]))
    new = jnp.log(jnp.array([0.5, 0.75, 0.25, 0.55]))  # ratios 1.0, 1.5, 0.5, 1.1
    adv = jnp.array([1.0, 2.0, -1.0, -2.0])
    values, returns = jnp.array([0.0, 1.0, 2.0, 3.0]), jnp.array([1.0, 1.0, 1.0, 1.0])
    entropy = jnp.array([0.3, 0.3, 0.3, 0.3])
    total, m = losses.ppo_terms(new, old, adv, values, returns, entropy, clip=0.2, value_coef=0.5,
                                entropy_coef=0.01, normalize_advantages=False)
    # by hand: min(r A, clip(r) A) = [1, 1.2*2, 0.8*-1, 1.1*-2]
    surrogate = np.array([1.0, 2.4, -0.8, -2.2])
    policy = -surrogate.mean()
    value = 0.5 * np.mean([1.0, 0.0, 1.0, 4.0])
    ent = -0.01 * 0.3
    assert float(m["loss/policy"]) == pytest.approx(policy, rel=1e-6)
    assert float(m["loss/value"]) == pytest.approx(value, rel=1e-6)
    assert float(total) == pytest.approx(policy + value + ent, rel=1e-6)
    assert float(m["ppo/clip_fraction"]) == pytest.approx(0.5)  # ratios 1.5 and 0.5
    # clipped samples carry no gradient: d loss / d logp is zero for them
    g = jax.grad(lambda lp: losses.ppo_terms(lp, old, adv, values, returns, entropy,
                                             normalize_advantages=False)[0])(new)
    assert float(g[1]) == 0.0 and float(g[2]) == 0.0
    assert float(g[0]) != 0.0 and float(g[3]) != 0.0


def test_gaussian_log_prob_and_entropy():
    mean, log_std = jnp.array([0.5, -1.0]), jnp.log(jnp.array([0.2, 2.0]))
    x = jnp.array([0.7, 0.0])
    ref = sum(-0.5 * ((xi - m) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi)
              for xi, m, s in zip([0.7, 0.0], [0.5, -1.0], [0.2, 2.0], strict=True))
    assert float(losses.gaussian_log_prob(x, mean, log_std)) == pytest.approx(ref, rel=1e-6)
    ref_h = sum(0.5 * np.log(2 * np.pi * np.e * s**2) for s in (0.2, 2.0))
    assert float(losses.gaussian_entropy(log_std)) == pytest.approx(ref_h, rel=1e-6)


def test_vae_kl_and_recon_for_known_inputs():
    mu = jnp.zeros((2, 32)).at[1, 0].set(1.0)
    log_sigma = jnp.zeros((2, 32)).at[1, 1].set(jnp.log(2.0))
    kl = np.asarray(vae_lib.kl_divergence(mu, log_sigma))
    assert kl[0] == pytest.approx(0.0, abs=1e-7)
    # 0.5 (mu^2) + 0.5 (sigma^2 - 1 - 2 log sigma) for the two touched dimensions
    assert kl[1] == pytest.approx(0.5 * 1.0 + 0.5 * (4.0 - 1.0 - 2 * np.log(2.0)), rel=1e-6)
    pred, target = jnp.zeros((1, 3, 70)), jnp.zeros((1, 3, 70)).at[0, 0, :10].set(2.0)
    assert float(vae_lib.reconstruction_loss(pred, target)[0]) == pytest.approx(40.0 / 210)


def _tiny_expert(n, seed):
    """An expert agent, its params and normaliser, and n random observations."""
    from telegate_jax.envs.observations import Observation
    from telegate_jax.stages.expert import ExpertAgent

    agent = ExpertAgent()
    rng = np.random.default_rng(seed)
    f = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)  # noqa: E731
    obs = Observation(proprio=f(n, 96), ref=f(n, 70), history=f(n, 5, 70), future=f(n, 3, 70),
                      critic=f(n, 531))
    params = agent.init(jax.random.PRNGKey(0), obs)
    return agent, params, agent.update_normalizer(agent.init_normalizer(obs), obs), obs


def test_each_loss_term_sends_gradient_to_the_encoder():
    agent, params, norm, obs = _tiny_expert(4, 1)
    action, extras, _ = agent.sample(params, norm, obs, jax.random.PRNGKey(1))

    def encoder_grad_norm(which):
        def loss(p):
            logp, _, _, _ = agent.evaluate(p, norm, obs, extras, action)
            mean, log_std, mu, log_sigma, z = agent._forward(p, norm, obs, extras["eps"])
            return {"ppo": -logp.mean(), "recon": agent.reconstruction_loss(p, norm, obs, z),
                    "kl": vae_lib.kl_divergence(mu, log_sigma).mean()}[which]

        g = jax.grad(loss)(params)["vae"]["params"]["encoder"]
        return float(jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree_util.tree_leaves(g))))

    for which in ("ppo", "recon", "kl"):
        assert encoder_grad_norm(which) > 1e-6, which


def test_normalizer_matches_numpy_and_merges_batches():
    rng = np.random.default_rng(2)
    a, b = rng.normal(3.0, 2.0, (50, 4)), rng.normal(-1.0, 0.5, (70, 4))
    s = norm_lib.update(norm_lib.update(norm_lib.init(4), jnp.asarray(a)), jnp.asarray(b))
    both = np.concatenate([a, b])
    np.testing.assert_allclose(s.mean, both.mean(0), rtol=1e-5)
    np.testing.assert_allclose(s.std, np.sqrt(both.var(0) + norm_lib.EPS), rtol=1e-4)


def test_net_precision_reaches_the_network_matmuls_only_on_gpu():
    """`cfg.net_precision` is traced into the networks' dots (GPU); the CPU ignores it, and
    dots traced outside the context keep the process-wide precision."""
    import ml_collections

    from telegate_jax.ppo import train

    cfg = ml_collections.ConfigDict({"net_precision": "BF16_BF16_F32_X3"})
    x = jnp.ones((8, 8))

    def lowered(backend):
        def f(a):
            with train.net_precision(cfg, backend):
                inside = a @ a
            return inside, a @ (2 * a)  # the second: outside, like the physics
        return [ln for ln in jax.jit(f).lower(x).as_text().splitlines() if "dot_general" in ln]

    gpu = lowered("gpu")
    assert len(gpu) == 2 and "bf16" in gpu[0] and "bf16" not in gpu[1]
    assert not any("bf16" in ln for ln in lowered("cpu"))
    assert not any("bf16" in ln for ln in lowered(None))  # this CPU machine: a no-op
    cfg.net_precision = ""
    assert not any("bf16" in ln for ln in lowered("gpu"))


def test_precision_benchmark_batch_is_on_policy():
    """bench/net_precision.py times the loss on the policy's own samples: PPO ratio 1."""
    from conftest import bench_module

    bench = bench_module("net_precision")
    agent, params, norm, obs = _tiny_expert(6, 2)
    batch = bench.on_policy_batch(agent, params, norm, obs, jax.random.PRNGKey(3))
    logp, *_ = agent.evaluate(params, norm, obs, batch["extras"], batch["action"])
    np.testing.assert_allclose(np.exp(logp - batch["logp"]), 1.0, atol=1e-4)


def test_net_parts_benchmark_accounts_for_the_sgd_step(tmp_path):
    """bench/net_parts.py (`bench/gpu.sh netparts`) on the default recipe's VAE settings: a
    row per part and the whole step, and the parts' FLOPs (the attention core is inside the
    encoder) add up to nearly all of the step's, the rest being the losses and Adam."""
    from conftest import bench_module

    from telegate_jax.stages import expert

    out = tmp_path / "parts.json"
    bench_module("net_parts").main(["--minibatch", "16", "--repeats", "1", "--json", str(out)])
    report = json.loads(out.read_text())
    recipe = expert.expert_config()
    assert (report["vae_dtype"], report["recon_fraction"]) == (recipe.vae_dtype, recipe.vae_recon_fraction)
    rows = {r["part"]: r for r in report["rows"]["einsum"]}
    assert set(rows) == {"encoder", "decoder", "attention", "actor", "critic", "sgd step"}
    assert all(r["ms"] > 0 and r["mflop_per_sample"] > 0 for r in rows.values())
    parts = sum(rows[k]["mflop_per_sample"] for k in ("encoder", "decoder", "actor", "critic"))
    assert 0.9 * rows["sgd step"]["mflop_per_sample"] < parts <= rows["sgd step"]["mflop_per_sample"]


def test_eta_counts_remaining_updates_or_the_wall_limit_whichever_ends_first():
    from telegate_jax.ppo.runner import eta_s

    # 2289 updates configured, 8 done at 53.3 s each: without a wall limit, all the rest
    assert eta_s(8, 2289, 53.3) == pytest.approx(53.3 * 2281)
    # a 60-minute box with 3000 s left: the run stops after the update in flight at the limit
    assert eta_s(8, 2289, 53.3, wall_left_s=3000.0) == pytest.approx(53.3 * 57)
    # few updates left end before the limit; a limit already passed leaves nothing
    assert eta_s(2287, 2289, 53.3, wall_left_s=3000.0) == pytest.approx(106.6)
    assert eta_s(8, 2289, 53.3, wall_left_s=-5.0) == 0.0


def test_logger_keeps_nan_in_the_csv_and_leaves_it_out_of_tensorboard(tmp_path):
    import csv

    from telegate_jax.ppo.runner import Logger

    class Scalars:  # stands in for tensorboardX's writer
        def __init__(self):
            self.calls = []

        def add_scalar(self, key, value, step):
            self.calls.append((key, value, step))

        def flush(self):
            pass

        def close(self):
            pass

    logger = Logger(tmp_path, use_tensorboard=False)
    logger.tb = Scalars()
    logger.write({"update": 1, "env_steps": 160, "rollout/episode_length": float("nan"), "loss/total": 2.5})
    logger.write({"update": 2, "env_steps": 320, "rollout/episode_length": 28.0, "loss/total": 1.5})
    logger.close()
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert rows[0]["rollout/episode_length"] == "nan" and rows[1]["rollout/episode_length"] == "28.0"
    assert logger.tb.calls == [("loss/total", 2.5, 160), ("rollout/episode_length", 28.0, 320),
                               ("loss/total", 1.5, 320)]


def test_logger_continuing_a_csv_keeps_its_rows_and_widens_its_header_for_new_columns(tmp_path):
    """A resumed or continued run appends to the metrics.csv that is there; a column the
    earlier rows lack (a config that logs more) is added, not silently dropped."""
    import csv

    from telegate_jax.ppo.runner import Logger

    first = Logger(tmp_path, use_tensorboard=False)
    first.write({"update": 1, "env_steps": 10, "loss/total": 2.5})
    later = Logger(tmp_path, use_tensorboard=False)
    later.write({"update": 2, "env_steps": 20, "loss/total": 1.5, "eval/sr": 0.25})
    later.write({"update": 3, "env_steps": 30, "loss/total": 1.0, "eval/sr": 0.5})
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    assert [r["update"] for r in rows] == ["1", "2", "3"]
    assert [r["eval/sr"] for r in rows] == ["", "0.25", "0.5"]
    assert [r["loss/total"] for r in rows] == ["2.5", "1.5", "1.0"]


def test_train_rate_benchmark_reports_physics_env_and_training_from_one_process(tmp_path):
    """bench/train_rate.py on a CPU-sized config: three positive rates, their ratios and
    the update's split, all from measured times (nothing asserted about speed)."""
    import json

    from conftest import bench_module

    out = tmp_path / "rate.json"
    rc = bench_module("train_rate").main([
        "--config", "experiments/smoke.py", "--updates", "1", "--json", str(out),
        "--set", "num_envs=4", "--set", "unroll_length=4", "--set", "num_minibatches=2",
        "--set", "update_epochs=1", "--set", "synth_minutes=2.0"])
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["physics"] > 0 and r["env"] > 0 and r["training"] > 0
    assert r["training_over_env"] == pytest.approx(r["training"] / r["env"])
    # the env again with every env on the shared nominal model: the per-env models' cost
    assert r["env_nominal"] > 0
    assert r["randomization_cost"] == pytest.approx(r["env_nominal"] / r["env"] - 1.0)
    assert r["env_share_of_update_s"] + r["networks_share_of_update_s"] == pytest.approx(r["update_s"])
    # the physics runs the env's own model: the default recipe's lower legs' contacts, not
    # the whole scene's, so the training / env / physics rates compare like for like
    from mujoco import mjx

    from telegate_jax.envs import bench
    from telegate_jax.envs.tracking import TrackingEnv
    from telegate_jax.stages.expert import expert_config

    env = TrackingEnv(expert_config().env)
    assert r["contacts"] == env.config.contacts == "lower_legs"
    # MJX allocates a static contact count per model: the whole scene's without a compile
    whole = int(np.asarray(mjx.make_data(bench.scene_model("fast"))._impl.ncon).reshape(-1)[0])
    assert r["ncon"] == int(np.asarray(env.template._impl.ncon).reshape(-1)[0]) < whole
    # --training-only (bench/gpu.sh xlaflags): the updates alone, the first one's compile timed
    only = tmp_path / "only.json"
    assert bench_module("train_rate").main([
        "--config", "experiments/smoke.py", "--updates", "1", "--json", str(only), "--training-only",
        "--set", "num_envs=4", "--set", "unroll_length=4", "--set", "num_minibatches=2",
        "--set", "update_epochs=1", "--set", "synth_minutes=2.0"]) == 0
    r = json.loads(only.read_text())
    assert "physics" not in r and "env" not in r
    assert r["training"] > 0 and r["first_update_s"] > 0
    assert r["first_update_parts"]["compile_s"] > 0   # the update compiled ahead, timed apart


def test_profile_update_attributes_device_time_to_phases_and_parts(tmp_path):
    """bench/profile_update.py's reading of a jax.profiler trace: an actor's gradient traced
    under the `learn` scope is found as learn / actor, forward and backward; the busy time
    is the union of the kernels' intervals, never more than their sum."""
    import collections

    import jax
    import jax.numpy as jnp
    from conftest import bench_module

    from telegate_jax.nets import policy

    prof = bench_module("profile_update")
    assert prof.busy_us([{"ts": 0.0, "dur": 10.0}, {"ts": 5.0, "dur": 10.0},
                         {"ts": 20.0, "dur": 5.0}]) == pytest.approx(20.0)
    assert prof.classify("jit(u)/rollout/while/body/env/vmap(physics)/while/solve") == (
        "rollout", "physics", "forward")
    assert prof.classify("jit(u)/learn/while/transpose(jvp(VAE))/decoder/Dense_0/dot") == (
        "learn", "VAE decoder", "backward")

    # the VAE as the expert agent calls it (`apply(..., method=VAE.encode / VAE.decode)`):
    # every op of its compiled gradient lands on the encoder or the decoder
    from telegate_jax.nets import vae

    model = vae.VAE()
    hist, eps = jnp.zeros((2, 5, 70)), jnp.zeros((2, vae.LATENT_DIM))
    vae_params = model.init(jax.random.PRNGKey(0), hist, eps)

    def vae_loss(p, hist):
        mu, _ = model.apply(p, hist, method=vae.VAE.encode)
        return jnp.sum(model.apply(p, mu, method=vae.VAE.decode) ** 2)

    with jax.named_scope("learn"):
        hlo = jax.jit(jax.grad(vae_loss)).lower(vae_params, hist).compile().as_text()
    parts = collections.Counter(prof.classify(n)[1:] for n in prof.op_names(hlo).values()
                                if "VAE" in n)
    assert parts[("VAE encoder", "forward")] and parts[("VAE encoder", "backward")]
    assert parts[("VAE decoder", "forward")] and parts[("VAE decoder", "backward")]
    assert set(parts) == {(f"VAE {c}", d) for c in ("encoder", "decoder")
                          for d in ("forward", "backward")}

    actor = policy.Actor(hidden=(64, 64))
    x = jnp.ones((256, 40))
    params = actor.init(jax.random.PRNGKey(0), x[:, :20], x[:, 20:30], x[:, 30:])

    def step(p, x):
        with jax.named_scope("learn"):
            return jax.grad(lambda p: jnp.sum(actor.apply(p, x[:, :20], x[:, 20:30], x[:, 30:])[0] ** 2))(p)

    compiled = jax.jit(step).lower(params, x).compile()
    names = prof.op_names(compiled.as_text())
    assert any("Actor" in n for n in names.values())
    jax.block_until_ready(compiled(params, x))
    with jax.profiler.trace(str(tmp_path)):
        for _ in range(3):
            out = compiled(params, x)
        jax.block_until_ready(out)
    events, _ = prof.kernel_events(prof.load_trace(str(tmp_path)))
    r = prof.summarise(events, names, updates=3, wall_s=1.0, top=5)
    found = {(g["phase"], g["part"], g["direction"]) for g in r["groups"] if g["s_per_update"] > 0}
    assert {("learn", "actor", "forward"), ("learn", "actor", "backward")} <= found
    assert 0 < r["busy_s_per_update"] <= r["kernel_s_per_update"] + 1e-12
    assert sum(g["s_per_update"] for g in r["groups"]) == pytest.approx(r["kernel_s_per_update"])
    # a kernel run inside a command buffer (XLA:GPU's CUDA graphs): the trace names the
    # buffer's instruction, the kernel's name its fusion
    names = {"command_buffer_7": "", "loop_add_fusion.3": "jit(u)/learn/Actor/add",
             "input_reduce_fusion": "jit(u)/rollout/env/vmap(physics)/while/solve/reduce"}
    events = [{"ts": 0.0, "dur": 4.0, "name": "loop_add_fusion_3", "args": {"hlo_op": "command_buffer_7"}},
              {"ts": 4.0, "dur": 2.0, "name": "input_reduce_fusion", "args": {"hlo_op": "command_buffer_7"}},
              {"ts": 6.0, "dur": 1.0, "name": "memcpy", "args": {"hlo_op": "command_buffer_7"}}]
    r = prof.summarise(events, names, updates=1, wall_s=1.0, top=5)
    got = {(g["phase"], g["part"]): g["s_per_update"] * 1e6 for g in r["groups"]}
    assert got == pytest.approx({("learn", "actor"): 4.0, ("rollout", "physics"): 2.0,
                                 ("other", "unattributed"): 1.0})
    assert {o["op"] for o in r["top_ops"]} == {"loop_add_fusion.3", "input_reduce_fusion",
                                                "command_buffer_7"}
    with pytest.raises(FileNotFoundError, match="no .*trace"):
        prof.load_trace(str(tmp_path / "empty"))


def test_the_divergence_check_finds_a_non_finite_value_in_any_float_leaf():
    from telegate_jax.ppo import runner
    params = {"actor": {"w": np.ones((3, 4), np.float32), "b": np.zeros(4, np.float32)},
              "vae": {"w": np.ones((2, 2), np.float32)}, "count": np.array(7, np.int32)}
    assert runner._finite(params)
    for leaf, value in [("actor/w", np.nan), ("actor/b", np.inf), ("vae/w", -np.inf)]:
        bad = jax.tree_util.tree_map(np.copy, params)
        group, name = leaf.split("/")
        bad[group][name].flat[-1] = value
        assert not runner._finite(bad), leaf
    # integer leaves are not checked (they cannot hold a NaN)
    assert runner._finite({**params, "count": np.array(-1, np.int32)})


def test_the_tensorboard_logger_starts_without_importing_torch(tmp_path):
    """tensorboardX's writer imports torch where it is installed (seconds of a GPU
    machine's start); the Logger keeps it out and leaves torch importable afterwards. A
    stand-in torch package records whether it was imported."""
    import subprocess
    import textwrap

    fake = tmp_path / "site" / "torch"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text(
        f"open({str(tmp_path / 'imported')!r}, 'a').write('torch\\n')\n")
    code = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from telegate_jax.ppo.runner import Logger
        logger = Logger(Path({str(tmp_path / 'run')!r}), use_tensorboard=True)
        assert logger.tb is not None, "tensorboardX is a dependency"
        logger.write({{"update": 1, "env_steps": 10, "loss/total": 2.5}})
        logger.close()
        assert "torch" not in sys.modules
        import torch  # the stand-in: importable once the Logger is made
    """)
    (tmp_path / "run").mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(tmp_path / "site")] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    # imported once: by the script's own `import torch`, not by tensorboardX
    assert (tmp_path / "imported").read_text() == "torch\n"
    assert list((tmp_path / "run" / "tb").iterdir())   # the event file was written
