"""PPO over the tracking env: one training update is a pure function of `TrainState`.

    update(ts, env_params, library) -> (ts, metrics)
      1. rollout: `unroll_length` env steps under `lax.scan`, storing observations, the
         agent's sampling extras (the VAE's eps), actions, log-probs, rewards, flags and
         the values V(s_t) and V(final state) for bootstrapping;
      2. GAE (losses.compute_gae) with truncation bootstrapping;
      3. `update_epochs` x `num_minibatches` Adam steps on PPO + the agent's auxiliary
         loss, gradients clipped to a global norm;
      4. observation statistics and the segment curriculum updated from the rollout.
    The normaliser used in steps 1-3 is the one from before the rollout, so the PPO ratio
    starts at exactly 1; its update takes effect from the next rollout.

Data parallel. The update runs under `jax.shard_map` over a 1-D mesh of all devices
(axis "data"): envs and their keys are split across devices, parameters, optimiser,
normaliser and curriculum are replicated, gradients and statistics are averaged/summed
with `pmean`/`psum`. On one device the mesh has one entry and the code is the same.
Every random draw of the rollout is keyed per env, so the same seed gives the same
rollout on any number of devices. Multi-host: call `jax.distributed.initialize()` before
building the trainer; `jax.devices()` then spans all hosts and the mesh with it (each
host feeds its local shard; not exercised by the tests).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from telegate_jax.envs import curriculum, rewards
from telegate_jax.envs.rewards import TRACKING_TERMS as _TRACKING
from telegate_jax.ppo import losses

# optax >= 0.2.9 deprecates global_norm for tree.norm; older releases lack tree.norm
_tree_norm = getattr(getattr(optax, "tree", None), "norm", None) or optax.global_norm

AXIS = "data"
LR_SCHEDULES = ("constant", "adaptive_kl")


@struct.dataclass
class TrainState:
    params: Any
    opt_state: Any
    normalizer: Any
    curriculum: curriculum.CurriculumState
    env_state: Any
    policy_keys: jax.Array   # (num_envs, 2): one key per env, sharded with the envs
    key: jax.Array           # replicated
    update: jax.Array        # () int32


@struct.dataclass
class Transition:
    obs: Any
    extras: Any
    action: jax.Array
    logp: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    value: jax.Array
    bootstrap: jax.Array
    segment: jax.Array
    local_frame: jax.Array   # the step's frame counted from its segment's first (start bins)
    metrics: Any


def make_optimizer(cfg):
    """Adam after global-norm clipping; the learning rate lives in the optimiser state
    (`optax.inject_hyperparams`) so the adaptive-KL schedule can change it per step."""
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                       optax.inject_hyperparams(optax.adam)(learning_rate=cfg.learning_rate))


def learning_rate(opt_state):
    return opt_state[1].hyperparams["learning_rate"]


def with_learning_rate(opt_state, lr):
    inner = opt_state[1]
    return (opt_state[0], inner._replace(hyperparams={**inner.hyperparams, "learning_rate": lr}),
            *opt_state[2:])


def adapt_learning_rate(lr, kl, cfg, first=False):
    """The adaptive-KL schedule (as rsl_rl's PPO): after each minibatch's forward pass,
    divide the rate by 1.5 when the KL between the rollout policy and the current one
    exceeds 2 x `desired_kl`, multiply it by 1.5 when the KL is below half of it, within
    [lr_min, lr_max]. Not on an update's `first` minibatch, which meets the rollout's own
    policy: its KL is 0 up to the forwards' rounding (TF32's is not exactly 0), which
    says nothing of the rate."""
    target = cfg.get("desired_kl", 0.01)
    low = (kl < 0.5 * target) & jnp.logical_not(first)
    lr = jnp.where(kl > 2.0 * target, lr / 1.5, jnp.where(low, lr * 1.5, lr))
    return jnp.clip(lr, cfg.get("lr_min", 1e-5), cfg.get("lr_max", 1e-2))


def _split_per_env(keys):
    pair = jax.vmap(jax.random.split)(keys)
    return pair[:, 0], pair[:, 1]


def net_precision(cfg, backend: str | None = None):
    """A context for tracing the networks' matmuls at `cfg.net_precision` (a
    `jax.default_matmul_precision` value or `DotAlgorithmPreset` name); the physics,
    traced outside it, keeps the process-wide setting (`highest` on the GPU: MJX's
    solver needs float32). GPU only: the CPU computes float32 whatever is asked and
    XLA:CPU rejects some algorithms, so there it is a no-op."""
    value = cfg.get("net_precision", "")
    if not value or (backend or jax.default_backend()) != "gpu":
        return contextlib.nullcontext()
    return jax.default_matmul_precision(value)


def rollout(env, agent, params, norm, env_params, library, env_state, policy_keys, length,
            nets=contextlib.nullcontext, action_var_sum=None):
    """`nets`: a context factory the agent's forwards are traced under (see net_precision).
    `action_var_sum` (the policy's sum of sigma^2, or None): add back to each step's reward
    the action-rate penalty's expected share of the exploration noise
    (`rewards.action_rate_noise_share`), logged as `reward/action_rate_noise_removed`."""
    def step(carry, _):
        state, keys = carry
        keys, k_act = _split_per_env(keys)
        with nets():
            action, extras, logp = jax.vmap(agent.sample, in_axes=(None, None, 0, 0))(
                params, norm, state.obs, k_act)
        with jax.named_scope("env"):
            nxt = env.step_batch(env_params, library, state, action)
        with nets():
            value = agent.value(params, norm, state.obs.critic)
            bootstrap = agent.value(params, norm, nxt.final_critic)
        reward, metrics = nxt.reward, nxt.metrics
        if action_var_sum is not None:
            noise = rewards.action_rate_noise_share(env_params.reward_weights.action_rate,
                                                    action_var_sum, state.step_count == 0)
            reward = reward - env.dt * noise
            metrics = {**metrics, "reward/action_rate_noise_removed": -noise}
        tr = Transition(obs=state.obs, extras=extras, action=action, logp=logp,
                        reward=reward, terminated=nxt.terminated, truncated=nxt.truncated,
                        value=value, bootstrap=bootstrap, segment=state.segment,
                        local_frame=state.frame + 1 - library.seg_start[state.segment],
                        metrics=metrics)
        return (nxt, keys), tr

    (env_state, policy_keys), traj = jax.lax.scan(step, (env_state, policy_keys), None, length=length)
    return env_state, policy_keys, traj


def trainable(agent, params):
    """The parameters the optimiser owns: all but the agent's `frozen_keys` (e.g. the
    gate's stacked experts, which get no gradient, no optimiser state and no update)."""
    return {k: v for k, v in params.items() if k not in agent.frozen_keys}


def _loss(agent, cfg, axis_name, params, norm, batch):
    logp, entropy, aux, aux_metrics = agent.evaluate(params, norm, batch["obs"], batch["extras"],
                                                     batch["action"])
    values = agent.value(params, norm, batch["obs"].critic)
    ppo_loss, metrics = losses.ppo_terms(
        logp, batch["logp"], batch["advantages"], values, batch["returns"], entropy,
        clip=cfg.clip_epsilon, value_coef=cfg.value_coef, entropy_coef=cfg.entropy_coef,
        axis_name=axis_name)
    total = cfg.get("ppo_weight", 1.0) * ppo_loss + aux  # 0: pure distillation (DAgger)
    return total, {**metrics, **aux_metrics, "loss/total": total}


@struct.dataclass
class Rollout:
    """What the update's first half (`collect`) hands its second (`learn`): the rollout's
    samples flattened over time and envs, each device's key for its minibatch shuffles,
    the normaliser updated from the rollout (it takes effect after the learning, which
    uses the one from before) and the rollout's metrics (already averaged over devices)."""
    data: Any
    perm_key: jax.Array      # (1, 2) per device
    normalizer: Any
    metrics: Any


# `Rollout`'s PartitionSpecs: samples and shuffle keys split with the envs, the rest replicated
ROLLOUT_SPECS = Rollout(data=P(AXIS), perm_key=P(AXIS), normalizer=P(), metrics=P())


def make_update_parts(env, agent, cfg, optimizer, axis_name=AXIS):
    """The per-device update in two halves, `collect(ts, env_params, library) -> (ts,
    Rollout)` (curriculum weights, rollout, GAE, normaliser and curriculum updates) and
    `learn(ts, Rollout) -> (ts, metrics)` (the epochs of minibatch steps). `make_update`
    composes them into one program; `compile_update` with `cfg.split_update` compiles
    them as two, side by side."""
    T, M = cfg.unroll_length, cfg.num_minibatches
    nets = lambda: net_precision(cfg)  # noqa: E731
    ramp_start = float(cfg.get("penalty_ramp_start", 1.0))
    ramp_updates = int(cfg.get("penalty_ramp_updates", 0))
    if not 0.0 <= ramp_start <= 1.0 or ramp_updates < 0:
        raise ValueError(f"penalty_ramp_start {ramp_start!r} must lie in [0, 1] and "
                         f"penalty_ramp_updates {ramp_updates!r} be >= 0")
    # the action-rate penalty's exploration-noise share is a cost per step alive that the
    # deployed (deterministic) policy never pays; removing it keeps that policy's expected
    # penalty and stops it lowering the value of staying up (docs/design.md, PPO)
    noise_offset = bool(cfg.get("action_rate_noise_offset", False))
    if noise_offset and not hasattr(agent, "action_var_sum"):
        raise ValueError(f"action_rate_noise_offset needs a Gaussian policy; "
                         f"{type(agent).__name__} has no action_var_sum")
    schedule = cfg.get("lr_schedule", "constant")
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule {schedule!r}: expected one of {LR_SCHEDULES}")
    adaptive = schedule == "adaptive_kl"

    def loss(train_p, frozen, norm, batch):
        with nets():
            return _loss(agent, cfg, axis_name, {**frozen, **train_p}, norm, batch)

    loss_and_grad = jax.value_and_grad(loss, has_aux=True)

    def sgd_step(carry, batch):
        params, opt_state = carry
        train_p = trainable(agent, params)
        frozen = {k: v for k, v in params.items() if k not in train_p}
        (_, metrics), grads = loss_and_grad(train_p, frozen, batch["norm"], batch["data"])
        grads = jax.lax.pmean(grads, axis_name)
        if adaptive:
            kl = jax.lax.pmean(metrics["ppo/approx_kl"], axis_name)
            opt_state = with_learning_rate(opt_state, adapt_learning_rate(
                learning_rate(opt_state), kl, cfg, first=batch["first"]))
        metrics["opt/learning_rate"] = learning_rate(opt_state)
        updates, opt_state = optimizer.update(grads, opt_state, train_p)
        params = {**frozen, **optax.apply_updates(train_p, updates)}
        metrics["opt/grad_norm"] = _tree_norm(grads)
        return (params, opt_state), metrics

    def collect(ts: TrainState, env_params, library):
        env_params = env_params.replace(segment_log_weights=curriculum.log_weights(
            ts.curriculum, jnp.asarray(library.seg_length, jnp.float32) / library.fps,
            cfg.env.curriculum_gamma, cfg.env.curriculum_beta),
            start_log_weights=env.start_log_weights(ts.curriculum, library))
        penalty_scale = rewards.penalty_ramp(ts.update, ramp_start, ramp_updates)
        if ramp_updates > 0:
            env_params = env_params.replace(reward_weights=rewards.ramp_penalties(
                env_params.reward_weights, penalty_scale))
        action_var_sum = agent.action_var_sum(ts.params) if noise_offset else None
        # named scopes label the phases in profiles (bench/profile_update.py); no runtime cost
        with jax.named_scope("rollout"):
            env_state, policy_keys, traj = rollout(env, agent, ts.params, ts.normalizer, env_params,
                                                   library, ts.env_state, ts.policy_keys, T, nets,
                                                   action_var_sum)
        with jax.named_scope("gae"):
            adv, returns = losses.compute_gae(traj.reward, traj.value, traj.bootstrap,
                                              traj.terminated, traj.truncated, cfg.gamma, cfg.gae_lambda)
        data = {"obs": traj.obs, "extras": traj.extras, "action": traj.action, "logp": traj.logp,
                "advantages": adv, "returns": returns}
        n = T * traj.reward.shape[1]
        flat = jax.tree_util.tree_map(lambda x: x.reshape((n,) + x.shape[2:]), data)
        key, k_perm = jax.random.split(ts.key)
        k_perm = jax.random.fold_in(k_perm, jax.lax.axis_index(axis_name))
        normalizer = agent.update_normalizer(ts.normalizer, traj.obs, axis_name)
        ended = traj.terminated | traj.truncated
        cur = curriculum.update(ts.curriculum, traj.segment, ended, traj.terminated,
                                cfg.env.curriculum_ema, axis_name)
        cur = curriculum.update_bins(cur, traj.segment, traj.local_frame, traj.terminated,
                                     env.frames_per_bin(library), cfg.env.get("start_bin_ema", 0.1),
                                     axis_name)
        metrics = _rollout_metrics(traj, cur, axis_name)
        metrics["curriculum/penalty_scale"] = penalty_scale
        metrics.update(agent.rollout_metrics(traj, axis_name, env.dt))  # e.g. the gate's choices
        ts = ts.replace(curriculum=cur, env_state=env_state, policy_keys=policy_keys, key=key)
        return ts, Rollout(data=flat, perm_key=k_perm[None], normalizer=normalizer,
                           metrics=jax.lax.pmean(metrics, axis_name))

    def learn(ts: TrainState, batch: Rollout):
        n = jax.tree_util.tree_leaves(batch.data)[0].shape[0]

        def epoch(carry, xs):
            k, i = xs
            perm = jax.random.permutation(k, n)
            mbs = jax.tree_util.tree_map(
                lambda x: x[perm].reshape((M, n // M) + x.shape[1:]), batch.data)
            norms = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (M,) + x.shape),
                                           ts.normalizer)
            first = (i == 0) & (jnp.arange(M) == 0)  # the update's first minibatch
            return jax.lax.scan(sgd_step, carry, {"data": mbs, "norm": norms, "first": first})

        with jax.named_scope("learn"):
            (params, opt_state), sgd_metrics = jax.lax.scan(
                epoch, (ts.params, ts.opt_state),
                (jax.random.split(batch.perm_key[0], cfg.update_epochs),
                 jnp.arange(cfg.update_epochs)))
        metrics = jax.lax.pmean({k: v.mean() for k, v in sgd_metrics.items()}, axis_name)
        metrics.update(batch.metrics)
        ts = ts.replace(params=params, opt_state=opt_state, normalizer=batch.normalizer,
                        update=ts.update + 1)
        return ts, metrics

    return collect, learn


def make_update(env, agent, cfg, optimizer, axis_name=AXIS):
    """The per-device update as one function; wrap with `shard_map` (see `compile_update`)."""
    collect, learn = make_update_parts(env, agent, cfg, optimizer, axis_name)

    def update(ts: TrainState, env_params, library):
        return learn(*collect(ts, env_params, library))

    return update


def _rollout_metrics(traj: Transition, cur, axis_name=AXIS):
    """Means over the rollout; episode statistics over the episodes that ended on any
    device (NaN where none did, so plots show a gap rather than a false zero)."""
    ended = traj.metrics["episode/ended"]
    total = lambda x: jax.lax.psum(jnp.sum(x), axis_name)  # noqa: E731
    n_ended = total(ended)
    safe = jnp.maximum(n_ended, 1.0)
    out = {"rollout/reward": traj.reward.mean(),
           "rollout/episode_length": jnp.where(
               n_ended > 0, total(traj.metrics["episode/length"] * ended) / safe, jnp.nan),
           "rollout/failure_rate": jnp.where(
               n_ended > 0, total(traj.metrics["episode/failed"]) / safe, jnp.nan),
           "rollout/episodes_ended": n_ended,
           "curriculum/mean_failure_pct": cur.failure_rate.mean(),
           "curriculum/max_failure_pct": cur.failure_rate.max(),
           "curriculum/max_bin_hazard": cur.bin_hazard.max()}
    for k, v in traj.metrics.items():
        if k.startswith(("reward/", "error/", "term/")):
            out[k] = v.mean()
    out["rollout/tracking_reward"] = sum(v.mean() for k, v in traj.metrics.items()
                                         if k.startswith("reward/") and k[7:] in _TRACKING)
    return out


# ---------------------------------------------------------------- sharding plumbing

def make_mesh(devices=None) -> Mesh:
    return Mesh(np.array(devices or jax.devices()), (AXIS,))


def state_specs(ts: TrainState) -> TrainState:
    """PartitionSpecs: env-indexed leaves split over devices, the rest replicated."""
    return TrainState(params=P(), opt_state=P(), normalizer=P(), curriculum=P(),
                      env_state=P(AXIS), policy_keys=P(AXIS), key=P(), update=P())


def shard_state(ts: TrainState, mesh: Mesh) -> TrainState:
    specs = state_specs(ts)
    return jax.tree_util.tree_map(
        lambda spec, sub: jax.tree_util.tree_map(
            lambda x: jax.device_put(x, NamedSharding(mesh, spec)), sub),
        specs, ts, is_leaf=lambda x: isinstance(x, P))


def _with_shardings(shapes, specs, mesh: Mesh):
    """`shapes` (ShapeDtypeStructs) given the shardings of `specs` (a prefix tree of
    PartitionSpecs) on `mesh`."""
    return jax.tree_util.tree_map(
        lambda spec, sub: jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=NamedSharding(mesh, spec),
                                           weak_type=getattr(x, "weak_type", False)), sub),
        specs, shapes, is_leaf=lambda x: isinstance(x, P))


