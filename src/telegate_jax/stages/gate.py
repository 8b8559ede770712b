"""Gate stage (paper Stage III): a gating network picks one of K frozen experts per step.

The K expert runs' parameters (actor, VAE, observation normalisers) are stacked on a
leading K axis and stored, frozen, in the gate's own parameters under "experts", so a
gate checkpoint is self-contained (it loads and exports without the expert folders).
`frozen_keys` tells the trainer to take no gradient and keep no optimiser state for them:
they come out of every update bitwise unchanged.

Every control step runs all K experts with `vmap` (z = mu of each expert's own encoder on
its own normalisation, the actor's mean: the deployed expert) and keeps the chosen one by
a one-hot contraction. The gate is an MLP on the gate's normalised (o_t, m_t) giving K
logits. The PPO "action" is the expert index: rollouts sample it from the categorical
(stored as extras["choice"], so the ratio is exact and the update never re-runs the
experts), evaluation and deployment take the argmax. Loss: PPO alone (policy, value,
entropy) - the gate and a fresh critic train, nothing else.

Modes (the Table-3 variants share this class):
- "top1": the paper's gate (above);
- "top2": the two highest-scoring experts' actions fused with softmax weights over their
  two logits; PPO over a Gaussian around the fused action (learned log std), the K
  expert actions stored with the transition;
- "oracle": the segment's ground-truth expert group picks the expert (upper bound);
  nothing to learn but the critic.

    python -m telegate_jax.train --config experiments/gate.py \\
        --config.experts=runs/walk_run,runs/dance_fight,runs/fall_getup,runs/jump
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import ml_collections

from telegate_jax import robot
from telegate_jax.envs.observations import Observation
from telegate_jax.nets.gate import Gate
from telegate_jax.nets.policy import Critic
from telegate_jax.ppo import losses
from telegate_jax.ppo import normalizer as norm_lib
from telegate_jax.stages import expert as expert_lib
from telegate_jax.stages import run_files


def expert_dirs(cfg) -> list[str]:
    dirs = [d.strip() for d in str(cfg.get("experts", "")).split(",") if d.strip()]
    if not dirs:
        raise ValueError("the gate needs expert runs: --config.experts=runs/a,runs/b,...")
    return dirs


def stack_trees(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


# what the K experts must share: one ExpertAgent (built from the first run's config) runs
# them all, and the gate's env steps them with one physics step and one residual scale
SHARED_EXPERT_FIELDS = {"use_vae": True, "vae_dtype": "float32", "env.profile": "default",
                        "env.alpha": 1.0}


def _field(cfg, dotted, default):
    for part in dotted.split("."):
        if part not in cfg:
            return default
        cfg = cfg[part]
    return cfg


def load_experts(dirs):
    """(stacked frozen tree, expert config of the first run, group index per expert)."""
    loaded = []
    for d in dirs:
        cfg = run_files.load_config(d)
        if cfg.get("stage", "expert") != "expert":
            raise ValueError(f"{d}: a {cfg.stage!r} run, not an expert")
        for name, default in SHARED_EXPERT_FIELDS.items():
            mine, first = (_field(c, name, default) for c in (cfg, loaded[0][0] if loaded else cfg))
            if mine != first:
                raise ValueError(f"{d}: {name} = {mine!r}, but {dirs[0]} has {first!r}; the experts "
                                 f"of one gate must share {', '.join(SHARED_EXPERT_FIELDS)}")
        _, params, normalizer = run_files.load_trees(d)
        loaded.append((cfg, params, normalizer))
    frozen = stack_trees([
        {"actor": params["actor"], **({"vae": params["vae"]} if cfg.use_vae else {}),
         "norm": {"proprio": normalizer["proprio"], "ref": normalizer["ref"]}}
        for cfg, params, normalizer in loaded])
    groups = [robot.group_index(str(cfg.groups).split(",")[0]) for cfg, _, _ in loaded]
    return frozen, loaded[0][0], groups


class Top1:
    """The paper's gate: sample the expert from the categorical, deploy its argmax."""

    def extra_params(self, agent):
        return {}

    def choice(self, agent, params, norm, obs):
        return jnp.argmax(agent.logits(params, norm, obs), axis=-1).astype(jnp.int32)

    def deterministic(self, agent, params, norm, obs, actions):
        return agent.select(self.choice(agent, params, norm, obs), actions)

    def sample(self, agent, params, norm, obs, actions, key):
        logits = agent.logits(params, norm, obs)
        choice = jax.random.categorical(key, logits).astype(jnp.int32)
        logp = jnp.take_along_axis(jax.nn.log_softmax(logits), choice[..., None], -1)[..., 0]
        return agent.select(choice, actions), {"choice": choice}, logp

    def evaluate(self, agent, params, norm, obs, extras, action):
        logp_all = jax.nn.log_softmax(agent.logits(params, norm, obs))
        logp = jnp.take_along_axis(logp_all, extras["choice"][..., None], -1)[..., 0]
        entropy = -jnp.sum(jnp.exp(logp_all) * logp_all, -1)
        return logp, entropy, jnp.zeros(()), {}


