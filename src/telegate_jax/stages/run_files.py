"""A run folder's files without its agent: the config and the checkpoint's trees.

    cfg = load_config("runs/walk_run")
    step, params, normalizer = load_trees("runs/walk_run")   # latest checkpoint

The gate reads its frozen experts through this (it needs their parameters, not their
agents); `stages.runs.load_run` builds the agent on top of it.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import ml_collections

from telegate_jax.ppo import checkpoint
from telegate_jax.ppo.normalizer import RunningStats


def load_config(run_dir) -> ml_collections.ConfigDict:
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (is {run_dir} a training run?)")
    try:
        return ml_collections.ConfigDict(json.loads(path.read_text()))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a run config ({exc})") from None


def _as_stats(tree):
    """Turn the checkpoint's {count, mean, m2} dicts back into RunningStats."""
    if isinstance(tree, dict):
        if set(tree) == {"count", "mean", "m2"}:
            return RunningStats(*(jnp.asarray(tree[k]) for k in ("count", "mean", "m2")))
        return {k: _as_stats(v) for k, v in tree.items()}
    return jnp.asarray(tree)


def load_trees(run_dir, step: int | None = None):
    """(step, params, normalizer) of a run's checkpoint (latest unless `step`); frozen
    experts inside a gate's parameters carry their normalisers as RunningStats too."""
    step, tree = checkpoint.load_tree(run_dir, step)
    return int(step), _as_stats(tree["params"]), _as_stats(tree["normalizer"])
