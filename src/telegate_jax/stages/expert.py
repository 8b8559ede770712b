"""Expert agent (stage II): Gaussian residual policy + Transformer VAE prior + critic.

How z enters the policy. At every rollout step the VAE encoder maps the (normalised)
history M_t^- to (mu, log sigma); a standard normal `eps` is drawn and z = mu + sigma eps
is fed to the actor together with (o_t, m_t). `eps` is stored with the transition. In
the PPO update the log-probability of the stored action is recomputed with the *same*
eps under the current parameters, so the policy is the deterministic map
(o, m, M^-, eps) -> N(mean, std) and the ratio pi_new / pi_old is exact; the policy
gradient reaches the encoder through mu and sigma (reparameterisation). The decoder
reconstructs the normalised future M_t^+ from the same z (recon, weight 0.5) and the
KL to N(0, I) is weighted 5e-4 -- all three losses reach the encoder. Deployment and
evaluation use z = mu (eps = 0) and the actor's mean.

`vae=False` gives the ablation without a prior (z is dropped, the actor sees (o, m)).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from telegate_jax import robot
from telegate_jax.envs.observations import Observation
from telegate_jax.envs.tracking import default_config as env_config
from telegate_jax.nets import vae as vae_lib
from telegate_jax.nets.policy import Actor, Critic
from telegate_jax.ppo import losses
from telegate_jax.ppo import normalizer as norm_lib
from telegate_jax.stages import recipes


class ExpertAgent:
    """A single tracking policy with its prior (`stages.agent.Agent`)."""

    frozen_keys = ()
    num_experts = 1
    gated = False

    def __init__(self, *, init_std=0.3, use_vae=True, recon_weight=0.5,
                 kl_weight=5e-4, action_dim=29, attention="einsum", vae_dtype="float32",
                 recon_fraction=1.0):
        attention = vae_lib.attention_for_backend(attention)
        if attention not in vae_lib.ATTENTION:
            raise ValueError(f"vae_attention {attention!r}: expected auto or one of "
                             f"{sorted(vae_lib.ATTENTION)}")
        vae_lib.compute_dtype(vae_dtype)  # a clear error for an unknown name
        if not 0.0 < recon_fraction <= 1.0:
            raise ValueError(f"vae_recon_fraction {recon_fraction!r}: expected a fraction in (0, 1]")
        self.actor = Actor(action_dim=action_dim, init_std=init_std)
        self.critic = Critic()
        self.vae = vae_lib.VAE(encoder=vae_lib.Encoder(attention=attention, dtype=vae_dtype),
                               decoder=vae_lib.Decoder(attention=attention, dtype=vae_dtype))
        self.use_vae = use_vae
        self.recon_weight, self.kl_weight = recon_weight, kl_weight
        self.recon_fraction = recon_fraction
        self.latent_dim = vae_lib.LATENT_DIM if use_vae else 0

    # ------------------------------------------------------------ setup

    def init(self, key, obs: Observation):
        k1, k2, k3 = jax.random.split(key, 3)
        z = jnp.zeros(obs.proprio.shape[:-1] + (self.latent_dim,))
        params = {"actor": self.actor.init(k1, obs.proprio, obs.ref, z),
                  "critic": self.critic.init(k2, obs.critic)}
        if self.use_vae:
            eps = jnp.zeros(obs.history.shape[:-2] + (vae_lib.LATENT_DIM,))
            params["vae"] = self.vae.init(k3, obs.history, eps)
        return params

    @staticmethod
    def init_normalizer(obs: Observation):
        return {"proprio": norm_lib.init(obs.proprio.shape[-1]),
                "ref": norm_lib.init(obs.ref.shape[-1]),
                "critic": norm_lib.init(obs.critic.shape[-1])}

    @staticmethod
    def update_normalizer(norm, obs: Observation, axis_name=None):
        return {"proprio": norm_lib.update(norm["proprio"], obs.proprio, axis_name),
                # history frames are reference frames: they share m_t's statistics
                "ref": norm_lib.update(norm["ref"], obs.history, axis_name),
                "critic": norm_lib.update(norm["critic"], obs.critic, axis_name)}

    # ------------------------------------------------------------ forward

    def _forward(self, params, norm, obs: Observation, eps):
        p = norm_lib.normalize(norm["proprio"], obs.proprio)
        r = norm_lib.normalize(norm["ref"], obs.ref)
        if self.use_vae:
            hist = norm_lib.normalize(norm["ref"], obs.history)
            mu, log_sigma = self.vae.apply(params["vae"], hist, method=vae_lib.VAE.encode)
            z = mu + jnp.exp(log_sigma) * eps
        else:
            mu = log_sigma = None
            z = jnp.zeros(p.shape[:-1] + (0,))
        mean, log_std = self.actor.apply(params["actor"], p, r, z)
        return mean, log_std, mu, log_sigma, z

    def reconstruction_loss(self, params, norm, obs: Observation, z):
        """The VAE's reconstruction MSE of M_t^+ from z, on the batch's first
        `recon_fraction` of samples (all by default). The decoder serves only this loss
        (~35 % of a learning step's FLOPs); the PPO update's minibatches are random
        permutations of the rollout, so their first samples are a uniform subsample and
        the loss an unbiased estimate of the full one."""
        target = norm_lib.normalize(norm["ref"], obs.future)
        if self.recon_fraction < 1.0:
            z, target = z.reshape(-1, z.shape[-1]), target.reshape((-1,) + target.shape[-2:])
            keep = max(1, round(self.recon_fraction * z.shape[0]))
            z, target = z[:keep], target[:keep]
        recon = self.vae.apply(params["vae"], z, method=vae_lib.VAE.decode)
        return vae_lib.reconstruction_loss(recon, target).mean()

    def latent(self, params, norm, obs: Observation):
        """Deployment latent: the encoder's mean."""
        hist = norm_lib.normalize(norm["ref"], obs.history)
        return self.vae.apply(params["vae"], hist, method=vae_lib.VAE.encode)[0]

    def predict_future(self, params, norm, obs: Observation):
        """The VAE's guess of M_t^+ (3 x 70, raw units) from M_t^- with z = mu."""
        mu = self.latent(params, norm, obs)
        pred = self.vae.apply(params["vae"], mu, method=vae_lib.VAE.decode)
        return pred * norm["ref"].std + norm["ref"].mean

    def sample(self, params, norm, obs: Observation, key):
        """Rollout action: (action, extras to store, log-prob)."""
        k_eps, k_act = jax.random.split(key)
        batch = obs.proprio.shape[:-1]
        eps = (vae_lib.sample_eps(k_eps, batch) if self.use_vae
               else jnp.zeros(batch + (vae_lib.LATENT_DIM,)))
        mean, log_std, *_ = self._forward(params, norm, obs, eps)
        action = mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape)
        return action, {"eps": eps}, losses.gaussian_log_prob(action, mean, log_std)

    @staticmethod
    def action_var_sum(params):
        """sum(sigma^2) over the joints of the sampling noise (state-independent)."""
        return jnp.sum(jnp.exp(2.0 * params["actor"]["params"]["log_std"]))

    def deterministic(self, params, norm, obs: Observation):
        batch = obs.proprio.shape[:-1]
        mean, *_ = self._forward(params, norm, obs, jnp.zeros(batch + (vae_lib.LATENT_DIM,)))
        return mean

    def evaluate(self, params, norm, obs: Observation, extras, action):
        """(log-prob, entropy, weighted auxiliary loss, metrics) for the PPO update."""
        mean, log_std, mu, log_sigma, z = self._forward(params, norm, obs, extras["eps"])
        logp = losses.gaussian_log_prob(action, mean, log_std)
        entropy = losses.gaussian_entropy(log_std)
        if not self.use_vae:
            return logp, entropy, jnp.zeros(()), {}
        recon_loss = self.reconstruction_loss(params, norm, obs, z)
        kl = vae_lib.kl_divergence(mu, log_sigma).mean()
        aux = self.recon_weight * recon_loss + self.kl_weight * kl
        return logp, entropy, aux, {"vae/recon": recon_loss, "vae/kl": kl,
                                    "policy/std": jnp.exp(log_std).mean()}

    def value(self, params, norm, critic_obs):
        return self.critic.apply(params["critic"], norm_lib.normalize(norm["critic"], critic_obs))

    def choice(self, params, norm, obs: Observation):
        return jnp.zeros(obs.proprio.shape[:-1], jnp.int32)

    def rollout_metrics(self, traj, axis_name, dt) -> dict:
        return {}