def abstract_state(ts: TrainState, mesh: Mesh) -> TrainState:
    """`shard_state`'s result as `jax.ShapeDtypeStruct`s (shape, dtype, sharding): what
    the update lowers for before the state exists."""
    return _with_shardings(ts, state_specs(ts), mesh)


def compile_update(env, agent, cfg, optimizer, mesh: Mesh, ts_example: TrainState):
    """The jitted update `(ts, env_params, library) -> (ts, metrics)` over `mesh`: one
    program, or with `cfg.split_update` a `SplitUpdate` of two (the same computation)."""
    specs = state_specs(ts_example)
    shard = lambda f, in_specs, out_specs: jax.jit(jax.shard_map(  # noqa: E731
        f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False))
    if not cfg.get("split_update", False):
        return shard(make_update(env, agent, cfg, optimizer), (specs, P(), P()), (specs, P()))
    collect, learn = make_update_parts(env, agent, cfg, optimizer)
    return SplitUpdate(shard(collect, (specs, P(), P()), (specs, ROLLOUT_SPECS)),
                       shard(learn, (specs, ROLLOUT_SPECS), (specs, P())), mesh)


class SplitUpdate:
    """The update as two jitted programs, collect (the rollout) then learn (the epochs):
    XLA compiles a program on one thread for most of its passes, so two halves compiled
    side by side (`lower(...).compile()`) finish sooner than the whole; a call runs one
    after the other (both dispatched at once, no wait between them)."""

    def __init__(self, collect, learn, mesh: Mesh):
        self.collect, self.learn, self.mesh = collect, learn, mesh

    def __call__(self, ts, env_params, library):
        return self.learn(*self.collect(ts, env_params, library))

    def lower(self, ts, env_params, library):
        traced = self.collect.trace(ts, env_params, library)
        # learn lowers for what collect returns, placed as collect's out_specs place it
        ts_out, rollout_shapes = traced.out_info
        return SplitLowered(traced.lower(), self.learn.lower(
            _with_shardings(ts_out, state_specs(ts_out), self.mesh),
            _with_shardings(rollout_shapes, ROLLOUT_SPECS, self.mesh)))


