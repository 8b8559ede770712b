"""Load a training run's policy: config, agent, parameters and observation normaliser.

    run = load_run("runs/walk_run")      # latest checkpoint; step=N for another
    action = run.agent.deterministic(run.params, run.normalizer, obs)

Works for every stage (`cfg.stage`: expert, gate and the baselines); a gated run's
checkpoint holds its frozen experts, so it loads without the expert runs' folders.
`AGENT_FACTORIES` is the one table that knows every stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import ml_collections

from telegate_jax.stages import baselines, expert, gate
from telegate_jax.stages.run_files import load_config, load_trees

AGENT_FACTORIES = {"expert": expert.make_agent, "gate": gate.make_agent,
                   "dagger": baselines.make_dagger, "moe": baselines.make_moe}

__all__ = ["AGENT_FACTORIES", "LoadedRun", "load_config", "load_run", "make_agent"]


@dataclass(frozen=True)
class LoadedRun:
    run_dir: Path
    step: int
    cfg: ml_collections.ConfigDict
    agent: Any
    params: Any
    normalizer: Any


def make_agent(cfg):
    """The agent a config trains (by `cfg.stage`)."""
    stage = cfg.get("stage", "expert")
    if stage not in AGENT_FACTORIES:
        raise ValueError(f"unknown stage {stage!r}: expected one of {sorted(AGENT_FACTORIES)}")
    return AGENT_FACTORIES[stage](cfg)


def load_run(run_dir, step: int | None = None) -> LoadedRun:
    cfg = load_config(run_dir)
    step, params, normalizer = load_trees(run_dir, step)
    return LoadedRun(Path(run_dir), step, cfg, make_agent(cfg), params, normalizer)
