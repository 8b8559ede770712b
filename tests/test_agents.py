"""Every stage's agent satisfies the agent interface the trainer and evaluation rely on."""

import pytest
import train_helpers

from telegate_jax.stages import agent as agent_lib
from telegate_jax.stages import baselines, expert, gate


@pytest.mark.parametrize("make", [
    lambda: expert.make_agent(train_helpers.tiny_config()),
    lambda: gate.GateAgent(4, expert.make_agent(train_helpers.tiny_config()), mode="top1"),
    lambda: gate.GateAgent(4, expert.make_agent(train_helpers.tiny_config()), mode="top2"),
    lambda: gate.GateAgent(4, expert.make_agent(train_helpers.tiny_config()), mode="oracle"),
    lambda: baselines.MoEAgent(4),
    lambda: baselines.DaggerAgent(gate.GateAgent(2, expert.make_agent(train_helpers.tiny_config()),
                                                 mode="oracle")),
], ids=["expert", "gate-top1", "gate-top2", "oracle", "moe", "dagger"])
def test_each_agent_satisfies_the_protocol(make):
    a = make()
    assert isinstance(a, agent_lib.Agent)
    assert a.gated == isinstance(a, gate.GateAgent)
    assert a.num_experts >= 1 and isinstance(a.frozen_keys, tuple)
    assert not a.use_vae or hasattr(a, "predict_future")


def test_the_stage_table_knows_every_stage_once():
    from telegate_jax.stages import runs

    assert sorted(runs.AGENT_FACTORIES) == ["dagger", "expert", "gate", "moe"]
    with pytest.raises(ValueError, match="unknown stage 'nope'"):
        runs.make_agent(train_helpers.tiny_config(stage="nope"))


