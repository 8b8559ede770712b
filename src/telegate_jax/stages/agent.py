"""The agent interface: what the trainer (`ppo.train`), the evaluation (`evaluate`) and the
export rely on. `ExpertAgent`, `GateAgent` and the baselines (`DaggerAgent`, `MoEAgent`)
satisfy it (tests/test_agents.py checks each).

Shapes: `obs` is an `envs.observations.Observation` with any leading batch shape; actions
are (..., 29) residuals; `extras` is a dict of arrays the rollout stores with each
transition and hands back to `evaluate` (e.g. the VAE's eps, the gate's choice), so the
PPO ratio is recomputed exactly.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class Agent(Protocol):
    frozen_keys: tuple    # parameter keys the optimiser leaves alone (frozen experts, a teacher)
    num_experts: int      # experts `choice` picks from (1: a single policy)
    gated: bool           # picks one expert per step (`choice` is meaningful)
    use_vae: bool         # has a motion prior: `predict_future` exists

    def init(self, key, obs) -> dict:
        """Parameters (a dict of pytrees) for observations shaped like `obs`."""

    def init_normalizer(self, obs) -> Any:
        """Fresh observation statistics."""

    def update_normalizer(self, norm, obs, axis_name=None) -> Any:
        """Statistics with a batch of observations folded in (summed over `axis_name`)."""

    def sample(self, params, norm, obs, key) -> tuple:
        """Rollout action: (action, extras, log-prob)."""

    def deterministic(self, params, norm, obs):
        """The deployed action (evaluation, export)."""

    def evaluate(self, params, norm, obs, extras, action) -> tuple:
        """(log-prob, entropy, weighted auxiliary loss, metrics) for the PPO update."""

    def value(self, params, norm, critic_obs):
        """V(s) from the critic observation."""

    def choice(self, params, norm, obs):
        """The expert in use per observation (int32; zeros when not gated)."""

    def rollout_metrics(self, traj, axis_name, dt) -> dict:
        """Extra per-update metrics from a rollout (e.g. the gate's expert shares)."""