class Top2:
    """Softmax fusion of the two best experts' actions; PPO over a Gaussian around the
    fused action (learned log std), the K expert actions stored with the transition."""

    def extra_params(self, agent):
        return {"log_std": jnp.full((robot.NUM_JOINTS,), agent.log_init_std)}

    @staticmethod
    def weights(logits, num_experts):
        """Softmax over the two highest logits, zero elsewhere: (..., K), sums to 1."""
        top = jax.lax.top_k(logits, 2)[1]
        mask = jax.nn.one_hot(top, num_experts).sum(-2) > 0
        return jax.nn.softmax(jnp.where(mask, logits, -jnp.inf), axis=-1)

    def choice(self, agent, params, norm, obs):
        return jnp.argmax(agent.logits(params, norm, obs), axis=-1).astype(jnp.int32)

    def _mean(self, agent, params, norm, obs, actions):
        logits = agent.logits(params, norm, obs)
        return fuse(self.weights(logits, agent.num_experts), actions), logits

    def deterministic(self, agent, params, norm, obs, actions):
        return self._mean(agent, params, norm, obs, actions)[0]

    def sample(self, agent, params, norm, obs, actions, key):
        mean, logits = self._mean(agent, params, norm, obs, actions)
        log_std = jnp.broadcast_to(params["log_std"], mean.shape)
        action = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        choice = jnp.argmax(logits, axis=-1).astype(jnp.int32)
        return (action, {"choice": choice, "expert_actions": actions},
                losses.gaussian_log_prob(action, mean, log_std))

    def evaluate(self, agent, params, norm, obs, extras, action):
        mean, _ = self._mean(agent, params, norm, obs, extras["expert_actions"])
        log_std = jnp.broadcast_to(params["log_std"], mean.shape)
        return (losses.gaussian_log_prob(action, mean, log_std), losses.gaussian_entropy(log_std),
                jnp.zeros(()), {})


class Oracle:
    """The segment's ground-truth group picks the expert: nothing to learn but the critic."""

    def extra_params(self, agent):
        return {}

    def choice(self, agent, params, norm, obs):
        return agent.expert_of_group[obs.group]

    def deterministic(self, agent, params, norm, obs, actions):
        return agent.select(self.choice(agent, params, norm, obs), actions)

    def sample(self, agent, params, norm, obs, actions, key):
        choice = self.choice(agent, params, norm, obs)
        return agent.select(choice, actions), {"choice": choice}, jnp.zeros(choice.shape)

    def evaluate(self, agent, params, norm, obs, extras, action):
        zero = jnp.zeros(obs.proprio.shape[:-1])
        return zero, zero, jnp.zeros(()), {}


