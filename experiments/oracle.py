"""Baseline (Table 3): the oracle, the ground-truth group label picks the expert (an
upper bound; nothing to learn but a critic, so one update makes a loadable run).
Same CLI as experiments/gate.py (pass --config.experts=...)."""

from telegate_jax.stages.gate import gate_config


def get_config():
    c = gate_config(mode="oracle", name="oracle")
    c.num_updates = 1
    return c