def test_broadcast_attention_computes_the_einsum_attention():
    """nets.vae.broadcast_attention against flax's dot_product_attention: same params, same
    outputs and gradients (up to float rounding), so either can run the VAE."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from telegate_jax.nets import vae as vae_lib

    hist = jax.random.normal(jax.random.PRNGKey(0), (16, 5, 70))
    eps = jax.random.normal(jax.random.PRNGKey(1), (16, vae_lib.LATENT_DIM))
    einsum = vae_lib.VAE()
    broadcast = vae_lib.VAE(encoder=vae_lib.Encoder(attention="broadcast"),
                            decoder=vae_lib.Decoder(attention="broadcast"))
    params = einsum.init(jax.random.PRNGKey(2), hist, eps)
    for a, b in zip(einsum.apply(params, hist, eps), broadcast.apply(params, hist, eps)):
        np.testing.assert_allclose(a, b, atol=2e-5, rtol=1e-5)

    def loss(module):
        def f(p):
            mu, log_sigma, _, recon = module.apply(p, hist, eps)
            return jnp.mean(recon**2) + jnp.mean(vae_lib.kl_divergence(mu, log_sigma))
        return f

    flat = lambda t: jnp.concatenate([x.ravel() for x in jax.tree_util.tree_leaves(t)])  # noqa: E731
    g_einsum, g_broadcast = flat(jax.grad(loss(einsum))(params)), flat(jax.grad(loss(broadcast))(params))
    assert float(jnp.linalg.norm(g_einsum)) > 0
    assert float(jnp.linalg.norm(g_einsum - g_broadcast) / jnp.linalg.norm(g_einsum)) < 1e-5
    # with the bfloat16 VAE (the fast recipes'): as close to float32's VAE as einsum is
    rel = lambda a, b: float(jnp.linalg.norm(a - b) / jnp.linalg.norm(a))  # noqa: E731
    bf16 = {a: vae_lib.VAE(encoder=vae_lib.Encoder(attention=a, dtype="bfloat16"),
                           decoder=vae_lib.Decoder(attention=a, dtype="bfloat16"))
            for a in ("einsum", "broadcast")}
    out32 = einsum.apply(params, hist, eps)
    err = {a: [rel(x, y) for x, y in zip(out32, m.apply(params, hist, eps))] for a, m in bf16.items()}
    for e_einsum, e_broadcast in zip(err["einsum"], err["broadcast"]):   # mu, log sigma, z, recon
        assert e_broadcast <= 1.25 * e_einsum + 1e-6
    g_bf16 = {a: flat(jax.grad(loss(m))(params)) for a, m in bf16.items()}
    assert rel(g_einsum, g_bf16["broadcast"]) <= 1.25 * rel(g_einsum, g_bf16["einsum"])
    with pytest.raises(ValueError):
        vae_lib.broadcast_attention(hist, hist, hist, mask=jnp.ones((16, 5, 5), bool))
    cfg = expert.expert_config()
    # the fast recipes' `auto`: broadcast on a GPU, einsum on a CPU (which compiles it slower)
    assert cfg.vae_attention == "auto" and expert.expert_config(recipe="paper").vae_attention == "einsum"
    assert [vae_lib.attention_for_backend("auto", b) for b in ("gpu", "cpu")] == ["broadcast", "einsum"]
    assert vae_lib.attention_for_backend("broadcast", "cpu") == "broadcast"
    assert expert.make_agent(cfg).vae.encoder.attention == vae_lib.attention_for_backend("auto")
    cfg.vae_attention = "broadcast"
    assert expert.make_agent(cfg).vae.encoder.attention == "broadcast"
    cfg.vae_attention = "flash"
    with pytest.raises(ValueError, match="vae_attention 'flash'"):
        expert.make_agent(cfg)


def test_bfloat16_vae_is_the_float32_vae_within_bfloat16_rounding():
    """vae_dtype=bfloat16 (mixed precision): the same parameter tree, float32 outputs, and
    the float32 VAE's latent, reconstruction and gradient within bfloat16's rounding."""
    import jax
    import jax.numpy as jnp

    from telegate_jax.nets import vae as vae_lib

    hist = jax.random.normal(jax.random.PRNGKey(0), (64, 5, 70))
    eps = jax.random.normal(jax.random.PRNGKey(1), (64, vae_lib.LATENT_DIM))
    f32 = vae_lib.VAE()
    bf16 = vae_lib.VAE(encoder=vae_lib.Encoder(dtype="bfloat16"), decoder=vae_lib.Decoder(dtype="bfloat16"))
    params = f32.init(jax.random.PRNGKey(2), hist, eps)
    assert (jax.tree_util.tree_structure(bf16.init(jax.random.PRNGKey(2), hist, eps))
            == jax.tree_util.tree_structure(params))
    rel = lambda a, b: float(jnp.linalg.norm(a - b) / jnp.linalg.norm(a))  # noqa: E731
    out32, out16 = f32.apply(params, hist, eps), bf16.apply(params, hist, eps)
    for a, b in zip(out32, out16):  # (mu, log sigma, z, recon)
        assert b.dtype == jnp.float32
        assert rel(a, b) < 3e-2   # bfloat16 keeps 8 bits of mantissa: ~4e-3 per rounding
    assert rel(out32[0], out16[0]) > 1e-4 and rel(out32[3], out16[3]) > 1e-4  # it ran in bfloat16

    def loss(module):
        def f(p):
            mu, log_sigma, _, recon = module.apply(p, hist, eps)
            return jnp.mean(recon**2) + jnp.mean(mu**2) + jnp.mean(vae_lib.kl_divergence(mu, log_sigma))
        return f

    flat = lambda t: jnp.concatenate([x.ravel() for x in jax.tree_util.tree_leaves(t)])  # noqa: E731
    g32, g16 = flat(jax.grad(loss(f32))(params)), flat(jax.grad(loss(bf16))(params))
    assert g16.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(g16)))
    assert rel(g32, g16) < 5e-2
    cfg = expert.expert_config()
    assert cfg.vae_dtype == "bfloat16" and expert.expert_config(recipe="paper").vae_dtype == "float32"
    cfg.vae_dtype = "bfloat16"
    assert expert.make_agent(cfg).vae.decoder.dtype == "bfloat16"
    cfg.vae_dtype = "float16"
    with pytest.raises(ValueError, match="vae_dtype 'float16'"):
        expert.make_agent(cfg)


def test_encoder_last_layer_on_cls_alone_is_the_full_encoder_for_less_work():
    """The encoder's last layer computes only the [CLS] token (its output is all that is
    read): same parameter tree, the same (mu, log sigma) and gradients as the layer over all
    6 tokens, and fewer FLOPs by XLA's own count."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from telegate_jax.nets import vae as vae_lib

    hist = jax.random.normal(jax.random.PRNGKey(0), (16, 5, 70))
    cls_only, full = vae_lib.Encoder(), vae_lib.Encoder(last_layer_cls_only=False)
    params = cls_only.init(jax.random.PRNGKey(2), hist)
    assert (jax.tree_util.tree_structure(params)
            == jax.tree_util.tree_structure(full.init(jax.random.PRNGKey(2), hist)))
    for a, b in zip(cls_only.apply(params, hist), full.apply(params, hist)):
        np.testing.assert_allclose(a, b, atol=2e-5, rtol=1e-5)
    assert not np.allclose(cls_only.apply(params, hist)[0],
                           cls_only.apply(params, hist[:, ::-1])[0], atol=1e-3)  # reads every frame

    def loss(module):
        return lambda p: sum(jnp.mean(jnp.sin(o)) for o in module.apply(p, hist))

    flat = lambda t: np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(t)])  # noqa: E731
    g_cls, g_full = flat(jax.grad(loss(cls_only))(params)), flat(jax.grad(loss(full))(params))
    assert np.linalg.norm(g_cls - g_full) <= 1e-4 * np.linalg.norm(g_full)

    def flops(module):
        cost = jax.jit(lambda p: module.apply(p, hist)).lower(params).compile().cost_analysis()
        return (cost[0] if isinstance(cost, list) else cost)["flops"]

    assert flops(cls_only) < 0.85 * flops(full)