MODES = {"top1": Top1(), "top2": Top2(), "oracle": Oracle()}


def fuse(weights, actions):
    """sum_k w_k a_k: (..., K) weights, (..., K, 29) actions."""
    return jnp.einsum("...k,...kj->...j", weights, actions)


class GateAgent:
    """The gate over K frozen experts (`stages.agent.Agent`); what the mode changes lives in
    one object of `MODES`."""

    frozen_keys = ("experts",)
    gated = True
    use_vae = False      # the gate predicts nothing; its experts keep their priors

    def __init__(self, num_experts, expert: expert_lib.ExpertAgent, *, mode="top1",
                 expert_groups=None, load_frozen=None, init_std=0.1):
        if mode not in MODES:
            raise ValueError(f"gate mode {mode!r}: expected one of {tuple(MODES)}")
        self.num_experts = num_experts
        self.expert = expert
        self.mode = mode
        self.policy = MODES[mode]
        self.gate = Gate(num_experts)
        self.critic = Critic()
        # group index -> expert index, for the oracle (-1: no expert of that group: use 0)
        groups = list(expert_groups or range(num_experts))
        self.expert_of_group = jnp.asarray(
            [groups.index(g) if g in groups else 0 for g in range(len(robot.EXPERT_GROUPS))], jnp.int32)
        self._load_frozen = load_frozen
        self.log_init_std = float(jnp.log(init_std))

    # ------------------------------------------------------------ setup

    def load_frozen(self):
        """The stacked frozen experts' parameters (from the expert runs)."""
        if self._load_frozen is None:
            raise ValueError("this gate agent was built without expert runs (cfg.experts)")
        return self._load_frozen()

    def init(self, key, obs: Observation):
        frozen = self.load_frozen()
        k1, k2 = jax.random.split(key)
        return {"gate": self.gate.init(k1, obs.proprio, obs.ref),
                "critic": self.critic.init(k2, obs.critic), "experts": frozen,
                **self.policy.extra_params(self)}

    init_normalizer = staticmethod(expert_lib.ExpertAgent.init_normalizer)
    update_normalizer = staticmethod(expert_lib.ExpertAgent.update_normalizer)

    # ------------------------------------------------------------ forward

    def expert_actions(self, params, obs: Observation):
        """Every expert's deployed action, (..., K, 29); no gradient reaches the experts."""
        ex = params["experts"]

        def one(p):
            sub = {k: v for k, v in p.items() if k != "norm"}
            return self.expert.deterministic(sub, p["norm"], obs)

        return jax.lax.stop_gradient(jax.vmap(one, out_axes=-2)(ex))

    def logits(self, params, norm, obs: Observation):
        p = norm_lib.normalize(norm["proprio"], obs.proprio)
        r = norm_lib.normalize(norm["ref"], obs.ref)
        return self.gate.apply(params["gate"], p, r)

    def select(self, choice, actions):
        """The chosen expert's action by a one-hot contraction: (...,), (..., K, 29)."""
        return fuse(jax.nn.one_hot(choice, self.num_experts, dtype=actions.dtype), actions)

    def choice(self, params, norm, obs: Observation):
        """The expert in use: argmax of the gate (oracle: the labelled group's expert)."""
        return self.policy.choice(self, params, norm, obs)

    def deterministic(self, params, norm, obs: Observation):
        return self.policy.deterministic(self, params, norm, obs, self.expert_actions(params, obs))

    def sample(self, params, norm, obs: Observation, key):
        return self.policy.sample(self, params, norm, obs, self.expert_actions(params, obs), key)

    def evaluate(self, params, norm, obs: Observation, extras, action):
        return self.policy.evaluate(self, params, norm, obs, extras, action)

    def value(self, params, norm, critic_obs):
        return self.critic.apply(params["critic"], norm_lib.normalize(norm["critic"], critic_obs))

    # ------------------------------------------------------------ logging

    def rollout_metrics(self, traj, axis_name, dt):
        return choice_metrics(traj.extras["choice"], traj.obs.group,
                              traj.terminated | traj.truncated, self.num_experts, axis_name, dt)


