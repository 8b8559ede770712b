"""Baseline (Table 3): top-2 gating, softmax fusion of the two highest-scoring experts.
Same CLI as experiments/gate.py (pass --config.experts=...)."""

from telegate_jax.stages.gate import gate_config


def get_config():
    return gate_config(mode="top2", name="top2")
