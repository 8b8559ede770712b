"""The G1 scene in MJX: 4 envs hold the standing pose under a JAX PD law for 1 s; importing
our MJX modules writes nothing to stdout."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from telegate_jax import robot

# The 10 Hz default gains belong to the tracking policy, which balances actively. Held
# passively, the robot is an inverted pendulum over its ankles that needs an ankle
# stiffness above m g l (~230 N m/rad); the default ankle kp is 28.5, so this hold
# test uses 8x kp (default kd: explicit damping at dt 0.002 s must stay below 2 J/dt).
HOLD_KP_SCALE = 8.0


def test_mjx_standing_pose_holds_for_one_second():
    model = mujoco.MjModel.from_xml_path(str(robot.scene_xml()))
    mx = mjx.put_model(model)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    d0 = mjx.put_data(model, data)
    kp = jnp.asarray(HOLD_KP_SCALE * robot.KP)
    kd = jnp.asarray(robot.KD)
    tau_max = jnp.asarray(robot.TORQUE_LIMITS)
    target = jnp.asarray(robot.DEFAULT_JOINT_POS)

    def substep(d, _):
        tau = jnp.clip(kp * (target - d.qpos[7:]) - kd * d.qvel[6:], -tau_max, tau_max)
        return mjx.step(mx, d.replace(ctrl=tau)), None

    def control_step(d, _):  # 50 Hz: 10 physics substeps of 2 ms
        d, _ = jax.lax.scan(substep, d, None, length=10)
        return d, d.qpos[:3]

    @jax.jit
    def rollout(batch):
        return jax.lax.scan(jax.vmap(control_step), batch, None, length=50)

    # four envs, each nudged differently so they are not one env four times
    noise = 0.01 * np.random.default_rng(0).standard_normal((4, 29))
    batch = jax.vmap(lambda dq: d0.replace(qpos=d0.qpos.at[7:].add(dq)))(jnp.asarray(noise))
    final, root = rollout(batch)
    root = np.asarray(root)  # (50, 4, 3)
    assert np.isfinite(np.asarray(final.qpos)).all()
    height = root[..., 2]
    assert height.min() > robot.DEFAULT_ROOT_HEIGHT - 0.05, height.min(axis=0)
    assert np.abs(root[..., :2]).max() < 0.1  # no walking off, no sliding away
    up = np.asarray(final.xmat)[:, 1, 2, 2]  # pelvis z axis . world z
    assert (up > 0.98).all()
    ncon = int(np.asarray(final._impl.ncon).reshape(-1)[0]) if hasattr(final, "_impl") else -1
    print(f"MJX standing: ncon={ncon}, pelvis height {height.min():.3f}..{height.max():.3f} m")


def test_importing_the_env_writes_nothing_to_stdout():
    """mujoco-mjx prints a notice about its optional Warp back end on import; our
    commands' stdout (tables a user may redirect to a file) must not start with it."""
    import os
    import subprocess
    import sys

    code = "import telegate_jax.envs.tracking, telegate_jax.envs.bench"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout == ""