def choice_metrics(choice, group, done, num_experts, axis_name, dt):
    """Share of steps of each ground-truth group that chose each expert, and switches/s.

    choice, group, done: (T, N). A switch is a change of expert between consecutive steps
    of one episode (not across a reset)."""
    total = lambda x: jax.lax.psum(jnp.sum(x), axis_name)  # noqa: E731
    out = {}
    for g, gname in enumerate(robot.EXPERT_GROUPS):
        in_g = (group == g).astype(jnp.float32)
        n = total(in_g)
        for k in range(num_experts):
            share = total(in_g * (choice == k)) / jnp.maximum(n, 1.0)
            out[f"gate/{gname}_expert{k}"] = jnp.where(n > 0, share, jnp.nan)
    same_episode = ~done[:-1]
    switched = (choice[1:] != choice[:-1]) & same_episode
    out["gate/switches_per_s"] = total(switched) / jnp.maximum(total(same_episode), 1.0) / dt
    return out


def gate_config(mode="top1", name="gate"):
    """Stage-III config: the expert stage's env, reward, randomisation, sampling and PPO."""
    c = expert_lib.expert_config(groups=robot.EXPERT_GROUPS, name=name)
    c.stage = "gate"
    c.gate_mode = mode
    c.experts = ""                   # comma-separated expert run folders, in gate-output order
    c.expert_groups = ""             # filled from the experts at training start (for loading)
    c.expert_use_vae = True          # likewise: the experts' architecture
    c.num_updates = 229              # the paper's ~150 M env steps at its 32768 envs x 20
    c.use_vae = False                # the gate itself has no prior; experts keep theirs
    # top2 only: the initial std of its Gaussian around the fused action. Small, because
    # the fused action of trained experts is already a good action.
    c.init_std = 0.1
    return c


def resolve_config(cfg, note=None):
    """Fill `expert_groups` from the expert runs (called once, before training), and run
    the gate on the experts' physics profile and residual scale: a policy is only valid at
    the physics step and action scale it was trained at. `note`: a callable told when the
    gate's config changes."""
    _, ecfg, groups = load_experts(expert_dirs(cfg))
    cfg.expert_groups = ",".join(robot.EXPERT_GROUPS[g] for g in groups)
    cfg.expert_use_vae = bool(ecfg.use_vae)
    for field in ("profile", "alpha"):
        theirs = _field(ecfg, "env." + field, SHARED_EXPERT_FIELDS["env." + field])
        if cfg.env[field] != theirs:
            if note is not None:
                note(f"note: the experts were trained with env.{field} = {theirs!r}; the gate uses "
                     f"it too (not {cfg.env[field]!r})")
            cfg.env[field] = theirs
    return cfg


def make_agent(cfg: ml_collections.ConfigDict, *, load=True) -> GateAgent:
    """The gate agent of a config. Its experts' architecture comes from the config's
    first expert run when that folder exists, else from the config itself (a loaded
    checkpoint carries the experts' parameters)."""
    dirs = expert_dirs(cfg)
    groups_txt = [g for g in str(cfg.get("expert_groups", "")).split(",") if g]
    groups = [robot.group_index(g) for g in groups_txt] or None
    first = Path(dirs[0])
    if (first / "config.json").is_file():
        expert = expert_lib.make_agent(run_files.load_config(first))
    else:
        expert = expert_lib.ExpertAgent(use_vae=bool(cfg.expert_use_vae))
    loader = (lambda: load_experts(dirs)[0]) if load else None
    return GateAgent(len(dirs), expert, mode=cfg.get("gate_mode", "top1"), expert_groups=groups,
                     load_frozen=loader, init_std=cfg.get("init_std", 0.1))