def test_reconstruction_loss_on_a_fraction_is_that_subsample_of_the_full_loss():
    """vae_recon_fraction f < 1: the decoder runs on the first f of the minibatch only;
    its loss is exactly the per-sample reconstruction MSE (the VAE module's own forward)
    averaged over those samples, the gradient still reaches the decoder, and XLA counts
    fewer FLOPs for the learning loss. f = 1 is the full loss; f outside (0, 1] is refused."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from telegate_jax.envs.observations import Observation
    from telegate_jax.nets import vae as vae_lib
    from telegate_jax.ppo import normalizer as norm_lib

    n = 64
    rng = np.random.default_rng(0)
    f = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)  # noqa: E731
    obs = Observation(proprio=f(n, 96), ref=f(n, 70), history=f(n, 5, 70), future=f(n, 3, 70),
                      critic=f(n, 531))
    full, quarter = expert.ExpertAgent(), expert.ExpertAgent(recon_fraction=0.25)
    params = full.init(jax.random.PRNGKey(0), obs)
    norm = full.update_normalizer(full.init_normalizer(obs), obs)
    eps = vae_lib.sample_eps(jax.random.PRNGKey(1), (n,))
    hist, target = norm_lib.normalize(norm["ref"], obs.history), norm_lib.normalize(norm["ref"], obs.future)
    *_, recon = full.vae.apply(params["vae"], hist, eps)  # the module's forward: decoder on all
    per_sample = np.asarray(vae_lib.reconstruction_loss(recon, target))
    z = full._forward(params, norm, obs, eps)[-1]
    np.testing.assert_allclose(full.reconstruction_loss(params, norm, obs, z), per_sample.mean(), rtol=1e-5)
    np.testing.assert_allclose(quarter.reconstruction_loss(params, norm, obs, z), per_sample[:16].mean(),
                               rtol=1e-5)
    assert abs(per_sample[:16].mean() - per_sample.mean()) > 1e-4  # a different estimate of it

    action, extras, _ = full.sample(params, norm, obs, jax.random.PRNGKey(2))

    def aux(agent):
        return lambda p: agent.evaluate(p, norm, obs, extras, action)[2]

    g = jax.grad(aux(quarter))(params)["vae"]["params"]["decoder"]
    assert sum(float(jnp.sum(x**2)) for x in jax.tree_util.tree_leaves(g)) > 0

    def flops(agent):
        cost = jax.jit(jax.grad(aux(agent))).lower(params).compile().cost_analysis()
        return (cost[0] if isinstance(cost, list) else cost)["flops"]

    assert flops(quarter) < 0.85 * flops(full)
    cfg = expert.expert_config()
    assert cfg.vae_recon_fraction == 0.25 and expert.expert_config(recipe="paper").vae_recon_fraction == 1.0
    cfg.vae_recon_fraction = 0.25
    assert expert.make_agent(cfg).recon_fraction == 0.25
    for bad in (0.0, 1.5):
        cfg.vae_recon_fraction = bad
        with pytest.raises(ValueError, match="vae_recon_fraction"):
            expert.make_agent(cfg)


def test_alpha_scales_the_residual_once():
    """The paper names alpha at the actor's output and again in the PD target; applied at
    both, a run's alpha = 1.5 would bound the residual at 2.25 rad. A saturated actor
    outputs 1 whatever alpha is, and the deployed target moves 1.5 rad off the reference."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from telegate_jax import deploy, robot

    cfg = train_helpers.tiny_config()
    cfg.env.alpha = 1.5
    actor = expert.make_agent(cfg).actor
    proprio, ref, z = jnp.zeros((1, 96)), jnp.zeros((1, 70)), jnp.zeros((1, 32))
    params = actor.init(jax.random.PRNGKey(0), proprio, ref, z)
    last = max(k for k in params["params"]["MLP_0"] if k.startswith("Dense_"))
    params = jax.tree_util.tree_map_with_path(
        lambda path, x: x + 100.0 if last in str(path) and "bias" in str(path) else x, params)
    mean, _ = actor.apply(params, proprio, ref, z)
    np.testing.assert_array_equal(np.asarray(mean), 1.0)

    stats = lambda n: deploy.Stats(np.zeros(n, np.float32), np.ones(n, np.float32))  # noqa: E731
    n = robot.NUM_JOINTS
    saturated = [(np.zeros((96 + 70, n), np.float32), np.full(n, 100.0, np.float32))]
    numpy_actor = deploy.Expert("walk_run", saturated, None, stats(96), stats(70))
    action = numpy_actor(np.zeros(96, np.float32), np.zeros(70, np.float32), None)
    np.testing.assert_array_equal(action, 1.0)
    meta = {"control": {"alpha": 1.5}, "robot": {"joint_limits": robot.JOINT_LIMITS.tolist()},
            "observation": {"history_offsets": [-1]}}
    target = deploy.Policy(meta, [numpy_actor], None).target(action, robot.DEFAULT_JOINT_POS)
    hip = robot.joint_index("left_hip_pitch_joint")
    assert target[hip] - robot.DEFAULT_JOINT_POS[hip] == 1.5