def _timed_compile(lowered):
    t0 = time.monotonic()
    return lowered.compile(), time.monotonic() - t0


class SplitLowered:
    """`SplitUpdate.lower`'s result: `compile()` compiles both halves on two threads."""

    def __init__(self, collect, learn):
        self.collect, self.learn = collect, learn

    def as_text(self) -> str:
        return self.collect.as_text() + "\n" + self.learn.as_text()

    def compile(self):
        with concurrent.futures.ThreadPoolExecutor(2, thread_name_prefix="update-half") as pool:
            learn = pool.submit(_timed_compile, self.learn)
            collect, collect_s = _timed_compile(self.collect)
            learn, learn_s = learn.result()
            # which half bounds a cold start (XLA's compile and autotuning of each)
            return SplitCompiled(collect, learn, {"collect": collect_s, "learn": learn_s})


class SplitCompiled:
    """Both halves' executables, called as the update is; `compile_s`: each half's compile
    seconds (side by side, so the update's compile is about the larger)."""

    def __init__(self, collect, learn, compile_s=None):
        self.collect, self.learn = collect, learn
        self.compile_s = compile_s or {}

    def __call__(self, ts, env_params, library):
        return self.learn(*self.collect(ts, env_params, library))

    def as_text(self) -> str:
        return self.collect.as_text() + "\n" + self.learn.as_text()
