"""Load a training run's policy: config, agent, parameters and observation normaliser.

    run = load_run("runs/walk_run")      # latest checkpoint; step=N for another
    action = run.agent.deterministic(run.params, run.normalizer, obs)

Works for every stage (`cfg.stage`: expert, gate and the baselines); a gated run's
checkpoint holds its frozen experts, so it loads without the expert runs' folders.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import ml_collections

from telegate_jax.ppo import checkpoint
from telegate_jax.ppo.normalizer import RunningStats


@dataclass(frozen=True)
class LoadedRun:
    run_dir: Path
    step: int
    cfg: ml_collections.ConfigDict
    agent: Any
    params: Any
    normalizer: Any


def load_config(run_dir) -> ml_collections.ConfigDict:
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (is {run_dir} a training run?)")
    try:
        return ml_collections.ConfigDict(json.loads(path.read_text()))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a run config ({exc})") from None


def make_agent(cfg):
    """The agent a config trains (dispatch on `cfg.stage`)."""
    stage = cfg.get("stage", "expert")
    if stage == "expert":
        from telegate_jax.stages import expert

        return expert.make_agent(cfg)
    if stage == "gate":
        from telegate_jax.stages import gate

        return gate.make_agent(cfg)
    from telegate_jax.stages import baselines

    if stage not in baselines.AGENT_FACTORIES:
        raise ValueError(f"unknown stage {stage!r}: expected expert, gate or one of "
                         f"{sorted(baselines.AGENT_FACTORIES)}")
    return baselines.AGENT_FACTORIES[stage](cfg)


def _as_stats(tree):
    """Turn the checkpoint's {count, mean, m2} dicts back into RunningStats."""
    if isinstance(tree, dict):
        if set(tree) == {"count", "mean", "m2"}:
            return RunningStats(*(jnp.asarray(tree[k]) for k in ("count", "mean", "m2")))
        return {k: _as_stats(v) for k, v in tree.items()}
    return jnp.asarray(tree)


def load_run(run_dir, step: int | None = None) -> LoadedRun:
    cfg = load_config(run_dir)
    step, tree = checkpoint.load_tree(run_dir, step)
    params = _as_stats(tree["params"])  # frozen experts carry their normalisers inside
    return LoadedRun(Path(run_dir), int(step), cfg, make_agent(cfg), params,
                     _as_stats(tree["normalizer"]))