FLOOR_GROUP = "fall_getup"   # the group whose motions touch the floor with more than the lower legs


def expert_config(groups=("walk_run",), name="expert", recipe=recipes.DEFAULT):
    """Stage-II training config: the paper's hyperparameters (appendix A), then the
    training recipe's settings (`stages.recipes`: `fast` by default, `paper` exactly)."""
    c = ml_collections.ConfigDict()
    c.name = name
    c.stage = "expert"
    c.groups = ",".join(groups)          # expert groups whose segments it trains on
    c.seed = 0
    c.num_envs = 32768
    c.unroll_length = 20
    c.num_updates = 2289                 # ~1.5 B env steps at 32768 envs x 20 steps
    c.learning_rate = 3e-4
    c.clip_epsilon = 0.2
    c.gae_lambda = 0.95
    c.gamma = 0.97
    c.update_epochs = 4
    c.num_minibatches = 32
    c.max_grad_norm = 1.0
    c.lr_schedule = "constant"           # or "adaptive_kl" (ppo.train.adapt_learning_rate)
    c.desired_kl = 0.01
    c.lr_min = 1e-5
    c.lr_max = 1e-2
    c.net_precision = ""                 # networks' GPU matmul precision; see ppo.train.net_precision
    c.entropy_coef = 0.01
    # the penalties but termination's scaled from penalty_ramp_start up to the paper's
    # weights over penalty_ramp_updates updates (0: the paper's weights from the start)
    c.penalty_ramp_start = 1.0
    c.penalty_ramp_updates = 0
    # True: the action-rate penalty's expected exploration-noise share (2 * 0.5 * sum sigma^2
    # a step) added back to each step's reward; the deployed policy's expected penalty stays
    # (ppo.train.rollout, rewards.action_rate_noise_share). Off: the paper's reward
    c.action_rate_noise_offset = False
    c.value_coef = 0.5
    c.use_vae = True
    c.recon_weight = 0.5
    c.kl_weight = 5e-4
    c.vae_attention = "einsum"           # how the VAE computes attention (nets.vae.ATTENTION, or auto)
    c.vae_dtype = "float32"              # the VAE's activations: float32 or bfloat16 (nets.vae)
    c.vae_recon_fraction = 1.0           # < 1: the reconstruction loss on that share of each minibatch
    c.init_std = 0.3
    c.checkpoint_every = 50
    c.max_wall_minutes = 0.0             # > 0: stop (and checkpoint) after this much training
    c.compile_ahead = True               # compile the update in a thread beside the setup's compiles
    c.ahead_trace_first = False          # the setup waits for that thread's trace (not its compile)
    c.split_update = True                # the update as two programs (collect, learn) compiled side by side
    c.keep_checkpoints = 3
    c.tensorboard = True
    # empty: the synthetic library. The training CLI records its --motions here (absolute
    # paths, os.pathsep between them), with --fps and --category, so evaluate finds them
    c.motions = ""
    c.motions_fps = 0.0                  # 0: the files give their frame rate
    c.motions_category = ""              # empty: the files give their category
    c.synth_minutes = 6.0
    c.synth_seed = 0
    c.synth_version = 1                  # the generator's (motion.synth.library.VERSIONS)
    c.env = env_config()
    # success rate during training (evaluate.in_training): every eval_every updates, the
    # evaluation protocol on eval_segments_per_category segments per category (0: all) x
    # eval_seeds seeds; 0 turns it off
    c.eval_every = 25
    c.eval_seeds = 2
    c.eval_segments_per_category = 0
    # when the evaluation compiles (evaluate.in_training.EVAL_COMPILE): after the first
    # update, or `beside_update`'s compile (bench/README.md §3)
    c.eval_compile = "after_first_update"
    c.recipe = recipe
    recipes.apply(c, recipe)
    if FLOOR_GROUP in groups:
        # its motions lie on the floor: every body's floor contact is part of the motion
        c.env.contacts = "whole"
    return c


def check_contacts(cfg, library) -> None:
    """A contact set short of the whole scene (`env.contacts`) only for motions that touch
    the floor with the lower legs alone: a clear error when the library holds the floor
    group's clips."""
    contacts = cfg.env.get("contacts", "whole") if "env" in cfg else "whole"
    floor = robot.group_index(FLOOR_GROUP)
    if contacts != "whole" and bool(np.any(np.asarray(library.clip_group) == floor)):
        raise ValueError(f"env.contacts={contacts!r} drops floor contacts that the motions' "
                         f"{FLOOR_GROUP} clips make; train them with --config.env.contacts=whole")


def agent_kwargs(cfg) -> dict:
    """ExpertAgent's arguments from a config (also the baselines' agents built on it)."""
    return dict(init_std=cfg.init_std, use_vae=cfg.use_vae,
                recon_weight=cfg.recon_weight, kl_weight=cfg.kl_weight,
                attention=cfg.get("vae_attention", "einsum"), vae_dtype=cfg.get("vae_dtype", "float32"),
                recon_fraction=cfg.get("vae_recon_fraction", 1.0))


def make_agent(cfg) -> ExpertAgent:
    return ExpertAgent(**agent_kwargs(cfg))
