"""The expert-integration baselines of the paper's Tables 2 and 3, as agent variants of
the one PPO trainer (`ppo/train.py`); no second training loop.

- single policy: an expert agent trained on all four groups (`experiments/single.py`);
- random partition: expert agents on a seeded random 4-way split of the clips
  (`experiments/random_partition.py`, `--config.partition_index=k`), then a gate over them;
- top-2 gating and the oracle: modes of `stages.gate.GateAgent` (`experiments/top2.py`,
  `experiments/oracle.py`);
- DAgger distillation (`DaggerAgent`, stage "dagger"): the student (an expert agent)
  acts in the rollouts; the segment's ground-truth group picks the frozen teacher; the
  loss is KL(teacher || student) between the two Gaussians at the visited states, plus
  the student's VAE terms when it has a prior; `ppo_weight` 0 turns PPO off;
- joint mixture of experts (`MoEAgent`, stage "moe"): K actor heads mixed by a learned
  router, trained end to end by PPO (+ VAE terms).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from telegate_jax.envs.observations import Observation
from telegate_jax.nets.moe import MoEActor
from telegate_jax.stages import expert as expert_lib
from telegate_jax.stages import gate as gate_lib


def gaussian_kl(mean_p, log_std_p, mean_q, log_std_q):
    """KL(N_p || N_q) of diagonal Gaussians, summed over the last axis."""
    var_p, var_q = jnp.exp(2 * log_std_p), jnp.exp(2 * log_std_q)
    return jnp.sum(log_std_q - log_std_p + (var_p + (mean_p - mean_q) ** 2) / (2 * var_q) - 0.5, -1)


class DaggerAgent(expert_lib.ExpertAgent):
    frozen_keys = ("teacher",)

    def __init__(self, teacher: gate_lib.GateAgent, **kw):
        super().__init__(**kw)
        self.teacher = teacher  # an oracle-mode gate: the labelled group's expert

    def init(self, key, obs: Observation):
        params = super().init(key, obs)
        params["teacher"] = self.teacher.load_frozen()
        return params

    def teacher_distribution(self, params, obs: Observation):
        actions = self.teacher.expert_actions({"experts": params["teacher"]}, obs)
        k = self.teacher.expert_of_group[obs.group]
        mean = self.teacher.select(k, actions)
        log_std = params["teacher"]["actor"]["params"]["log_std"][k]
        return mean, jax.lax.stop_gradient(log_std)

    def sample(self, params, norm, obs: Observation, key):
        action, extras, logp = super().sample(params, norm, obs, key)
        t_mean, t_log_std = self.teacher_distribution(params, obs)
        return action, {**extras, "teacher_mean": t_mean, "teacher_log_std": t_log_std}, logp

    def evaluate(self, params, norm, obs: Observation, extras, action):
        logp, entropy, aux, metrics = super().evaluate(params, norm, obs, extras, action)
        mean, log_std, *_ = self._forward(params, norm, obs, extras["eps"])
        kl = gaussian_kl(extras["teacher_mean"], extras["teacher_log_std"], mean, log_std).mean()
        return logp, entropy, aux + kl, {**metrics, "distill/kl": kl}


class MoEAgent(expert_lib.ExpertAgent):
    """K actor heads mixed by a learned router: one policy to the evaluation (not gated)."""

    def __init__(self, num_experts=4, **kw):
        super().__init__(**kw)
        self.actor = MoEActor(num_experts=num_experts, init_std=kw.get("init_std", 0.3))


def make_dagger(cfg) -> DaggerAgent:
    oracle = cfg.copy_and_resolve_references()
    oracle.gate_mode = "oracle"
    return DaggerAgent(gate_lib.make_agent(oracle), **expert_lib.agent_kwargs(cfg))


def make_moe(cfg) -> MoEAgent:
    return MoEAgent(cfg.get("num_experts", 4), **expert_lib.agent_kwargs(cfg))


AGENT_FACTORIES = {"dagger": make_dagger, "moe": make_moe}
