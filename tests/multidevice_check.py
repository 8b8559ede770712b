"""Run by tests/test_train.py in a subprocess with two fake CPU devices: one update on a
2-device mesh must equal one update on 1 device with the same total batch."""

import os
import sys

os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
os.environ.setdefault("JAX_PLATFORMS", "cpu")
sys.path.insert(0, os.path.dirname(__file__))

import jax  # noqa: E402
import numpy as np  # noqa: E402
import train_helpers  # noqa: E402

from telegate_jax import jax_cache  # noqa: E402
from telegate_jax.envs.tracking import TrackingEnv  # noqa: E402
from telegate_jax.ppo import runner, train  # noqa: E402
from telegate_jax.stages import expert  # noqa: E402


def one_update(mesh, cfg, env, agent, lib):
    params = env.default_params(lib)
    ts = runner.init_state(env, agent, cfg, params, lib.to_device(), mesh)
    fn = train.compile_update(env, agent, cfg, train.make_optimizer(cfg), mesh, ts)
    ts, metrics = fn(ts, params, lib.to_device())
    # replicated leaves must hold bitwise the same values on every device after the update
    for leaf in jax.tree_util.tree_leaves((ts.params, ts.opt_state, ts.normalizer)):
        shards = [np.asarray(s.data) for s in leaf.addressable_shards]
        for other in shards[1:]:
            np.testing.assert_array_equal(shards[0], other)
    return jax.device_get(ts), jax.device_get(metrics)


def main():
    jax_cache.enable()
    assert jax.device_count() == 2, jax.devices()
    # one minibatch: the gradient is then the mean over the same samples on 1 or 2 devices
    cfg = train_helpers.tiny_config(num_minibatches=1, update_epochs=2)
    # the default physics profile: the fast one's 5 ms steps amplify the float rounding of
    # differently vectorised batches to ~2e-4 rad in four steps, which says nothing about
    # the data-parallel plumbing checked here
    cfg.env.profile = "default"
    # the whole reconstruction loss in float32: a quarter of each device's shard is another
    # (equally unbiased) subsample than a quarter of the whole minibatch, and bfloat16
    # rounding would hide the plumbing's exactness too
    cfg.vae_recon_fraction, cfg.vae_dtype = 1.0, "float32"
    env, agent, lib = TrackingEnv(cfg.env), expert.make_agent(cfg), train_helpers.tiny_library()
    one, m1 = one_update(train.make_mesh(jax.devices()[:1]), cfg, env, agent, lib)
    two, m2 = one_update(train.make_mesh(jax.devices()), cfg, env, agent, lib)
    worst = 0.0
    leaves = jax.tree_util.tree_leaves
    for a, b in zip(leaves(one.params), leaves(two.params), strict=True):
        worst = max(worst, float(np.max(np.abs(a - b))))
    # same rollout up to float rounding (XLA vectorises a batch of 2 and of 4 differently)
    np.testing.assert_allclose(one.env_state.data.qpos, two.env_state.data.qpos, atol=1e-5)
    for a, b in zip(leaves(one.normalizer), leaves(two.normalizer), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    start = runner.init_state(env, agent, cfg, env.default_params(lib), lib.to_device(),
                              train.make_mesh(jax.devices()[:1]))
    moved = max(float(np.max(np.abs(a - b)))
                for a, b in zip(leaves(one.params), leaves(start.params), strict=True))
    print(f"max |param difference| 1 vs 2 devices: {worst:.3e}; update moved params by up to {moved:.3e}; "
          f"loss {float(m1['loss/total']):.6f} vs {float(m2['loss/total']):.6f}")
    assert moved > 1e-4, "the update did not change the parameters"
    leaves2 = zip(leaves(one.params), leaves(two.params), strict=True)
    diffs = np.concatenate([np.abs(a - b).ravel() for a, b in leaves2])
    # Adam turns float-rounding differences of near-zero gradients into steps of up to lr,
    # so a few entries may differ by up to lr per step; nearly all must agree to 1e-6
    share = float((diffs > 1e-6).mean())
    print(f"share of parameters differing by more than 1e-6: {share:.2e}")
    assert share < 1e-3, share
    # Adam moves a parameter by at most the learning rate per step; the adaptive-KL schedule
    # may raise the rate 1.5x per step
    steps = cfg.update_epochs * cfg.num_minibatches
    assert worst <= cfg.learning_rate * 1.5 ** steps * steps * 1.01, worst
    np.testing.assert_allclose(float(m1["opt/grad_norm"]), float(m2["opt/grad_norm"]), rtol=1e-5)
    np.testing.assert_allclose(float(m1["loss/total"]), float(m2["loss/total"]), rtol=1e-5)


if __name__ == "__main__":
    main()
