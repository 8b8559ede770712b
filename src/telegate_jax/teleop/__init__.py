"""Real-time teleoperation runtime (numpy + CPU MuJoCo; never jax).

    python -m telegate_jax.teleop --policy policy/ --source udp://127.0.0.1:9870
    python -m telegate_jax.teleop.send --clip walk.csv --to udp://127.0.0.1:9870

Modules: `packet` (the versioned UDP packet), `source` (UDP receiver and file replay,
validation and ordering), `reference` (stale-stream watchdog, finite-difference
velocities, forward kinematics -> m_t), `loop` (policy at 50 Hz, low-pass, PD at 500 Hz,
reports), `send` (stream a clip as a mocap pipeline would). Nothing is imported here, so
`python -m telegate_jax.teleop` can configure the GL backend before mujoco loads.
"""
