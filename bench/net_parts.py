"""Where the networks' learning time goes: each part of the expert's networks alone,
forward and backward on one minibatch, its time, XLA's FLOP count and the FLOP rate the
hardware reached on it.

    python bench/net_parts.py [--minibatch 49152] [--precision tensorfloat32]
        [--attention einsum broadcast] [--vae-dtype bfloat16] [--recon-fraction 0.25]
        [--repeats 10] [--json PATH]

Parts (each a gradient of a scalar loss with respect to the part's parameters, as in an
SGD step; the attention core with respect to its queries, keys and values):
  encoder    the VAE encoder, 5 history frames + [CLS] -> (mu, log sigma)
  decoder    the VAE decoder, z -> 3 future frames, with its reconstruction MSE, on the
             reconstruction's share of the minibatch
  attention  the encoder's softmax attention core alone (6 tokens, 8 heads of 32), x 3
             layers' worth is inside `encoder`
  actor      the actor MLP on (o, m, z)
  critic     the critic MLP on the privileged observation
  sgd step   the whole PPO + VAE loss, gradient and Adam step (bench/net_precision.py)
MFLOP / sample is per minibatch sample, so the parts add up to the step. A part whose
FLOP rate is far below the others' is where the GPU idles. Measures; asserts nothing.
Defaults: the default recipe's minibatch (8192 x 24 / 4), VAE dtype and reconstruction
share.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
import net_precision as npb  # noqa: E402  (its observation, timing and FLOP helpers)


def _scalar(tree):
    """A loss that reads every output: the sum of each leaf's mean square."""
    return sum(jnp.mean(jnp.square(x.astype(jnp.float32))) for x in jax.tree_util.tree_leaves(tree))


def parts(batch: int, attention: str, vae_dtype: str = "float32", recon_fraction: float = 1.0):
    """name -> (function of (params, inputs), params, inputs) for each part."""
    from telegate_jax.nets import policy
    from telegate_jax.nets import vae as vae_lib

    obs = npb._observation(jax.random.PRNGKey(0), batch)
    key = jax.random.PRNGKey(1)
    z = jax.random.normal(key, (batch, vae_lib.LATENT_DIM))
    out = {}
    enc = vae_lib.Encoder(attention=attention, dtype=vae_dtype)
    out["encoder"] = (lambda p, x: _scalar(enc.apply(p, x)), enc.init(key, obs.history[:1]), obs.history)
    dec = vae_lib.Decoder(attention=attention, dtype=vae_dtype)
    keep = max(1, round(recon_fraction * batch))
    out["decoder"] = (lambda p, x: jnp.mean(vae_lib.reconstruction_loss(dec.apply(p, x[0]), x[1])),
                      dec.init(key, z[:1]), (z[:keep], obs.future[:keep]))
    qkv = tuple(jax.random.normal(k, (batch, 6, 8, 32)) for k in jax.random.split(key, 3))
    core = vae_lib.ATTENTION[attention]
    out["attention"] = (lambda p, x: _scalar(core(*p)), qkv, ())
    actor = policy.Actor()
    out["actor"] = (lambda p, x: _scalar(actor.apply(p, *x)),
                    actor.init(key, obs.proprio[:1], obs.ref[:1], z[:1]), (obs.proprio, obs.ref, z))
    critic = policy.Critic()
    out["critic"] = (lambda p, x: _scalar(critic.apply(p, x)), critic.init(key, obs.critic[:1]), obs.critic)
    return out


def measure(batch=49152, precision="", attention="einsum", repeats=10, vae_dtype=None,
            recon_fraction=None):
    """A row per part and one for the whole SGD step; `vae_dtype` and `recon_fraction`
    default to the default recipe's."""
    from telegate_jax.ppo import train
    from telegate_jax.stages import expert

    cfg = expert.expert_config()
    cfg.net_precision = precision
    vae_dtype = vae_dtype or cfg.vae_dtype
    recon_fraction = cfg.vae_recon_fraction if recon_fraction is None else recon_fraction
    whole = npb.measure([precision or "float32"], minibatch=batch, rollout_envs=8, repeats=repeats,
                        attentions=(attention,), vae_dtypes=(vae_dtype,),
                        recon_fractions=(recon_fraction,))[0]
    rows = []
    for name, (loss, params, inputs) in parts(batch, attention, vae_dtype, recon_fraction).items():
        def step(p, x, _loss=loss):
            with train.net_precision(cfg):
                return jax.value_and_grad(_loss)(p, x)

        _, compile_s, seconds, flops = npb._time(step, (params, inputs), repeats)
        rows.append({"part": name, "ms": 1e3 * seconds, "mflop_per_sample": flops / batch / 1e6,
                     "tflop_per_s": flops / seconds / 1e12, "compile_s": compile_s})
        print(json.dumps(rows[-1]), flush=True)
    if "error" not in whole:
        flops = whole["sgd_mflop_per_sample"] * 1e6 * batch
        rows.append({"part": "sgd step", "ms": whole["sgd_step_ms"],
                     "mflop_per_sample": whole["sgd_mflop_per_sample"],
                     "tflop_per_s": flops / (whole["sgd_step_ms"] / 1e3) / 1e12,
                     "compile_s": whole["compile_s"]})
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minibatch", type=int, default=npb.SHAPES["fast"][0])
    p.add_argument("--precision", default="", help="net_precision (GPU only; empty: float32)")
    p.add_argument("--attention", nargs="+", default=["einsum"], help="nets.vae.ATTENTION names")
    p.add_argument("--vae-dtype", choices=["float32", "bfloat16"], default=None,
                   help="the VAE's activations (default: the default recipe's)")
    p.add_argument("--recon-fraction", type=float, default=None,
                   help="the decoder's share of the minibatch (default: the default recipe's)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--json")
    args = p.parse_args(argv)
    from telegate_jax import jax_cache
    from telegate_jax.stages import expert

    jax_cache.enable()
    recipe = expert.expert_config()
    vae_dtype = args.vae_dtype or recipe.vae_dtype
    recon = recipe.vae_recon_fraction if args.recon_fraction is None else args.recon_fraction
    device = jax.devices()[0].device_kind
    print(f"device: {device}; minibatch {args.minibatch}; precision {args.precision or 'float32'}; "
          f"VAE {vae_dtype}, reconstruction on {recon:g} of the minibatch", flush=True)
    table = {att: measure(args.minibatch, args.precision, att, args.repeats, vae_dtype, recon)
             for att in args.attention}
    print(f"\n{'attention':<10} {'part':<10} {'fwd+bwd':>10} {'MFLOP/sample':>13} {'TFLOP/s':>8}")
    for att, rows in table.items():
        for r in rows:
            print(f"{att:<10} {r['part']:<10} {r['ms']:8.2f}ms {r['mflop_per_sample']:13.2f} "
                  f"{r['tflop_per_s']:8.3f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": device, "minibatch": args.minibatch,
                       "precision": args.precision or "float32", "vae_dtype": vae_dtype,
                       "recon_fraction": recon, "rows": table}, f, indent=2)


if __name__ == "__main__":
    main()
