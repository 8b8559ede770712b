"""Small, fast training setups shared by the training tests (not collected by pytest)."""

import numpy as np

from telegate_jax import robot
from telegate_jax.motion import kinematics, library
from telegate_jax.stages import expert


def sway_clip(seconds=3.0, name="walk_sway"):
    """Standing with the arms and waist swaying: easy to track, cheap to build."""
    fps = 50.0
    T = int(round(seconds * fps)) + 1
    t = np.arange(T) / fps
    joints = np.tile(robot.DEFAULT_JOINT_POS, (T, 1))
    for j in robot.ARM_JOINTS:
        joints[:, j] += 0.2 * np.sin(1.2 * t + j)
    pos = np.stack([0 * t, 0 * t, robot.DEFAULT_ROOT_HEIGHT + 0 * t], -1)
    quat = np.tile([1.0, 0, 0, 0], (T, 1))
    return kinematics.make_clip(name, pos, quat, joints, fps, category="walk")


def tiny_library():
    return library.build_library([sway_clip()])


def tiny_config(**overrides):
    c = expert.expert_config(name="test")
    c.num_envs = 4
    c.unroll_length = 4
    c.num_minibatches = 2
    c.update_epochs = 1
    c.num_updates = 4
    c.checkpoint_every = 0
    c.tensorboard = False
    for k, v in overrides.items():
        setattr(c, k, v)
    return c


def deterministic_score(env, agent, params, normalizer, library, num_envs=2, steps=80, seed=123):
    """Mean survival (steps, capped) and mean tracking reward per alive step of the
    deterministic policy, with noise, randomisation and pushes off, from fixed resets."""
    import jax
    import jax.numpy as jnp

    from telegate_jax.envs import rewards

    env_params = env.default_params(library).replace(
        noise_scale=jnp.float32(0.0), randomize_scale=jnp.float32(0.0), push_scale=jnp.float32(0.0))
    lib = library.to_device()

    @jax.jit
    def run(params, normalizer):
        state = env.reset_batch(env_params, lib, jax.random.PRNGKey(seed), num_envs)

        def body(carry, _):
            s, alive = carry
            a = jax.vmap(agent.deterministic, in_axes=(None, None, 0))(params, normalizer, s.obs)
            s = env.step_batch(env_params, lib, s, a)
            track = sum(s.metrics["reward/" + k] for k in rewards.TRACKING_TERMS)
            alive_now = alive & ~s.terminated
            return (s, alive_now), (alive_now, track * alive_now)

        _, (alive, track) = jax.lax.scan(body, (state, jnp.ones(num_envs, bool)), None, length=steps)
        return alive.sum(0).mean(), track.sum() / jnp.maximum(alive.sum(), 1)

    survival, track = run(params, normalizer)
    return float(survival), float(track)
