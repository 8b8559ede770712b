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


def example_observation(batch=1):
    """Zero observations of the env's shapes (for building networks without an env)."""
    import jax.numpy as jnp

    from telegate_jax.envs import observations as obs
    from telegate_jax.envs.tracking import CRITIC_DIM

    z = lambda *shape: jnp.zeros((batch,) + shape)  # noqa: E731
    return obs.Observation(proprio=z(obs.PROPRIO_DIM), ref=z(obs.REF_DIM),
                           history=z(obs.NUM_HISTORY, obs.REF_DIM), future=z(obs.NUM_FUTURE, obs.REF_DIM),
                           critic=z(CRITIC_DIM))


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


_SCORERS = {}  # one jitted scorer per setup: a second trace of the same program can lower
# to a module that differs in its private function numbering, and so miss the compile cache


def deterministic_score(env, agent, params, normalizer, library, num_envs=2, steps=80, seed=123):
    """Mean survival (steps, capped) and mean tracking reward per alive step of the
    deterministic policy, with noise, randomisation and pushes off, from fixed resets."""
    key = (id(env), id(agent), id(library), num_envs, steps, seed)
    if key not in _SCORERS:
        _SCORERS[key] = (_make_scorer(env, agent, library, num_envs, steps, seed), env, agent, library)
    survival, track = _SCORERS[key][0](params, normalizer)
    return float(survival), float(track)


def _make_scorer(env, agent, library, num_envs, steps, seed):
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

    return run


def two_group_library():
    """A walk clip and a dance clip of the same length: two expert groups, and the two
    single-group selections share array shapes (and so one compiled update)."""
    clips = [sway_clip(name="walk_sway"), sway_clip(name="dance_sway")]
    clips[1] = kinematics.make_clip("dance_sway", clips[1].root_pos, clips[1].root_quat,
                                    clips[1].joint_pos[::-1].copy(), clips[1].fps, category="dance")
    return library.build_library(clips)


EXPERT_GROUPS = ("walk_run", "dance_fight")


def train_tiny_experts(root, compiled, num_updates=2):
    """Two tiny expert runs, one per group of `two_group_library()`: {group: run_dir}."""
    from telegate_jax.envs.tracking import TrackingEnv
    from telegate_jax.ppo import runner

    lib = two_group_library()
    runs = {}
    for i, group in enumerate(EXPERT_GROUPS):
        # a float32 VAE, the precision exports run at, so that the export tests can hold
        # numpy to the JAX agent at 1e-5 (test_export checks a bfloat16 run's export apart)
        cfg = tiny_config(name=group, groups=group, seed=i, num_updates=num_updates, vae_dtype="float32")
        env = compiled.setdefault("env", TrackingEnv(cfg.env))
        agent = compiled.setdefault("agent", expert.make_agent(cfg))
        runner.run(cfg, env, agent, lib.select_groups([group]), root / group, quiet=True,
                   compiled=compiled)
        runs[group] = root / group
    return runs
