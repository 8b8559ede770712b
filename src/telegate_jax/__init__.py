"""telegate-jax: TeleGate whole-body motion tracking for the Unitree G1 in JAX/MJX.

Import order runs one way (DESIGN.md): robot -> motion -> envs -> nets -> ppo ->
stages -> (evaluate, export, render). `deploy` and `teleop` use numpy and mujoco
only, so this top-level module imports nothing heavy.
"""

__version__ = "0.1.0"
